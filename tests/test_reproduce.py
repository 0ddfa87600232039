"""Table I aggregation, headline figures and the training cache of the pipeline."""

import numpy as np
import pandas as pd
import pytest

from anodec.paper import reproduce as rp


def _per_reference() -> pd.DataFrame:
    rows = []
    for setup, counts in ((1, (2, 2, 12)), (2, (2, 2, 4))):
        for family, n in zip(("step", "double_step", "spline"), counts):
            for i in range(n):
                rows.append({"setup": setup, "references": family, "index": i, "pid_rmse": 10.0 + i, "anodec_rmse": 5.0 + 2 * i})
    return pd.DataFrame(rows)


def test_table1_has_the_papers_columns_and_counts():
    table = rp.table1(_per_reference())
    assert list(table.columns) == ["setup", "references", "n", "pid_mean", "pid_std", "anodec_mean", "anodec_std"]
    assert table.n.tolist() == [2, 2, 12, 2, 2, 4]
    step = table.iloc[0]
    assert step.pid_mean == pytest.approx(10.5) and step.pid_std == pytest.approx(0.5)  # ddof = 0


def test_headline_counts_wins_and_mean_reduction():
    df = pd.DataFrame({"setup": [1, 1], "references": ["step", "step"], "index": [0, 1], "pid_rmse": [10.0, 10.0], "anodec_rmse": [5.0, 12.0]})
    h = rp.headline(df)["all"]
    assert h["anodec_wins"] == 1 and h["n"] == 2
    assert h["mean_reduction_pct"] == pytest.approx(100 * (0.5 - 0.2) / 2)


def test_markdown_puts_the_paper_beside_ours():
    md = rp.table1_markdown(rp.table1(_per_reference()))
    assert "12.89 ± 6.14" in md and "| 1 | Cubic Splines | 12 |" in md


def test_quick_mode_cuts_steps_and_redirects_outputs(monkeypatch):
    monkeypatch.setenv("ANODEC_QUICK", "1")
    assert rp.quick_steps(50_000, 12_000) == (rp.QUICK_MODEL_STEPS, rp.QUICK_CONTROLLER_STEPS)
    assert "quick" in str(rp.figures_dir())
    monkeypatch.setenv("ANODEC_QUICK", "0")
    assert rp.quick_steps(50_000, 12_000) == (50_000, 12_000)


def test_training_cache_hits_on_the_same_config_and_misses_on_another(tmp_path, monkeypatch):
    monkeypatch.setenv("ANODEC_CACHE_DIR", str(tmp_path))
    data = rp.probing_data(1)
    config = rp.TrainConfig(setup=1, model_steps=20, controller_steps=5)
    model, fit, cached = rp.learn_model(config, data, progress=False)
    assert not cached and any(tmp_path.rglob("model-*.pt"))
    again, fit2, cached2 = rp.learn_model(config, data, progress=False)
    assert cached2 and fit2.history["train_loss"] == pytest.approx(fit.history["train_loss"])
    for a, b in zip(model.parameters(), again.parameters()):
        assert np.array_equal(a.numpy(), b.numpy())
    _, _, cached3 = rp.learn_model(rp.TrainConfig(setup=1, model_steps=21), data, progress=False)
    assert not cached3
    _, _, forced = rp.learn_model(config, data, force=True, progress=False)
    assert not forced
    ctl, _, c1 = rp.learn_controller(config, model, data, progress=False)
    _, _, c2 = rp.learn_controller(config, again, data, progress=False)
    assert not c1 and c2


def test_robust_design_cache_hits_on_the_second_call(tmp_path, monkeypatch):
    monkeypatch.setenv("ANODEC_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("ANODEC_QUICK", "1")  # the tiny recipe (its rig_snapshots tuple must survive the JSON sidecar)
    first, config, cached = rp.robust_design(1, 0, progress=False)
    assert not cached
    again, config2, cached2 = rp.robust_design(1, 0, progress=False)
    assert cached2 and config2 == config and type(again) is type(first)
    # another recipe is cached under its own key, not served from notebook 08's entry
    from dataclasses import replace

    other = replace(rp.robust_recipe(), anti_windup_zone=2.0)
    _, config3, cached3 = rp.robust_design(1, 0, progress=False, recipe=other)
    assert not cached3 and config3["anti_windup_zone"] == 2.0 and config["anti_windup_zone"] == 0.0
    assert rp.robust_design(1, 0, progress=False, recipe=other)[2]


def test_recording_the_probing_trials_again_gives_the_committed_data():
    for setup in rp.SETUPS:
        committed, again = rp.probing_data(setup), rp.record_probing(setup)
        assert np.array_equal(committed.u, again.u) and np.array_equal(committed.phi, again.phi)


def test_model_closed_loop_check_reports_a_model_that_drifts_out_of_range():
    """A learned model whose loop drifts far outside the angle range is the check's finding, not a sensor fault."""
    import torch

    from anodec.models import NeuralODEModel

    data = rp.probing_data(2)
    span = data.phi_max - data.phi_min
    model = NeuralODEModel(9, seed=0, dtype=torch.float64)
    with torch.no_grad():  # dxi/dt = tanh(b1) whatever u: phi drifts by 3 spans over one trial
        model.A1.zero_()
        model.b1.fill_(float(np.arctanh(0.9)))
        model.A2.zero_()
        model.A2[0, 0] = 3.0 * span / (0.9 * data.u.shape[1] * data.dt)
        model.b2.fill_(data.phi_max)
    check = rp.model_closed_loop_check(2, model, data, n_levels=2)
    assert np.isfinite(check[["pid_rmse_model", "final_model"]].to_numpy()).all()
    assert (check.final_model > data.phi_max + 2.0 * span).all()


@pytest.mark.parametrize("setup", [1, 2])
def test_reference_trial_is_the_trial_of_evaluate_references(setup):
    _, trials = rp.evaluate_references(setup, {"pid": rp.baseline_pid()})
    for (family, index, _), trial in trials.items():
        again = rp.reference_trial(setup, family, index, rp.baseline_pid())
        assert np.array_equal(again.phi, trial.phi) and np.array_equal(again.u, trial.u), (family, index)


def test_reference_trial_names_what_is_wrong():
    with pytest.raises(ValueError, match=r"family 'ramp': Setup 1 has the reference families \['step', 'double_step', 'spline'\]"):
        rp.reference_trial(1, "ramp", 0, rp.baseline_pid())
    with pytest.raises(ValueError, match="index 4: Setup 2 has 4 spline references, 0 to 3"):
        rp.reference_trial(2, "spline", 4, rp.baseline_pid())
    with pytest.raises(ValueError, match="setup must be 1"):
        rp.reference_trial(3, "step", 0, rp.baseline_pid())

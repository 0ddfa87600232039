"""The robust recipe (anodec.robust): options, references, integral start, a tiny design on a suite plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from anodec import design
from anodec.controllers import NeuralODEController, pi_controller
from anodec.models import NeuralODEModel
from anodec.robust import ROBUST, RobustRecipe, needs_closed_loop, reachable_band, reference_pool
from anodec.training import fit_controller_ensemble

TINY = RobustRecipe(ensemble=2, n_trials=3, model_steps=15, refit_steps=5, controller_steps=6, retrain_steps=3,
                    batch_size=4, pool_size=8, loop_references=1)


@pytest.mark.parametrize(("field", "value", "match"), [
    ("ensemble", 0, "ensemble must be an integer >= 1"),
    ("ensemble", 6, "needs at least ensemble \\+ 1 = 7 probing trials"),
    ("references", "splines", "references must be 'mixed' or 'constant'"),
    ("pi_start", "oracle", "pi_start must be 'rig' or 'model'"),
    ("loop_rounds", -1, "loop_rounds must be an integer >= 0"),
    ("lam", math.nan, "lam must be finite"),
    ("keep_margin", 1.0, "keep_margin must be < 1"),
    ("keep_margin", -0.1, "keep_margin must be finite and >= 0"),
    ("gain_perturbation", -0.1, "gain_perturbation must be finite and >= 0"),
    ("rig_snapshots", (0.5, 1.0), "rig_snapshots must be a tuple of fractions in \\(0, 1\\)"),
    ("rig_snapshots", [0.5], "rig_snapshots must be a tuple of fractions"),
    ("hold", "cubic", "hold must be 'linear' or 'zoh'"),
    ("keep_rule", "all", "keep_rule must be 'mean' or 'every'"),
    ("closed_loop_probing", 6, "closed_loop_probing=6 leaves no open-loop probing trial"),
    ("closed_loop_probing", -1, "closed_loop_probing must be an integer >= 0"),
    ("anti_windup_zone", -1.0, "anti_windup_zone must be finite and >= 0"),
    ("start_candidates", 0, "start_candidates must be an integer >= 1"),
    ("start_candidates", 1.5, "start_candidates must be an integer >= 1"),
])
def test_recipe_rejects_bad_options(field, value, match):
    with pytest.raises(ValueError, match=match):
        RobustRecipe(**{field: value})


def test_design_rejects_an_unknown_recipe():
    from anodec.plants.suite import make_plant

    with pytest.raises(ValueError, match=r"recipe must be one of \['feedforward', 'paper', 'paper-text', 'pi-loop', 'robust'\] or a recipe object, got 'fast'"):
        design(make_plant("dead_time"), recipe="fast")


def test_paper_options_are_refused_by_the_other_recipes():
    """``design()``'s paper-recipe keywords are an error with another recipe, never silently ignored."""
    from anodec.plants.suite import make_plant

    with pytest.raises(ValueError, match="hold sets an option of the paper recipe; recipe 'pi-loop' does not take it"):
        design(make_plant("dead_time"), recipe="robust", hold="zoh")
    with pytest.raises(ValueError, match="model_steps, n_trials set options of the paper recipe"):
        design(make_plant("dead_time"), recipe=TINY, model_steps=-5, n_trials=3)
    with pytest.raises(ValueError, match="dataset= .* applies to recipe 'paper' only"):
        design(make_plant("dead_time"), recipe="pi-loop", dataset=object())  # type: ignore[arg-type]


def test_reachable_band_is_inside_the_data_and_the_range():
    phi = np.concatenate([np.full(10, -1.0), np.linspace(-0.5, 0.9, 500)])
    lo, hi = reachable_band(phi, -1.0, 0.8)
    assert -0.5 < lo < hi < 0.8
    with pytest.raises(ValueError, match="span no band"):
        reachable_band(np.zeros(100), -1.0, 1.0)


def test_reference_pool_is_seeded_bounded_and_mixed():
    a = reference_pool(-0.3, 0.6, 500, 16, seed=4)
    assert np.array_equal(a, reference_pool(-0.3, 0.6, 500, 16, seed=4))
    assert not np.array_equal(a, reference_pool(-0.3, 0.6, 500, 16, seed=5))
    assert a.min() >= -0.3 and a.max() <= 0.6
    constant_rows = sum(np.ptp(row) == 0 for row in a)
    assert 0 < constant_rows < 16  # constants and moving references
    assert all(np.ptp(row) == 0 for row in reference_pool(-0.3, 0.6, 500, 8, seed=4, kind="constant"))


def test_needs_closed_loop_sees_a_trial_lying_on_a_stop():
    t = np.linspace(0, 5, 500)
    assert needs_closed_loop(np.where(t > 0.8, 1.0, 0.01), -1.0, 1.0)
    assert not needs_closed_loop(0.7 * np.sin(t), -1.0, 1.0)


def test_pi_controller_integrates_and_training_keeps_the_integrator():
    c = pi_controller(2.0, 30.0, -6.0, 6.0, dtype=torch.float32)
    rt = c.runtime(0.01)
    rt.reset()
    us = [rt.step(0.0, 0.01) for _ in range(200)]  # constant error 0.01 rad: u ramps like kp e + ki t e
    assert 0.0 == us[0] and us[-1] > us[100] > us[10] > 0
    assert us[-1] == pytest.approx(2.0 * 0.01 + 30.0 * 0.01 * 1.99, rel=0.05)
    model = NeuralODEModel(9, seed=0, dtype=torch.float32).requires_grad_(False)
    refs = torch.as_tensor(reference_pool(-0.5, 0.5, 100, 8, seed=0), dtype=torch.float32)
    trained, fit = fit_controller_ensemble([model, model], c, refs, refs[:2], steps=5, batch_size=4, progress=False,
                                           lr=1e-2)
    assert fit.steps_done == 5
    assert torch.equal(trained.A1[0], c.A1[0]) and torch.equal(trained.b1[0], c.b1[0])
    assert not torch.equal(trained.A1[1:], c.A1[1:])


def test_tiny_robust_design_counts_rig_time_and_keeps_the_best_candidate():
    from anodec.plants.suite import make_plant

    result = design(make_plant("dead_time", 0), seed=0, recipe=TINY, trial_duration=1.0, progress=False)
    cfg = result.config
    assert cfg["recipe"] == "robust" and cfg["identification"] == "open-loop" and len(result.ensemble) == 2
    scores = {h["candidate"]: h["rig_rmse_deg"] for h in cfg["history"] if "candidate" in h}
    chosen = next(h["chosen"] for h in cfg["history"] if "chosen" in h)
    # the start stays unless a trained candidate beats it by more than keep_margin
    margin = {"start": 1.0 - TINY.keep_margin}
    assert chosen == min(scores, key=lambda k: scores[k] * margin.get(k, 1.0))
    per_ref = [h["rig_rmse_per_reference_deg"] for h in cfg["history"] if "candidate" in h]
    assert all(len(r) == TINY.loop_references for r in per_ref)
    assert [float(np.mean(r)) for r in per_ref] == list(scores.values())
    tuner = cfg["rig_time_s"] - (3 + len(scores)) * 1.0
    assert 0 < tuner <= TINY.tune_trials * 1.0 + 6.0 + 1e-9  # tuner budget: max(tune_trials x T, 6 s)
    assert isinstance(result.controller, NeuralODEController) or chosen == "start"


def test_keep_rule_every_needs_a_win_on_each_loop_reference():
    from anodec.recipes.robust import _keep_best

    start = (10.0, [12.0, 8.0], "start", "pi", None)
    lucky = (8.0, [6.0, 10.0], "round 0", "a", None)  # 20 % better on the mean, worse on the second reference
    steady = (9.0, [10.8, 7.2], "round 0 @150", "b", None)  # 10 % better on both
    assert _keep_best([start, lucky, steady], 0.05)[1] == "round 0"
    assert _keep_best([start, lucky, steady], 0.05, "every")[1] == "round 0 @150"
    assert _keep_best([start, lucky], 0.05, "every")[1] == "start"
    assert _keep_best([start, steady], 0.15, "every")[1] == "start"  # 10 % is inside a 15 % margin
    assert _keep_best([lucky, steady], 0.05, "every")[1] == "round 0"  # no start: the lowest mean


def test_a_snapshot_is_what_the_shorter_run_returns():
    from anodec.training import _snapshot_controllers

    c = pi_controller(2.0, 30.0, -6.0, 6.0, dtype=torch.float32)
    model = NeuralODEModel(9, seed=0, dtype=torch.float32).requires_grad_(False)
    refs = torch.as_tensor(reference_pool(-0.5, 0.5, 100, 8, seed=0), dtype=torch.float32)
    kw = dict(batch_size=4, progress=False, lr=1e-2, val_every=4)
    long, fit = fit_controller_ensemble([model], c, refs, refs[:2], steps=9, snapshot_steps=(3, 6), **kw)
    assert sorted(fit.snapshots) == [3, 6]
    for steps, snap in _snapshot_controllers(long, fit):
        short, sfit = fit_controller_ensemble([model], c, refs, refs[:2], steps=steps, **kw)
        assert sfit.best_step == fit.snapshots[steps][0]
        for name, p in short.state_dict().items():
            assert torch.equal(p, snap.state_dict()[name]), (steps, name)
    plain, _ = fit_controller_ensemble([model], c, refs, refs[:2], steps=9, **kw)
    assert all(torch.equal(p, long.state_dict()[n]) for n, p in plain.state_dict().items())


def test_perturbed_models_scale_the_output_deviation():
    from anodec.integration import simulate_model
    from anodec.robust import perturbed_models

    m = NeuralODEModel(9, seed=0, dtype=torch.float64)
    assert perturbed_models([m], 0.0) == [m]
    ms = perturbed_models([m], 0.25)
    assert len(ms) == 3 and ms[0] is m
    u = torch.linspace(-1.0, 1.0, 50, dtype=torch.float64)[None]
    y = [simulate_model(k, u, dt=0.01) - m.b2 for k in ms]
    assert torch.allclose(y[1], 1.25 * y[0]) and torch.allclose(y[2], y[0] / 1.25)
    assert torch.equal(m.A2, NeuralODEModel(9, seed=0, dtype=torch.float64).A2)  # the original is untouched


def test_lagged_model_is_the_model_behind_a_first_order_lag():
    from anodec.integration import simulate_closed_loop, simulate_model
    from anodec.robust import lagged_model, perturbed_models

    m = NeuralODEModel(9, seed=3, dtype=torch.float64).requires_grad_(False)
    u = 4.0 * torch.sin(torch.linspace(0.0, 12.0, 400, dtype=torch.float64))[None]
    y = simulate_model(m, u, dt=0.01, hold="zoh")
    # the same model fed with u low-passed (tau = 20 ms), integrated finely, against the lagged model
    tau, dt = 0.02, 0.01
    ul = torch.zeros_like(u)
    for k in range(1, u.shape[1]):
        ul[0, k] = u[0, k - 1] + (ul[0, k - 1] - u[0, k - 1]) * math.exp(-dt / tau)
    lag = lagged_model(m, tau)
    assert lag.A1.shape == (10, 11)
    y_lag = simulate_model(lag, u, dt=dt, hold="zoh")
    y_ref = simulate_model(m, ul, dt=dt, hold="linear")
    assert float((y_lag - y_ref).abs().max()) < 0.05 * float((y_lag - y).abs().max()) + 1e-4
    assert float((y_lag - y).abs().max()) > 1e-3  # the lag is there
    c = pi_controller(2.0, 30.0, -6.0, 6.0, dtype=torch.float64)
    phi, _ = simulate_closed_loop(lag, c, torch.full((2, 100), 0.1, dtype=torch.float64), dt=dt)
    assert torch.isfinite(phi).all()
    ms = perturbed_models([m], 0.0, tau)
    assert len(ms) == 2 and ms[0] is m and ms[1].A1.shape == (10, 11)
    with pytest.raises(ValueError, match="tau must be a positive number of seconds"):
        lagged_model(m, 0.0)


def test_rig_snapshots_are_scored_as_candidates():
    from dataclasses import replace

    from anodec.plants.suite import make_plant

    recipe = replace(TINY, rig_snapshots=(0.5,))
    result = design(make_plant("dead_time", 0), seed=0, recipe=recipe, trial_duration=1.0, progress=False)
    scores = [h["candidate"] for h in result.config["history"] if "candidate" in h]
    assert scores[:3] == ["start", "round 0 @3", "round 0"]


def test_closed_loop_probing_replaces_the_last_open_loop_trials():
    from dataclasses import replace

    from anodec.plants.suite import make_plant

    plain = design(make_plant("dead_time", 0), seed=0, recipe=replace(TINY, tuner_data=False), trial_duration=1.0,
                   progress=False)
    mixed = design(make_plant("dead_time", 0), seed=0, recipe=replace(TINY, tuner_data=False, closed_loop_probing=1),
                   trial_duration=1.0, progress=False)
    assert plain.config["identification"] == "open-loop"
    assert mixed.config["identification"] == "open-loop + closed-loop"
    assert mixed.dataset.u.shape == plain.dataset.u.shape  # the same number of probing trials, the same rig time
    np.testing.assert_array_equal(mixed.dataset.u[:2], plain.dataset.u[:2])  # Algorithm 1's first two
    assert not np.array_equal(mixed.dataset.u[2], plain.dataset.u[2])  # the third: the tuned PI's command
    assert mixed.config["rig_time_s"] == pytest.approx(plain.config["rig_time_s"])


def test_anti_windup_zone_reaches_the_pi_start():
    from dataclasses import replace

    from anodec.plants.suite import make_plant

    result = design(make_plant("dead_time", 0), seed=0, recipe=replace(TINY, anti_windup_zone=2.0, keep_margin=0.0,
                                                                      loop_rounds=0), trial_duration=1.0, progress=False)
    assert result.controller.anti_windup > 0 and result.controller.anti_windup_zone == 2.0


def test_zoh_recipe_trains_on_the_sampled_loop():
    from dataclasses import replace

    from anodec.plants.suite import make_plant

    c = pi_controller(2.0, 30.0, -6.0, 6.0, dtype=torch.float32)
    model = NeuralODEModel(9, seed=0, dtype=torch.float32).requires_grad_(False)
    refs = torch.as_tensor(reference_pool(-0.5, 0.5, 100, 8, seed=0), dtype=torch.float32)
    kw = dict(steps=3, batch_size=4, progress=False, lr=1e-2)
    lin, fl = fit_controller_ensemble([model], c, refs, refs[:2], **kw)
    zoh, fz = fit_controller_ensemble([model], c, refs, refs[:2], hold="zoh", **kw)
    assert fl.history["val_loss"][0] != fz.history["val_loss"][0]  # another loop from the first evaluation on
    result = design(make_plant("dead_time", 0), seed=0, recipe=replace(TINY, hold="zoh"), trial_duration=1.0,
                    progress=False)
    assert result.config["hold"] == "zoh"
    with pytest.raises(ValueError, match="RobustRecipe"):
        design(make_plant("dead_time"), recipe="robust", hold="zoh")


def test_tuner_trials_join_the_models_data_masked():
    from dataclasses import replace

    from anodec.plants.suite import make_plant
    from anodec.robust import _Recorder
    from anodec.training import fit_model

    rec = _Recorder(make_plant("dead_time", 0))
    rec.reset()
    for u in (1.0, 2.0, 3.0):
        rec.step(u)
    rec.reset()
    rec.step(0.5)
    (u, phi), = rec.model_trials(min_samples=3)
    assert u.tolist() == [1.0, 2.0, 3.0] and phi.size == 3
    # padding after a trial's end changes nothing when it is masked out
    g = np.random.default_rng(0)
    us, ys = g.normal(size=(2, 60)), 0.1 * g.normal(size=(2, 60))
    mask = np.ones((2, 60))
    mask[1, 40:] = 0.0
    kw = dict(dt=0.01, steps=4, progress=False, dtype=torch.float64)
    ys_other = ys.copy()
    ys_other[1, 40:] += 5.0
    a, _ = fit_model(us, ys, us[:1], ys[:1], mask_train=mask, **kw)
    b, _ = fit_model(us, ys_other, us[:1], ys[:1], mask_train=mask, **kw)
    assert all(torch.equal(p, b.state_dict()[n]) for n, p in a.state_dict().items())
    with pytest.raises(ValueError, match="mask_train must be non-negative weights of shape"):
        fit_model(us, ys, us[:1], ys[:1], mask_train=np.ones((2, 5)), **kw)
    result = design(make_plant("dead_time", 0), seed=0, recipe=replace(TINY, tuner_data=True), trial_duration=1.0,
                    progress=False)
    assert result.config["tuner_data"] is True and result.dataset.u.shape[0] == TINY.n_trials  # probing data only
    plain = design(make_plant("dead_time", 0), seed=0, recipe=replace(TINY, tuner_data=False), trial_duration=1.0,
                   progress=False)
    assert not torch.equal(result.ensemble[0].A1, plain.ensemble[0].A1)  # the models saw more data


def test_defaults_are_the_recipe():
    assert ROBUST == RobustRecipe() and ROBUST.integral and ROBUST.ensemble == 3
    assert ROBUST.anti_windup and ROBUST.feedthrough and ROBUST.keep_margin == 0.05
    assert ROBUST.rig_snapshots == (0.1, 0.33) and ROBUST.hold == "linear"
    assert ROBUST.gain_perturbation == 0.0 and ROBUST.lag_perturbation == 0.0
    assert ROBUST.tuner_data and ROBUST.keep_rule == "every"


def test_cli_refuses_the_robust_recipe_on_recorded_data(tmp_path, capsys):
    from anodec import cli

    assert cli.main(["design", "--recipe", "robust", "--data", str(tmp_path), "--no-progress"]) == 2
    assert "--recipe robust runs trials on the plant; it cannot design from --data" in capsys.readouterr().err


def test_every_scoreboard_variant_is_a_valid_recipe_stated_against_its_base():
    from dataclasses import replace

    from anodec.bench import METHODS
    from anodec.bench.methods import ROBUST_VARIANTS

    recipes = {name: RobustRecipe(**changes) for name, changes in ROBUST_VARIANTS.items()}
    assert recipes["anodec_robust"] == ROBUST
    assert all(r != ROBUST for name, r in recipes.items() if name != "anodec_robust")
    assert len(set(recipes.values())) == len(recipes)  # no two names for one recipe
    assert set(ROBUST_VARIANTS) <= set(METHODS)
    previous = RobustRecipe(tuner_data=False, keep_rule="mean")
    assert recipes["robust_previous_default"] == previous
    # the rows measured beside an earlier default keep that default's options
    assert recipes["robust_no_snapshots"] == replace(previous, rig_snapshots=())
    assert recipes["robust_zoh"] == replace(previous, rig_snapshots=(), hold="zoh")
    assert recipes["robust_loop_refs_3"] == replace(previous, loop_references=3)


def test_check_tuner_pick_runs_distinct_unaborted_runners_up_and_keeps_the_best():
    from types import SimpleNamespace

    from anodec.controllers import PID
    from anodec.recipes.robust import _check_tuner_pick

    pid = PID(kp=2.0, ki=8.0, kd=0.0, u_min=-1.0, u_max=1.0)
    pid.tuning = SimpleNamespace(history=[
        {"kp": 2.0, "ki": 8.0, "cost": 1.0, "aborted": False},  # the pick itself
        {"kp": 9.0, "ki": 9.0, "cost": 0.5, "aborted": True},  # aborted: never a candidate
        {"kp": 1.0, "ki": 4.0, "cost": 1.5, "aborted": False},
        {"kp": 4.0, "ki": 16.0, "cost": 2.0, "aborted": False},
        {"kp": 0.5, "ki": 2.0, "cost": math.inf, "aborted": False},
    ])

    class Rig:  # a first-order plant: the tracking error is lowest for the highest gains here
        dt, u_min, u_max, phi_min, phi_max = 0.01, -1.0, 1.0, -1.0, 1.0

        def reset(self):
            self.phi = 0.0
            return self.phi

        def step(self, u):
            self.phi += self.dt * 5.0 * (u - self.phi)
            return self.phi

    refs = np.full((1, 100), 0.3)
    log, rig_time = [], [0.0]
    best, (rmse, per_ref) = _check_tuner_pick(Rig(), pid, 3, refs, None, log, rig_time)
    assert [(h["kp"], h["ki"]) for h in log] == [(2.0, 8.0), (1.0, 4.0), (4.0, 16.0)]
    assert [h["candidate"] for h in log] == ["tuned PI", "tuned PI, runner-up 1", "tuned PI, runner-up 2"]
    assert rig_time[0] == pytest.approx(3.0)
    scores = [h["rig_rmse_deg"] for h in log]
    assert rmse == min(scores) and per_ref == log[int(np.argmin(scores))]["rig_rmse_per_reference_deg"]
    assert (best.kp, best.ki) == (4.0, 16.0) and best.tuning is pid.tuning
    same, _ = _check_tuner_pick(Rig(), pid, 1, refs, None, [], [0.0])
    assert same is pid


def test_start_candidates_score_the_tuners_runners_up_before_training():
    from dataclasses import replace

    from anodec.plants.suite import make_plant

    base = replace(TINY, tune_trials=12.0)  # 12 s of tuning at 1-s trials: the tuner tries several gains
    recipe = replace(base, start_candidates=2)
    result = design(make_plant("dead_time", 0), seed=0, recipe=recipe, trial_duration=1.0, progress=False)
    cfg = result.config
    cands = [h for h in cfg["history"] if "candidate" in h]
    assert [h["candidate"] for h in cands[:2]] == ["tuned PI", "tuned PI, runner-up 1"]
    assert "start" not in [h["candidate"] for h in cands]  # the start's trials are the winner's
    winner = min(cands[:2], key=lambda h: h["rig_rmse_deg"])
    assert cfg["pi_start"] == {"kp": winner["kp"], "ki": winner["ki"]}
    plain = design(make_plant("dead_time", 0), seed=0, recipe=base, trial_duration=1.0, progress=False).config
    assert cfg["rig_time_s"] == pytest.approx(plain["rig_time_s"] + recipe.loop_references * 1.0)


def test_robust_rig_time_counts_the_tuners_runners_up():
    from anodec.bench.methods import Budget, robust_rig_time
    from anodec.plants.suite import PLANTS

    T = PLANTS["dead_time"].duration
    base = robust_rig_time("dead_time", Budget())
    assert base == pytest.approx((ROBUST.tune_trials + ROBUST.n_trials + 5 * ROBUST.loop_references) * T)
    assert robust_rig_time("dead_time", Budget(), "robust_check_tuner") == pytest.approx(base + ROBUST.loop_references * T)
    assert robust_rig_time("dead_time", Budget(), "robust_tune_6") == pytest.approx(base + 3 * T)

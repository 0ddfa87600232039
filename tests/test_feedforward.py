"""The reference feedforward (anodec.feedforward), its compiled adjoint, the preview interface of run_trial,
and the feedforward recipe."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import anodec
from anodec import feedforward as F
from anodec.controllers import PID
from anodec.models import NeuralODEModel
from anodec.plants.model_rig import ModelRig
from anodec.recipes import FEEDFORWARD, RECIPES, FeedforwardRecipe, RobustRecipe, design, recipe_named

from .test_recipes import TINY, Tank


def _models(count: int = 3, latent: int = 5) -> list[NeuralODEModel]:
    models = [NeuralODEModel(latent, seed=s) for s in range(count)]
    with torch.no_grad():  # livelier than the initialisation: the loop saturates and the anti-windup acts
        for m in models:
            m.A1.mul_(3.0)
            m.A2.mul_(2.0)
    return models


def _refs(n: int = 120) -> np.ndarray:
    t = np.arange(n) * 0.01
    return np.stack([np.where(t < 0.5, 0.4, -0.3), 0.3 * np.sin(4 * t), np.full(n, -0.5)])


PI = PID(kp=3.0, ki=20.0, u_min=-1.0, u_max=1.0)


@pytest.mark.parametrize("anti_windup", [True, False])
def test_compiled_adjoint_matches_autograd(anti_windup):
    models, refs = _models(), _refs()
    pid = PID(kp=PI.kp, ki=PI.ki, u_min=PI.u_min, u_max=PI.u_max, anti_windup=anti_windup)
    params = F._stack(models)
    ff = np.random.default_rng(0).normal(0.0, 0.4, refs.shape)
    opts = F.FeedforwardOptions(spread=0.7, smooth=0.3)
    loss, grad = F._loss_and_grad(params, pid, ff, refs, 0.01, 0.5, opts)
    ff_t = torch.tensor(ff, requires_grad=True)
    phi = F._rollout(params, pid, ff_t, torch.tensor(refs), 0.01)
    lin = F._fast_rollout(params, pid, ff, refs, 0.01)[3]
    assert 0.05 < lin.mean() < 0.95  # the test covers both clipped and linear samples
    ref_t = torch.tensor(refs)
    expect = (((ref_t[None] - phi) ** 2).mean(dim=(0, 2)) + opts.spread * phi.var(dim=0, unbiased=False).mean(-1)
              + opts.smooth * ((0.5 * (ff_t[:, 1:] - ff_t[:, :-1])) ** 2).mean(-1))
    expect.sum().backward()
    assert np.allclose(loss, expect.detach().numpy(), rtol=1e-12, atol=0)
    assert ff_t.grad is not None
    assert np.abs(grad - ff_t.grad.numpy()).max() <= 1e-10 * np.abs(grad).max()


def test_plan_lowers_the_predicted_error_and_is_bounded():
    models, refs = _models(), _refs()
    opts = F.FeedforwardOptions(iterations=60, spread=0.0, smooth=0.0)
    ff = F.plan_feedforward(models, PI, refs, 0.01, phi_range=(-1.0, 1.0), options=opts)
    assert ff.shape == refs.shape and np.abs(ff).max() <= PI.u_max - PI.u_min
    before = ((F.predict_closed_loop(models, PI, refs, 0.01) - refs) ** 2).mean()
    after = ((F.predict_closed_loop(models, PI, refs, 0.01, ff) - refs) ** 2).mean()
    assert after < 0.8 * before
    # zero iterations: the plain PI
    assert not F.plan_feedforward(models, PI, refs, 0.01, phi_range=(-1, 1), options=F.FeedforwardOptions(iterations=0)).any()


def test_plans_in_a_batch_are_the_plans_made_one_at_a_time():
    models, refs = _models(2), _refs()
    opts = F.FeedforwardOptions(iterations=15)
    batch = F.plan_feedforward(models, PI, refs, 0.01, phi_range=(-1.0, 1.0), options=opts)
    for row, ref in zip(batch, refs):
        assert np.array_equal(row, F.plan_feedforward(models, PI, ref, 0.01, phi_range=(-1.0, 1.0), options=opts)[0])


def test_the_runtime_on_the_model_is_what_the_planner_predicts():
    """run_trial hands the whole reference to plan(); on a rig that is the model, the trial is the prediction."""
    model = _models(1)[0]
    ff = F.FeedforwardPI(PI, [model], 0.01, (-1.0, 1.0), F.FeedforwardOptions(iterations=10))
    rig = ModelRig(model, 0.01, PI.u_min, PI.u_max, -2.0, 2.0)
    for ref in _refs():
        trial = anodec.run_trial(rig, controller=ff, reference=ref)
        assert np.abs(trial.phi - ff.predict(ref)[0]).max() < 1e-12  # the same RK4 (3/8 rule), rounding only
    assert "3 plans cached" in repr(ff)


def test_without_a_plan_the_runtime_is_the_pi_and_past_its_plan_holds_the_last_value():
    ff = F.FeedforwardPI(PI, _models(1), 0.01, (-1.0, 1.0))
    rt, pi = ff.runtime(0.01), PI.runtime(0.01)
    rt.reset()
    pi.reset()
    phis = np.linspace(-0.5, 0.5, 40)
    assert [rt.step(p, 0.2) for p in phis] == [pi.step(p, 0.2) for p in phis]
    rt.reset()
    rt.plan(np.full(5, 0.1))
    rt._ff = np.array([0.0, 0.0, 0.0, 0.0, 0.25])  # a plan shorter than the trial: its last value is held
    out = [rt.step(0.1, 0.1) for _ in range(8)]
    assert out[4:] == [0.25] * 4
    with pytest.raises(ValueError, match="planned for dt=0.01 s, the runtime asks dt=0.02 s"):
        ff.runtime(0.02)


def test_a_runtime_without_plan_is_not_handed_the_reference():
    class Recorder:
        planned: list = []

        def reset(self):
            pass

        def step(self, phi, reference):
            return 0.0

    class Previewing(Recorder):
        def plan(self, reference):
            self.planned.append(np.array(reference))

    ref = np.linspace(0.0, 0.5, 30)
    anodec.run_trial(Tank(), controller=Recorder(), reference=ref)
    assert Recorder.planned == []
    p = Previewing()
    assert isinstance(p, anodec.protocols.PreviewRuntime)
    anodec.run_trial(Tank(), controller=p, reference=ref)
    assert len(p.planned) == 1 and np.array_equal(p.planned[0], ref)


def test_bad_options_and_feedback_are_named():
    with pytest.raises(ValueError, match="FeedforwardOptions.iterations must be an integer >= 0, got -1"):
        F.FeedforwardOptions(iterations=-1)
    with pytest.raises(ValueError, match="FeedforwardOptions.smooth must be finite and >= 0, got nan"):
        F.FeedforwardOptions(smooth=math.nan)
    with pytest.raises(ValueError, match="must be a PI \\(kd=0"):
        F.FeedforwardPI(PID(kp=1.0, ki=1.0, kd=0.1), _models(1), 0.01, (-1.0, 1.0))
    with pytest.raises(TypeError, match="must be a PID, got str"):
        F.predict_closed_loop(_models(1), "pi", _refs(), 0.01)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="references must be finite, of shape \\(N,\\) or \\(R, N\\)"):
        F.predict_closed_loop(_models(1), PI, np.zeros((2, 2, 2)), 0.01)
    with pytest.raises(ValueError, match="share one latent size"):
        F.FeedforwardPI(PI, [NeuralODEModel(3), NeuralODEModel(4)], 0.01, (-1.0, 1.0))
    with pytest.raises(ValueError, match="FeedforwardRecipe.keep_rule must be one of 'every', 'mean', 'families', 'always', got 'all'"):
        FeedforwardRecipe(keep_rule="all")
    with pytest.raises(ValueError, match="integral=True"):
        FeedforwardRecipe(base=RobustRecipe(integral=False))


def test_the_feedforward_recipe_designs_checks_on_the_rig_and_logs_the_prediction():
    assert recipe_named("feedforward") is RECIPES["feedforward"] is FEEDFORWARD
    recipe = FeedforwardRecipe(base=TINY, kind="plan", plan=F.FeedforwardOptions(iterations=5), keep_rule="mean")
    rig = Tank()
    result = design(rig, seed=0, recipe=recipe, trial_duration=0.5, progress=False)
    c = result.config
    assert c["recipe"] == "feedforward"
    ff = c["feedforward"]
    assert len(ff["feedforward_rig_rmse_per_reference_deg"]) == TINY.loop_references
    assert all(math.isfinite(v) for v in (ff["pi_predicted_rmse_deg"], ff["feedforward_predicted_rmse_deg"]))
    kept_ff = isinstance(result.controller, F.FeedforwardPI)
    assert ff["kept"].startswith("feedforward" if kept_ff else "base")
    ff_mean, base_mean = np.mean(ff["feedforward_rig_rmse_per_reference_deg"]), np.mean(ff["base_rig_rmse_per_reference_deg"])
    assert kept_ff == (ff_mean < 0.95 * base_mean)  # the mean rule: the margin on the mean of the loop references
    always = design(Tank(), seed=0, recipe=FeedforwardRecipe(base=TINY, kind="plan", plan=recipe.plan, keep_rule="always"),
                    trial_duration=0.5, progress=False)
    assert isinstance(always.controller, F.FeedforwardPI) and always.config["feedforward"]["kept"] == "feedforward"
    base = design(Tank(), seed=0, recipe=TINY, trial_duration=0.5, progress=False)
    extra = TINY.loop_references * 0.5  # the feedforward's loop trials
    assert c["rig_time_s"] == pytest.approx(base.config["rig_time_s"] + extra)
    with pytest.raises(ValueError, match="sets an option of the paper recipe"):
        design(Tank(), recipe="feedforward", model_steps=5)


def test_checkpoint_round_trip_and_damaged_files(tmp_path):
    import json

    from anodec import checkpoint

    ff = F.FeedforwardPI(PI, _models(2), 0.01, (-1.0, 1.0), F.FeedforwardOptions(iterations=7, smooth=0.2))
    path = checkpoint.save(ff, tmp_path / "ff", seed=3)
    back = checkpoint.load(path)
    assert isinstance(back, F.FeedforwardPI) and back.pid == ff.pid and back.options == ff.options and back.dt == ff.dt
    ref = _refs()[0]
    assert np.array_equal(back.plan(ref), ff.plan(ref))  # planning is deterministic: the same plan after loading
    with pytest.raises(ValueError, match="dt=0.02 s, but the FeedforwardPI is made for dt=0.01 s"):
        checkpoint.save(ff, tmp_path / "other", dt=0.02)
    side = tmp_path / "ff.json"
    meta = json.loads(side.read_text())
    meta["hyperparameters"]["phi_range"] = [0.0]
    side.write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="ff.json: hyperparameter 'phi_range' must be \\[phi_min, phi_max\\]"):
        checkpoint.load(path)
    meta["hyperparameters"]["phi_range"] = [-1.0, 1.0]
    meta["hyperparameters"]["models"] = meta["hyperparameters"]["models"][:1]
    side.write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="tensors must be models.<i>.<name> for i < 1"):
        checkpoint.load(path)


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no system C compiler (cc)")
def test_c_export_of_the_plans_matches_the_python_runtime(tmp_path):
    import json
    import subprocess

    from anodec.export import ExportError, export

    from .test_export import compile_driver

    ff = F.FeedforwardPI(PI, _models(2), 0.01, (-1.0, 1.0), F.FeedforwardOptions(iterations=10))
    refs = {"step": _refs()[0], "sine": _refs()[1]}
    with pytest.raises(ExportError, match="pass references="):
        export(ff, tmp_path / "x")
    with pytest.raises(ExportError, match="references= applies to a FeedforwardPI"):
        export(PI, tmp_path / "x", dt=0.01, references=refs)
    paths = export(ff, tmp_path / "out", references=refs, ranges={"phi_min": -1.0, "phi_max": 1.0})
    doc = json.loads(paths["json"].read_text())
    assert doc["class"] == "FeedforwardPI" and list(doc["plans"]) == ["step", "sine"]
    assert np.array_equal(doc["plans"]["sine"]["u_ff"], ff.plan(refs["sine"]))  # JSON floats round-trip exactly
    driver = r"""
#include <stdio.h>
#include "anodec_controller.h"
int main(int argc, char **argv) {
    anodec_controller_state s;
    double phi, ref;
    const double *plans[2] = {anodec_plan_0, anodec_plan_1};
    int lengths[2] = {ANODEC_PLAN_0_LENGTH, ANODEC_PLAN_1_LENGTH};
    int which = argv[1][0] - '0';
    (void)argc;
    anodec_controller_reset(&s);
    anodec_controller_set_plan(&s, plans[which], lengths[which]);
    while (scanf("%lf %lf", &phi, &ref) == 2) {
        printf("%.17g\n", anodec_controller_step(&s, phi, ref));
    }
    return 0;
}
"""
    exe = compile_driver(tmp_path / "out", tmp_path, driver)
    rng = np.random.default_rng(4)
    for which, ref in enumerate(refs.values()):
        n = ref.size + 20  # past the plan's end: its last value is held
        r = np.concatenate([ref, np.full(20, ref[-1])])
        phi = 0.5 * np.sin(np.arange(n) * 0.05) + 0.05 * rng.standard_normal(n)
        lines = "".join(f"{p:.17g} {q:.17g}\n" for p, q in zip(phi, r))
        u_c = np.array([float(v) for v in subprocess.run([exe, str(which)], input=lines, capture_output=True, text=True,
                                                         check=True).stdout.split()])
        rt = ff.runtime(0.01)
        rt.reset()
        rt.plan(ref)
        u_py = np.array([rt.step(float(p), float(q)) for p, q in zip(phi, r)])
        assert np.abs(u_c - u_py).max() <= 1e-9
        assert (np.abs(u_py) >= 1.0).any() and (np.abs(u_py) < 0.9).any()  # both clipped and linear samples


def test_the_preview_controller_sees_the_window_and_the_recipe_trains_it():
    models, refs = _models(2), _refs()
    band = (-0.6, 0.6)
    H = F.preview_horizon(models, PI, band, 0.01, refs.shape[1])
    assert 4 <= H <= refs.shape[1] // 5
    w = F.fit_preview(models, PI, refs, 0.01, horizon=H, band=band, phi_range=(-1.0, 1.0),
                      options=F.PreviewOptions(iterations=30, batch_size=2), seed=1)
    pv = F.PreviewPI(PI, w, H, band, 0.01)
    before = ((F.predict_closed_loop(models, PI, refs, 0.01) - refs) ** 2).mean()
    after = ((F.predict_closed_loop(models, PI, refs, 0.01, np.stack([pv.feedforward(r) for r in refs])) - refs) ** 2).mean()
    assert after <= before  # the best snapshot, the zero start included
    # the feedforward at sample k depends on the reference over [k, k + H) only
    r = refs[1].copy()
    changed = r.copy()
    changed[60:] += 0.1
    a, b = pv.feedforward(r), pv.feedforward(changed)
    assert np.array_equal(a[:60 - H + 1], b[:60 - H + 1]) and not np.array_equal(a[:61], b[:61])
    # run_trial hands it the reference; without a plan it holds the present reference over the window
    rig = ModelRig(models[0], 0.01, PI.u_min, PI.u_max, -2.0, 2.0)
    trial = anodec.run_trial(rig, controller=pv, reference=r)
    assert np.abs(trial.phi - F.predict_closed_loop([models[0]], PI, r, 0.01, pv.feedforward(r))[0, 0]).max() < 1e-9
    rt = pv.runtime(0.01)
    rt.reset()
    const = pv.feedforward(np.full(H + 1, 0.3))[0]
    assert rt.step(0.1, 0.3) == min(max(const + PI.kp * 0.2, PI.u_min), PI.u_max)
    with pytest.raises(ValueError, match="PreviewPI.weights must be 9 finite numbers"):
        F.PreviewPI(PI, np.zeros(3), 5, band, 0.01)
    recipe = FeedforwardRecipe(base=TINY, kind="preview", preview=F.PreviewOptions(iterations=5, batch_size=2), pool_size=4)
    result = design(Tank(), seed=0, recipe=recipe, trial_duration=0.5, progress=False)
    summary = result.config["feedforward"]
    assert summary["kind"] == "preview" and summary["horizon"] >= 4
    assert isinstance(result.controller, F.PreviewPI) == (summary["kept"] == "feedforward")
    with pytest.raises(ValueError, match="FeedforwardRecipe.kind must be 'plan' or 'preview', got 'mpc'"):
        FeedforwardRecipe(kind="mpc")


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no system C compiler (cc)")
def test_preview_checkpoint_and_c_export_match_the_python_runtime(tmp_path):
    import json
    import subprocess

    from anodec import checkpoint
    from anodec.export import export

    from .test_export import compile_driver

    rng = np.random.default_rng(2)
    H = 7
    pv = F.PreviewPI(PI, rng.normal(0.0, 0.3, 4 + H), H, (-0.6, 0.6), 0.01)
    back = checkpoint.load(checkpoint.save(pv, tmp_path / "pv"))
    assert isinstance(back, F.PreviewPI) and np.array_equal(back.weights, pv.weights) and back.horizon == H
    doc = json.loads((tmp_path / "pv.json").read_text())
    doc["hyperparameters"]["horizon"] = 0
    (tmp_path / "pv.json").write_text(json.dumps(doc))
    with pytest.raises(checkpoint.CheckpointError, match="'horizon' must be an integer from 1"):
        checkpoint.load(tmp_path / "pv")
    paths = export(pv, tmp_path / "out")
    assert json.loads(paths["json"].read_text())["preview"]["horizon"] == H
    driver = r"""
#include <stdio.h>
#include "anodec_controller.h"
int main(int argc, char **argv) {
    anodec_controller_state s;
    double phi, w[ANODEC_PREVIEW_H];
    int j, preview = argv[1][0] == 'p';
    (void)argc;
    anodec_controller_reset(&s);
    while (scanf("%lf", &phi) == 1) {
        for (j = 0; j < ANODEC_PREVIEW_H; j++) {
            if (scanf("%lf", &w[j]) != 1) return 1;
        }
        printf("%.17g\n", preview ? anodec_controller_step_preview(&s, phi, w) : anodec_controller_step(&s, phi, w[0]));
    }
    return 0;
}
"""
    exe = compile_driver(tmp_path / "out", tmp_path, driver)
    ref = _refs(300)[1] * 2.5
    phi = 0.4 * np.sin(np.arange(300) * 0.03)
    windows = F._windows(ref[None], H)[0]
    lines = "".join(f"{p:.17g} " + " ".join(f"{v:.17g}" for v in win) + "\n" for p, win in zip(phi, windows))
    for mode, planned in (("p", True), ("n", False)):
        u_c = np.array([float(v) for v in subprocess.run([exe, mode], input=lines, capture_output=True, text=True,
                                                         check=True).stdout.split()])
        rt = pv.runtime(0.01)
        rt.reset()
        if planned:
            rt.plan(ref)
        u_py = np.array([rt.step(float(p), float(r)) for p, r in zip(phi, ref)])
        assert np.abs(u_c - u_py).max() <= 1e-9
        assert (np.abs(u_py) >= 1.0).any() and (np.abs(u_py) < 0.9).any()


def test_the_scoreboard_shares_one_base_design_and_gets_the_same_bits():
    """The feedforward methods of one (plant, seed) design the base once, on a copy of the rig after it: the result
    is what one ``design()`` gives."""
    from dataclasses import replace

    from anodec.bench import methods as M
    from anodec.plants.suite import PLANTS, make_plant

    M._BASE_DESIGNS.clear()
    task = M.Task("dead_time", 0, "anodec_ff", M.QUICK_BUDGET)
    M.METHODS["anodec_ff"](task)
    assert len(M._BASE_DESIGNS) == 1
    shared = M.METHODS["anodec_preview"](replace(task, method="anodec_preview"))
    direct = design(make_plant("dead_time", 0), seed=0, recipe=replace(M.feedforward_recipe(task), kind="preview", keep_rule="mean"),
                    trial_duration=PLANTS["dead_time"].duration, progress=False)
    assert shared.info["feedforward"] == {k: v for k, v in direct.config["feedforward"].items() if k != "trials"}
    assert shared.rig_time_s == direct.config["rig_time_s"]
    a, b = shared.controller, direct.controller
    assert type(a) is type(b)
    if isinstance(a, F.PreviewPI):
        assert np.array_equal(a.weights, b.weights)
    M._BASE_DESIGNS.clear()


@pytest.mark.parametrize("kind", ["plan", "preview"])
def test_the_design_report_shows_a_kept_feedforward(tmp_path, kind):
    recipe = FeedforwardRecipe(base=TINY, kind=kind, keep_rule="always", plan=F.FeedforwardOptions(iterations=3),
                               preview=F.PreviewOptions(iterations=3, batch_size=2), pool_size=4)
    result = design(Tank(), seed=0, recipe=recipe, trial_duration=0.5, progress=False)
    path = anodec.report(result, tmp_path / "r.html", rig=Tank(), references=[("step", np.full(50, 0.3))])
    html = path.read_text()
    assert "plus a reference feedforward" in html or "plus a feedforward of the reference" in html
    assert "kept <b>feedforward</b>" in html and "kept: PI + " in html


class _DelayTank(Tank):
    """The tank with a dead time of ``delay`` samples on its command."""

    def __init__(self, delay: int = 15) -> None:
        super().__init__()
        self.delay = delay

    def reset(self) -> float:
        self.queue = [0.0] * self.delay
        return super().reset()

    def step(self, u: float) -> float:
        self.queue.append(u)
        return super().step(self.queue.pop(0))


def test_the_static_inverse_is_the_plants_steady_map_and_its_dead_time():
    pid = PID(kp=3.0, ki=20.0, u_min=Tank.u_min, u_max=Tank.u_max)
    ff, info = F.fit_static_inverse(Tank(), pid, duration=5.0)
    assert ff is not None and info["rig_time_s"] == pytest.approx(10.0) and sum(info["settled"]) >= 6
    assert set(np.round(ff.levels, 9)) <= set(np.round(-0.8 + 0.2 * np.arange(9), 9))  # levels 0.1 .. 0.9 of the rig's range
    assert np.abs(np.tanh(ff.commands / 3.0) - ff.levels).max() < 0.05  # the plant's steady map is phi = tanh(u / 3)
    assert info["delay"] <= 5  # no dead time: the tenth of each step is reached within the lag's first samples
    gentle = PID(kp=1.5, ki=8.0, u_min=Tank.u_min, u_max=Tank.u_max)  # the dead time would make the first PI ring
    slow, info = F.fit_static_inverse(_DelayTank(15), gentle, duration=5.0)
    assert slow is not None and 15 <= info["delay"] <= 22 and info["delay_s"] == pytest.approx(0.01 * info["delay"])


def test_the_static_inverse_reads_the_reference_ahead_and_beats_its_pi():
    pid = PID(kp=3.0, ki=20.0, u_min=Tank.u_min, u_max=Tank.u_max)
    ff = F.StaticInversePI(pid, [-0.9, 0.0, 0.9], [-4.0, 0.0, 4.0], delay=5, dt=0.01)
    ref = np.linspace(-0.5, 0.5, 50)
    expect = np.interp(ref[np.minimum(np.arange(50) + 5, 49)], ff.levels, ff.commands)
    assert np.array_equal(ff.feedforward(ref), expect)
    rt = ff.runtime(0.01)
    rt.reset()
    assert rt.step(0.2, 0.45) == pytest.approx(pid.runtime(0.01).step(0.2, 0.45, offset=2.0))  # no plan: the present reference
    rt.reset()
    rt.plan(ref)
    assert rt.step(-0.5, -0.5) == pytest.approx(pid.runtime(0.01).step(-0.5, -0.5, offset=float(expect[0])))
    with pytest.raises(ValueError, match="measured at dt=0.01"):
        ff.runtime(0.02)
    t = np.arange(300) * 0.01
    spline = 0.5 * np.sin(2 * t)
    fitted, _ = F.fit_static_inverse(Tank(), pid)
    assert fitted is not None
    assert anodec.evaluate(Tank(), fitted, spline).rmse_deg < 0.8 * anodec.evaluate(Tank(), pid, spline).rmse_deg


def test_static_inverse_bad_values_are_named_and_a_stuck_plant_gives_none():
    pid = PID(kp=3.0, ki=20.0, u_min=-6.0, u_max=6.0)
    with pytest.raises(ValueError, match="levels must be finite and increasing"):
        F.StaticInversePI(pid, [0.2, 0.1], [0.0, 1.0], delay=0, dt=0.01)
    with pytest.raises(ValueError, match="two 1-D arrays of one length >= 2"):
        F.StaticInversePI(pid, [0.2], [0.0], delay=0, dt=0.01)
    with pytest.raises(ValueError, match="delay must be an integer >= 0"):
        F.StaticInversePI(pid, [0.1, 0.2], [0.0, 1.0], delay=-1, dt=0.01)
    with pytest.raises(ValueError, match="band must be"):
        F.fit_static_inverse(Tank(), pid, band=(0.5, 0.5))

    class Stuck(Tank):  # sits at 0.9: only the level nearest it (0.8) looks settled
        def step(self, u: float) -> float:
            return self.phi

    ff, info = F.fit_static_inverse(Stuck(), pid, duration=1.0)
    assert ff is None and sum(info["settled"]) == 1 and len(info["levels"]) == 1 and info["rig_time_s"] == pytest.approx(2.0)


def test_the_families_rule_checks_a_constant_and_a_step_too():
    from anodec.recipes.feedforward import family_references
    from anodec.recipes.robust import loop_references

    preview = F.PreviewOptions(iterations=5, batch_size=2)
    assert FEEDFORWARD.keep_rule == "families"  # the default
    mean = design(Tank(), seed=0, recipe=FeedforwardRecipe(base=TINY, preview=preview, pool_size=4, keep_rule="mean"),
                  trial_duration=0.5, progress=False)
    fam = design(Tank(), seed=0, recipe=FeedforwardRecipe(base=TINY, preview=preview, pool_size=4), trial_duration=0.5,
                 progress=False)
    s = fam.config["feedforward"]
    assert s["check_families"] == ["constant", "step"] + ["spline"] * TINY.loop_references
    assert fam.config["rig_time_s"] == pytest.approx(mean.config["rig_time_s"] + 4 * 0.5)  # base and preview on two more
    ratios = [r / r0 for r, r0 in zip(s["feedforward_rig_rmse_per_reference_deg"], s["base_rig_rmse_per_reference_deg"], strict=True)]
    assert s["family_ratios"]["constant"] == pytest.approx(ratios[0]) and s["family_ratios"]["step"] == pytest.approx(ratios[1])
    assert s["family_ratios"]["spline"] == pytest.approx(np.mean(ratios[2:]))
    wins = max(s["family_ratios"].values()) <= 1.0 and np.mean(list(s["family_ratios"].values())) < 0.95
    assert (s["kept"] == "feedforward") == wins == isinstance(fam.controller, F.PreviewPI)
    with pytest.raises(ValueError, match=r"family_slack must be in \[0, 1\), got 1.5"):
        FeedforwardRecipe(family_slack=1.5)
    with pytest.raises(ValueError, match="horizon must be None or an integer >= 1"):
        FeedforwardRecipe(horizon=0)
    one = design(Tank(), seed=0, recipe=FeedforwardRecipe(base=TINY, preview=preview, pool_size=4, horizon=1, keep_rule="always"),
                 trial_duration=0.5, progress=False)
    assert isinstance(one.controller, F.PreviewPI) and one.controller.horizon == 1
    # the splines are the loop references; the constant and the step come from the same draw, before them
    refs = family_references(TINY, -0.5, 0.5, 50, 0.01, 3)
    assert np.ptp(refs[0]) == 0 and len(np.unique(refs[1])) > 1
    assert not np.isin(refs, loop_references(TINY, -0.5, 0.5, 50, 0.01, 3)).all(axis=1).any()

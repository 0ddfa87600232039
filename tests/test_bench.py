"""The scoreboard runner: quick sweeps in-process and on Ray, resume, failures, summaries."""

from __future__ import annotations

import dataclasses
import math

import pandas as pd
import pytest

from anodec.bench import METHODS, QUICK_BUDGET, Design, load_results, register_method, run_sweep, write_readme_block, write_summary
from anodec.bench.__main__ import main
from anodec.bench.runner import DESIGNS_CSV, QUALITY_COLUMNS, QUALITY_CSV
from anodec.plants import PLANTS, DeadTimeRig, PlantSpec

PI_METHODS = ["pi_paper", "pi_tuned", "pi_oracle"]


def _sweep(out, plants=("dead_time",), methods=PI_METHODS, seeds=(0,), **kw):
    return run_sweep(list(plants), list(methods), list(seeds), QUICK_BUDGET, out, use_ray=kw.pop("use_ray", False), log=None, **kw)


def test_quick_sweep_tidy_csv_summary_and_figure(tmp_path):
    plants = ["dead_time", "mujoco_elbow"] if PLANTS["mujoco_elbow"].available() else ["dead_time"]
    rep = _sweep(tmp_path, plants, PI_METHODS)
    assert rep.ran == rep.tasks == 3 * len(plants) and rep.failed == 0
    rep = _sweep(tmp_path, ["dead_time"], ["anodec_paper"])
    assert rep.ran == 1 and rep.failed == 0
    quality, designs = load_results(tmp_path)
    assert list(pd.read_csv(tmp_path / QUALITY_CSV).columns) == QUALITY_COLUMNS
    assert set(quality.method) == set(PI_METHODS) | {"anodec_paper"}
    assert (quality.groupby(["plant", "seed", "method"]).size() == QUICK_BUDGET.n_references).all()
    assert quality.rmse.gt(0).all() and quality.rmse.lt(180).all()
    ok = designs[designs.status == "ok"]
    assert (ok.rig_time_s[ok.method == "pi_tuned"] <= 3 * 5.0 + 1e-9).all()  # the ANODEC budget: 3 quick trials of 5 s
    assert float(ok.rig_time_s[(ok.method == "anodec_paper")].iloc[0]) == 15.0
    if "mujoco_elbow" in plants:
        row = designs[(designs.plant == "mujoco_elbow") & (designs.method == "pi_paper")].iloc[0]
        assert row.status.startswith("n/a")
    path = write_summary(tmp_path)
    text = path.read_text()
    assert "| dead_time |" in text and "Tuner against the oracle PI" in text and "20 model + 5 controller steps" in text
    assert (tmp_path / "control_quality.png").stat().st_size > 1000


def test_resume_skips_done_tasks_and_reruns_an_interrupted_one(tmp_path):
    _sweep(tmp_path)
    before, _ = load_results(tmp_path)
    assert _sweep(tmp_path).ran == 0
    # simulate an interruption after the quality rows of the last task, before its designs row
    lines = (tmp_path / DESIGNS_CSV).read_text().splitlines()
    (tmp_path / DESIGNS_CSV).write_text("\n".join(lines[:-1]) + "\n")
    rep = _sweep(tmp_path)
    assert rep.ran == 1 and rep.skipped == 2
    after, _ = load_results(tmp_path)
    key = ["plant", "seed", "method", "references", "index"]
    pd.testing.assert_frame_equal(before.sort_values(key).reset_index(drop=True), after.sort_values(key).reset_index(drop=True))


def test_another_budget_needs_another_folder(tmp_path):
    _sweep(tmp_path, methods=["pi_paper"])
    with pytest.raises(ValueError, match="another budget"):
        run_sweep(["dead_time"], ["pi_paper"], [0], dataclasses.replace(QUICK_BUDGET, model_steps=21), tmp_path, use_ray=False, log=None)


class _NaNAfter(DeadTimeRig):
    def step(self, u):
        phi = super().step(u)
        self._k = getattr(self, "_k", 0) + 1
        return math.nan if self._k > 150 else phi


class _Raises(DeadTimeRig):
    def step(self, u):
        raise OSError("sensor unplugged")


class _Diverges(DeadTimeRig):
    def step(self, u):
        return 10.0 * super().step(u) + 5.0


def test_a_broken_plant_gets_one_failed_line_and_the_sweep_goes_on(tmp_path, monkeypatch):
    for name, cls in (("nan_plant", _NaNAfter), ("raising_plant", _Raises), ("diverging_plant", _Diverges)):
        monkeypatch.setitem(PLANTS, name, PlantSpec(name, cls, (-0.5, 0.5), 5.0, "broken"))
    rep = _sweep(tmp_path, ["nan_plant", "raising_plant", "diverging_plant", "dead_time"], ["pi_paper", "pi_tuned"])
    assert rep.ran == 8
    quality, designs = load_results(tmp_path)
    status = {(r.plant, r.method): r.status for r in designs.itertuples()}
    assert status[("dead_time", "pi_paper")] == status[("dead_time", "pi_tuned")] == "ok"
    assert "OSError: sensor unplugged" in status[("raising_plant", "pi_paper")]
    assert status[("nan_plant", "pi_paper")].startswith("failed: evaluation: RigError")
    assert status[("nan_plant", "pi_tuned")].startswith("failed: design raised")
    assert status[("diverging_plant", "pi_paper")].startswith("failed: evaluation: RigError")
    assert "far outside its range" in status[("diverging_plant", "pi_paper")]  # run_trial's plausibility check
    assert set(quality.plant) == {"dead_time"}
    where = designs[(designs.plant == "raising_plant") & (designs.method == "pi_tuned")]["info"].iloc[0]
    assert "test_bench.py" in where and "/" not in where  # where it failed, without this machine's paths
    text = write_summary(tmp_path).read_text()
    assert text.count("failed: ") == 6
    assert "| raising_plant | failed | failed |" in text


def test_registered_methods_join_the_sweep(tmp_path, monkeypatch):
    import anodec.bench.methods as methods_module
    import anodec.bench.runner as runner
    from anodec import PID

    fresh = dict(METHODS)  # the registration must not leak into other tests
    monkeypatch.setattr(methods_module, "METHODS", fresh)
    monkeypatch.setattr(runner, "METHODS", fresh)

    @register_method("pi_weak")
    def _weak(task):
        return Design(PID(kp=0.5, ki=1.0), rig_time_s=0.0, info={"kp": 0.5})

    with pytest.raises(ValueError, match="already registered"):
        register_method("pi_weak")(_weak)
    _sweep(tmp_path, methods=["pi_tuned", "pi_weak"])
    quality, _ = load_results(tmp_path)
    means = quality.groupby("method").rmse.mean()
    assert means["pi_weak"] > means["pi_tuned"]


def test_cli_and_readme_block(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["--quick", "--no-ray", "--plants", "dead_time", "--methods", "pi_paper", "pi_tuned", "--seeds", "0", "1", "--out", str(out)]) == 0
    assert "4 task(s) run" in capsys.readouterr().out
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- BEGIN control-quality -->\nold\n<!-- END control-quality -->\n\ntail\n")
    assert main(["--report-only", "--out", str(out), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "old" not in text and text.endswith("tail\n") and "| dead_time |" in text
    assert "python -m anodec.bench --quick --no-ray" in text
    bad = tmp_path / "BAD.md"
    bad.write_text("no markers\n")
    with pytest.raises(ValueError, match="markers"):
        write_readme_block(out, bad)
    assert main(["--plants", "nope", "--out", str(out)]) == 2


def test_two_task_quick_sweep_on_local_ray_gives_the_in_process_numbers(tmp_path):
    pytest.importorskip("ray")
    rep = _sweep(tmp_path / "ray", methods=["pi_paper", "pi_tuned"], use_ray=True, workers=2)
    assert rep.backend.startswith("ray") and rep.ran == 2 and rep.failed == 0
    _sweep(tmp_path / "local", methods=["pi_paper", "pi_tuned"])
    key = ["plant", "seed", "method", "references", "index"]
    a = load_results(tmp_path / "ray")[0].sort_values(key).reset_index(drop=True)
    b = load_results(tmp_path / "local")[0].sort_values(key).reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)


def test_readme_block_matches_the_committed_scoreboard():
    from pathlib import Path

    from anodec.bench.report import readme_block_is_current

    root = Path(__file__).resolve().parents[1]
    assert (root / "benchmarks" / QUALITY_CSV).exists()
    assert readme_block_is_current(root / "benchmarks", root / "docs" / "results.md"), (
        "run `python -m anodec.bench --report-only --out benchmarks --readme docs/results.md`")


def test_a_method_that_cannot_run_at_the_budget_is_na_before_designing():
    from anodec.bench.methods import PAPER_BUDGET, Task, cannot_run
    from anodec.bench.runner import run_task

    assert all(cannot_run(m, PAPER_BUDGET) is None for m in METHODS)  # the committed scoreboard's budget runs everything
    quick = {m: cannot_run(m, QUICK_BUDGET) for m in METHODS}
    assert quick["robust_cl_probe_2"] is None and quick["anodec_robust"] is None and quick["pi_paper"] is None
    reason = quick["robust_cl_probe_3"]
    assert reason == "closed_loop_probing=3 needs at least 4 probing trials, the budget has n_trials=3"
    assert all("\n" not in r for r in quick.values() if r)
    assert cannot_run("robust_cl_probe_3", dataclasses.replace(QUICK_BUDGET, n_trials=4)) is None
    assert "at least 2 probing trials" in cannot_run("anodec_robust", dataclasses.replace(QUICK_BUDGET, n_trials=1))
    # run_task asks first: the recipe's own ValueError would read "failed: design raised ValueError ..."
    row = run_task(Task("dead_time", 0, "robust_cl_probe_3", QUICK_BUDGET))["design"]
    assert row["status"] == f"n/a: {reason}" and math.isnan(row["design_time_s"])


@pytest.fixture
def weak_method(monkeypatch):
    """A cheap method outside the headline ones (registered for one test only)."""
    import anodec.bench.methods as methods_module
    import anodec.bench.runner as runner
    from anodec import PID

    fresh = dict(METHODS)
    monkeypatch.setattr(methods_module, "METHODS", fresh)
    monkeypatch.setattr(runner, "METHODS", fresh)
    register_method("pi_weak")(lambda task: Design(PID(kp=0.5, ki=1.0)))
    return "pi_weak"


def test_cli_quick_skips_with_a_line_each_and_prints_the_compact_table(tmp_path, capsys, monkeypatch, weak_method):
    import anodec.plants.suite as suite

    plants = {"dead_time": PLANTS["dead_time"], "needs_extra": PlantSpec("needs_extra", DeadTimeRig, (-0.5, 0.5), 5.0, "x", requires="anodec_no_such_pkg")}
    monkeypatch.setattr(suite, "PLANTS", plants)
    out = tmp_path / "res"
    assert main(["--quick", "--no-ray", "--methods", "pi_paper", weak_method, "robust_cl_probe_3", "--seeds", "0", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert "skipped plant needs_extra: needs the optional 'anodec_no_such_pkg' package (pip install 'anodec[anodec_no_such_pkg]')" in lines
    assert "skipped method robust_cl_probe_3: closed_loop_probing=3 needs at least 4 probing trials, the budget has n_trials=3" in lines
    assert "2 task(s) run, 0 already done, 0 failed" in text
    assert "the numbers say nothing about the methods" in text
    table = [line.split() for line in lines if line.startswith(("method ", "pi_"))]
    assert table[0] == ["method", "dead_time"] and [r[0] for r in table[1:]] == ["pi_paper"]  # pi_weak is no headline method
    assert float(table[1][1]) > 0 and max(len(line) for line in lines if line.startswith("pi_")) < 40
    summary = (out / "control_quality.md").read_text()
    assert "`robust_cl_probe_3` |" not in summary and "| needs_extra |" not in summary and "failed" not in summary
    assert ("Left out: plant needs_extra (needs the optional 'anodec_no_such_pkg' package (pip install 'anodec[anodec_no_such_pkg]')); "
            "method robust_cl_probe_3 (closed_loop_probing=3 needs at least 4 probing trials, the budget has n_trials=3).") in summary
    assert "the numbers say nothing about the methods" in summary
    assert main(["--report-only", "--full-table", "--out", str(out)]) == 0
    rows = [line.split()[0] for line in capsys.readouterr().out.splitlines() if line.startswith("pi_")]
    assert rows == ["pi_paper", "pi_weak"]
    # a plant asked for by name whose extra is missing: an error, nothing run
    assert main(["--quick", "--no-ray", "--plants", "needs_extra", "--out", str(tmp_path / "none")]) == 2
    assert "needs the optional 'anodec_no_such_pkg' package" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_the_summary_of_a_method_that_failed_everywhere_warns_nothing(tmp_path, monkeypatch, weak_method):
    import anodec.bench.methods as methods_module

    def broken(task):
        raise RuntimeError("no design")

    monkeypatch.setitem(methods_module.METHODS, weak_method, broken)
    rep = _sweep(tmp_path, methods=["pi_paper", weak_method])
    assert rep.failed == 1
    text = write_summary(tmp_path).read_text()  # numpy's "Mean of empty slice" would be an error here (filterwarnings)
    (cost,) = [line for line in text.splitlines() if line.startswith(f"| `{weak_method}` |")]
    assert cost.endswith("| - |")  # no rig time recorded for a design that raised
    assert "the numbers say nothing" in text

"""The design report (anodec.report): one self-contained HTML file; its figures render in headless Chromium."""

from __future__ import annotations

import base64
import dataclasses
import json
import re
import shutil
import subprocess

import numpy as np
import pytest

import anodec
from anodec.design_report import SECTIONS, default_baselines
from anodec.signals import evaluation_references

from .conftest import BACKEND, FirstOrderPlant

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
IMG = re.compile(r'<img alt="([^"]*)" src="([^"]*)">')


@pytest.fixture(scope="module")
def small_design():
    # the smallest design of the tests (test_design.py's determinism check): seconds
    return anodec.design(FirstOrderPlant(), seed=0, recipe="paper", model_steps=30, controller_steps=5, trial_duration=1.0,
                         backend=BACKEND, progress=False)


@pytest.fixture(scope="module")
def written(small_design, tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "design.html"
    refs = evaluation_references(3, 1.0, 0.01, -1.0, 1.0, seed=0)
    return anodec.report(small_design, path, rig=FirstOrderPlant(), references=refs)


def test_report_is_self_contained_with_every_section(written):
    text = written.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    for key in SECTIONS:
        assert f'<section id="{key}">' in text
    # nothing loaded from elsewhere: no links, scripts, stylesheets or remote/file URLs
    assert not re.search(r"<(script|link|iframe)\b", text)
    assert not re.search(r"(https?:|file:)//", text)
    images = IMG.findall(text)
    assert len(images) >= 6  # probing, model fit, losses, Bode, one comparison per family
    for alt, src in images:
        assert src.startswith("data:image/png;base64,"), alt
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n", alt
    # the tracking table: the kept controller against the paper's PI on each family, with the step metrics
    assert "ANODEC (kept)" in text and "PI (2, 30)" in text
    for word in ("step_00", "double_step_01", "spline_02", "overshoot [%]", "rise 10-90 % [s]", "settling 2 % [s]", "IAE"):
        assert word in text
    assert "the paper's recipe keeps the controller snapshot" in text
    assert "largest |z|" in text and "gain margin [dB]" in text


def test_tracking_numbers_are_the_metrics_of_the_trials(small_design, written):
    text = written.read_text(encoding="utf-8")
    ref = evaluation_references(1, 1.0, 0.01, -1.0, 1.0, seed=0)[0][1]
    trial = anodec.evaluate(FirstOrderPlant(), small_design.controller, ref)
    m = anodec.trial_metrics(trial)
    row = re.search(r"<tr><td>step_00</td><td>step</td><td>ANODEC \(kept\)</td>(.*?)</tr>", text)
    assert row is not None
    cells = re.findall(r"<td>([^<]*)</td>", row.group(1))
    assert float(cells[0]) == pytest.approx(np.degrees(m.rmse), rel=1e-2)
    assert float(cells[5]) == pytest.approx(np.degrees(m.iae), rel=1e-2)


def test_nothing_is_overwritten_and_no_rig_means_no_tracking_table(small_design, written):
    with pytest.raises(FileExistsError, match="exists; pass overwrite=True"):
        anodec.report(small_design, written)
    path = anodec.report(small_design, written.with_name("again.html"))
    text = path.read_text(encoding="utf-8")
    assert "No tracking trials: pass rig=" in text and "Per reference" not in text
    assert not list(written.parent.glob("*.tmp*"))  # atomic: no leftovers


def test_robust_result_shows_the_ensemble_spread_the_decision_log_and_the_tuned_pi(small_design, tmp_path):
    other = anodec.NeuralODEModel(seed=1)
    history = [{"candidate": "tuned PI", "rig_rmse_deg": 3.0, "rig_rmse_per_reference_deg": [2.0, 4.0], "kp": 1.5, "ki": 20.0},
               {"candidate": "round 0", "rig_rmse_deg": 2.0, "rig_rmse_per_reference_deg": [1.5, 2.5]},
               {"chosen": "round 0"}]
    config = {**small_design.config, "recipe": "robust", "pi_start": {"kp": 1.5, "ki": 20.0}, "history": history,
              "keep_margin": 0.02, "keep_rule": "mean", "loop_stopped": "rounds done", "rig_time_s": 12.0}
    result = dataclasses.replace(small_design, config=config, ensemble=[small_design.model, other])
    (name, pid), = default_baselines(result).items()  # no pi_tuned (an older result): the history says it
    assert name == "tuned PI" and (pid.kp, pid.ki) == (1.5, 20.0)
    assert list(default_baselines(dataclasses.replace(result, config={**config, "pi_tuned": False}))) == ["PI start (model)"]
    trials = {"ANODEC (kept)": [anodec.evaluate(FirstOrderPlant(), result.controller, np.full(100, 0.2))],
              "tuned PI": [anodec.evaluate(FirstOrderPlant(), pid, np.full(100, 0.2))]}
    text = anodec.report(result, tmp_path / "r.html", trials=trials).read_text(encoding="utf-8")
    assert "ensemble std, mean" in text and "an ensemble; the band is ±2 standard deviations" in text
    assert "<tr class='kept'><td>round 0</td>" in text and "kept <b>round 0</b>" in text
    assert "tuned PI" in text and "reference_00" in text


@pytest.mark.slow  # a robust design: ~30 s here, most of it compiling its kernels
def test_report_of_a_real_robust_design(tmp_path):
    from anodec.plants.suite import make_plant
    from anodec.robust import RobustRecipe

    tiny = RobustRecipe(ensemble=2, n_trials=3, model_steps=15, refit_steps=5, controller_steps=6, retrain_steps=3,
                        batch_size=4, pool_size=8, loop_references=1)
    rig = make_plant("dead_time", 0)
    result = anodec.design(rig, seed=0, recipe=tiny, trial_duration=1.0, progress=False)
    assert result.config["pi_tuned"] is True and "tuned PI" in default_baselines(result)
    refs = evaluation_references(3, 1.0, rig.dt, rig.phi_min, rig.phi_max, 0)
    text = anodec.report(result, tmp_path / "r.html", rig=rig, references=refs).read_text(encoding="utf-8")
    chosen = next(h["chosen"] for h in result.config["history"] if "chosen" in h)
    assert f"kept <b>{chosen}</b>" in text and f"<tr class='kept'><td>{chosen}</td>" in text
    assert "ensemble std, mean" in text and "tuned PI" in text


def test_bad_arguments(small_design, tmp_path):
    with pytest.raises(TypeError, match="takes a DesignResult"):
        anodec.report(small_design.controller, tmp_path / "x.html")
    with pytest.raises(ValueError, match=r"trials\['PI'\] holds 1 trials for 3 references"):
        anodec.report(small_design, tmp_path / "x.html", references=evaluation_references(3, 1.0, 0.01, -1, 1, 0),
                      trials={"PI": [anodec.evaluate(FirstOrderPlant(), anodec.PID(), np.zeros(100))]})


_CHECK = """<img id="anodec-broken" src="data:image/png;base64,iVBORw0KGgoAAAA">
<script>window.addEventListener("load", () => {
  const r = [...document.images].map(i => [i.id, i.complete, i.naturalWidth]);
  const p = document.createElement("pre"); p.id = "anodec-check"; p.textContent = JSON.stringify(r);
  document.body.appendChild(p);
});</script></body>"""


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine (Debian: apt-get install chromium; make test-lab installs it)")
def test_figures_render_in_headless_chromium(written, tmp_path):
    # a copy with a checking script (the report itself has none) and one broken image: the check can fail
    page = tmp_path / "check.html"
    page.write_text(written.read_text(encoding="utf-8").replace("</body>", _CHECK), encoding="utf-8")
    assert CHROMIUM is not None
    out = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                          "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    found = re.search(r'<pre id="anodec-check">([^<]*)</pre>', out.stdout)
    assert found is not None, out.stderr[-2000:]
    images = json.loads(found.group(1))
    *figures, broken = images
    assert broken[0] == "anodec-broken" and broken[2] == 0
    assert len(figures) == len(IMG.findall(written.read_text(encoding="utf-8")))
    assert all(complete and width > 0 for _, complete, width in figures), figures


def test_design_report_from_the_command_line(tmp_path, capsys):
    from anodec import cli

    from .test_cli import TINY

    path = tmp_path / "report.html"
    assert cli.main(["design", *TINY, "--out", str(tmp_path / "d"), "--report", str(path)]) == 0
    assert f"report written to {path}" in capsys.readouterr().out
    text = path.read_text(encoding="utf-8")
    assert all(f'<section id="{key}">' in text for key in SECTIONS)
    # the evaluation's own trials (3 references, the PI of --pi-kp/--pi-ki) fill the table: not run twice
    assert "PI (2, 30)" in text and "double_step_01" in text and "spline_02" in text and "step_03" not in text
    assert "digital twin of Setup 1" in text
    # an existing report is refused before any work
    assert cli.main(["design", *TINY, "--out", str(tmp_path / "e"), "--report", str(path)]) == 2
    assert "--report" in capsys.readouterr().err and not (tmp_path / "e").exists()

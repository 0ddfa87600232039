"""The README's promises: its example runs, and its generated blocks match the committed results."""

import re

import numpy as np
import pytest

from anodec.paper.report import README, stale_blocks


def _example() -> str:
    text = README.read_text()
    section = text.split("## Your own plant", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_runs_as_written_with_fewer_steps(tmp_path, monkeypatch, capsys):
    code = _example()
    call = "anodec.design(Tank(), seed=0)"
    assert call in code
    code = code.replace(call, "anodec.design(Tank(), seed=0, model_steps=300, controller_steps=30, progress=False)")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    printed = capsys.readouterr().out.split("\n")
    rmse = [float(line.split()[-1]) for line in printed if line.startswith(("ANODEC", "PI"))]
    assert len(rmse) == 2 and np.isfinite(rmse).all()
    assert (tmp_path / "tank_controller.pt").exists() and (tmp_path / "tank_controller.json").exists()


def test_readme_blocks_match_committed_results():
    assert stale_blocks() == [], "run `python -m anodec.paper.report` after regenerating results"


@pytest.mark.slow
def test_readme_example_with_paper_defaults_beats_pi(tmp_path, monkeypatch, capsys):
    """The README's claim about its example (about 3 min on one core): `pytest -m slow tests/test_readme.py`."""
    monkeypatch.chdir(tmp_path)
    exec(compile(_example().replace("anodec.design(Tank(), seed=0)", "anodec.design(Tank(), seed=0, progress=False)"), "README.md", "exec"), {})
    out = dict(line.split() for line in capsys.readouterr().out.splitlines() if line.startswith(("ANODEC", "PI")))
    assert float(out["ANODEC"]) < float(out["PI"])

"""The README's promises: its example runs, and its generated blocks match the committed results."""

import re

import numpy as np
import pytest

from anodec.paper.report import README, stale_blocks


def _example(index: int = 0) -> str:
    text = README.read_text()
    section = text.split("## Your own plant", 1)[1]
    return re.findall(r"```python\n(.*?)```", section, re.S)[index]


def test_readme_example_runs_as_written_with_fewer_steps(tmp_path, monkeypatch, capsys):
    code = _example()
    call = 'anodec.design(Tank(), recipe="paper", seed=0)'
    assert call in code
    code = code.replace(call, 'anodec.design(Tank(), recipe="paper", seed=0, model_steps=300, controller_steps=30, progress=False)')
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
    exec(compile(_example().replace('anodec.design(Tank(), recipe="paper", seed=0)',
                                    'anodec.design(Tank(), recipe="paper", seed=0, progress=False)'), "README.md", "exec"), {})
    out = dict(line.split() for line in capsys.readouterr().out.splitlines() if line.startswith(("ANODEC", "PI")))
    assert float(out["ANODEC"]) < float(out["PI"])


def test_readme_is_short_and_its_links_resolve():
    """The README is the five-minute read (at most 250 lines, no wrapped-away walls of text); results live in docs/."""
    from anodec.paper.report import DOCUMENTS

    text = README.read_text()
    lines = text.splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines; move results to docs/results.md"
    assert max(len(line) for line in lines) <= 300, "README.md has a line over 300 characters"
    docs = [*DOCUMENTS, README.parent / "benchmarks" / "robust" / "README.md", README.parent / "docs" / "library.md"]
    for doc in docs:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            assert (doc.parent / target).exists(), f"{doc.name}: link to {target!r} does not resolve"


def test_every_generated_block_is_in_one_of_the_documents(tmp_path):
    from anodec.paper.report import BLOCKS, RESULTS, update_readme

    doc = tmp_path / "results.md"
    doc.write_text(RESULTS.read_text())
    assert stale_blocks([doc]) == []
    text = doc.read_text()
    name = next(iter(BLOCKS))
    start, end = text.index(f"<!-- BEGIN {name} -->"), text.index(f"<!-- END {name} -->") + len(f"<!-- END {name} -->")
    doc.write_text(text[:start] + text[end:])
    with pytest.raises(ValueError, match=name):
        update_readme([doc])


def test_readme_pi_loop_example_runs_to_the_end_when_the_tuned_pi_is_kept(tmp_path, monkeypatch, capsys):
    """The README's PI-loop example, with a tiny recipe whose keep margin keeps the tuned PI: save and export a PID."""
    from anodec import PID, RobustRecipe

    code = _example(1)
    call = 'anodec.design(Tank(), recipe="pi-loop", seed=0)'
    assert call in code
    tiny = RobustRecipe(ensemble=2, n_trials=3, model_steps=15, refit_steps=5, controller_steps=6, retrain_steps=3, pool_size=32,
                        tune_trials=2.0, keep_margin=0.9)  # a trained candidate must be 90 % better: the tuned PI stays
    code = code.replace(call, "anodec.design(Tank(), recipe=_tiny, seed=0, progress=False)")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"_tiny": tiny}
    exec(compile(_example(0).split("result = ")[0] + code, "README.md", "exec"), namespace)
    assert isinstance(namespace["result"].controller, PID)
    assert "kept" in capsys.readouterr().out
    assert (tmp_path / "tank_pi_loop.json").exists() and (tmp_path / "tank_board" / "anodec_controller.c").exists()

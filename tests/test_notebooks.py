"""The notebooks explain themselves and show their figures inline.

Static checks over every notebook (committed without outputs, a ``quick`` papermill parameter, what it
reproduces and how to read it, every plotting cell through the figure helper, no paper number typed in),
and one executed notebook (01, no training) whose plotting cell must carry an ``image/png`` output.
The slow variant executes notebook 03 (training in quick mode) and checks its notice and figure.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from anodec.paper import paths
from anodec.paper.setups import PAPER, PAPER_TABLE1

ROOT = paths.repo_root()
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
PLOTTING = re.compile(r"\bplots\.plot_\w+\(")


def _cells(path: Path) -> list[dict]:
    return json.loads(path.read_text())["cells"]


def _source(cell: dict) -> str:
    return "".join(cell["source"])


def test_there_are_notebooks():
    assert len(NOTEBOOKS) == 8


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_without_outputs(path):
    for cell in _cells(path):
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, f"{path.name}: clear the outputs before committing"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_says_what_it_reproduces_and_how_to_read_it(path):
    intro = _source(_cells(path)[0])
    assert "**Reproduces:**" in intro and "**How to read it:**" in intro, path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_quick_is_a_papermill_parameter_and_is_used(path):
    cells = _cells(path)
    params = [c for c in cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(params) == 1 and re.search(r"^quick: bool = False", _source(params[0]), re.M), path.name
    body = "".join(_source(c) for c in cells if c is not params[0])
    assert "quick=quick" in body or "use_quick(quick)" in body, f"{path.name}: the quick parameter is never passed on"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_papermill_reads_every_parameter(path):
    """``papermill --help-notebook`` lists each parameter with its type and help (a stray ``=`` in a comment hides it)."""
    from papermill.translators import PythonTranslator

    params = [c for c in _cells(path) if "parameters" in c.get("metadata", {}).get("tags", [])]
    source = _source(params[0])
    names = [line.split(":")[0] for line in source.splitlines() if re.match(r"^\w+\s*:", line)]

    parsed = PythonTranslator.inspect({"source": source})  # pyright: ignore[reportArgumentType]
    assert [p.name for p in parsed] == names, path.name
    assert all(p.inferred_type_name != "None" and p.help for p in parsed), path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_plotting_cells_use_the_figure_helper(path):
    for cell in _cells(path):
        src = _source(cell)
        if cell["cell_type"] != "code":
            continue
        assert "matplotlib.use" not in src and "plt.savefig" not in src, f"{path.name}: figures go through anodec.plots"
        if PLOTTING.search(src):
            assert "plots.save_figure(" in src, f"{path.name}: a plotting cell must save its figure with plots.save_figure"


def test_no_paper_number_is_typed_into_a_notebook():
    numbers = {f"{v:.2f}" for v in PAPER_TABLE1[["pid_mean", "pid_std", "anodec_mean", "anodec_std"]].to_numpy().ravel()}
    numbers |= {f"{PAPER['setup1_mean_reduction_pct']:g}"}
    for path in NOTEBOOKS:
        text = "".join(_source(c) for c in _cells(path))
        typed = sorted(n for n in numbers if re.search(rf"(?<![\d.]){re.escape(n)}(?![\d])", text))
        assert not typed, f"{path.name}: paper numbers {typed} typed in; read them from anodec.paper.setups"


def test_notebook_04_passes_the_input_limits():
    text = "".join(_source(c) for c in _cells(ROOT / "notebooks" / "04_evaluation.ipynb"))
    assert re.search(r"plot_tracking_examples\([^)]*u_range=", text)


def _execute(name: str, tmp_path: Path, **parameters) -> dict:
    papermill = pytest.importorskip("papermill")
    out = tmp_path / name
    papermill.execute_notebook(str(ROOT / "notebooks" / name), str(out), parameters={"quick": True, **parameters},
                               kernel_name="python3", progress_bar=False, cwd=str(ROOT))
    return json.loads(out.read_text())


def _check_figures_inline(nb: dict, name: str) -> int:
    plotted = 0
    for cell in nb["cells"]:
        if cell["cell_type"] == "code" and PLOTTING.search(_source(cell)):
            plotted += 1
            kinds = {k for o in cell["outputs"] for k in o.get("data", {})}
            assert "image/png" in kinds, f"{name}: a plotting cell shows no figure (outputs: {sorted(kinds) or 'none'})"
    assert plotted, f"{name}: no plotting cell"
    return plotted


def test_executed_notebook_01_shows_its_figure_inline(tmp_path, monkeypatch):
    monkeypatch.setenv("ANODEC_BUILD_DIR", str(tmp_path / "build"))  # quick outputs out of the checkout
    monkeypatch.delenv("ANODEC_QUICK", raising=False)  # the papermill parameter alone switches quick mode on
    nb = _execute("01_data.ipynb", tmp_path)
    _check_figures_inline(nb, "01_data.ipynb")
    assert list((tmp_path / "build" / "quick" / "figures").glob("*.png")), "quick=True moves the figures to build/quick"


@pytest.mark.slow
def test_executed_notebook_03_announces_training_and_shows_its_figure(tmp_path, monkeypatch):
    monkeypatch.setenv("ANODEC_BUILD_DIR", str(tmp_path / "build"))
    monkeypatch.setenv("ANODEC_CACHE_DIR", str(tmp_path / "cache"))  # an empty cache: it must train, and say so first
    monkeypatch.delenv("ANODEC_QUICK", raising=False)
    nb = _execute("03_controller_learning.ipynb", tmp_path)
    _check_figures_inline(nb, "03_controller_learning.ipynb")
    text = "".join("".join(o.get("text", "")) for c in nb["cells"] if c["cell_type"] == "code" for o in c["outputs"])
    assert "Not in the training cache: training the model" in text and "training the controller" in text
    assert os.environ.get("ANODEC_QUICK") is None

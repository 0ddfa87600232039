"""The notebooks explain themselves and show their figures inline.

Static checks over every notebook (committed without outputs, a ``quick`` papermill parameter, what it
reproduces and how to read it, a sentence before every step, every plotting cell through the figure helper,
no paper number typed in), the reproduction's list of notebooks, the quickstart's public API and the
explorer's widgets, and one executed notebook (01, no training) whose plotting cell must carry an
``image/png`` output.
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
#: the notebooks beyond the reproduction: a user's first design, and the explorer of the reproduction's trials
NOT_REPRODUCED = ("00_quickstart.ipynb", "10_explorer.ipynb")


#: modules of the core package a user's notebook may import besides ``anodec`` (not ``anodec.paper``)
PUBLIC_MODULES = {"anodec.plots", "anodec.signals", "anodec.metrics", "anodec.data", "anodec.checkpoint"}


def _cells(path: Path) -> list[dict]:
    return json.loads(path.read_text())["cells"]


def _source(cell: dict) -> str:
    return "".join(cell["source"])


def test_there_are_notebooks():
    assert len(NOTEBOOKS) == 11


def test_the_reproduction_runs_the_papers_notebooks_and_only_those():
    """``make reproduce`` runs 01-09; the quickstart and the explorer reproduce nothing and are left out of it."""
    from anodec.cli import DEFAULT_RECIPE_NOTEBOOK, PREVIEW_RECIPE_NOTEBOOK, SETUP_NOTEBOOKS, TABLE_NOTEBOOK

    reproduced = {*SETUP_NOTEBOOKS, TABLE_NOTEBOOK, DEFAULT_RECIPE_NOTEBOOK, PREVIEW_RECIPE_NOTEBOOK}
    assert reproduced | set(NOT_REPRODUCED) == {p.name for p in NOTEBOOKS} and not reproduced & set(NOT_REPRODUCED)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_a_sentence_between_steps(path):
    """After the parameters and the imports, every code cell follows a markdown cell that says what it shows."""
    cells = _cells(path)
    params = next(i for i, c in enumerate(cells) if "parameters" in c.get("metadata", {}).get("tags", []))
    assert cells[params + 1]["cell_type"] == "code", f"{path.name}: the imports follow the parameters"
    for before, cell in zip(cells[params + 1:], cells[params + 2:]):
        if cell["cell_type"] == "code":
            assert before["cell_type"] == "markdown" and _source(before).strip(), \
                f"{path.name}: no sentence before the cell starting {_source(cell)[:60]!r}"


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
    passed_on = "quick=quick" in body or "use_quick(quick)" in body
    if path.name == "00_quickstart.ipynb":  # the public API only: it reads ANODEC_QUICK itself and cuts its steps
        passed_on = bool(re.search(r"^quick = quick or os\.environ\.get\(\"ANODEC_QUICK\"", body, re.M)) and "if quick:" in body
    assert passed_on, f"{path.name}: the quick parameter is never passed on"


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


def test_the_quickstart_uses_the_public_api_only():
    cells = _cells(ROOT / "notebooks" / "00_quickstart.ipynb")
    code = "\n".join(_source(c) for c in cells if c["cell_type"] == "code")
    imported = set(re.findall(r"^(?:from|import) (anodec[\w.]*)", code, re.M))
    assert imported and all(m == "anodec" or m in PUBLIC_MODULES for m in imported), sorted(imported)
    assert "anodec.paper" not in code and "rp." not in code
    for call in ("anodec.check_rig(", "anodec.probe(", "anodec.design(", "anodec.tune_pid(", "anodec.evaluate(", "anodec.export("):
        assert call in code, call
    assert "assert" in _source(cells[-1])


def test_the_explorer_has_widgets_and_shows_its_selection_without_them():
    cells = _cells(ROOT / "notebooks" / "10_explorer.ipynb")
    code = [_source(c) for c in cells if c["cell_type"] == "code"]
    assert any("import ipywidgets" in src for src in code)
    shown = [src for src in code if "interactive_output(" in src]
    assert [name for name in ("show", "pi_on_twin") if any(f"interactive_output({name}," in src for src in shown)] == ["show", "pi_on_twin"]
    # the static output (and the asserts) come from plain calls, outside any widget
    assert any(src.startswith("table = show(setup, family, index)") for src in code)
    assert any(src.startswith("pi_table = pi_on_twin(setup, family, index, kp, ki)") for src in code)
    assert not any("interactive_output(" in src for src in code if src.lstrip().startswith("assert"))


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

"""Figures: backend left alone (inline in Jupyter), PDF + PNG saved, and the figure fixes of issue 13."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")  # this test process only; the subprocesses below check the package's own behaviour
import matplotlib.pyplot as plt  # noqa: E402

import anodec  # noqa: E402
from anodec import plots  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(code: str, **env) -> str:
    base = {k: v for k, v in os.environ.items() if k not in ("MPLBACKEND", "DISPLAY", "WAYLAND_DISPLAY")}
    base["PYTHONPATH"] = ROOT + os.pathsep + base.get("PYTHONPATH", "")
    base.update(env)
    return subprocess.run([sys.executable, "-c", code], env=base, capture_output=True, text=True, check=True, timeout=120).stdout


def test_import_leaves_the_backend_alone_and_headless_scripts_still_save(tmp_path):
    backends = ["svg"] + (["module://matplotlib_inline.backend_inline"] if importlib.util.find_spec("matplotlib_inline") else [])
    code = f"""
import importlib
import matplotlib
before = matplotlib.rcParams._get("backend")
import anodec.plots as plots
assert matplotlib.rcParams._get("backend") is before, "importing anodec.plots changed the backend setting"
# no MPLBACKEND, no display: matplotlib picks Agg by itself and saving works
import matplotlib.pyplot as plt
fig = plots.plot_losses({{"run": {{"train_loss": [3.0, 2.0, 1.0], "val_step": [0, 3], "val_loss": [3.0, 1.5]}}}})
paths = plots.save_figure(fig, "x", {str(tmp_path)!r})
print(matplotlib.get_backend().lower(), plt.fignum_exists(fig.number), *(p.stat().st_size > 0 for p in paths))
# a backend chosen before (Jupyter's inline one) survives the import
for backend in {backends!r}:
    matplotlib.use(backend)
    importlib.reload(plots)
    assert matplotlib.get_backend() == backend, (backend, matplotlib.get_backend())
"""
    assert _run(code).split() == ["agg", "True", "True", "True"]


def test_save_figure_writes_pdf_and_png_and_keeps_the_figure_open(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    paths = plots.save_figure(fig, "fig", tmp_path)
    assert [p.suffix for p in paths] == [".pdf", ".png"] and all(p.stat().st_size > 0 for p in paths)
    assert plt.fignum_exists(fig.number)  # left for inline display
    plt.close(fig)


def _trial(t, u, phi, ref):
    return anodec.Trial(t=t, u=u, phi=phi, reference=ref)


def _examples(n=300):
    t = np.arange(n) * 0.01
    ref = np.where(t > 1, 0.5, -0.2)
    out = []
    for scale in (1.0, 0.3, 2.0):  # inputs of different size: the panels must still share one range
        pid = _trial(t, np.clip(scale * 6 * np.sin(t * 3), -6, 6), ref + 0.1 * np.sin(t), ref)
        ano = _trial(t, np.clip(scale * 3 * np.cos(t * 3), -6, 6), ref + 0.05 * np.sin(t), ref)
        out.append({"title": f"x{scale}", "t": t, "reference": ref, "pid": pid, "anodec": ano})
    return out


def test_fig5_u_panels_show_limits_share_a_range_and_say_pi():
    fig = plots.plot_tracking_examples(_examples(), u_range=(-6.0, 6.0))
    top, bottom = fig.axes[:3], fig.axes[3:]
    ylims = {ax.get_ylim() for ax in bottom}
    assert len(ylims) == 1
    lo, hi = ylims.pop()
    assert lo < -6.0 and hi > 6.0
    for ax in bottom:
        horizontal = sorted(line.get_ydata()[0] for line in ax.get_lines() if np.ptp(line.get_ydata()) == 0 and len(line.get_ydata()) == 2)
        assert horizontal == [-6.0, 6.0]
    for ax in top:
        labels = [text.get_text() for text in ax.get_legend().get_texts()]
        assert any(label.startswith("PI (") for label in labels) and not any("PID" in label for label in labels)
    plt.close(fig)


def _table1_module():
    return importlib.import_module("anodec.paper.reproduce")


def test_table1_says_pi_like_the_figures():
    import pandas as pd

    rp = _table1_module()
    per_ref = pd.DataFrame({"setup": [1, 1], "references": ["step", "step"], "index": [0, 1], "pid_rmse": [10.0, 12.0], "anodec_rmse": [5.0, 6.0]})
    header = rp.table1_markdown(rp.table1(per_ref)).splitlines()[0]
    assert f"{plots.LABELS['pid']} (twin)" in header and "PID" not in header


def test_fig6_legend_is_outside_the_data():
    t = np.arange(500) * 0.01
    trial = _trial(t, np.zeros_like(t), 0.5 * np.sin(t), 0.5 * np.sin(t))
    fig = plots.plot_disturbances([{"title": "a", "trial": trial, "windows": [(1.0, 2.0)]}, {"title": "b", "trial": trial, "windows": []}])
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) == 1
    box = legends[0].get_window_extent(renderer)
    assert all(box.x0 >= ax.get_window_extent(renderer).x1 for ax in fig.axes)
    assert "disturbance" in [text.get_text() for text in legends[0].get_texts()]
    plt.close(fig)


def _history(steps=12_000, best=7_000, every=500):
    rng = np.random.default_rng(0)
    train = list(np.exp(-np.arange(steps) / 3000) + 0.01 * rng.random(steps))
    val_step = list(range(0, steps + 1, every))
    val = [1.0 + abs(s - best) / steps for s in val_step]
    return {"step": list(range(steps)), "train_loss": train, "val_step": val_step, "val_loss": val}


def _snapshot_marker(ax):
    marks = [line for line in ax.get_lines() if line.get_label().startswith("snapshot used")]
    assert len(marks) == 1
    return float(marks[0].get_xdata()[0])


def test_loss_plots_mark_the_snapshot_used():
    h = _history()
    assert plots.best_snapshot(h) == (7000, 1.0)
    fig = plots.plot_losses({"model": h})
    assert _snapshot_marker(fig.axes[0]) == 7000
    plt.close(fig)
    # a FitResult's own best_step wins (e.g. the first of equal minima)
    from anodec.training import FitResult

    fit = FitResult(history=h, best_step=6500)
    fig = plots.plot_losses({"model": fit})
    assert _snapshot_marker(fig.axes[0]) == 6500
    plt.close(fig)
    assert plots.best_snapshot({"val_step": [0, 1], "val_loss": [float("nan"), float("nan")]}) is None


def test_controller_loss_ticks_do_not_run_together():
    h = _history(steps=20_000, best=15_000)
    t = np.arange(200) * 0.01
    levels = [-0.5, 0.0, 0.5]
    fig = plots.plot_controller_learning(h, t, levels, np.array([lv * (1 - np.exp(-t)) for lv in levels]))
    ax = fig.axes[0]
    assert _snapshot_marker(ax) == 15_000
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    lo, hi = ax.get_xlim()
    boxes = [lab.get_window_extent(renderer) for tick, lab in zip(ax.get_xticks(), ax.get_xticklabels()) if lo <= tick <= hi and lab.get_text()]
    assert 3 <= len(boxes) <= 6
    assert all(a.x1 < b.x0 for a, b in zip(boxes, boxes[1:])), "x tick labels overlap"
    assert any(lab.get_text().endswith("k") for lab in ax.get_xticklabels())
    plt.close(fig)


def test_an_executed_notebook_shows_the_figure_inline(tmp_path, monkeypatch):
    """The bug of issue 13: after ``from anodec import plots`` the backend was Agg and cells had no image."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    pytest.importorskip("matplotlib_inline")
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell(f"import sys; sys.path.insert(0, {str(ROOT)!r})\nfrom anodec import plots"),
        nbformat.v4.new_code_cell(
            "fig = plots.plot_losses({'run': {'train_loss': [3.0, 2.0, 1.0], 'val_step': [0, 3], 'val_loss': [3.0, 1.5]}})\n"
            f"paths = plots.save_figure(fig, 'loss', {str(tmp_path)!r})"
        ),
    ]
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel inherits the environment
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3").execute()
    outputs = nb.cells[1].outputs
    assert any("image/png" in out.get("data", {}) for out in outputs), outputs
    assert (tmp_path / "loss.pdf").exists() and (tmp_path / "loss.png").exists()


def test_figure_style_keeps_the_interactive_mode_it_ends_with():
    """Jupyter's inline backend turns interactive mode on inside the first styled figure; the style must not undo that."""
    import matplotlib.pyplot as plt

    from anodec.plots import figure_style

    before = plt.isinteractive()
    try:
        plt.interactive(False)
        with figure_style():
            plt.interactive(True)  # what the inline backend does when it draws the first figure
        assert plt.isinteractive()
        with figure_style():
            pass
        assert plt.isinteractive()
    finally:
        plt.interactive(before)

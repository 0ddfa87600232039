"""The one figure helper and the paper's figures.

:func:`save_figure` writes PDF and PNG with a scoped style
(``plt.rc_context``), so importing this module changes no global state.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import matplotlib

matplotlib.use("Agg", force=False)  # headless by default; Jupyter's inline backend still wins there
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "STYLE",
    "COLORS",
    "figure_style",
    "save_figure",
    "plot_probing_data",
    "plot_losses",
    "plot_model_fit",
    "plot_tracking_examples",
    "plot_disturbances",
    "plot_controller_training",
]

STYLE = {
    "figure.dpi": 110,
    "savefig.dpi": 200,
    "savefig.bbox": "tight",
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 8,
    "legend.frameon": False,
    "lines.linewidth": 1.3,
    "pdf.fonttype": 42,
    "svg.hashsalt": "anodec",
}
COLORS = {"reference": "black", "pid": "tab:orange", "anodec": "tab:blue", "model": "tab:red", "data": "tab:gray"}


@contextmanager
def figure_style() -> Iterator[None]:
    """Context manager with the package's plot style (scoped ``plt.rc_context``)."""
    with plt.rc_context(STYLE):  # pyright: ignore[reportArgumentType]
        yield


def save_figure(fig: plt.Figure, name: str, directory: str | Path) -> list[Path]:
    """Save ``fig`` as ``<directory>/<name>.pdf`` and ``.png``; return both paths.

    PDF metadata carries no creation date, so reruns give identical bytes
    where matplotlib allows.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    with figure_style():
        for ext, meta in (("pdf", {"CreationDate": None, "Creator": "anodec"}), ("png", {"Software": "anodec"})):
            path = directory / f"{name}.{ext}"
            fig.savefig(path, metadata=meta)
            paths.append(path)
    return paths


def plot_probing_data(u: np.ndarray, phi: np.ndarray, dt: float, *, u_range: tuple[float, float], phi_range: tuple[float, float], title: str = "") -> plt.Figure:
    """Fig. 3: the six input-output pairs; the validation trial (last) dashed, feasible ranges shaded."""
    with figure_style():
        fig, (ax_u, ax_phi) = plt.subplots(2, 1, figsize=(6.5, 4.2), sharex=True)
        t = np.arange(u.shape[1]) * dt
        colors = plt.cm.viridis(np.linspace(0, 0.9, len(u)))
        for i, (ui, yi) in enumerate(zip(u, phi)):
            last = i == len(u) - 1
            style = dict(color="black" if last else colors[i], ls="--" if last else "-", lw=1.4 if last else 1.0)
            label = "validation" if last else f"trial {i + 1}"
            ax_u.plot(t, ui, label=label, **style)
            ax_phi.plot(t, yi, **style)
        for ax, (lo, hi), unit in ((ax_u, u_range, "u [bar]"), (ax_phi, phi_range, r"$\varphi$ [rad]")):
            ax.axhspan(lo, hi, color="tab:green", alpha=0.06, lw=0)
            ax.axhline(lo, color="tab:green", lw=0.8, ls=":")
            ax.axhline(hi, color="tab:green", lw=0.8, ls=":")
            ax.set_ylabel(unit)
        ax_phi.set_xlabel("t [s]")
        ax_u.legend(ncol=6, loc="upper center", bbox_to_anchor=(0.5, 1.25))
        if title:
            fig.suptitle(title, y=1.06)
    return fig


def plot_losses(histories: dict[str, dict], *, title: str = "") -> plt.Figure:
    """Training (and validation) loss over optimizer steps, log scale; one panel per run."""
    with figure_style():
        fig, axes = plt.subplots(1, len(histories), figsize=(3.4 * len(histories), 2.6), squeeze=False)
        for ax, (name, h) in zip(axes[0], histories.items()):
            train = np.asarray(h["train_loss"])
            if train.size:
                window = max(1, train.size // 200)
                smooth = np.convolve(train, np.ones(window) / window, mode="valid")
                ax.plot(np.arange(smooth.size) + window - 1, smooth, label="training", color="tab:blue")
            if len(h.get("val_loss", [])):
                ax.plot(h["val_step"], h["val_loss"], label="validation", color="tab:red", alpha=0.8)
            ax.set_yscale("log")
            ax.set_xlabel("optimizer step")
            ax.set_ylabel("loss")
            ax.set_title(name)
            ax.legend()
        if title:
            fig.suptitle(title, y=1.03)
    return fig


def plot_model_fit(t: np.ndarray, u: np.ndarray, measured: np.ndarray, predicted: np.ndarray, *, rmse_deg: float, title: str = "") -> plt.Figure:
    """Validation trial: measured against predicted angle, with the input."""
    with figure_style():
        fig, (ax_u, ax_phi) = plt.subplots(2, 1, figsize=(6.5, 3.6), sharex=True, height_ratios=(1, 2))
        ax_u.plot(t, u, color=COLORS["data"])
        ax_u.set_ylabel("u [bar]")
        ax_phi.plot(t, measured, color="black", label="measured")
        ax_phi.plot(t, predicted, color=COLORS["model"], ls="--", label=f"model (RMSE {rmse_deg:.2f}°)")
        ax_phi.set_ylabel(r"$\varphi$ [rad]")
        ax_phi.set_xlabel("t [s]")
        ax_phi.legend()
        if title:
            fig.suptitle(title)
    return fig


def plot_tracking_examples(examples: Sequence[dict], *, title: str = "") -> plt.Figure:
    """Fig. 5: one panel per example with reference, PI and ANODEC, RMSE in the legend.

    Each example is ``{"title", "t", "reference", "pid": Trial, "anodec": Trial}``.
    """
    with figure_style():
        fig, axes = plt.subplots(2, len(examples), figsize=(3.3 * len(examples), 3.8), sharex="col", height_ratios=(2, 1), squeeze=False)
        for col, ex in enumerate(examples):
            ax, ax_u = axes[0, col], axes[1, col]
            ax.plot(ex["t"], ex["reference"], color=COLORS["reference"], ls="--", label="reference")
            for name, label in (("pid", "PI"), ("anodec", "ANODEC")):
                trial = ex[name]
                ax.plot(trial.t, trial.phi, color=COLORS[name], label=f"{label} ({trial.rmse_deg:.1f}°)")
                ax_u.plot(trial.t, trial.u, color=COLORS[name], lw=0.9)
            ax.set_title(ex["title"])
            ax.legend(loc="best")
            ax_u.set_xlabel("t [s]")
            if col == 0:
                ax.set_ylabel(r"$\varphi$ [rad]")
                ax_u.set_ylabel("u [bar]")
        if title:
            fig.suptitle(title, y=1.02)
    return fig


def plot_disturbances(panels: Sequence[dict], *, title: str = "") -> plt.Figure:
    """Fig. 6: disturbed trials; disturbance windows shaded.

    Each panel is ``{"title", "trial": Trial, "windows": [(t0, t1), ...]}``.
    """
    with figure_style():
        fig, axes = plt.subplots(len(panels), 1, figsize=(6.5, 2.2 * len(panels)), sharex=True, squeeze=False)
        for ax, panel in zip(axes[:, 0], panels):
            trial = panel["trial"]
            for t0, t1 in panel["windows"]:
                ax.axvspan(t0, t1, color="tab:red", alpha=0.15, lw=0)
            ax.plot(trial.t, trial.reference, color=COLORS["reference"], ls="--", label="reference")
            ax.plot(trial.t, trial.phi, color=COLORS["anodec"], label="ANODEC")
            ax.set_ylabel(r"$\varphi$ [rad]")
            ax.set_title(panel["title"])
            ax.legend(loc="lower right")
        axes[-1, 0].set_xlabel("t [s]")
        if title:
            fig.suptitle(title, y=1.02)
    return fig


def plot_controller_training(
    history: dict, t: np.ndarray, levels: np.ndarray, phi_hat: np.ndarray, *, title: str = ""
) -> plt.Figure:
    """Controller learning: the loss curves, and the closed loop on the learned model for constant references.

    Parameters
    ----------
    history : dict
        :attr:`anodec.FitResult.history` (``train_loss``, ``val_step``, ``val_loss``).
    t : numpy.ndarray
        Sample times (s).
    levels : numpy.ndarray
        The constant references (rad), one per row of ``phi_hat``.
    phi_hat : numpy.ndarray
        ``(len(levels), len(t))`` model angles in closed loop (rad).
    title : str
        Figure title.
    """
    with figure_style():
        fig, (ax_loss, ax_cl) = plt.subplots(1, 2, figsize=(7.5, 2.8))
        train = np.asarray(history["train_loss"])
        w = max(1, train.size // 200)
        ax_loss.plot(np.convolve(train, np.ones(w) / w, mode="valid"), label="training (moving mean)")
        ax_loss.plot(history["val_step"], history["val_loss"], label="fixed validation grid")
        ax_loss.set_yscale("log")
        ax_loss.set_xlabel("optimizer step")
        ax_loss.set_ylabel("loss")
        ax_loss.legend()
        for level, trace in zip(np.asarray(levels), np.asarray(phi_hat)):
            ax_cl.plot(t, trace)
            ax_cl.axhline(level, color="black", lw=0.6, ls="--")
        ax_cl.set_xlabel("t [s]")
        ax_cl.set_ylabel(r"$\hat\varphi$ [rad] (model)")
        fig.suptitle(title)
    return fig

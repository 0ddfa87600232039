"""The one figure helper and the paper's figures.

:func:`save_figure` writes PDF and PNG with a scoped style
(``plt.rc_context``), so importing this module changes no global state: in
particular it leaves matplotlib's backend alone, so Jupyter's inline backend
shows every figure, and a headless script gets ``Agg`` from matplotlib itself
(no ``MPLBACKEND`` needed). Figures stay open after saving, for display.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter, MaxNLocator

__all__ = [
    "STYLE",
    "COLORS",
    "figure_style",
    "save_figure",
    "plot_probing_data",
    "plot_preview_split",
    "plot_losses",
    "plot_controller_learning",
    "best_snapshot",
    "plot_model_fit",
    "plot_tracking_examples",
    "plot_disturbances",
    "plot_controller_training",
    "plot_trial",
    "plot_comparison",
    "plot_bode",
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
COLORS = {"reference": "black", "pid": "tab:orange", "anodec": "tab:blue", "model": "tab:red", "data": "tab:gray", "limit": "tab:green"}
#: legend names of the controllers; "PI" as in Table I (the paper's baseline has kd = 0)
LABELS = {"pid": "PI", "anodec": "ANODEC"}
#: the paper's input range (bar), the default limits drawn in Fig. 5
PAPER_U_RANGE = (-6.0, 6.0)


@contextmanager
def figure_style() -> Iterator[None]:
    """Context manager with the package's plot style (scoped ``plt.rc_context``).

    Interactive mode is kept as it is at the end: Jupyter's inline backend turns it on when it draws its first
    figure, and restoring it with the style would turn it off again, so later cells' figures would not show.
    """
    interactive = plt.isinteractive()
    with plt.rc_context(STYLE):  # pyright: ignore[reportArgumentType]
        try:
            yield
        finally:
            interactive = plt.isinteractive()
    plt.interactive(interactive)


def save_figure(fig: plt.Figure, name: str, directory: str | Path) -> list[Path]:
    """Save ``fig`` as ``<directory>/<name>.pdf`` and ``.png``; return both paths.

    PDF metadata carries no creation date, so reruns give identical bytes
    where matplotlib allows. The figure is left open, so a notebook cell
    shows it inline; close it with ``plt.close(fig)`` in long scripts.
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


def _steps_label(x: float, _pos=None) -> str:
    return f"{x / 1000:g}k" if abs(x) >= 1000 else f"{x:g}"


def _step_axis(ax: plt.Axes) -> None:
    """Optimizer steps on x: at most five ticks, ``12k`` rather than ``12000``."""
    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, integer=True, min_n_ticks=3))
    ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    ax.set_xlabel("optimizer step")


def best_snapshot(history: Mapping) -> tuple[int, float] | None:
    """``(step, validation loss)`` of the snapshot training returns (early stopping), or None.

    The first minimum of the finite validation losses, as in
    :func:`anodec.training.fit_model` (a snapshot replaces the kept one only
    if strictly better; step 0 is the initial parameters).
    """
    val = np.asarray(history.get("val_loss", []), float)
    if not val.size or not np.isfinite(val).any():
        return None
    i = int(np.argmin(np.where(np.isfinite(val), val, np.inf)))
    return int(np.asarray(history["val_step"])[i]), float(val[i])


def _history_and_best(run) -> tuple[Mapping, tuple[int, float] | None]:
    """Accept a history dict or a :class:`~anodec.training.FitResult`."""
    if hasattr(run, "history"):
        history = run.history
        if hasattr(run, "best_step") and len(history.get("val_loss", [])):
            steps = list(history["val_step"])
            if run.best_step in steps:
                return history, (int(run.best_step), float(history["val_loss"][steps.index(run.best_step)]))
        return history, best_snapshot(history)
    return run, best_snapshot(run)


def _loss_panel(ax: plt.Axes, run, *, train_label: str = "training", val_label: str = "validation") -> None:
    h, best = _history_and_best(run)
    train = np.asarray(h.get("train_loss", []), float)
    if train.size:
        window = max(1, train.size // 200)
        smooth = np.convolve(train, np.ones(window) / window, mode="valid")
        ax.plot(np.arange(smooth.size) + window, smooth, label=train_label if window == 1 else f"{train_label} (moving mean)",
                color="tab:blue")
    if len(h.get("val_loss", [])):
        ax.plot(h["val_step"], h["val_loss"], label=val_label, color="tab:red", alpha=0.8)
    if best is not None:
        ax.axvline(best[0], color="black", lw=0.8, ls=":")
        ax.plot([best[0]], [best[1]], marker="o", ms=5, mfc="none", color="black", ls="none",
                label="snapshot used (lowest validation loss)")
        ax.annotate(f"step {_steps_label(best[0])}", (best[0], best[1]), xytext=(4, 6), textcoords="offset points", fontsize=7)
    ax.set_yscale("log")
    _step_axis(ax)
    ax.set_ylabel("loss")


def _legend_below(fig: plt.Figure, ax: plt.Axes) -> None:
    """One figure legend under the panels (never over the curves)."""
    fig.tight_layout()
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=min(3, len(labels)))


def plot_losses(histories: Mapping[str, Mapping], *, title: str = "") -> plt.Figure:
    """Training (and validation) loss over optimizer steps, log scale; one panel per run.

    Each value is a history dict (``FitResult.history``) or a
    :class:`~anodec.training.FitResult`; the snapshot that training returns
    (lowest validation loss, early stopping) is marked.
    """
    with figure_style():
        fig, axes = plt.subplots(1, len(histories), figsize=(3.6 * len(histories), 2.7), squeeze=False)
        for ax, (name, run) in zip(axes[0], histories.items()):
            _loss_panel(ax, run)
            ax.set_title(name)
        if title:
            fig.suptitle(title)
        _legend_below(fig, axes[0, 0])
    return fig


def plot_controller_learning(fit, t: np.ndarray, levels: Sequence[float], phi_hat: np.ndarray, *, title: str = "") -> plt.Figure:
    """Controller learning: loss over steps (used snapshot marked) and the learned closed loop on the model.

    Parameters
    ----------
    fit : FitResult or dict
        The controller's training run (or its history).
    t : numpy.ndarray
        Sample times of the closed-loop simulation (s).
    levels : sequence of float
        Constant references simulated.
    phi_hat : numpy.ndarray
        ``(len(levels), len(t))`` model angles in closed loop.
    title : str
    """
    with figure_style():
        fig, (ax_loss, ax_cl) = plt.subplots(1, 2, figsize=(7.8, 2.9))
        _loss_panel(ax_loss, fit, val_label="fixed validation grid")
        for level, trace in zip(np.asarray(levels, float), np.asarray(phi_hat, float)):
            (line,) = ax_cl.plot(t, trace)
            ax_cl.axhline(level, color=line.get_color(), lw=0.7, ls="--")
        ax_cl.set_xlabel("t [s]")
        ax_cl.set_ylabel(r"$\hat\varphi$ [rad] (model)")
        ax_cl.set_title("closed loop on the model (dashed: references)", fontsize=8)
        if title:
            fig.suptitle(title)
        _legend_below(fig, ax_loss)
    return fig


def plot_model_fit(t: np.ndarray, u: np.ndarray, measured: np.ndarray, predicted: np.ndarray, *, rmse_deg: float, title: str = "",
                   spread: np.ndarray | None = None) -> plt.Figure:
    """Validation trial: measured against predicted angle, with the input.

    ``spread`` (the standard deviation of an ensemble's predictions, same shape as
    ``predicted``) adds a band of ``predicted +- 2 spread``.
    """
    with figure_style():
        fig, (ax_u, ax_phi) = plt.subplots(2, 1, figsize=(6.5, 3.6), sharex=True, height_ratios=(1, 2))
        ax_u.plot(t, u, color=COLORS["data"])
        ax_u.set_ylabel("u [bar]")
        ax_phi.plot(t, measured, color="black", label="measured")
        ax_phi.plot(t, predicted, color=COLORS["model"], ls="--", label=f"model (RMSE {rmse_deg:.2f}°)")
        if spread is not None:
            ax_phi.fill_between(t, predicted - 2 * spread, predicted + 2 * spread, color=COLORS["model"], alpha=0.25, lw=0,
                                label="ensemble ± 2 std")
        ax_phi.set_ylabel(r"$\varphi$ [rad]")
        ax_phi.set_xlabel("t [s]")
        ax_phi.legend()
        if title:
            fig.suptitle(title)
    return fig


def plot_tracking_examples(examples: Sequence[dict], *, u_range: tuple[float, float] | None = PAPER_U_RANGE, title: str = "") -> plt.Figure:
    """Fig. 5: one column per example with reference, PI and ANODEC (RMSE in the legend) over the input.

    Each example is ``{"title", "t", "reference", "pid": Trial, "anodec": Trial}``
    (optionally ``"u_range"``). The input panels share one y-range and show
    the input limits ``u_range`` (default the paper's [-6, 6] bar; None: no
    limits drawn).
    """
    with figure_style():
        fig, axes = plt.subplots(2, len(examples), figsize=(3.3 * len(examples), 3.9), sharex="col", height_ratios=(2, 1), squeeze=False)
        for col, ex in enumerate(examples):
            ax, ax_u = axes[0, col], axes[1, col]
            if col:
                ax_u.sharey(axes[1, 0])
            ax.plot(ex["t"], ex["reference"], color=COLORS["reference"], ls="--", label="reference")
            for name in ("pid", "anodec"):
                trial = ex[name]
                ax.plot(trial.t, trial.phi, color=COLORS[name], label=f"{LABELS[name]} ({trial.rmse_deg:.1f}°)")
                ax_u.plot(trial.t, trial.u, color=COLORS[name], lw=0.9)
            limits = ex.get("u_range", u_range)
            if limits is not None:
                for bound in limits:
                    ax_u.axhline(bound, color=COLORS["limit"], lw=0.8, ls=":")
            ax.set_title(ex["title"])
            ax.legend(loc="best")
            ax_u.set_xlabel("t [s]")
            if col == 0:
                ax.set_ylabel(r"$\varphi$ [rad]")
                ax_u.set_ylabel("u [bar]")
            else:
                ax_u.tick_params(labelleft=False)
        ranges = [ex.get("u_range", u_range) for ex in examples]
        if all(r is not None for r in ranges):
            lo, hi = min(r[0] for r in ranges), max(r[1] for r in ranges)
            pad = 0.08 * (hi - lo)
            axes[1, 0].set_ylim(lo - pad, hi + pad)
        if title:
            fig.suptitle(title, y=1.02)
    return fig


def plot_preview_split(trial: Any, feedforward: np.ndarray, horizon_s: float, *, t_mark: float | None = None,
                       u_range: tuple[float, float] | None = PAPER_U_RANGE, title: str = "") -> plt.Figure:
    """A preview controller's trial split into its parts: the reference window, the feedforward and the feedback.

    Top: the reference, the angle, and the window ``[t_mark, t_mark + horizon_s]`` the controller reads at
    ``t_mark`` (default: a third into the trial), shaded. Bottom: the command, its feedforward part
    ``feedforward`` (one per sample, e.g. :meth:`~anodec.feedforward.PreviewPI.feedforward`) and the feedback
    part, the command less the feedforward (after clipping: what the PI added within the limits).
    """
    t = np.asarray(trial.t)
    ff = np.asarray(feedforward, float)
    if ff.shape != t.shape:
        raise ValueError(f"plot_preview_split: feedforward must have one value per sample ({t.size}), got shape {ff.shape}")
    mark = float(t[t.size // 3]) if t_mark is None else float(t_mark)
    with figure_style():
        fig, (ax, ax_u) = plt.subplots(2, 1, figsize=(6.4, 4.4), sharex=True, height_ratios=(2, 1.4))
        ax.axvspan(mark, mark + horizon_s, color=COLORS["anodec"], alpha=0.12, lw=0, label=f"window read at t = {mark:.1f} s")
        ax.plot(t, trial.reference, color=COLORS["reference"], ls="--", label="reference")
        ax.plot(t, trial.phi, color=COLORS["anodec"], label=f"angle ({trial.rmse_deg:.1f}°)")
        ax.axvline(mark, color=COLORS["anodec"], lw=0.8)
        ax.set_ylabel(r"$\varphi$ [rad]")
        ax.legend(loc="best")
        ax_u.plot(t, trial.u, color="black", lw=1.0, label="command")
        ax_u.plot(t, ff, color=COLORS["anodec"], lw=1.0, label="feedforward")
        ax_u.plot(t, np.asarray(trial.u) - ff, color=COLORS["pid"], lw=0.9, label="feedback")
        if u_range is not None:
            for bound in u_range:
                ax_u.axhline(bound, color=COLORS["limit"], lw=0.8, ls=":")
        ax_u.set_xlabel("t [s]")
        ax_u.set_ylabel("u [bar]")
        ax_u.legend(loc="best", ncol=3)
        if title:
            fig.suptitle(title)
    return fig


def plot_disturbances(panels: Sequence[dict], *, title: str = "") -> plt.Figure:
    """Fig. 6: disturbed trials; disturbance windows shaded; one legend outside the data, on the right.

    Each panel is ``{"title", "trial": Trial, "windows": [(t0, t1), ...]}``.
    """
    from matplotlib.patches import Patch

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
        handles, labels = axes[0, 0].get_legend_handles_labels()
        handles.append(Patch(color="tab:red", alpha=0.15, lw=0))
        labels.append("disturbance")
        axes[0, 0].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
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


# ---------------------------------------------------------------------------
# a user's own plant: one trial, several controllers, the loop view


def _limit_lines(ax: plt.Axes, limits: tuple[float, float] | None, label: str | None = None) -> None:
    if limits is not None:
        for i, bound in enumerate(limits):
            ax.axhline(bound, color=COLORS["limit"], lw=0.8, ls=":", label=label if i == 0 else None)


def _finish_trial_axes(fig: plt.Figure, ax: plt.Axes, ax_u: plt.Axes, phi_range, u_range, unit: str, title: str,
                       limit_label: str | None = None) -> None:
    """The limits, labels, legend and title of an output-over-command pair of panels."""
    _limit_lines(ax, phi_range, limit_label)
    _limit_lines(ax_u, u_range)
    ax.set_ylabel(rf"$\varphi$ [{unit}]")
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("t [s]")
    ax.legend(loc="best")
    if title:
        fig.suptitle(title)


def _metrics_label(name: str, trial, unit: str) -> str:
    from .metrics import RADIAN_UNITS, trial_metrics

    m = trial_metrics(trial)
    scale, shown = (180.0 / np.pi, "°") if unit.strip().lower() in RADIAN_UNITS else (1.0, f" {unit}")
    text = f"{name}: RMSE {m.rmse * scale:.2f}{shown}"
    if m.steps and not np.isnan(m.overshoot_pct):
        settle = "not settled" if np.isnan(m.settling_time_s) else f"t_s {m.settling_time_s:.2f} s"
        text += f", OS {m.overshoot_pct:.0f} %, {settle}"
    return text


def plot_trial(trial, *, u_range: tuple[float, float] | None = None, phi_range: tuple[float, float] | None = None,
               unit: str = "rad", title: str = "", label: str = "measured") -> plt.Figure:
    """One trial: reference and measured output above, the command below, with the rig's limits dotted.

    Parameters
    ----------
    trial : Trial
        Open or closed loop (an open-loop trial has no reference line).
    u_range, phi_range : (float, float), optional
        The rig's limits (``(rig.u_min, rig.u_max)``, ``(rig.phi_min, rig.phi_max)``); None: not drawn.
    unit : str
        Unit of ``phi`` (``"rad"``: the legend's RMSE in degrees).
    title, label : str
        Figure title; the measured curve's legend name.

    Returns
    -------
    matplotlib.figure.Figure
    """
    with figure_style():
        fig, (ax, ax_u) = plt.subplots(2, 1, figsize=(6.5, 3.8), sharex=True, height_ratios=(2, 1))
        if trial.reference is not None:
            ax.plot(trial.t, trial.reference, color=COLORS["reference"], ls="--", label="reference")
            label = _metrics_label(label, trial, unit)
        ax.plot(trial.t, trial.phi, color=COLORS["anodec"], label=label)
        ax_u.plot(trial.t, trial.u, color=COLORS["anodec"], lw=0.9)
        _finish_trial_axes(fig, ax, ax_u, phi_range, u_range, unit, title, "limits")
    return fig


def plot_comparison(trials: Mapping[str, Any], *, u_range: tuple[float, float] | None = None,
                    phi_range: tuple[float, float] | None = None, unit: str = "rad", title: str = "") -> plt.Figure:
    """Several controllers' trials on one reference: outputs and commands, the metrics in the legend.

    Parameters
    ----------
    trials : mapping of str to Trial
        Closed-loop trials on the same reference (and time grid), by controller name.
    u_range, phi_range : (float, float), optional
        The rig's limits, dotted.
    unit : str
        Unit of ``phi``.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
        The legend gives each trial's RMSE and, for step references, overshoot and
        settling time (:func:`anodec.metrics.trial_metrics`).

    Raises
    ------
    ValueError
        No trials, an open-loop trial, or trials on different references.
    """
    items = list(trials.items())
    if not items:
        raise ValueError("plot_comparison needs at least one trial")
    first = items[0][1]
    for name, tr in items:
        if getattr(tr, "reference", None) is None:
            raise ValueError(f"trial {name!r} has no reference (an open-loop trial)")
        if tr.reference.shape != first.reference.shape or not np.allclose(tr.reference, first.reference):
            raise ValueError(f"trial {name!r} ran on another reference than {items[0][0]!r}; compare trials on one reference")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    with figure_style():
        fig, (ax, ax_u) = plt.subplots(2, 1, figsize=(6.5, 4.0), sharex=True, height_ratios=(2, 1))
        ax.plot(first.t, first.reference, color=COLORS["reference"], ls="--", label="reference")
        for i, (name, tr) in enumerate(items):
            color = colors[i % len(colors)]
            ax.plot(tr.t, tr.phi, color=color, label=_metrics_label(name, tr, unit))
            ax_u.plot(tr.t, tr.u, color=color, lw=0.9)
        _finish_trial_axes(fig, ax, ax_u, phi_range, u_range, unit, title)
    return fig


def plot_bode(loops: Mapping[str, Any], *, title: str = "") -> plt.Figure:
    """Bode plot of loop gains (``anodec.loop.loop_gain``), gain and phase margins in the legend.

    Parameters
    ----------
    loops : mapping of str to control.StateSpace
        Discrete loop gains by controller name (python-control systems).
    title : str

    Returns
    -------
    matplotlib.figure.Figure
        Up to the Nyquist frequency ``pi / dt``.

    Raises
    ------
    ImportError
        Without python-control (``pip install 'anodec[control]'``).
    """
    from .loop import _control, frequency_response

    control = _control()
    with figure_style():
        fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(6.5, 4.2), sharex=True)
        for name, L in loops.items():
            w, mag, phase = frequency_response(L)
            gm, pm, _, _, _, _ = control.stability_margins((mag, phase, w))
            (line,) = ax_m.plot(w, 20 * np.log10(mag), label=f"{name}: GM {20 * np.log10(gm):.1f} dB, PM {pm:.0f}°"
                                if np.isfinite(gm) and gm > 0 else f"{name}: GM inf, PM {pm:.0f}°")
            ax_p.plot(w, phase, color=line.get_color())
        ax_m.axhline(0.0, color="black", lw=0.7)
        ax_p.axhline(-180.0, color="black", lw=0.7)
        ax_m.set_xscale("log")
        ax_m.set_ylabel("|L| [dB]")
        ax_p.set_ylabel("phase [°]")
        ax_p.set_xlabel(r"$\omega$ [rad/s]")
        ax_m.legend(loc="best")
        if title:
            fig.suptitle(title)
    return fig

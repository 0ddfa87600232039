"""The design report: one self-contained HTML file about a :class:`~anodec.DesignResult`.

:func:`report` (``anodec.report``; ``anodec design ... --report PATH``) writes the
probing data, the model fit and its uncertainty (an ensemble's spread), the kept
controller and why, its loop view and the tracking table against a PI with the
metrics of :mod:`anodec.metrics`. Figures are embedded as base64 PNG; the file
loads nothing else. Not to be confused with :mod:`anodec.paper.report` (the
paper's tables in the README).
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ._io import atomic_write
from .metrics import RADIAN_UNITS, family_metrics, trial_metrics

__all__ = ["report", "default_baselines", "kept_label", "SECTIONS"]

#: the ``id`` of each ``<section>`` of the report, in order
SECTIONS = ("summary", "probing", "model", "controller", "loop", "tracking")

_CSS = """body{font-family:system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;color:#222}
h1{font-size:1.5rem}h2{font-size:1.15rem;border-bottom:1px solid #ccc;padding-bottom:.2rem;margin-top:2rem}
table{border-collapse:collapse;margin:.5rem 0;font-size:.85rem}td,th{border:1px solid #ddd;padding:.2rem .5rem;text-align:right}
th{background:#f4f4f4}td:first-child,th:first-child{text-align:left}img{max-width:100%;display:block;margin:.5rem 0}
.note{color:#555;font-size:.9rem}.kept{font-weight:bold}"""


def _e(x: Any) -> str:
    return html.escape(str(x))


def _num(x: Any, digits: int = 3) -> str:
    if x is None:
        return "–"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return _e(x)
    return "–" if not math.isfinite(x) else f"{x:.{digits}g}"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], kept_row: int | None = None) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join(("<tr class='kept'>" if i == kept_row else "<tr>") + "".join(f"<td>{c}</td>" for c in row) + "</tr>"
                   for i, row in enumerate(rows))
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _figure(fig, alt: str) -> str:
    """``fig`` as an ``<img>`` with a base64 PNG (closed afterwards)."""
    import matplotlib.pyplot as plt

    from .plots import figure_style

    buf = io.BytesIO()
    with figure_style():
        fig.savefig(buf, format="png", dpi=100, metadata={"Software": "anodec"})
    plt.close(fig)
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}">'


def _pid(kp: float, ki: float, u_min: float, u_max: float):
    from .controllers import PID

    return PID(kp=float(kp), ki=float(ki), kd=0.0, u_min=u_min, u_max=u_max)


def default_baselines(result) -> dict[str, Any]:
    """The PI the report compares against: the robust recipe's PI (tuned on the rig), else the paper's PI (2, 30).

    Returns
    -------
    dict of str to PID
        One entry: ``{"tuned PI": PID(...)}`` when the result holds PI gains tuned on the
        rig (``config["pi_start"]`` with ``config["pi_tuned"]``, or the kept controller is
        that PID), ``{"PI start (model)": ...}`` for PI gains from the models, otherwise
        ``{"PI (2, 30)": PID(2, 30)}`` (the paper's) clipped to the data's input range.
    """
    from .controllers import PID

    ds = result.dataset
    if isinstance(result.controller, PID):
        return {"tuned PI": result.controller}
    gains = result.config.get("pi_start")
    if isinstance(gains, Mapping) and "kp" in gains:
        tuned = result.config.get("pi_tuned")
        if tuned is None:  # a result from before ``pi_tuned``: the tuner's pick ran on the rig under its name
            tuned = any(str(h.get("candidate", "")).startswith("tuned PI") for h in result.config.get("history", []))
        return {"tuned PI" if tuned else "PI start (model)": _pid(gains["kp"], gains["ki"], ds.u_min, ds.u_max)}
    return {"PI (2, 30)": _pid(2.0, 30.0, ds.u_min, ds.u_max)}


def kept_label(result) -> str:
    """The kept controller's name in the report: ``"ANODEC (kept)"``, ``"kept: tuned PI"`` for a PID, or
    ``"kept: PI + feedforward"`` for a :class:`~anodec.feedforward.FeedforwardPI`."""
    from .controllers import PID
    from .feedforward import FeedforwardPI, PreviewPI

    if isinstance(result.controller, FeedforwardPI):
        return "kept: PI + feedforward"
    if isinstance(result.controller, PreviewPI):
        return "kept: PI + preview"
    return "kept: tuned PI" if isinstance(result.controller, PID) else "ANODEC (kept)"


def _summary(result, unit: str) -> str:
    cfg = result.config
    rows = [("recipe", _e(cfg.get("recipe", "paper"))), ("seed", _e(cfg.get("seed", "–"))),
            ("kept controller", _e(type(result.controller).__name__)),
            ("probing trials", f"{result.dataset.u.shape[0]} of {result.dataset.duration:g} s (last {result.dataset.n_val} validate)"),
            ("sample period", f"{result.dataset.dt:g} s"), ("output unit", _e(unit)),
            ("training time", f"{_num(cfg.get('train_time_s'))} s")]
    if "rig_time_s" in cfg:
        rows.append(("rig time", f"{_num(cfg['rig_time_s'])} s"))
    if "identification" in cfg:
        rows.append(("identification", _e(cfg["identification"])))
    return _table(("", ""), rows)


def _probing(result, unit: str) -> str:
    from .plots import plot_probing_data

    ds = result.dataset
    fig = plot_probing_data(ds.u, ds.phi, ds.dt, u_range=(ds.u_min, ds.u_max), phi_range=(ds.phi_min, ds.phi_max))
    rows = [("input range", f"[{_num(ds.u_min)}, {_num(ds.u_max)}]"), (f"output range [{_e(unit)}]", f"[{_num(ds.phi_min)}, {_num(ds.phi_max)}]"),
            ("data fingerprint", f"<code>{ds.fingerprint()[:16]}</code>")]
    return _table(("", ""), rows) + _figure(fig, "probing data: inputs and outputs of every trial")


def _scale(unit: str) -> tuple[float, str]:
    return (180.0 / math.pi, "deg") if unit.strip().lower() in RADIAN_UNITS else (1.0, unit)


def _model(result, unit: str) -> str:
    import torch

    from .integration import simulate_model
    from .plots import plot_losses, plot_model_fit

    ds, cfg = result.dataset, result.config
    hold = cfg.get("hold", "linear")
    hold = hold[0] if isinstance(hold, (list, tuple)) else hold
    with torch.no_grad():
        pred = simulate_model(result.model, torch.as_tensor(ds.u, dtype=result.model.A1.dtype), dt=ds.dt,
                              hold=hold).double().numpy()
    spread = None
    if len(result.ensemble) > 1:
        from .robust import ensemble_prediction

        _, spread = ensemble_prediction(result.ensemble, ds.u, ds.dt, hold=hold)
    k, shown = _scale(unit)
    err = pred - ds.phi
    rows = []
    for i in range(ds.u.shape[0]):
        role = "validation" if i >= ds.u.shape[0] - ds.n_val else "training"
        row = [f"{i}", role, _num(k * float(np.sqrt(np.mean(err[i] ** 2))))]
        if spread is not None:
            row += [_num(k * float(np.mean(spread[i]))), _num(k * float(np.max(spread[i])))]
        rows.append(row)
    header = ["trial", "role", f"model RMSE [{shown}]"] + (
        [f"ensemble std, mean [{shown}]", f"ensemble std, max [{shown}]"] if spread is not None else [])
    fit = result.model_fit
    text = (f"<p>Model: the first of {len(result.ensemble)} (an ensemble; the band is ±2 standard deviations of its "
            "predictions)</p>" if spread is not None else
            "<p>Model: one neural ODE (no ensemble: no spread to show; the robust recipe fits an ensemble).</p>")
    text += (f"<p>Kept snapshot: step {fit.best_step:,} of {fit.steps_done:,} (lowest validation loss "
             f"{_num(fit.best_val_loss)}), stopped: {_e(fit.stopped)}.</p>")
    t = np.arange(ds.u.shape[1]) * ds.dt
    v = ds.u.shape[0] - 1
    fig = plot_model_fit(t, ds.u[v], ds.phi[v], pred[v], rmse_deg=k * float(np.sqrt(np.mean(err[v] ** 2))),
                         spread=None if spread is None else spread[v], title="validation trial")
    out = text + _table(header, rows) + _figure(fig, "model fit on the validation trial")
    runs = {name: f for name, f in (("model", result.model_fit), ("controller", result.controller_fit))
            if len(f.history.get("train_loss", []))}
    if runs:
        out += _figure(plot_losses(runs), "training losses")
    return out


def _feedback(controller):
    """The feedback part of a controller (the loop view's): a feedforward controller's PI, else itself."""
    from .feedforward import FeedforwardPI, PreviewPI

    return controller.pid if isinstance(controller, (FeedforwardPI, PreviewPI)) else controller


def _feedforward(cfg: Mapping) -> str:
    """Why the feedforward recipe kept what it kept: its loop references, measured and predicted."""
    ff = cfg["feedforward"]
    rows = [["feedforward", " ".join(_num(r) for r in ff["feedforward_rig_rmse_per_reference_deg"]),
             _num(ff["feedforward_predicted_rmse_deg"])],
            ["the PI-loop recipe's pick", " ".join(_num(r) for r in ff["base_rig_rmse_per_reference_deg"]), "–"]]
    return (f"<p>Then the feedforward ({_e(ff['kind'])}) ran on the same loop references and was kept only if better "
            f"by more than keep_margin = {_num(ff['keep_margin'])} (keep_rule = {_e(ff['keep_rule'])}): kept "
            f"<b>{_e(ff['kept'])}</b>. The models predicted {_num(ff['pi_predicted_rmse_deg'])} deg for the tuned PI "
            "there.</p>" + _table(("candidate", "rig RMSE per loop reference [deg]", "predicted [deg]"), rows,
                                  0 if ff["kept"] == "feedforward" else 1))


def _controller(result) -> str:
    from .controllers import PID
    from .feedforward import FeedforwardPI, PreviewPI

    cfg, fit, c = result.config, result.controller_fit, result.controller
    if isinstance(c, PID):
        what = f"<p>A PID: kp = {_num(c.kp)}, ki = {_num(c.ki)}, kd = {_num(c.kd)}.</p>"
    elif isinstance(c, FeedforwardPI):
        what = (f"<p>A PI (kp = {_num(c.pid.kp)}, ki = {_num(c.pid.ki)}) plus a reference feedforward planned for each "
                f"reference through {len(c.models)} models before its trial.</p>")
    elif isinstance(c, PreviewPI):
        what = (f"<p>A PI (kp = {_num(c.pid.kp)}, ki = {_num(c.pid.ki)}) plus a feedforward of the reference over the "
                f"next {c.horizon} samples ({_num(c.horizon * c.dt)} s).</p>")
    else:
        what = (f"<p>A neural-ODE controller: latent size {c.latent_size}, anti-windup {_num(c.anti_windup)}, "
                f"feedthrough {c.feedthrough}"
                + (", its command read after the step that takes the measured angle (same_sample)" if getattr(c, "same_sample", False)
                   else "") + ".</p>")
    if cfg.get("recipe") in ("robust", "feedforward"):
        chosen = next((h["chosen"] for h in cfg.get("history", []) if "chosen" in h), "round 0")
        why = (f"<p>Why: the robust recipe ran each candidate on the rig on its loop references and kept "
               f"<b>{_e(chosen)}</b>: the lowest mean rig RMSE, where the start stays unless beaten by more than "
               f"keep_margin = {_num(cfg.get('keep_margin'))} (keep_rule = {_e(cfg.get('keep_rule', 'mean'))}). "
               f"Data in the loop: {_e(cfg.get('loop_stopped', '–'))}.</p>")
        cands = [h for h in cfg.get("history", []) if "candidate" in h]
        kept = next((i for i, h in enumerate(cands) if h["candidate"] == chosen), None)
        rows = [[_e(h["candidate"]), _num(h["rig_rmse_deg"]), " ".join(_num(r) for r in h.get("rig_rmse_per_reference_deg", []))]
                for h in cands]
        why += _table(("candidate", "rig RMSE, mean [deg]", "per loop reference [deg]"), rows, kept) if rows else ""
        if "feedforward" in cfg:
            why += _feedforward(cfg)
    else:
        why = (f"<p>Why: the paper's recipe keeps the controller snapshot with the lowest closed-loop loss on the "
               f"model over its validation references: step {fit.best_step:,} of {fit.steps_done:,} (loss "
               f"{_num(fit.best_val_loss)}), stopped: {_e(fit.stopped)}. No trial on the rig chose it.</p>")
    return what + why


def _loop(result, controllers: Mapping[str, Any]) -> str:
    from .loop import controller_poles, loop_gain, margins

    c, ds = _feedback(result.controller), result.dataset  # a feedforward acts outside the loop: its PI is the loop
    try:
        poles = controller_poles(c, ds.dt)
    except TypeError as exc:
        return f"<p class='note'>No loop view: {_e(exc)}</p>"
    radius = float(np.max(np.abs(poles)))
    out = (f"<p>Controller poles (eigenvalues of its sampled state matrix): largest |z| = {radius:.6g}"
           + (" &gt; 1: <b>unstable on its own</b> (its state grows while the loop is open or the output "
              "saturated)." if radius > 1 + 1e-9 else " (stable or an integrator on its own).") + "</p>")
    reference = 0.5 * (ds.phi_min + ds.phi_max)
    loops, rows = {}, []
    for name, ctrl in controllers.items():
        try:
            m = margins(_feedback(ctrl), result.model, ds.dt, reference)
            loops[name] = loop_gain(_feedback(ctrl), result.model, ds.dt, reference)
        except ImportError as exc:
            return out + f"<p class='note'>Margins and Bode plot left out: {_e(exc)}</p>"
        except ValueError as exc:
            rows.append([_e(name), f"not computed: {_e(exc)}", "", "", ""])
            continue
        gm_db = 20 * math.log10(m.gain_margin) if math.isfinite(m.gain_margin) and m.gain_margin > 0 else math.inf
        rows.append([_e(name), _num(gm_db), _num(m.phase_margin_deg), _num(m.gain_crossover_rad_s), "yes" if m.stable else "no"])
    out += (f"<p>Loop gain L = -K<sub>phi</sub> P with the learned model linearised at phi = {_num(reference)} "
            "(the middle of the range) and the controller linearised at the command that holds it.</p>")
    out += _table(("controller", "gain margin [dB]", "phase margin [deg]", "gain crossover [rad/s]", "closed loop stable"), rows)
    if loops:
        from .plots import plot_bode

        out += _figure(plot_bode(loops), "Bode plot of the loop gains")
    return out


def _tracking(result, trials: Mapping[str, Sequence[Any]], names: Sequence[str], unit: str, where: str) -> str:
    from .plots import plot_comparison

    ds = result.dataset
    k, shown = _scale(unit)
    metrics = {c: [trial_metrics(t) for t in trs] for c, trs in trials.items()}

    def cells(m) -> list[str]:
        return [_num(k * m.rmse), _num(m.overshoot_pct), _num(m.rise_time_s), _num(m.settling_time_s),
                _num(k * m.steady_state_error), _num(k * m.iae)]

    cols = [f"RMSE [{shown}]", "overshoot [%]", "rise 10-90 % [s]", "settling 2 % [s]", f"steady-state error [{shown}]",
            f"IAE [{shown}·s]"]
    rows = [[_e(name), _e(metrics[c][i].family), _e(c), *cells(metrics[c][i])] for i, name in enumerate(names) for c in trials]
    fam_rows = []
    for c, ms in metrics.items():
        for fam, f in family_metrics(ms).items():
            settled = "–" if fam == "spline" else f"{_num(f.settling_time_s)} ({f.n_settled}/{f.n_trials} settled)"
            fam_rows.append([_e(fam), _e(c), f"{f.n_trials}", _num(k * f.rmse), _num(f.overshoot_pct), _num(f.rise_time_s),
                             settled, _num(k * f.abs_steady_state_error), _num(k * f.iae)])
    means = {c: float(np.mean([m.rmse for m in ms])) for c, ms in metrics.items()}
    out = (f"<p>On {_e(where)}: {len(names)} references. Step metrics per constant segment of a reference, relative "
           "to the step from the measurement at the segment's start; a trial reports the worst segment (the last "
           "one's steady-state error, averaged over its final 10 %). Splines: RMSE and IAE only. "
           "Mean RMSE: " + ", ".join(f"{_e(c)} {_num(k * v)} {_e(shown)}" for c, v in means.items()) + ".</p>")
    fam_cols = [*cols[:4], f"|steady-state error| [{shown}]", cols[5]]
    out += "<h3>Per family (means)</h3>" + _table(["family", "controller", "trials", *fam_cols], fam_rows)
    out += "<h3>Per reference</h3>" + _table(["reference", "family", "controller", *cols], rows)
    seen = set()
    for i, name in enumerate(names):
        fam = metrics[next(iter(metrics))][i].family
        if fam in seen:
            continue
        seen.add(fam)
        fig = plot_comparison({c: trs[i] for c, trs in trials.items()}, u_range=(ds.u_min, ds.u_max),
                              phi_range=(ds.phi_min, ds.phi_max), unit=unit, title=f"{name} ({fam})")
        out += _figure(fig, f"tracking comparison on {name}")
    return out


def report(result, path: str | Path, *, rig: Any = None, references: Sequence[tuple[str, Any]] | None = None,
           trials: Mapping[str, Sequence[Any]] | None = None, baselines: Mapping[str, Any] | None = None,
           unit: str = "rad", where: str | None = None, title: str = "anodec design report",
           overwrite: bool = False) -> Path:
    """Write the design report of ``result`` as one self-contained HTML file (atomically).

    Sections (``<section id=...>``, :data:`SECTIONS`): summary; probing data; the model
    fit per trial and, for an ensemble, its spread; the kept controller and why (the
    result's fit and decision log); the loop view (poles, margins and Bode plot through
    python-control where installed); tracking against a PI with the metrics of
    :func:`anodec.metrics.trial_metrics`.

    Parameters
    ----------
    result : DesignResult
    path : str or pathlib.Path
        The ``.html`` file to write.
    rig : Rig, optional
        Where the tracking trials run (the rig the design used, or a
        :class:`~anodec.ModelRig`). Without it and without ``trials`` the tracking
        section says so and holds no table.
    references : sequence of (name, array), optional
        The references (default: 6 of :func:`anodec.signals.evaluation_references`,
        two each of steps, double steps and splines, as long as a probing trial).
    trials : mapping of str to sequence of Trial, optional
        Trials already run (one per reference, by controller name): not run again.
    baselines : mapping of str to controller, optional
        What the kept controller is compared with (default :func:`default_baselines`:
        the robust recipe's tuned PI, else the paper's PI (2, 30)).
    unit : str
        Unit of ``phi`` (``"rad"``: errors shown in degrees).
    where : str, optional
        Words for the plant the tracking ran on (default: the rig's class name).
    title : str
    overwrite : bool
        Replace an existing file (otherwise :class:`FileExistsError`).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        ``trials`` of different lengths than ``references``.

    Examples
    --------
    >>> result = anodec.design(rig)                                  # doctest: +SKIP
    >>> anodec.report(result, "design.html", rig=rig)                # doctest: +SKIP
    """
    from ._version import __version__
    from .pipeline import DesignResult, run_trial
    from .signals import evaluation_references

    if not isinstance(result, DesignResult):
        raise TypeError(f"report takes a DesignResult (from anodec.design), got {type(result).__name__}")
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists; pass overwrite=True (CLI: --overwrite) to replace it")
    ds = result.dataset
    got = {name: list(trs) for name, trs in (trials or {}).items()}
    if references is None and got:
        n = len(next(iter(got.values())))
        names = [f"reference_{i:02d}" for i in range(n)]
    else:
        if references is None:
            references = evaluation_references(6, ds.duration, ds.dt, ds.phi_min, ds.phi_max, int(result.config.get("seed", 0)))
        names = [str(name) for name, _ in references]
    for name, trs in got.items():
        if len(trs) != len(names):
            raise ValueError(f"trials[{name!r}] holds {len(trs)} trials for {len(names)} references")
    others = default_baselines(result) if baselines is None else dict(baselines)
    controllers = {kept_label(result): result.controller, **{n: b for n, b in others.items() if b is not result.controller}}
    if rig is not None and references is not None:
        for name, controller in controllers.items():
            if name not in got:
                got[name] = [run_trial(rig, controller=controller, reference=np.asarray(ref, float)) for _, ref in references]
    tracking = {name: got[name] for name in controllers if name in got} | {n: t for n, t in got.items() if n not in controllers}
    where = where or (type(rig).__name__ if rig is not None else "the plant")
    parts = {
        "summary": ("Summary", _summary(result, unit)),
        "probing": ("Probing data", _probing(result, unit)),
        "model": ("Model fit", _model(result, unit)),
        "controller": ("Kept controller and why", _controller(result)),
        "loop": ("Loop view", _loop(result, controllers)),
        "tracking": ("Tracking", _tracking(result, tracking, names, unit, where) if tracking else
                     "<p class='note'>No tracking trials: pass rig= (or trials=) to anodec.report to run the kept "
                     "controller and the PI on step, double-step and spline references.</p>"),
    }
    body = "".join(f'<section id="{key}"><h2>{_e(h)}</h2>{content}</section>' for key, (h, content) in parts.items())
    doc = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
           f"<style>{_CSS}</style></head><body><h1>{_e(title)}</h1><p class='note'>anodec {_e(__version__)}</p>"
           f"{body}</body></html>\n")
    return atomic_write(path, doc.encode("utf-8"), overwrite=overwrite)

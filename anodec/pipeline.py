"""The user-facing pipeline: probe a rig, design a controller, evaluate it.

Works with any object satisfying :class:`anodec.Rig` (see :mod:`anodec.protocols`).
This module was ``anodec/design.py``; :func:`design` is re-exported as ``anodec.design``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from . import _repr
from .data import Recording, rounded
from .errors import DesignInterrupted, RigError
from .metrics import rmse_deg
from .models import NeuralODEModel
from .protocols import Controller, ControllerRuntime, Rig, check_rig
from .training import FitResult

__all__ = ["ProbingData", "Trial", "DesignResult", "RigError", "DesignInterrupted", "probe", "run_trial", "evaluate"]


@dataclass
class Trial:
    """One trial on a rig.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times (s).
    u : numpy.ndarray
        Commands applied on ``[t_k, t_{k+1})`` (bar).
    phi : numpy.ndarray
        Angles measured at ``t_k`` (rad).
    reference : numpy.ndarray or None
        Reference angles (closed-loop trials only).
    """

    t: np.ndarray
    u: np.ndarray
    phi: np.ndarray
    reference: np.ndarray | None = None

    @property
    def rmse_deg(self) -> float:
        """Tracking RMSE over the whole trial, in degrees."""
        if self.reference is None:
            raise ValueError("this trial has no reference (an open-loop probing trial)")
        return rmse_deg(self.phi, self.reference)

    def plot(self, rig: Rig | None = None, **kwargs):
        """Reference, ``phi`` and ``u`` over time, with ``rig``'s limits (:func:`anodec.plots.plot_trial`; needs matplotlib)."""
        from .plots import plot_trial

        if rig is not None:
            kwargs.setdefault("u_range", (float(rig.u_min), float(rig.u_max)))
            kwargs.setdefault("phi_range", (float(rig.phi_min), float(rig.phi_max)))
        return plot_trial(self, **kwargs)

    def to_recording(self, rig: Rig, *, source: str, start_time: str | None = None, **meta) -> Recording:
        """This trial as a :class:`~anodec.data.Recording` (columns ``t, u, phi`` and ``reference`` if any).

        The ranges and the sample rate come from ``rig``; its ``setup``, ``seed`` and
        ``param_hash`` attributes (if it has them, e.g. the twin) become metadata.
        ``meta`` is further metadata (``controller=...``); ``setup``, ``seed`` or ``param_hash`` in it
        replace the rig's.
        """
        columns = {"t": self.t, "u": self.u, "phi": self.phi}
        if self.reference is not None:
            columns["reference"] = self.reference
        meta = {"setup": getattr(rig, "setup", None), "seed": getattr(rig, "seed", None),
                "param_hash": getattr(rig, "param_hash", None), **meta}
        return Recording.new(
            columns, source=source, sample_rate_hz=1.0 / float(rig.dt),
            u_min=float(rig.u_min), u_max=float(rig.u_max), phi_min=float(rig.phi_min), phi_max=float(rig.phi_max),
            start_time=start_time, **meta,
        )

    @classmethod
    def from_recording(cls, recording: Recording) -> "Trial":
        """The trial stored in ``recording`` (a ``kind="trial"`` recording)."""
        cols = recording.columns
        return cls(t=cols["t"], u=cols["u"], phi=cols["phi"], reference=cols.get("reference"))

    def _summary(self) -> list[tuple[str, str]]:
        n = len(self.t)
        dt = float(self.t[1] - self.t[0]) if n > 1 else math.nan
        rows = [("kind", "closed loop" if self.reference is not None else "open loop (probing)"),
                ("samples", f"{n} ({_repr.num(n * dt)} s at dt = {_repr.num(dt)} s)")]
        if self.reference is not None:
            rows.append(("RMSE", f"{_repr.num(self.rmse_deg, 3)} deg"))
        return rows + [("u", f"{_repr.span(self.u)} bar"), ("phi", f"{_repr.span(self.phi)} rad")]

    def __repr__(self) -> str:
        return "Trial(" + ", ".join(v if k == "kind" else f"{k} {v}" for k, v in self._summary()) + ")"

    def _repr_html_(self) -> str:
        def draw(fig) -> None:
            top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": (2, 1)})
            if self.reference is not None:
                top.plot(self.t, np.degrees(self.reference), "k--", lw=0.8, label="reference")
            top.plot(self.t, np.degrees(self.phi), lw=1.0, label="phi")
            top.set_ylabel("deg")
            bottom.plot(self.t, self.u, lw=0.8, color="tab:orange")
            bottom.set_ylabel("u (bar)")
            bottom.set_xlabel("t (s)")

        return _repr.html_summary("Trial", self._summary(), _repr.thumbnail(draw, alt="angle and command over time"))


@dataclass
class ProbingData:
    """The dataset ``D`` of the paper: input-output trials, the last ones for validation.

    Attributes
    ----------
    u, phi : numpy.ndarray
        ``(n_trials, N)`` inputs (bar) and measured angles (rad).
    dt : float
        Sample period (s).
    u_min, u_max, phi_min, phi_max : float
        The rig's feasible ranges.
    n_val : int
        Number of validation trials at the end (1 in the paper).
    """

    u: np.ndarray
    phi: np.ndarray
    dt: float
    u_min: float
    u_max: float
    phi_min: float
    phi_max: float
    n_val: int = 1

    def __post_init__(self) -> None:
        self.u = np.asarray(self.u, float)
        self.phi = np.asarray(self.phi, float)
        if self.u.ndim != 2 or self.u.shape != self.phi.shape:
            raise ValueError(f"u and phi must both have shape (n_trials, N); got u {self.u.shape}, phi {self.phi.shape}")
        if not 1 <= self.n_val < self.u.shape[0]:
            raise ValueError(f"n_val must be in [1, n_trials-1] = [1, {self.u.shape[0] - 1}], got {self.n_val}")
        for name in ("u", "phi"):
            arr = getattr(self, name)
            if not np.isfinite(arr).all():
                trial, sample = np.argwhere(~np.isfinite(arr))[0]
                raise ValueError(f"{name} contains NaN or inf (trial {trial}, sample {sample})")
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min must be < u_max, got u_min={self.u_min}, u_max={self.u_max}")

    @property
    def duration(self) -> float:
        """Trial length in seconds."""
        return self.u.shape[1] * self.dt

    @property
    def train(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u, phi)`` of the training trials."""
        return self.u[: -self.n_val], self.phi[: -self.n_val]

    @property
    def val(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u, phi)`` of the validation trials."""
        return self.u[-self.n_val :], self.phi[-self.n_val :]

    @classmethod
    def from_trials(cls, trials: "list[Trial]", rig: Rig, *, n_val: int = 1) -> "ProbingData":
        """Stack open-loop trials of ``rig`` (the last ``n_val`` validate); ranges and ``dt`` from ``rig``."""
        return cls(
            u=np.stack([tr.u for tr in trials]), phi=np.stack([tr.phi for tr in trials]), dt=float(rig.dt),
            u_min=float(rig.u_min), u_max=float(rig.u_max), phi_min=float(rig.phi_min), phi_max=float(rig.phi_max), n_val=n_val,
        )

    @classmethod
    def from_recordings(cls, recordings: "list[Recording]", rig: Rig, *, n_val: int = 1) -> "ProbingData":
        """Probing data from trial recordings, rounded to the CSV's digits (so freshly recorded trials equal saved files)."""
        trials = [Trial(t=r.columns["t"], u=rounded(r.u, "u"), phi=rounded(r.phi, "phi")) for r in recordings]
        return cls.from_trials(trials, rig, n_val=n_val)

    def __repr__(self) -> str:
        n, N = self.u.shape
        return (f"ProbingData({n} trials x {N} samples ({n - self.n_val} train, {self.n_val} validation), dt={_repr.num(self.dt)} s, "
                f"{_repr.num(self.duration)} s each, u {_repr.span(self.u)} of [{_repr.num(self.u_min)}, {_repr.num(self.u_max)}] bar, "
                f"phi {_repr.span(self.phi)} rad)")

    def fingerprint(self) -> str:
        """SHA-256 of the data and sampling, for cache keys and sidecars."""
        import hashlib

        h = hashlib.sha256()
        for arr in (self.u, self.phi):
            h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
        h.update(repr((self.dt, self.u_min, self.u_max, self.phi_min, self.phi_max, self.n_val)).encode())
        return h.hexdigest()


@dataclass
class DesignResult:
    """What :func:`design` returns.

    Attributes
    ----------
    model : NeuralODEModel
    controller : NeuralODEController or PID
        A :class:`~anodec.controllers.PID` only from ``recipe="robust"``, when its tuned PI start
        beat every trained controller on the rig.
    dataset : ProbingData
    model_fit, controller_fit : FitResult
    config : dict
        The arguments of the run (``recipe="robust"``: also its rig time and rounds).
    ensemble : list of NeuralODEModel
        All models of an ensemble (``recipe="robust"``); empty for the paper's recipe.
    """

    model: NeuralODEModel
    controller: Any
    dataset: ProbingData
    model_fit: FitResult
    controller_fit: FitResult
    config: dict = field(default_factory=dict)
    ensemble: list = field(default_factory=list)

    def _summary(self) -> list[tuple[str, str]]:
        d, c = self.dataset, self.config

        def fit(f: FitResult, requested: str, loss: str) -> str:
            of = f" of {c[requested]}" if requested in c else ""
            return f"{f.stopped}, {f.steps_done}{of} steps, best at {f.best_step}, {loss}"

        model_rmse = math.degrees(math.sqrt(self.model_fit.best_val_loss)) if self.model_fit.best_val_loss >= 0 else math.nan
        kept = " (the tuned PI start, kept: no trained controller beat it)" if type(self.controller).__name__ == "PID" else ""
        rows = [("recipe", f"{c.get('recipe', 'paper')}, seed {c.get('seed', '?')}"),
                ("data", f"{d.u.shape[0]} trials x {d.u.shape[1]} samples, dt = {_repr.num(d.dt)} s ({d.n_val} validation)"),
                ("model", repr(self.model)),
                ("model fit", fit(self.model_fit, "model_steps", f"validation RMSE {_repr.num(model_rmse, 3)} deg")),
                ("controller", repr(self.controller) + kept),
                ("controller fit", fit(self.controller_fit, "controller_steps", f"validation loss {_repr.num(self.controller_fit.best_val_loss, 3)}"))]
        if self.ensemble:
            rows.append(("ensemble", f"{len(self.ensemble)} models"))
        if "rig_time_s" in c:
            rows.append(("rig time", f"{_repr.num(c['rig_time_s'])} s"))
        if "train_time_s" in c:
            rows.append(("train time", f"{_repr.num(c['train_time_s'], 3)} s"))
        return rows

    def __repr__(self) -> str:
        return "DesignResult(\n" + "".join(f"  {k}: {v}\n" for k, v in self._summary()) + ")"

    def _repr_html_(self) -> str:
        d = self.dataset

        def draw(fig) -> None:
            data, losses = fig.subplots(1, 2)
            t = np.arange(d.u.shape[1]) * d.dt
            for i, phi in enumerate(d.phi):
                data.plot(t, np.degrees(phi), lw=0.7, ls="--" if i >= d.u.shape[0] - d.n_val else "-")
            data.set_title("probing data (dashed: validation)")
            data.set_xlabel("t (s)")
            data.set_ylabel("phi (deg)")
            for f, label in ((self.model_fit, "model"), (self.controller_fit, "controller")):
                h = f.history
                if h.get("val_step"):
                    losses.semilogy(h["val_step"], h["val_loss"], lw=1.0, label=label)
            losses.set_title("validation loss")
            losses.set_xlabel("step")
            losses.legend(fontsize=6)

        return _repr.html_summary("DesignResult", self._summary(), _repr.thumbnail(draw, size=(5.6, 2.0), alt="probing data and losses"))


def _abort(rig, message: str, nonfinite: bool = False) -> RigError:
    """Stop a rig that can be stopped (``rig.safe_stop``, e.g. :class:`~anodec.rig.UdpRig`); return the error.

    A stop the rig reports as not acknowledged (``acknowledged is False``, the arm may still be moving) is in the
    error's message (the driver also warns, :class:`~anodec.rig.udp.StopNotAcknowledged`).
    """
    stop = getattr(rig, "safe_stop", None)
    if callable(stop):
        try:  # the reason by name: the core does not import the rig layer
            result = stop("NONFINITE" if nonfinite else "EXCEPTION", message)
        except Exception as exc:  # noqa: BLE001 - the RigError below is what the caller must see
            message += f" (and rig.safe_stop() failed: {exc!r})"
        else:
            if getattr(result, "acknowledged", None) is False:
                note = str(getattr(result, "detail", result))
                message = note if note.startswith(message) else f"{message}; rig.safe_stop(): {note}"
    return RigError(message)


def _number(value) -> float | None:
    """``float(value)`` for a real number (numpy / torch scalars included); None for bools, strings, others."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return None
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "iuf":
        return float(value.reshape(-1)[0])
    if isinstance(value, torch.Tensor) and value.numel() == 1 and value.dtype != torch.bool and not value.is_complex():
        return float(value.reshape(-1)[0])
    return None


def _measure(rig, value, k: int) -> float:
    phi = _number(value)
    if phi is None:
        raise _abort(rig, f"rig {type(rig).__name__} returned {value!r} ({type(value).__name__}) at sample {k}; "
                          "expected a float angle (rad)")
    if not math.isfinite(phi):
        raise _abort(rig, f"rig {type(rig).__name__} returned {phi!r} at sample {k}; expected a finite angle",
                     nonfinite=True)
    lo, hi = float(rig.phi_min), float(rig.phi_max)
    margin = hi - lo
    if not lo - margin <= phi <= hi + margin:
        raise _abort(rig, f"rig {type(rig).__name__} returned phi={phi!r} rad at sample {k}, far outside its range "
                          f"[phi_min, phi_max]=[{lo}, {hi}] (more than phi_max - phi_min = {margin} beyond): "
                          "wrong units (degrees?) or a broken sensor")
    return phi


def _command(rig, value, k: int) -> float:
    u = _number(value)
    if u is None or not math.isfinite(u):
        raise _abort(rig, f"controller output {value!r} at sample {k} is not a finite number (bar); it was not sent "
                          "to the plant", nonfinite=True)
    return u


def run_trial(
    rig: Rig,
    u: ArrayLike | None = None,
    *,
    controller: Controller | ControllerRuntime | None = None,
    reference: ArrayLike | None = None,
) -> Trial:
    """Run one trial from ``rig.reset()``: open loop (``u``) or closed loop.

    Parameters
    ----------
    rig : Rig
        The plant.
    u : array_like, optional
        Open-loop commands, one per sample (clipped to the rig's range).
    controller : object, optional
        A controller with ``runtime(dt)`` or a runtime with ``reset()`` and
        ``step(phi, reference) -> u``. A runtime that also has ``plan(reference)``
        (:class:`~anodec.protocols.PreviewRuntime`) is given the whole reference
        after ``reset()``, before the first sample.
    reference : array_like, optional
        Reference angles (rad), one per sample, within ``[phi_min, phi_max]``; required
        with ``controller``.

    Returns
    -------
    Trial

    Raises
    ------
    RigError
        The controller returned NaN, inf or something that is not a number (it is
        never sent: a rig with ``safe_stop()``, e.g. :class:`~anodec.rig.UdpRig`, is
        stopped first; a stop it did not acknowledge is named in the message), or the rig returned a non-number (``"0.5"``, ``True``), a
        non-finite angle, or one more than ``phi_max - phi_min`` outside its range.
    ValueError
        A reference outside the rig's range, or a malformed ``u``/``reference``.
    """
    check_rig(rig)
    if (u is None) == (controller is None):
        raise ValueError("give either u (open loop) or controller and reference (closed loop)")
    if controller is not None:
        if reference is None:
            raise ValueError("a closed-loop trial needs a reference")
        signal = np.asarray(reference, float)
        name = "reference"
    else:
        signal = np.asarray(u, float)
        name = "u"
    if signal.ndim != 1 or signal.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 samples at rig.dt, got shape {signal.shape}")
    if not np.isfinite(signal).all():
        raise ValueError(f"{name} contains NaN or inf (first at sample {int(np.argmax(~np.isfinite(signal)))})")
    if controller is not None:
        plo, phi_hi = float(rig.phi_min), float(rig.phi_max)
        outside = (signal < plo - 1e-9) | (signal > phi_hi + 1e-9)
        if outside.any():
            i = int(np.argmax(outside))
            raise ValueError(f"reference[{i}]={float(signal[i])!r} rad is outside the rig's range [phi_min, phi_max]="
                             f"[{plo}, {phi_hi}]")
    n = signal.size
    lo, hi = float(rig.u_min), float(rig.u_max)
    runtime: Any = None
    if controller is not None:
        runtime = controller.runtime(float(rig.dt)) if isinstance(controller, Controller) else controller
        if not (callable(getattr(runtime, "reset", None)) and callable(getattr(runtime, "step", None))):
            raise TypeError(f"controller {type(controller).__name__} needs runtime(dt), or reset() and step(phi, reference)")
        runtime.reset()
        if callable(getattr(runtime, "plan", None)):  # a preview runtime (PreviewRuntime): the whole reference, ahead
            runtime.plan(signal.copy())
    us, phis = np.empty(n), np.empty(n)
    phi = _measure(rig, rig.reset(), 0)
    for k in range(n):
        phis[k] = phi
        command = _command(rig, runtime.step(phi, signal[k]), k) if runtime is not None else float(signal[k])
        us[k] = min(max(command, lo), hi)
        if k < n - 1:
            phi = _measure(rig, rig.step(us[k]), k + 1)
    t = np.arange(n) * float(rig.dt)
    return Trial(t=t, u=us, phi=phis, reference=signal.copy() if controller is not None else None)


def probe(rig: Rig, inputs: ArrayLike) -> ProbingData:
    """Record one open-loop trial per row of ``inputs``, each from ``rig.reset()``.

    Parameters
    ----------
    rig : Rig
        The plant.
    inputs : array_like
        ``(n_trials, N)`` commands; the last row is the validation trial.

    Returns
    -------
    ProbingData
    """
    inputs = np.asarray(inputs, float)
    if inputs.ndim != 2:
        raise ValueError(f"inputs must have shape (n_trials, N), got {inputs.shape}")
    return ProbingData.from_trials([run_trial(rig, row) for row in inputs], rig)


def evaluate(rig: Rig, controller: Controller | ControllerRuntime, reference: ArrayLike) -> Trial:
    """Run one closed-loop trial on ``rig`` from its saturated start state.

    Parameters
    ----------
    rig : Rig
        The plant.
    controller : NeuralODEController, PID or runtime
        Anything with ``runtime(dt)``, or with ``reset()`` and ``step(phi, reference)``.
    reference : array_like
        Reference angles (rad) sampled at ``rig.dt``; the trial lasts as long.

    Returns
    -------
    Trial
        With ``u``, ``phi``, ``reference`` and ``rmse_deg``.

    Raises
    ------
    RigError
        As :func:`run_trial`: a non-finite or non-numeric controller output (never sent
        to the plant) or an implausible rig value. If the rig's stop was not acknowledged
        (:class:`~anodec.rig.UdpRig`: the embedded side did not answer), the message says
        so ("NOT acknowledged ... check the rig") and the driver warns
        (:class:`~anodec.rig.udp.StopNotAcknowledged`).
    """
    return run_trial(rig, controller=controller, reference=reference)


def __getattr__(name: str):
    # ``anodec.pipeline.design`` moved to :func:`anodec.recipes.design` (the recipes import this module, so it
    # is looked up by name, not imported here: the package has no import cycles).
    if name == "design":
        import importlib

        return importlib.import_module("anodec.recipes").design
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

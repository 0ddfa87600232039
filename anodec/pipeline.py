"""The user-facing pipeline: probe a rig, design a controller, evaluate it.

Works with any object satisfying :class:`anodec.Rig` (see :mod:`anodec.protocols`).
This module was ``anodec/design.py``; :func:`design` is re-exported as ``anodec.design``.
"""

from __future__ import annotations

import math
import numbers
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from ._hold import HOLDS, check_hold
from .data import Recording, rounded
from .metrics import rmse_deg
from .models import NeuralODEModel
from .protocols import Controller, ControllerRuntime, Rig, check_rig
from .signals import probing_inputs
from .training import FitResult, fit_controller, fit_model

__all__ = ["ProbingData", "Trial", "DesignResult", "RigError", "DesignInterrupted", "probe", "run_trial", "design",
           "evaluate"]


class RigError(RuntimeError):
    """A rig returned something that is not a finite angle in a plausible range, or a controller asked for a
    non-finite or non-numeric command (which is never sent; a rig with ``safe_stop()`` is stopped first)."""


class DesignInterrupted(KeyboardInterrupt):
    """:func:`design` was interrupted (Ctrl-C or SIGTERM); what was done so far is attached.

    A subclass of :class:`KeyboardInterrupt`, so it ends a script like Ctrl-C does.

    Attributes
    ----------
    stage : {"probing", "model", "controller"}
        Where it was interrupted.
    signal_name : str
        ``"SIGINT"`` or ``"SIGTERM"``.
    trials : list of Trial
        Every probing trial completed before the interruption.
    recordings : list of pathlib.Path
        Their recordings, if ``record_to`` was given (written as each trial ended).
    dataset : ProbingData or None
        The probing data, once probing is complete.
    model, model_fit : NeuralODEModel, FitResult or None
        The model (best snapshot so far) and its fit, if model learning started.
    controller, controller_fit : NeuralODEController, FitResult or None
        Same for the controller.
    """

    def __init__(self, stage: str, signal_name: str, *, trials=(), recordings=(), dataset=None, model=None,
                 model_fit=None, controller=None, controller_fit=None) -> None:
        self.stage, self.signal_name = stage, signal_name
        self.trials, self.recordings = list(trials), list(recordings)
        self.dataset, self.model, self.model_fit = dataset, model, model_fit
        self.controller, self.controller_fit = controller, controller_fit
        kept = f"{len(self.trials)} probing trial(s) kept" + (f", recorded as {len(self.recordings)} file(s)"
                                                              if self.recordings else "")
        super().__init__(f"design() interrupted by {signal_name} during {stage}; {kept}"
                         + ("; no controller was trained on the interrupted model" if stage == "model" else ""))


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
        ``meta`` is further metadata (``controller=...``).
        """
        columns = {"t": self.t, "u": self.u, "phi": self.phi}
        if self.reference is not None:
            columns["reference"] = self.reference
        return Recording.new(
            columns, setup=getattr(rig, "setup", None), source=source, seed=getattr(rig, "seed", None),
            param_hash=getattr(rig, "param_hash", None), sample_rate_hz=1.0 / float(rig.dt),
            u_min=float(rig.u_min), u_max=float(rig.u_max), phi_min=float(rig.phi_min), phi_max=float(rig.phi_max),
            start_time=start_time, **meta,
        )

    @classmethod
    def from_recording(cls, recording: Recording) -> "Trial":
        """The trial stored in ``recording`` (a ``kind="trial"`` recording)."""
        cols = recording.columns
        return cls(t=cols["t"], u=cols["u"], phi=cols["phi"], reference=cols.get("reference"))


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


def _abort(rig, message: str, nonfinite: bool = False) -> RigError:
    """Stop a rig that can be stopped (``rig.safe_stop``, e.g. :class:`~anodec.rig.UdpRig`); return the error."""
    stop = getattr(rig, "safe_stop", None)
    if callable(stop):
        try:  # the reason by name: the core does not import the rig layer
            stop("NONFINITE" if nonfinite else "EXCEPTION", message)
        except Exception as exc:  # noqa: BLE001 - the RigError below is what the caller must see
            message += f" (and rig.safe_stop() failed: {exc!r})"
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
        ``step(phi, reference) -> u``.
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
        stopped first), or the rig returned a non-number (``"0.5"``, ``True``), a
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


def design(
    rig: Rig,
    *,
    seed: int = 0,
    model_steps: int = 50_000,
    controller_steps: int = 12_000,
    trial_duration: float = 5.0,
    n_trials: int = 6,
    model_lr: float = 1e-3,
    controller_lr: float = 1e-3,
    dataset: ProbingData | None = None,
    backend: str = "fast",
    dtype: torch.dtype = torch.float32,
    progress: bool = True,
    record_to: str | os.PathLike | None = None,
    on_interrupt: str = "raise",
    recipe: Any = "paper",
    hold: str | tuple[str, str] = "linear",
) -> DesignResult:
    """Design a feedback controller for ``rig`` from input-output data alone (ANODEC).

    1. probe the rig with ``n_trials`` trials of ``trial_duration`` s
       (Algorithm 1 inputs, the last one for validation), unless ``dataset`` is given;
    2. learn the neural-ODE model with early stopping on the validation trial;
    3. learn the neural-ODE controller in closed loop with the frozen model on
       random constant references in ``[phi_min, phi_max]``.

    Parameters
    ----------
    rig : Rig
        The plant.
    seed : int
        Seed of the probing inputs, both initialisations and the reference draws.
    model_steps, controller_steps : int
        Adam steps (paper: 50,000 and 12,000).
    trial_duration : float
        Length of each probing trial and the controller-training horizon (s).
    n_trials : int
        Probing trials (paper: 6).
    model_lr, controller_lr : float
        Adam learning rates (paper: 1e-3 both).
    dataset : ProbingData, optional
        Use recorded data instead of probing.
    backend : str
        Integrator backend for training (see :mod:`anodec.integration`).
    dtype : torch.dtype
        Training precision.
    progress : bool
        Show progress bars.
    record_to : str or Path, optional
        Folder (created; must not hold ``probe_NN`` recordings already) where each
        probing trial is saved as an :mod:`anodec.data` recording as soon as it ends.
    on_interrupt : {"raise", "continue"}
        What an interrupted training (Ctrl-C or SIGTERM during model or controller
        learning) does: ``"raise"`` (default) raises :class:`DesignInterrupted`;
        ``"continue"`` keeps the best snapshot so far, goes on (a controller is then
        trained on a model whose ``model_fit.stopped == "interrupted"``) and returns.
    recipe : {"paper", "robust"} or RobustRecipe
        ``"paper"``: the paper's Algorithm, as above. ``"robust"`` (or a
        :class:`~anodec.robust.RobustRecipe` with other options): the recipe of
        :mod:`anodec.robust` (integral action, an ensemble, references like the
        ones tracked, data in the loop, closed-loop identification when needed);
        it uses ``seed``, ``trial_duration`` and ``progress`` and takes its step
        counts from the recipe (``model_steps``, ``controller_steps``, ``n_trials``,
        the learning rates, ``dataset``, ``record_to`` and ``on_interrupt`` apply to
        ``"paper"`` only).
    hold : {"linear", "zoh"} or (model_hold, controller_hold)
        ``"linear"`` (the paper's recipe): the model sees the recorded input linearly
        interpolated and the controller is trained on the continuous closed loop.
        ``"zoh"``: the model sees the input held over each sample (as the rig applied
        it) and the controller is trained on the sampled loop exactly as deployed.
        A pair sets the two separately (``hold=`` of :func:`~anodec.fit_model` and
        :func:`~anodec.fit_controller`).

    Returns
    -------
    DesignResult

    Raises
    ------
    DesignInterrupted
        On Ctrl-C or SIGTERM (SIGTERM is handled while ``design`` runs in the main
        thread): probing trials done so far (and their recordings), the dataset, the
        partial model are attached. Interrupted during probing, the rig's own
        safety applies first (:class:`~anodec.rig.UdpRig` stops the plant). No
        controller is trained on an interrupted model unless ``on_interrupt="continue"``.
    RigError
        A rig value or controller output that must not be used (see :func:`run_trial`).
    """
    check_rig(rig)
    if not isinstance(recipe, str) or recipe != "paper":
        from .robust import ROBUST, RobustRecipe

        if isinstance(recipe, str) and recipe == "robust":
            recipe = ROBUST
        if not isinstance(recipe, RobustRecipe):
            raise ValueError(f"recipe must be 'paper', 'robust' or a RobustRecipe, got {recipe!r}")
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral) or not 0 <= seed < 2**32:
            raise ValueError(f"seed must be an integer >= 0 and < 2**32, got {seed!r}")
        if hold != "linear":
            raise ValueError(f"hold={hold!r} applies to recipe='paper' only; the robust recipe's hold is "
                             f"RobustRecipe.hold (this recipe's: {recipe.hold!r})")
        from . import kernels

        with kernels._prefetch_for(recipe.batch_size):  # the closed-loop layout its controller training uses
            return _design_robust(rig, seed=int(seed), recipe=recipe, trial_duration=float(trial_duration),
                                  progress=progress)
    for name, value, low in (("seed", seed, 0), ("model_steps", model_steps, 1), ("controller_steps", controller_steps, 1),
                             ("n_trials", n_trials, 2)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < low or \
                (name == "seed" and value >= 2**32):
            raise ValueError(f"{name} must be an integer >= {low}" + (" and < 2**32" if name == "seed" else "")
                             + f", got {value!r}")
    for name, value in (("trial_duration", trial_duration), ("model_lr", model_lr), ("controller_lr", controller_lr)):
        if _number(value) is None or not math.isfinite(float(value)) or not float(value) > 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if dataset is None and not trial_duration >= 2 * float(rig.dt):
        raise ValueError(f"trial_duration={trial_duration} s is shorter than two samples (rig.dt={rig.dt} s)")
    if on_interrupt not in ("raise", "continue"):
        raise ValueError(f"on_interrupt must be 'raise' or 'continue', got {on_interrupt!r}")
    holds = _holds(hold)
    seed = int(seed)
    folder = None
    if record_to is not None and dataset is None:
        from pathlib import Path

        folder = Path(record_to)
        folder.mkdir(parents=True, exist_ok=True)
        taken = sorted(p.name for p in folder.glob("probe_*") if p.suffix in (".csv", ".json"))
        if taken:
            raise FileExistsError(f"{folder}: already holds probing recordings {taken[:3]}...; give an empty folder "
                                  "(nothing is overwritten)")
    got = {"signal": "SIGINT"}
    previous = None
    if threading.current_thread() is threading.main_thread():
        def _on_sigterm(signum, frame):  # noqa: ARG001
            got["signal"] = "SIGTERM"
            raise KeyboardInterrupt("SIGTERM")

        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _design(rig, seed, model_steps, controller_steps, trial_duration, n_trials, model_lr, controller_lr,
                       dataset, backend, dtype, progress, folder, on_interrupt, got, holds)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _holds(hold) -> tuple[str, str]:
    """``(model_hold, controller_hold)`` from :func:`design`'s ``hold``, checked."""
    pair = (hold, hold) if isinstance(hold, str) else hold
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
        raise ValueError(f"hold must be one of {HOLDS} or a pair (model_hold, controller_hold) of them, got {hold!r}")
    for h in pair:
        check_hold(h, "hold")
    return str(pair[0]), str(pair[1])


def _probing_recording(rig, trial: Trial, index: int, n_trials: int, seed: int):
    from .data import Recording

    span = float(rig.phi_max) - float(rig.phi_min)
    return Recording.new({"t": trial.t, "u": trial.u, "phi": trial.phi}, setup=getattr(rig, "setup", None) or 0,
                         source="rig" if type(rig).__name__ == "UdpRig" else type(rig).__name__, seed=seed,
                         sample_rate_hz=1.0 / float(rig.dt), u_min=float(rig.u_min), u_max=float(rig.u_max),
                         phi_min=float(rig.phi_min), phi_max=float(rig.phi_max), phi_margin=span,
                         role="validation" if index == n_trials - 1 else "training", probe_index=index,
                         written_by="anodec.pipeline.design")


def _design(rig, seed, model_steps, controller_steps, trial_duration, n_trials, model_lr, controller_lr, dataset,
            backend, dtype, progress, folder, on_interrupt, got, holds=("linear", "linear")) -> DesignResult:
    trials: list[Trial] = []
    recordings: list = []
    if dataset is None:
        inputs = probing_inputs(n_trials, trial_duration, float(rig.dt), float(rig.u_min), float(rig.u_max), seed=seed)
        try:
            for i, row in enumerate(inputs):
                trial = run_trial(rig, row)
                trials.append(trial)
                if folder is not None:
                    from .data import save_recording

                    recordings.append(save_recording(folder / f"probe_{i:02d}",
                                                     _probing_recording(rig, trial, i, n_trials, seed)))
        except KeyboardInterrupt as exc:
            raise DesignInterrupted("probing", got["signal"], trials=trials, recordings=recordings) from exc
        dataset = ProbingData(
            u=np.stack([tr.u for tr in trials]), phi=np.stack([tr.phi for tr in trials]), dt=float(rig.dt),
            u_min=float(rig.u_min), u_max=float(rig.u_max), phi_min=float(rig.phi_min), phi_max=float(rig.phi_max),
        )
    u_tr, y_tr = dataset.train
    u_va, y_va = dataset.val
    start = time.perf_counter()
    kept = dict(trials=trials, recordings=recordings, dataset=dataset)
    try:
        model, model_fit = fit_model(
            u_tr, y_tr, u_va, y_va, dt=dataset.dt, steps=model_steps, lr=model_lr, seed=seed, backend=backend, dtype=dtype, progress=progress,
            hold=holds[0],
        )
    except KeyboardInterrupt as exc:  # e.g. during the first validation, before the loop catches it
        raise DesignInterrupted("model", got["signal"], **kept) from exc
    if model_fit.stopped == "interrupted" and on_interrupt == "raise":
        raise DesignInterrupted("model", got["signal"], model=model, model_fit=model_fit, **kept)
    try:
        controller, controller_fit = fit_controller(
            model,
            phi_min=dataset.phi_min,
            phi_max=dataset.phi_max,
            u_min=dataset.u_min,
            u_max=dataset.u_max,
            duration=dataset.duration,
            dt=dataset.dt,
            steps=controller_steps,
            lr=controller_lr,
            seed=seed,
            backend=backend,
            progress=progress,
            hold=holds[1],
        )
    except KeyboardInterrupt as exc:
        raise DesignInterrupted("controller", got["signal"], model=model, model_fit=model_fit, **kept) from exc
    if controller_fit.stopped == "interrupted" and on_interrupt == "raise":
        raise DesignInterrupted("controller", got["signal"], model=model, model_fit=model_fit, controller=controller,
                                controller_fit=controller_fit, **kept)
    config = {
        "seed": seed,
        "model_steps": model_steps,
        "controller_steps": controller_steps,
        "model_lr": model_lr,
        "controller_lr": controller_lr,
        "trial_duration": dataset.duration,
        "n_trials": int(dataset.u.shape[0]),
        "backend": backend,
        "dtype": str(dtype).removeprefix("torch."),
        "hold": holds[0] if holds[0] == holds[1] else list(holds),
        "train_time_s": time.perf_counter() - start,
    }
    return DesignResult(model, controller, dataset, model_fit, controller_fit, config)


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
        to the plant) or an implausible rig value.
    """
    return run_trial(rig, controller=controller, reference=reference)


def _rig_trials(rig, controller, refs: np.ndarray, data, log: list, label: str, rig_time: list):
    rmses = []
    for ref in refs:
        trial = run_trial(rig, controller=controller, reference=ref)
        rig_time[0] += ref.size * float(rig.dt)
        rmses.append(trial.rmse_deg)
        if data is not None:
            data.add(trial.u, trial.phi)
    rmse = float(np.mean(rmses))
    log.append({"candidate": label, "rig_rmse_deg": rmse, "rig_rmse_per_reference_deg": [float(r) for r in rmses]})
    return rmse, rmses


def _keep_best(scored: list, keep_margin: float, keep_rule: str = "mean") -> tuple:
    """The candidate the rig keeps: ``scored`` holds ``(mean_rmse, per_reference_rmses, label, controller, fit)``.

    The start stays unless a trained candidate beats it by more than ``keep_margin``: on the mean over the loop
    references (``keep_rule="mean"``), or on each of them (``"every"``; then the lowest mean among those wins).
    Returns ``(mean_rmse, label, controller, fit)`` of the kept one.
    """
    factor = {"start": 1.0 - keep_margin}
    start_refs = next((s[1] for s in scored if s[2] == "start"), None)
    if keep_rule == "every" and start_refs is not None:
        scored = [s for s in scored if s[2] == "start" or all(
            r < (1.0 - keep_margin) * r0 for r, r0 in zip(s[1], start_refs, strict=True))]
    best = min(scored, key=lambda s: s[0] * factor.get(s[2], 1.0))
    return best[0], best[2], best[3], best[4]


def _check_tuner_pick(rig, pid, count: int, refs: np.ndarray, data, log: list, rig_time: list):
    """Run the tuner's best ``count`` distinct PI gains on ``refs``; the lowest mean RMSE wins.

    Returns the winner (a :class:`~anodec.controllers.PID` like the tuner's) and its ``(mean, per-reference)``
    RMSEs. The tuner's own pick runs first; its runners-up are taken by the tuner's score, aborted trials excluded.
    """
    from .controllers import PID

    tried = sorted((h for h in pid.tuning.history if not h["aborted"] and math.isfinite(h["cost"])),
                   key=lambda h: h["cost"])
    gains = [(float(pid.kp), float(pid.ki))]
    for h in tried:
        g = (float(h["kp"]), float(h["ki"]))
        if len(gains) >= count:
            break
        if all(not (math.isclose(g[0], k[0]) and math.isclose(g[1], k[1])) for k in gains):
            gains.append(g)
    best = None
    for i, (kp, ki) in enumerate(gains):
        c = pid if i == 0 else PID(kp=kp, ki=ki, kd=0.0, u_min=pid.u_min, u_max=pid.u_max)
        label = "tuned PI" if i == 0 else f"tuned PI, runner-up {i}"
        rmse, rmses = _rig_trials(rig, c, refs, data, log, label, rig_time)
        log[-1].update(kp=kp, ki=ki)
        if best is None or rmse < best[0]:
            best = (rmse, rmses, c)
    assert best is not None
    if best[2] is not pid:
        best[2].tuning = pid.tuning
    return best[2], (best[0], best[1])


def _design_robust(
    rig: Rig,
    *,
    seed: int = 0,
    recipe,
    trial_duration: float = 5.0,
    progress: bool = True,
):
    """Design a controller for ``rig`` with the robust recipe (see the module docstring).

    Parameters
    ----------
    rig : Rig
        The plant: any object satisfying :class:`anodec.Rig`, nothing more.
    seed : int
        Seed of every draw (probing inputs, initialisations, references, batches).
    recipe : RobustRecipe
        The options (defaults: :data:`ROBUST`).
    trial_duration : float
        Length of every rig trial (s).
    progress : bool
        Show progress bars.

    Returns
    -------
    DesignResult
        ``model`` is the ensemble's first model, ``ensemble`` all of them;
        ``config`` holds the recipe, ``rig_time_s``, ``identification``
        (``"open-loop"`` or ``"closed-loop"``), the PI start gains (``pi_start``; ``pi_tuned``:
        whether :func:`~anodec.tune_pid` found them on the rig) and the rounds
        (``history``: each candidate's rig RMSE on the loop references).
    """
    from dataclasses import asdict, replace

    from .controllers import NeuralODEController, pi_controller
    from .robust import (
        _CLID_TAG,
        _LOOP_TAG,
        RobustRecipe,
        _Data,
        _Dithered,
        _fit_ensemble,
        _model_cost,
        _model_pi_gains,
        _Recorder,
        needs_closed_loop,
        perturbed_models,
        reachable_band,
        reference_pool,
    )
    from .signals import draw_spline, time_grid
    from .training import _snapshot_controllers, fit_controller_ensemble

    check_rig(rig)
    if not isinstance(recipe, RobustRecipe):
        raise TypeError(f"recipe must be a RobustRecipe, got {type(recipe).__name__}")
    start = time.perf_counter()
    dt = float(rig.dt)
    u_min, u_max = float(rig.u_min), float(rig.u_max)
    p_min, p_max = float(rig.phi_min), float(rig.phi_max)
    n = time_grid(trial_duration, dt).size
    rig_time = [0.0]
    data = _Data()
    history: list = []
    identification = "open-loop"
    pi_gains = None

    pid = None

    tuner_trials: list = []

    def tuned():
        from .tuning import tune_pid

        target = _Recorder(rig) if recipe.tuner_data else rig
        p = tune_pid(target, seed=seed, budget_s=max(recipe.tune_trials * trial_duration, 6.0))
        assert p.tuning is not None
        rig_time[0] += p.tuning.rig_time_s
        if isinstance(target, _Recorder):
            tuner_trials.extend(target.model_trials())
        return p

    if recipe.integral and recipe.pi_start == "rig":
        pid = tuned()
        pi_gains = (float(pid.kp), float(pid.ki))
    def closed_loop_trials(count: int) -> None:
        # the tuned PI holds the plant on four random levels while a spline dithers its output
        nonlocal pid, pi_gains
        if pid is None:
            pid = tuned()
            pi_gains = (float(pid.kp), float(pid.ki))
        rng = np.random.default_rng(np.random.SeedSequence([seed, _CLID_TAG]))
        mid, half = 0.5 * (p_min + p_max), 0.3 * (p_max - p_min)
        for _ in range(count):
            levels = rng.uniform(mid - half, mid + half, size=4)
            ref = np.repeat(levels, int(math.ceil(n / 4)))[:n]
            dither = draw_spline(trial_duration, rng, dt=dt, u_min=-0.25 * (u_max - u_min) / 2,
                                 u_max=0.25 * (u_max - u_min) / 2)
            tr = run_trial(rig, controller=_Dithered(pid.runtime(dt), dither), reference=ref)
            rig_time[0] += n * dt
            data.add(tr.u, tr.phi)

    # 1. probing: open loop (Algorithm 1) unless the first trial shows the plant must be stabilised;
    # the last ``closed_loop_probing`` trials run in closed loop with the tuned PI
    inputs = probing_inputs(recipe.n_trials, trial_duration, dt, u_min, u_max, seed=seed)
    first = run_trial(rig, inputs[0])
    rig_time[0] += n * dt
    if not needs_closed_loop(first.phi, p_min, p_max):
        data.add(first.u, first.phi)
        for row in inputs[1:recipe.n_trials - recipe.closed_loop_probing]:
            tr = run_trial(rig, row)
            rig_time[0] += n * dt
            data.add(tr.u, tr.phi)
        if recipe.closed_loop_probing:
            identification = "open-loop + closed-loop"
            closed_loop_trials(recipe.closed_loop_probing)
    else:
        identification = "closed-loop"
        closed_loop_trials(max(recipe.ensemble + 1, recipe.n_trials - 1))
    data.n_probe = len(data.u)
    if recipe.ensemble > data.n_probe - 1:
        raise ValueError(f"recipe.ensemble={recipe.ensemble} needs {recipe.ensemble + 1} probing trials, "
                         f"got {data.n_probe}")
    dataset = ProbingData(u=np.stack(data.u), phi=np.stack(data.phi), dt=dt, u_min=u_min, u_max=u_max,
                          phi_min=p_min, phi_max=p_max)
    for u_t, phi_t in tuner_trials:  # after the probing trials: they never validate (and are not probing data)
        data.add_short(u_t, phi_t, n)

    # 2. models
    models, model_fits = _fit_ensemble(data, recipe, dt, seed, recipe.model_steps, None, progress)

    # 3. training references and the controller's start
    lo, hi = reachable_band(dataset.phi, p_min, p_max) if recipe.references == "mixed" else (p_min, p_max)
    pool = reference_pool(lo, hi, n, recipe.pool_size, dt=dt, seed=seed, kind=recipe.references)
    val = reference_pool(lo, hi, n, 24, dt=dt, seed=seed + 1, kind=recipe.references)
    dtype = models[0].A1.dtype
    refs_t, val_t = torch.as_tensor(pool, dtype=dtype), torch.as_tensor(val, dtype=dtype)
    # the tuner's runners-up checked on the loop references: the best there is the start (and its trials score it)
    loop_refs = reference_pool(lo, hi, n, recipe.loop_references + 2, dt=dt, seed=seed ^ _LOOP_TAG)[2:]
    start_scored = None
    if recipe._checks_tuner_pick and pid is not None:
        pid, start_scored = _check_tuner_pick(rig, pid, recipe.start_candidates, loop_refs, data, history, rig_time)
        pi_gains = (float(pid.kp), float(pid.ki))
    if recipe.integral:
        if pi_gains is None:
            kp, ki, _ = _model_pi_gains(models, u_min, u_max, lo, hi, val_t, dt, anti_windup=recipe.anti_windup,
                                        feedthrough=recipe.feedthrough, hold=recipe.hold,
                                        anti_windup_zone=recipe.anti_windup_zone)
            pi_gains = (kp, ki)
        start_c = pi_controller(pi_gains[0], pi_gains[1], u_min, u_max, seed=seed, dtype=dtype,
                                anti_windup=recipe.anti_windup, feedthrough=recipe.feedthrough,
                                anti_windup_zone=recipe.anti_windup_zone)
    else:
        start_c = NeuralODEController(5, u_min, u_max, seed=seed, dtype=dtype)

    def train(init, models, steps, round_seed, snapshot_steps=()):
        models = perturbed_models(models, recipe.gain_perturbation, recipe.lag_perturbation)
        return fit_controller_ensemble(models, init, refs_t, val_t, dt=dt, steps=max(1, steps), batch_size=recipe.batch_size, lam=recipe.lam,
                                       lr=recipe.controller_lr, worst_case=recipe.worst_case, seed=round_seed,
                                       progress=progress, snapshot_steps=snapshot_steps, hold=recipe.hold)

    controller, controller_fit = train(start_c, models, recipe.controller_steps, seed, recipe.snapshot_steps)
    snapshots = [(f"round 0 @{k}", c, replace(controller_fit, best_step=controller_fit.snapshots[k][0]))
                 for k, c in _snapshot_controllers(controller, controller_fit)]

    # 4. data in the loop: the plant chooses
    stopped = "no rounds"
    if recipe.loop_rounds > 0:
        first = pid if pid is not None else start_c  # the tuned PI itself (with its anti-windup) when there is one
        candidates = ([("start", first, None)] if recipe.integral and start_scored is None else []) + snapshots + \
            [("round 0", controller, controller_fit)]
        scored: list[tuple[Any, ...]] = [] if start_scored is None else [(*start_scored, "start", pid, None)]
        for label, c, fit in candidates:
            scored.append((*_rig_trials(rig, c, loop_refs, data, history, label, rig_time), label, c, fit))
        stopped = "rounds done"

        for r in range(1, recipe.loop_rounds + 1):
            best_rmse, best_label, best_c, _ = _keep_best(scored, recipe.keep_margin, recipe.keep_rule)
            predicted = math.nan
            if isinstance(best_c, NeuralODEController):
                predicted = math.degrees(math.sqrt(_model_cost(models, best_c, torch.as_tensor(loop_refs, dtype=dtype), dt,
                                                                recipe.hold)))
            history.append({"round": r - 1, "best": best_label, "predicted_rmse_deg": predicted})
            if best_label != "start" and abs(predicted - best_rmse) <= recipe.stop_tolerance * best_rmse:
                stopped = f"models predict the rig within {recipe.stop_tolerance:.0%} after round {r - 1}"
                break
            models, model_fits = _fit_ensemble(data, recipe, dt, seed + r, recipe.refit_steps, models, progress)
            c, fit = train(best_c if isinstance(best_c, NeuralODEController) else controller, models,
                           recipe.retrain_steps, seed + 100 * r)
            keep = data if r < recipe.loop_rounds else None  # the last round's trials only score it
            scored.append((*_rig_trials(rig, c, loop_refs, keep, history, f"round {r}", rig_time), f"round {r}", c, fit))
        _, chosen, controller, fit = _keep_best(scored, recipe.keep_margin, recipe.keep_rule)
        controller_fit = fit if fit is not None else FitResult(stopped="start kept")
        history.append({"chosen": chosen})
    config = {"recipe": "robust", "seed": int(seed), "trial_duration": float(trial_duration), **asdict(recipe),
              "rig_time_s": rig_time[0], "identification": identification,
              "pi_start": None if pi_gains is None else {"kp": pi_gains[0], "ki": pi_gains[1]},
              "pi_tuned": pid is not None,  # pi_start's gains come from tune_pid on the rig (else from the models)
              "reachable_band": [lo, hi], "loop_stopped": stopped, "history": history,
              "train_time_s": time.perf_counter() - start}
    return DesignResult(models[0], controller, dataset, model_fits[0], controller_fit, config, ensemble=models)

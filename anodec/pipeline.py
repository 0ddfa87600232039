"""The user-facing pipeline: probe a rig, design a controller, evaluate it.

Works with any object satisfying :class:`anodec.Rig` (see :mod:`anodec.protocols`).
This module was ``anodec/design.py``; :func:`design` is re-exported as ``anodec.design``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from .controllers import NeuralODEController
from .data import Recording, rounded
from .metrics import rmse_deg
from .models import NeuralODEModel
from .protocols import Controller, ControllerRuntime, Rig, check_rig
from .signals import probing_inputs
from .training import FitResult, fit_controller, fit_model

__all__ = ["ProbingData", "Trial", "DesignResult", "RigError", "probe", "run_trial", "design", "evaluate"]


class RigError(RuntimeError):
    """A rig returned something that is not a finite angle."""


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
    controller : NeuralODEController
    dataset : ProbingData
    model_fit, controller_fit : FitResult
    config : dict
        The arguments of the run.
    """

    model: NeuralODEModel
    controller: NeuralODEController
    dataset: ProbingData
    model_fit: FitResult
    controller_fit: FitResult
    config: dict = field(default_factory=dict)


def _measure(rig, value, k: int) -> float:
    try:
        phi = float(value)
    except (TypeError, ValueError):
        raise RigError(f"rig {type(rig).__name__} returned {value!r} at sample {k}; expected a float angle") from None
    if not math.isfinite(phi):
        raise RigError(f"rig {type(rig).__name__} returned {phi!r} at sample {k}; expected a finite angle")
    return phi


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
        Reference angles (rad), one per sample; required with ``controller``.

    Returns
    -------
    Trial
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
        command = runtime.step(phi, signal[k]) if runtime is not None else signal[k]
        us[k] = min(max(float(command), lo), hi)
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

    Returns
    -------
    DesignResult
    """
    check_rig(rig)
    if dataset is None:
        inputs = probing_inputs(n_trials, trial_duration, float(rig.dt), float(rig.u_min), float(rig.u_max), seed=seed)
        dataset = probe(rig, inputs)
    u_tr, y_tr = dataset.train
    u_va, y_va = dataset.val
    start = time.perf_counter()
    model, model_fit = fit_model(
        u_tr, y_tr, u_va, y_va, dt=dataset.dt, steps=model_steps, lr=model_lr, seed=seed, backend=backend, dtype=dtype, progress=progress
    )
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
    )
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
    """
    return run_trial(rig, controller=controller, reference=reference)

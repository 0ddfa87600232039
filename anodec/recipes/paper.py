"""The paper's recipe (``recipe="paper"``): probe, learn one model, learn the controller on it.

1. probe the rig with ``n_trials`` trials of ``trial_duration`` s (Algorithm 1 inputs, the last one for
   validation), unless recorded data are given;
2. learn the neural-ODE model with early stopping on the validation trial;
3. learn the neural-ODE controller in closed loop with the frozen model on random constant references
   in ``[phi_min, phi_max]``.
"""

from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .._hold import HOLDS, check_hold
from ..pipeline import DesignResult, ProbingData, Trial, run_trial
from ..protocols import Rig, RigLimits
from ..signals import probing_inputs
from ..training import fit_controller, fit_model
from ._base import DesignRun, _recording

__all__ = ["PaperRecipe", "PAPER"]


def _integer(name: str, value: Any, low: int) -> None:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def _positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating)) or not math.isfinite(float(value)) \
            or not float(value) > 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def holds(hold) -> tuple[str, str]:
    """``(model_hold, controller_hold)`` from ``hold`` (one of :data:`~anodec._hold.HOLDS` or a pair), checked."""
    pair = (hold, hold) if isinstance(hold, str) else hold
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
        raise ValueError(f"hold must be one of {HOLDS} or a pair (model_hold, controller_hold) of them, got {hold!r}")
    for h in pair:
        check_hold(h, "hold")
    return str(pair[0]), str(pair[1])


@dataclass(frozen=True)
class PaperRecipe:
    """The paper's recipe and its options (the defaults are the paper's).

    Attributes
    ----------
    model_steps, controller_steps : int
        Adam steps (paper: 50,000 and 12,000).
    n_trials : int
        Probing trials (paper: 6; the last validates).
    model_lr, controller_lr : float
        Adam learning rates (paper: 1e-3 both).
    backend : str
        Integrator backend for training (see :mod:`anodec.integration`).
    dtype : torch.dtype
        Training precision.
    hold : {"linear", "zoh"} or (model_hold, controller_hold)
        ``"linear"`` (the paper's): the model sees the recorded input linearly interpolated and the controller
        is trained on the continuous closed loop. ``"zoh"``: the input held over each sample (as the rig
        applied it) and the controller trained on the sampled loop exactly as deployed.

    Examples
    --------
    >>> from anodec.recipes import PaperRecipe
    >>> PaperRecipe(model_steps=2_000, controller_steps=500).name
    'paper'
    """

    model_steps: int = 50_000
    controller_steps: int = 12_000
    n_trials: int = 6
    model_lr: float = 1e-3
    controller_lr: float = 1e-3
    backend: str = "fast"
    dtype: torch.dtype = torch.float32
    hold: Any = "linear"

    name = "paper"

    def __post_init__(self) -> None:
        _integer("model_steps", self.model_steps, 1)
        _integer("controller_steps", self.controller_steps, 1)
        _integer("n_trials", self.n_trials, 2)
        _positive("model_lr", self.model_lr)
        _positive("controller_lr", self.controller_lr)
        holds(self.hold)

    def design(self, rig: Rig, *, seed: int, trial_duration: float, run: DesignRun,
               dataset: ProbingData | None = None) -> DesignResult:
        """Probe ``rig`` (unless ``dataset`` is given), learn the model, learn the controller.

        Raises
        ------
        DesignInterrupted
            On Ctrl-C or SIGTERM, with what was done so far (see :func:`anodec.design`).
        """
        limits = RigLimits.of(rig)
        if dataset is None and not trial_duration >= 2 * limits.dt:
            raise ValueError(f"trial_duration={trial_duration} s is shorter than two samples (rig.dt={rig.dt} s)")
        model_hold, controller_hold = holds(self.hold)
        trials: list[Trial] = []
        if dataset is None:
            run.stage = "probing"
            inputs = probing_inputs(self.n_trials, trial_duration, limits.dt, limits.u_min, limits.u_max, seed=seed)
            try:
                for i, row in enumerate(inputs):
                    trial = run_trial(rig, row)
                    trials.append(trial)
                    run.save(f"probe_{i:02d}", _recording(rig, trial, seed, role="validation" if i == self.n_trials - 1 else "training",
                                                          probe_index=i, written_by="anodec.pipeline.design"))
            except KeyboardInterrupt as exc:
                raise run.interrupted(trials=trials) from exc
            dataset = ProbingData(
                u=np.stack([tr.u for tr in trials]), phi=np.stack([tr.phi for tr in trials]), dt=limits.dt,
                u_min=limits.u_min, u_max=limits.u_max, phi_min=limits.phi_min, phi_max=limits.phi_max,
            )
        u_tr, y_tr = dataset.train
        u_va, y_va = dataset.val
        start = time.perf_counter()
        kept = dict(trials=trials, dataset=dataset)
        run.stage = "model"
        try:
            model, model_fit = fit_model(
                u_tr, y_tr, u_va, y_va, dt=dataset.dt, steps=self.model_steps, lr=self.model_lr, seed=seed, backend=self.backend,
                dtype=self.dtype, progress=run.progress, hold=model_hold,
            )
        except KeyboardInterrupt as exc:  # e.g. during the first validation, before the loop catches it
            raise run.interrupted(**kept) from exc
        if model_fit.stopped == "interrupted" and run.on_interrupt == "raise":
            raise run.interrupted(model=model, model_fit=model_fit, **kept)
        run.stage = "controller"
        try:
            controller, controller_fit = fit_controller(
                model,
                phi_min=dataset.phi_min,
                phi_max=dataset.phi_max,
                u_min=dataset.u_min,
                u_max=dataset.u_max,
                duration=dataset.duration,
                dt=dataset.dt,
                steps=self.controller_steps,
                lr=self.controller_lr,
                seed=seed,
                backend=self.backend,
                progress=run.progress,
                hold=controller_hold,
            )
        except KeyboardInterrupt as exc:
            raise run.interrupted(model=model, model_fit=model_fit, **kept) from exc
        if controller_fit.stopped == "interrupted" and run.on_interrupt == "raise":
            raise run.interrupted(model=model, model_fit=model_fit, controller=controller, controller_fit=controller_fit, **kept)
        config = {
            "seed": seed,
            "model_steps": self.model_steps,
            "controller_steps": self.controller_steps,
            "model_lr": self.model_lr,
            "controller_lr": self.controller_lr,
            "trial_duration": dataset.duration,
            "n_trials": int(dataset.u.shape[0]),
            "backend": self.backend,
            "dtype": str(self.dtype).removeprefix("torch."),
            "hold": model_hold if model_hold == controller_hold else [model_hold, controller_hold],
            "train_time_s": time.perf_counter() - start,
        }
        if "interrupted" in (model_fit.stopped, controller_fit.stopped):
            config["interrupted"] = "model" if model_fit.stopped == "interrupted" else "controller"
        return DesignResult(model, controller, dataset, model_fit, controller_fit, config)


#: the paper's recipe with the paper's defaults
PAPER = PaperRecipe()

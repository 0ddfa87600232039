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
from ..training import LOSSES, fit_controller, fit_model
from ._base import DesignRun, _recording, check_hold_still, hold_still_rmse_deg

__all__ = ["PaperRecipe", "PAPER", "PAPER_TEXT"]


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
        ``"zoh"`` (the authors' code): the input held over each sample (as the rig applied it) and the
        controller trained on the sampled loop exactly as deployed. ``"linear"`` (the paper's text read
        literally): the model sees the recorded input linearly interpolated and the controller is trained
        on the continuous closed loop.
    same_sample : bool
        True (the authors' code): ``u_k`` is read from the controller state after the RK4 step that takes
        ``phi_k`` (:class:`~anodec.controllers.NeuralODEController`); False: from the state before it.
    controller_batch_size, controller_minibatches : int
        References per Adam update and updates per step. The authors' trainers count a step as an epoch
        of minibatches (5 here), each of 6 references drawn anew: 12,000 steps are 60,000 updates. The
        paper's text: 50 references, one update per step.
    loss : {"squared", "absolute"}
        Error norm of both training losses: squared (both of the authors' codes) or absolute (the paper's
        eqs. model_learning and controller_learning as written).

    The defaults are what the authors ran where the paper is silent or ambiguous
    (``docs/paper_fidelity.md`` cites the files); :data:`PAPER_TEXT` is the
    paper's text read literally, this package's recipe before it.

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
    hold: Any = "zoh"
    same_sample: bool = True
    controller_batch_size: int = 6
    controller_minibatches: int = 5
    loss: str = "squared"

    name = "paper"

    def __post_init__(self) -> None:
        _integer("model_steps", self.model_steps, 1)
        _integer("controller_steps", self.controller_steps, 1)
        _integer("n_trials", self.n_trials, 2)
        _integer("controller_batch_size", self.controller_batch_size, 1)
        _integer("controller_minibatches", self.controller_minibatches, 1)
        _positive("model_lr", self.model_lr)
        _positive("controller_lr", self.controller_lr)
        holds(self.hold)
        if not isinstance(self.same_sample, (bool, np.bool_)):
            raise ValueError(f"same_sample must be True or False, got {self.same_sample!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")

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
                dtype=self.dtype, progress=run.progress, hold=model_hold, loss=self.loss,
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
                same_sample=self.same_sample,
                batch_size=self.controller_batch_size,
                minibatches=self.controller_minibatches,
                loss=self.loss,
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
            "same_sample": self.same_sample,
            "controller_batch_size": self.controller_batch_size,
            "controller_minibatches": self.controller_minibatches,
            "loss": self.loss,
            "train_time_s": time.perf_counter() - start,
        }
        if "interrupted" in (model_fit.stopped, controller_fit.stopped):
            config["interrupted"] = "model" if model_fit.stopped == "interrupted" else "controller"
        _check_on_model(config, model, controller, dataset)
        return DesignResult(model, controller, dataset, model_fit, controller_fit, config)


#: constant references (fractions of the angle range) the paper recipe's controller is checked on, on its model
HOLD_CHECK_LEVELS = (0.1, 0.3, 0.5, 0.7, 0.9)


def _check_on_model(config: dict, model, controller, dataset: ProbingData) -> None:
    """The paper recipe runs no closed-loop rig trial: its controller is checked against holding still on its own
    model (:data:`HOLD_CHECK_LEVELS`, one trial length each), which catches a training that failed, not a wrong model."""
    import warnings

    from ..errors import PoorDesignWarning
    from ..models import NeuralODEModel
    from ..pipeline import RigError, evaluate
    from ..plants.model_rig import ModelRig

    if not isinstance(model, NeuralODEModel) or not hasattr(controller, "runtime"):
        return  # a fit the caller substituted (tests replace fit_model / fit_controller): nothing to simulate
    span = dataset.phi_max - dataset.phi_min
    wide = (dataset.phi_min - 10.0 * span, dataset.phi_max + 10.0 * span)  # a model that drifts is the check's finding
    n = dataset.u.shape[1]
    rmses, holds = [], []
    for level in HOLD_CHECK_LEVELS:
        try:
            trial = evaluate(ModelRig(model, dataset.dt, dataset.u_min, dataset.u_max, *wide), controller,
                             np.full(n, dataset.phi_min + level * span))
        except RigError as exc:  # the closed loop on the model blew up: say so, the design still returns
            config["hold_still"] = {"where": "on the learned model", "error": str(exc), "better": False}
            warnings.warn(f"design: the controller could not be checked against holding still on its learned model: {exc}",
                          PoorDesignWarning, stacklevel=3)
            return
        rmses.append(trial.rmse_deg)
        holds.append(hold_still_rmse_deg(trial))
    check_hold_still(config, rmses, holds, "on the learned model, on constant references across the angle range")


#: the paper's recipe as its authors ran it
PAPER = PaperRecipe()
#: the paper's recipe as its text reads (this package's ``recipe="paper"`` before the authors' code was read):
#: the input linearly interpolated, the controller trained on the continuous loop with ``u_k`` from the state
#: before the step, 50 references per update and one update per step
PAPER_TEXT = PaperRecipe(hold="linear", same_sample=False, controller_batch_size=50, controller_minibatches=1)

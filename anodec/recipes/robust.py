"""The PI-started, data-in-the-loop recipe: ``design(rig, recipe="pi-loop")`` (alias ``"robust"``).

(Over 500 lines: the options' documentation, one paragraph per option, is a third of it, and it belongs beside the
steps that read them; the pieces the steps use are in :mod:`anodec.recipes._robust_parts`.)

The paper's recipe (:func:`anodec.design` with ``recipe="paper"``) trains one
model on open-loop data and a controller from a random start on constant
references, and keeps whatever the model's own losses prefer. On plants
outside the twin that controller learns to exploit the model's errors, has no
integral action and cannot be probed open loop on an unstable plant. This
recipe changes these things, each an option of :class:`RobustRecipe` (and a row
of the scoreboard, ``python -m anodec.bench``):

``integral``
    The controller starts as a PI with an integrator state
    (:func:`~anodec.controllers.pi_controller`); the PI gains are tuned on the
    rig by :func:`anodec.tune_pid` (``pi_start="rig"``, the default) or on the
    models (a grid on the ensemble's closed loop, no rig time).
    Training pulls towards the PI, not towards zero.
``ensemble``
    ``K`` models, model ``k`` validated on probing trial ``-1-k`` and trained
    on the others; the controller minimises the mean (or worst) loss over them.
``references``
    Training references like the ones a user tracks (constants, steps,
    splines), inside the band of angles the probing data reached.
``loop_rounds``
    Data in the loop: the candidate controllers run on the rig on training
    references (never evaluation ones), those trials join the data, the models
    are refit (warm start) and the controller retrained; the controller kept is
    the one with the lowest rig RMSE on those trials (the plant chooses, not
    the model's loss). Rounds stop early when the rig no longer improves.
``rig_snapshots``
    Earlier snapshots of the first controller training (what a shorter run
    would have returned) are candidates on the rig too, so the plant also picks
    how far the controller moves from the PI start.
``closed-loop identification``
    When the first open-loop probing trial spends most of its time at a range
    limit (an unstable or drifting plant), probing switches to closed loop:
    the tuned PI tracks random steps with a spline dither added to its command.

Every trial on the rig counts towards ``DesignResult.config["rig_time_s"]``.
:meth:`RobustRecipe.design` runs the steps; :mod:`anodec.recipes._robust_parts` holds the pieces.
The old name ``anodec.robust`` re-exports both.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch

from ..controllers import PID, NeuralODEController, pi_controller
from ..pipeline import DesignInterrupted, DesignResult, ProbingData, run_trial
from ..protocols import Rig, RigLimits
from ..signals import draw_spline, probing_inputs, time_grid
from ..training import FitResult, _snapshot_controllers, fit_controller_ensemble
from ._base import DesignRun, check_hold_still, hold_still_rmse_deg
from ._robust_parts import (
    _CLID_TAG,
    _LOOP_TAG,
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

__all__ = ["RobustRecipe", "ROBUST"]


@dataclass(frozen=True)
class RobustRecipe:
    """Options of the robust recipe (the defaults are the recipe; each field is an ablation).

    Attributes
    ----------
    ensemble : int
        Models in the ensemble (1: a single model, as in the paper).
    worst_case : bool
        Train the controller on the worst model's loss instead of the mean.
    integral : bool
        Start the controller as a PI with an integrator state (False: the paper's
        random start, and the pull goes towards that start).
    anti_windup : bool
        Back-calculation anti-windup on that integrator (``pi_controller(anti_windup=True)``,
        tracking time ``kp / ki``); False: the integrator winds up while the output saturates.
    anti_windup_zone : float
        The anti-windup term's form (:class:`anodec.controllers.NeuralODEController`):
        0, ``tanh(v) - v``, which leaks a steady offset wherever holding the reference
        needs a command away from mid-range (``benchmarks/steady_offset.py``); ``c > 0``,
        ``clip(v, -c, c) - v``, zero while the command is within ``tanh(c)`` of the half-range.
    feedthrough : bool
        Direct feedthrough of ``[phi; phi_ref]`` to the output (``pi_controller(feedthrough=True)``):
        the PI's proportional path without the state path's sample of delay. With both
        ``anti_windup`` and ``feedthrough`` the start holds the tuned PI to within a few
        per cent on the suite (``benchmarks/controller_structure.md``); without them, at 2.3x its RMSE.
    references : {"mixed", "constant"}
        Training references: constants, steps and splines in the reachable band,
        or the paper's constants over ``[phi_min, phi_max]``.
    loop_rounds : int
        Rounds of data in the loop (0: none, and no rig trial beyond probing).
    loop_references : int
        Training references each candidate runs on in a round.
    keep_margin : float
        A trained candidate replaces the tuned PI start only if its rig RMSE on the
        loop references is lower by more than this fraction (two references are a
        small sample, and the PI is the known-safe fallback); 0: the lowest RMSE wins.
    keep_rule : {"mean", "every"}
        How ``keep_margin`` applies: to the mean RMSE over the loop references, or to
        each loop reference ("every": a trained candidate must beat the start by the
        margin on every one of them, and the lowest mean among those wins).
    stop_tolerance : float
        Stop the rounds early when the models predict the rig RMSE of the best
        candidate within this relative tolerance and it beat the PI start.
    n_trials : int
        Open-loop probing trials (as the paper's Algorithm 1).
    model_steps, refit_steps : int
        Adam steps of the first fit and of each warm refit, per model.
    controller_steps, retrain_steps : int
        Adam steps of the first controller training and of each warm retraining.
    batch_size : int
        References per controller step.
    lam : float
        Weight of the controller's distance to its start.
    model_lr, controller_lr : float
        Adam learning rates.
    pool_size : int
        Training references drawn once per design.
    tune_trials : float
        Rig time of :func:`anodec.tune_pid`, in probing-trial lengths.
    gain_perturbation : float
        Train the controller on gain-perturbed copies of the models as well: each
        model also with its output deviation ``A2 xi`` scaled by ``1 + p`` and by
        ``1 / (1 + p)`` (a loop-gain uncertainty of that factor); 0: the models only.
    rig_snapshots : tuple of float
        Besides the first training's result, score its snapshots after these
        fractions of ``controller_steps`` on the rig too (each on the loop
        references, like every candidate): the plant, not the model, picks how far
        the controller moves from the PI start. Empty: the result only.
    tuner_data : bool
        Give the models the tuner's own rig trials too (its relay experiment and
        PI trials: closed-loop data near the gains that work), padded to the
        probing trials' length and masked; they never validate.
    lag_perturbation : float
        Train the controller on copies of the models with a first-order input lag
        of this time constant (s) as well (:func:`lagged_model`): phase margin
        against the fast dynamics (delays, valves) that the models miss; 0: off.
    hold : {"linear", "zoh"}
        How the models see the input: linearly interpolated between samples (the
        paper's choice) or held over each sample as the plant applies it, with the
        controller then trained on the sampled loop exactly as deployed.
    closed_loop_probing : int
        Of the ``n_trials`` probing trials, run the last this many in closed loop
        with the tuned PI start and a spline dithering its output (as closed-loop
        identification does): data near the loop the controller is trained on,
        with the fast dynamics that limit its gain; the rest stay open loop
        (Algorithm 1). 0: open loop only (unless the plant needs closed-loop probing).
    pi_start : {"rig", "model"}
        Where the PI start's gains come from: :func:`anodec.tune_pid` on the rig
        (``tune_trials`` of rig time), or a grid on the models' closed loop (no rig
        time; the rig is still used when the plant needs closed-loop probing).
    start_candidates : int
        With ``pi_start="rig"`` and ``loop_rounds >= 1``: the tuner's best this many
        distinct PI gains (by its own score on its single training reference) are all
        run on the loop references before the controller is trained, and the one with
        the lowest mean RMSE there becomes the PI start (a check of the tuner's pick
        on references it did not search on; ``loop_references`` trials each). 1: the
        tuner's pick.
    """

    ensemble: int = 3
    worst_case: bool = False
    integral: bool = True
    anti_windup: bool = True
    anti_windup_zone: float = 0.0
    feedthrough: bool = True
    references: str = "mixed"
    loop_rounds: int = 1
    loop_references: int = 2
    stop_tolerance: float = 0.1
    keep_margin: float = 0.05
    keep_rule: str = "every"
    n_trials: int = 6
    model_steps: int = 3000
    refit_steps: int = 1000
    controller_steps: int = 1500
    retrain_steps: int = 750
    batch_size: int = 16
    lam: float = 1e-3
    model_lr: float = 2e-3
    controller_lr: float = 1e-3
    pool_size: int = 512
    tune_trials: float = 3.0
    pi_start: str = "rig"
    gain_perturbation: float = 0.0
    rig_snapshots: tuple = (0.1, 0.33)
    hold: str = "linear"
    lag_perturbation: float = 0.0
    tuner_data: bool = True
    closed_loop_probing: int = 0
    start_candidates: int = 1

    name = "pi-loop"

    def design(self, rig: Rig, *, seed: int, trial_duration: float, run: DesignRun) -> DesignResult:
        """Design a controller for ``rig`` with this recipe (see the module docstring).

        Returns
        -------
        DesignResult
            ``model`` is the ensemble's first model, ``ensemble`` all of them; ``config`` holds the recipe,
            ``rig_time_s``, ``identification`` (``"open-loop"`` or ``"closed-loop"``), the PI start gains
            (``pi_start``; ``pi_tuned``: whether :func:`~anodec.tune_pid` found them on the rig) and the rounds
            (``history``: each candidate's rig RMSE on the loop references).

        Raises
        ------
        DesignInterrupted
            On Ctrl-C or SIGTERM (``run.on_interrupt="raise"``, or ``"continue"`` before a controller
            exists), naming the stage, with the data, models and controller so far.
        """
        from .. import kernels

        with kernels._prefetch_for(self.batch_size):  # the closed-loop layout its controller training uses
            return _design(self, rig, seed=seed, trial_duration=trial_duration, run=run)

    @property
    def _checks_tuner_pick(self) -> bool:
        """Whether the tuner's runners-up are run on the loop references (``start_candidates``)."""
        return self.start_candidates > 1 and self.loop_rounds > 0 and self.integral and self.pi_start == "rig"

    @property
    def snapshot_steps(self) -> tuple[int, ...]:
        """The step counts of ``rig_snapshots`` (rounded; only those strictly inside ``1 .. controller_steps - 1``)."""
        steps = {int(round(f * self.controller_steps)) for f in self.rig_snapshots}
        return tuple(sorted(steps & set(range(1, self.controller_steps))))

    def __post_init__(self) -> None:
        for name in ("ensemble", "n_trials", "model_steps", "controller_steps", "batch_size", "pool_size",
                     "loop_references", "start_candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"RobustRecipe.{name} must be an integer >= 1, got {value!r}")
        for name in ("loop_rounds", "refit_steps", "retrain_steps", "closed_loop_probing"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 0:
                raise ValueError(f"RobustRecipe.{name} must be an integer >= 0, got {value!r}")
        if self.references not in ("mixed", "constant"):
            raise ValueError(f"RobustRecipe.references must be 'mixed' or 'constant', got {self.references!r}")
        if self.hold not in ("linear", "zoh"):
            raise ValueError(f"RobustRecipe.hold must be 'linear' or 'zoh', got {self.hold!r}")
        if self.keep_rule not in ("mean", "every"):
            raise ValueError(f"RobustRecipe.keep_rule must be 'mean' or 'every', got {self.keep_rule!r}")
        if self.pi_start not in ("rig", "model"):
            raise ValueError(f"RobustRecipe.pi_start must be 'rig' or 'model', got {self.pi_start!r}")
        if not self.keep_margin < 1.0:
            raise ValueError(f"RobustRecipe.keep_margin must be < 1 (a fraction of the PI start's RMSE), got {self.keep_margin!r}")
        snaps = self.rig_snapshots
        if not isinstance(snaps, tuple) or not all(isinstance(f, (int, float)) and not isinstance(f, bool)
                                                   and 0 < f < 1 for f in snaps):
            raise ValueError(f"RobustRecipe.rig_snapshots must be a tuple of fractions in (0, 1), got {snaps!r}")
        if self.n_trials < 2:
            raise ValueError(f"RobustRecipe.n_trials must be >= 2 (one validates), got {self.n_trials!r}")
        if self.closed_loop_probing > self.n_trials - 1:
            raise ValueError(f"RobustRecipe.closed_loop_probing={self.closed_loop_probing} leaves no open-loop probing "
                             f"trial: it must be <= n_trials - 1 = {self.n_trials - 1}")
        if self.ensemble > self.n_trials - 1:
            raise ValueError(f"RobustRecipe.ensemble={self.ensemble} needs at least ensemble + 1 = "
                             f"{self.ensemble + 1} probing trials, got n_trials={self.n_trials}")
        for name in ("lam", "model_lr", "controller_lr", "stop_tolerance", "tune_trials", "keep_margin",
                     "gain_perturbation", "lag_perturbation", "anti_windup_zone"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"RobustRecipe.{name} must be finite and >= 0, got {value!r}")


#: the recipe's defaults
ROBUST = RobustRecipe()


def _stop_if_interrupted(fits) -> None:
    """A training loop that caught Ctrl-C returns its best snapshot; the recipe stops there too."""
    if any(f.stopped == "interrupted" for f in fits):
        raise KeyboardInterrupt


@dataclass
class _State:
    """What a design has so far, for an interruption."""

    pid: Any = None
    dataset: ProbingData | None = None
    models: list = field(default_factory=list)
    model_fits: list = field(default_factory=list)
    controller: Any = None
    controller_fit: Any = None
    scored: list = field(default_factory=list)

    def best_so_far(self, recipe: "RobustRecipe", *, keep_margin: float, keep_rule: str) -> tuple | None:
        """``(controller, fit, label)`` to return after an interruption, or None if there is nothing to return.

        The rig's pick among the candidates scored so far; else the trained controller (scored on the models only);
        else nothing (no models yet)."""
        if self.dataset is None or not self.models:
            return None
        if self.scored:
            _, label, controller, fit = _keep_best(self.scored, keep_margin, keep_rule)
            return controller, fit if fit is not None else FitResult(stopped="start kept"), label
        if self.controller is not None:
            return self.controller, self.controller_fit, "round 0 (not scored on the rig)"
        return None


def loop_pool(recipe: "RobustRecipe", lo: float, hi: float, n: int, dt: float, seed: int) -> np.ndarray:
    """The loop stream's draw: a constant, a step, then the :func:`loop_references` (training references only)."""
    return reference_pool(lo, hi, n, recipe.loop_references + 2, dt=dt, seed=seed ^ _LOOP_TAG)


def loop_references(recipe: "RobustRecipe", lo: float, hi: float, n: int, dt: float, seed: int) -> np.ndarray:
    """The ``(loop_references, n)`` training references every rig candidate of a design runs on (never evaluation ones)."""
    return loop_pool(recipe, lo, hi, n, dt, seed)[2:]


def _tuning_summary(pid) -> dict | None:
    """The tuner's own check against holding still (``tune_pid`` warned if it failed), as ``config["pi_tuning"]``."""
    from ..tuning import HOLD_MARGIN

    r = getattr(pid, "tuning", None)
    if r is None:
        return None
    poor = not (r.best_cost < HOLD_MARGIN * r.hold_still_cost or r.best_median < HOLD_MARGIN * r.hold_still_median)
    return {"rule": r.rule, "rig_time_s": r.rig_time_s, "best_cost_deg": r.best_cost, "hold_still_cost_deg": r.hold_still_cost,
            "best_median_deg": r.best_median, "hold_still_median_deg": r.hold_still_median, "poor": bool(poor)}


def _rig_trials(rig, controller, refs: np.ndarray, data, log: list, label: str, rig_time: list, run: DesignRun | None = None):
    rmses, holds = [], []
    for ref in refs:
        trial = run_trial(rig, controller=controller, reference=ref) if run is None else \
            run.trial(rig, controller=controller, reference=ref, label=label)
        rig_time[0] += ref.size * float(rig.dt)
        rmses.append(trial.rmse_deg)
        holds.append(hold_still_rmse_deg(trial))
        if data is not None:
            data.add(trial.u, trial.phi)
    rmse = float(np.mean(rmses))
    log.append({"candidate": label, "rig_rmse_deg": rmse, "rig_rmse_per_reference_deg": [float(r) for r in rmses],
                "hold_still_rmse_per_reference_deg": holds})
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


def _check_tuner_pick(rig, pid, count: int, refs: np.ndarray, data, log: list, rig_time: list, run: DesignRun | None = None):
    """Run the tuner's best ``count`` distinct PI gains on ``refs``; the lowest mean RMSE wins.

    Returns the winner (a :class:`~anodec.controllers.PID` like the tuner's) and its ``(mean, per-reference)``
    RMSEs. The tuner's own pick runs first; its runners-up are taken by the tuner's score, aborted trials excluded.
    """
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
        rmse, rmses = _rig_trials(rig, c, refs, data, log, label, rig_time, run)
        log[-1].update(kp=kp, ki=ki)
        if best is None or rmse < best[0]:
            best = (rmse, rmses, c)
    assert best is not None
    if best[2] is not pid:
        best[2].tuning = pid.tuning
    return best[2], (best[0], best[1])


def _design(recipe: "RobustRecipe", rig: Rig, *, seed: int, trial_duration: float, run: DesignRun) -> DesignResult:
    """Run the recipe's steps; on Ctrl-C or SIGTERM raise or return the best so far (``run.on_interrupt``)."""
    state = _State()
    try:
        return _steps(recipe, rig, seed=seed, trial_duration=trial_duration, run=run, state=state)
    except KeyboardInterrupt as exc:
        if isinstance(exc, DesignInterrupted):
            raise
        if run.on_interrupt == "continue":
            kept = state.best_so_far(recipe, keep_margin=recipe.keep_margin, keep_rule=recipe.keep_rule)
            if kept is not None and state.dataset is not None:
                controller, fit, label = kept
                if not state.scored:
                    import warnings

                    warnings.warn(f"design interrupted during {run.stage}: returning {label}, a controller trained on the "
                                  "models and never run on the rig; it may track worse than the tuned PI or than holding "
                                  "still: evaluate it before use", RuntimeWarning, stacklevel=3)
                config = {"recipe": "robust", "seed": int(seed), "trial_duration": float(trial_duration), **asdict(recipe),
                          "interrupted": run.stage, "kept": label}
                return DesignResult(state.models[0], controller, state.dataset, state.model_fits[0], fit, config, ensemble=state.models)
        raise run.interrupted(dataset=state.dataset, model=state.models[0] if state.models else None,
                              model_fit=state.model_fits[0] if state.model_fits else None,
                              controller=state.controller, controller_fit=state.controller_fit) from exc


def _steps(recipe: "RobustRecipe", rig: Rig, *, seed: int, trial_duration: float, run: DesignRun, state: "_State") -> DesignResult:
    start = time.perf_counter()
    limits = RigLimits.of(rig)
    dt = limits.dt
    u_min, u_max = limits.u_min, limits.u_max
    p_min, p_max = limits.phi_min, limits.phi_max
    n = time_grid(trial_duration, dt).size
    rig_time = [0.0]
    data = _Data()
    history: list = []
    identification = "open-loop"
    pi_gains = None

    pid = None

    tuner_trials: list = []

    def tuned():
        from ..tuning import tune_pid

        run.stage = "tuning"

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
        state.pid = pid
    def closed_loop_trials(count: int) -> None:
        # the tuned PI holds the plant on four random levels while a spline dithers its output
        nonlocal pid, pi_gains
        if pid is None:
            pid = tuned()
            pi_gains = (float(pid.kp), float(pid.ki))
            state.pid = pid
        run.stage = "probing"
        rng = np.random.default_rng(np.random.SeedSequence([seed, _CLID_TAG]))
        mid, half = 0.5 * (p_min + p_max), 0.3 * (p_max - p_min)
        for _ in range(count):
            levels = rng.uniform(mid - half, mid + half, size=4)
            ref = np.repeat(levels, int(math.ceil(n / 4)))[:n]
            dither = draw_spline(trial_duration, rng, dt=dt, u_min=-0.25 * (u_max - u_min) / 2,
                                 u_max=0.25 * (u_max - u_min) / 2)
            tr = run.trial(rig, controller=_Dithered(pid.runtime(dt), dither), reference=ref, label="closed-loop probing", seed=seed)
            rig_time[0] += n * dt
            data.add(tr.u, tr.phi)

    # 1. probing: open loop (Algorithm 1) unless the first trial shows the plant must be stabilised;
    # the last ``closed_loop_probing`` trials run in closed loop with the tuned PI
    inputs = probing_inputs(recipe.n_trials, trial_duration, dt, u_min, u_max, seed=seed)
    run.stage = "probing"
    first = run.trial(rig, inputs[0], label="probing", seed=seed)
    rig_time[0] += n * dt
    if not needs_closed_loop(first.phi, p_min, p_max):
        data.add(first.u, first.phi)
        for row in inputs[1:recipe.n_trials - recipe.closed_loop_probing]:
            tr = run.trial(rig, row, label="probing", seed=seed)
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
    state.dataset = dataset

    # 2. models
    run.stage = "model"
    models, model_fits = _fit_ensemble(data, recipe, dt, seed, recipe.model_steps, None, run.progress)
    state.models, state.model_fits = models, model_fits
    _stop_if_interrupted(model_fits)

    # 3. training references and the controller's start
    lo, hi = reachable_band(dataset.phi, p_min, p_max) if recipe.references == "mixed" else (p_min, p_max)
    pool = reference_pool(lo, hi, n, recipe.pool_size, dt=dt, seed=seed, kind=recipe.references)
    val = reference_pool(lo, hi, n, 24, dt=dt, seed=seed + 1, kind=recipe.references)
    dtype = models[0].A1.dtype
    refs_t, val_t = torch.as_tensor(pool, dtype=dtype), torch.as_tensor(val, dtype=dtype)
    # the tuner's runners-up checked on the loop references: the best there is the start (and its trials score it)
    loop_refs = loop_references(recipe, lo, hi, n, dt, seed)
    start_scored = None
    if recipe._checks_tuner_pick and pid is not None:
        run.stage = "tuning"
        pid, start_scored = _check_tuner_pick(rig, pid, recipe.start_candidates, loop_refs, data, history, rig_time, run)
        state.pid = pid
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
                                       progress=run.progress, snapshot_steps=snapshot_steps, hold=recipe.hold)

    run.stage = "controller"
    controller, controller_fit = train(start_c, models, recipe.controller_steps, seed, recipe.snapshot_steps)
    state.controller, state.controller_fit = controller, controller_fit
    _stop_if_interrupted([controller_fit])
    snapshots = [(f"round 0 @{k}", c, replace(controller_fit, best_step=controller_fit.snapshots[k][0]))
                 for k, c in _snapshot_controllers(controller, controller_fit)]

    # 4. data in the loop: the plant chooses
    stopped = "no rounds"
    if recipe.loop_rounds > 0:
        run.stage = "loop"
        state.scored = []
        first = pid if pid is not None else start_c  # the tuned PI itself (with its anti-windup) when there is one
        candidates = ([("start", first, None)] if recipe.integral and start_scored is None else []) + snapshots + \
            [("round 0", controller, controller_fit)]
        scored: list[tuple[Any, ...]] = state.scored
        if start_scored is not None:
            scored.append((*start_scored, "start", pid, None))
        for label, c, fit in candidates:
            scored.append((*_rig_trials(rig, c, loop_refs, data, history, label, rig_time, run), label, c, fit))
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
            models, model_fits = _fit_ensemble(data, recipe, dt, seed + r, recipe.refit_steps, models, run.progress)
            _stop_if_interrupted(model_fits)
            c, fit = train(best_c if isinstance(best_c, NeuralODEController) else controller, models,
                           recipe.retrain_steps, seed + 100 * r)
            _stop_if_interrupted([fit])
            keep = data if r < recipe.loop_rounds else None  # the last round's trials only score it
            scored.append((*_rig_trials(rig, c, loop_refs, keep, history, f"round {r}", rig_time, run), f"round {r}", c, fit))
        _, chosen, controller, fit = _keep_best(scored, recipe.keep_margin, recipe.keep_rule)
        controller_fit = fit if fit is not None else FitResult(stopped="start kept")
        history.append({"chosen": chosen})
    config = {"recipe": "robust", "seed": int(seed), "trial_duration": float(trial_duration), **asdict(recipe),
              "rig_time_s": rig_time[0], "identification": identification,
              "pi_start": None if pi_gains is None else {"kp": pi_gains[0], "ki": pi_gains[1]},
              "pi_tuned": pid is not None,  # pi_start's gains come from tune_pid on the rig (else from the models)
              "pi_tuning": _tuning_summary(pid),
              "reachable_band": [lo, hi], "loop_stopped": stopped, "history": history,
              "train_time_s": time.perf_counter() - start}
    chosen_label = next((h["chosen"] for h in history if "chosen" in h), None)
    entry = next((h for h in reversed(history) if h.get("candidate") == chosen_label and "hold_still_rmse_per_reference_deg" in h), None)
    if entry is not None:
        check_hold_still(config, entry["rig_rmse_per_reference_deg"], entry["hold_still_rmse_per_reference_deg"],
                         "on the rig, on the loop references")
    return DesignResult(models[0], controller, dataset, model_fits[0], controller_fit, config, ensemble=models)

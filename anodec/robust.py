"""A design recipe beyond the paper: ``design(rig, recipe="robust")``.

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
The steps are run by :func:`anodec.design` (``recipe="robust"``, in
:mod:`anodec.pipeline`); this module holds the options and the pieces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from .controllers import NeuralODEController, pi_controller
from .integration import simulate_closed_loop, simulate_model
from .models import NeuralODEModel
from .signals import spline_reference
from .training import fit_model

__all__ = ["RobustRecipe", "ROBUST", "reachable_band", "reference_pool", "needs_closed_loop", "ensemble_prediction"]

_POOL_TAG = 0x706F_6F6C  # "pool": the controller's training references
_LOOP_TAG = 0x6C6F_6F70  # "loop": the references of the closed-loop rig trials
_CLID_TAG = 0x636C_6964  # "clid": closed-loop identification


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


def reachable_band(phi: np.ndarray, phi_min: float, phi_max: float, *, quantile: float = 0.02,
                   shrink: float = 0.05) -> tuple[float, float]:
    """The band of angles the data show the plant reaches: inner quantiles, shrunk a little, inside the range.

    Parameters
    ----------
    phi : numpy.ndarray
        Measured angles of the probing trials (any shape).
    phi_min, phi_max : float
        The rig's range.
    quantile : float
        Fraction cut at each end (outliers, the saturated start).
    shrink : float
        Fraction of the band removed at each end.

    Returns
    -------
    (float, float)
    """
    lo, hi = np.quantile(np.asarray(phi, float).ravel(), [quantile, 1 - quantile])
    lo, hi = max(float(lo), phi_min), min(float(hi), phi_max)
    if not hi > lo:
        raise ValueError(f"the probing data span no band of angles (quantiles {lo!r}..{hi!r} rad): the plant did not move")
    m = shrink * (hi - lo)
    return lo + m, hi - m


def reference_pool(lo: float, hi: float, n: int, count: int, *, dt: float = 0.01, seed: int = 0,
                   kind: str = "mixed") -> np.ndarray:
    """``count`` training references of ``n`` samples in ``[lo, hi]``.

    ``kind="mixed"``: a quarter constants, a quarter steps between two or three
    levels, half clamped cubic splines through knots every U(0.5, 1.5) s.
    ``kind="constant"``: constants only (the paper's training references).
    Drawn from ``default_rng([seed, "pool"])``, a stream no evaluation uses.

    Returns
    -------
    numpy.ndarray
        ``(count, n)`` references (rad).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _POOL_TAG]))
    t = np.arange(n) * dt
    out = np.empty((count, n))
    for i in range(count):
        family = 0 if kind == "constant" else i % 4
        if family == 0:
            out[i] = rng.uniform(lo, hi)
        elif family == 1:
            levels = rng.uniform(lo, hi, size=3)
            cuts = np.sort(rng.uniform(0.2, 0.9, size=2)) * n
            if rng.random() < 0.5:
                cuts[1] = n
            ref = np.full(n, levels[0])
            ref[int(cuts[0]):] = levels[1]
            ref[int(cuts[1]):] = levels[2]
            out[i] = ref
        else:
            times, values = [0.0], [rng.uniform(lo, hi)]
            while times[-1] < t[-1]:
                times.append(times[-1] + rng.uniform(0.5, 1.5))
                values.append(rng.uniform(lo, hi))
            out[i] = np.clip(spline_reference(t, times, values), lo, hi)
    return out


def needs_closed_loop(phi: np.ndarray, phi_min: float, phi_max: float, *, margin: float = 0.02,
                      fraction: float = 0.5) -> bool:
    """Whether an open-loop trial spent more than ``fraction`` of its samples at a range limit.

    The limit zone is the outer ``margin`` of ``[phi_min, phi_max]`` at each end. The
    saturated start state of a twin trial is one sample there, an unstable plant
    lying on its stop is most of the trial.
    """
    phi = np.asarray(phi, float)
    m = margin * (phi_max - phi_min)
    at_limit = (phi <= phi_min + m) | (phi >= phi_max - m)
    return bool(at_limit.mean() > fraction)


class _Dithered:
    """A controller runtime with a known signal added to its command (closed-loop identification)."""

    def __init__(self, runtime, dither: np.ndarray) -> None:
        self._inner, self.dither, self.k = runtime, dither, 0

    def reset(self) -> None:
        self._inner.reset()
        self.k = 0

    def step(self, phi: float, reference: float) -> float:
        u = float(self._inner.step(phi, reference)) + float(self.dither[min(self.k, self.dither.size - 1)])
        self.k += 1
        return u


@dataclass
class _Data:
    """Trials for the models: probing trials first (the validation candidates), then closed-loop trials."""

    u: list = field(default_factory=list)
    phi: list = field(default_factory=list)
    n_probe: int = 0
    mask: dict = field(default_factory=dict)  # trial index -> samples that count (shorter trials, padded)

    def add(self, u, phi) -> None:
        self.u.append(np.asarray(u, float))
        self.phi.append(np.asarray(phi, float))

    def add_short(self, u, phi, n: int) -> None:
        """A trial of at most ``n`` samples, padded to ``n`` (its last input and angle repeated, masked out)."""
        u, phi = np.asarray(u, float)[:n], np.asarray(phi, float)[:n]
        m = u.size
        self.mask[len(self.u)] = m
        self.add(np.concatenate([u, np.full(n - m, u[-1])]), np.concatenate([phi, np.full(n - m, phi[-1])]))


class _Recorder:
    """A rig that passes everything through and keeps each trial (``reset()`` to ``reset()``) as ``(u, phi)``."""

    def __init__(self, rig) -> None:
        self._rig = rig
        self.dt, self.u_min, self.u_max = rig.dt, rig.u_min, rig.u_max
        self.phi_min, self.phi_max = rig.phi_min, rig.phi_max
        self.trials: list[tuple[list, list]] = []

    def reset(self) -> float:
        phi = self._rig.reset()
        self.trials.append(([], [float(phi)]))
        return phi

    def step(self, u: float) -> float:
        phi = self._rig.step(u)
        us, phis = self.trials[-1]
        us.append(float(u))
        phis.append(float(phi))
        return phi

    def model_trials(self, min_samples: int = 10):
        """``(u_0..u_{M-1}, phi_0..phi_{M-1})`` of each trial with ``M >= min_samples`` steps (the last angle has no input)."""
        return [(np.array(u), np.array(p[:-1])) for u, p in self.trials if len(u) >= min_samples]


def _fit_ensemble(data: _Data, recipe: RobustRecipe, dt: float, seed: int, steps: int, previous, progress: bool):
    models, fits = [], []
    for k in range(recipe.ensemble):
        val = data.n_probe - 1 - k
        train = [i for i in range(len(data.u)) if i != val]
        u_tr, y_tr = np.stack([data.u[i] for i in train]), np.stack([data.phi[i] for i in train])
        init = previous[k] if previous is not None else None
        mask = None
        if data.mask:
            mask = np.ones_like(u_tr)
            for row, i in enumerate(train):
                mask[row, data.mask.get(i, u_tr.shape[1]):] = 0.0
        m, fit = fit_model(u_tr, y_tr, data.u[val][None], data.phi[val][None], dt=dt, steps=max(1, steps),
                           lr=recipe.model_lr, seed=seed + 1000 * k, progress=progress, init=init, hold=recipe.hold,
                           mask_train=mask)
        models.append(m)
        fits.append(fit)
    return models, fits


#: the lag state's input scale: keeps ``tanh`` of the lag row within 1e-3 of linear for inputs up to +-10 at tau >= dt / 2
_LAG_SCALE = 1e-4


def lagged_model(model: NeuralODEModel, tau: float) -> NeuralODEModel:
    """``model`` with a first-order lag of time constant ``tau`` (s) on its input, in the same model class.

    One more latent state ``z`` with ``dz/dt = tanh((s u - z) / tau)``, linear for
    ``|s u| << tau`` (``s`` = ``_LAG_SCALE``), so ``z / s`` is ``u`` low-passed; the
    original states see ``z / s`` where they saw ``u``. The lag starts at 0, like
    every latent state. Used to train a controller that keeps working when the plant
    has more phase lag than the model (``RobustRecipe.lag_perturbation``).
    """
    if not (math.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be a positive number of seconds, got {tau!r}")
    L = model.A1.shape[0]
    out = NeuralODEModel(L + 1, seed=0, dtype=model.A1.dtype).requires_grad_(False)
    with torch.no_grad():
        for p in out.parameters():
            p.zero_()
        out.A1[:L, :L] = model.A1[:, :L]
        out.A1[:L, L] = model.A1[:, L] / _LAG_SCALE
        out.A1[L, L] = -1.0 / tau
        out.A1[L, L + 1] = _LAG_SCALE / tau
        out.b1[:L] = model.b1
        out.A2[0, :L] = model.A2[0]
        out.b2.copy_(model.b2)
    return out


def perturbed_models(models, p: float, lag: float = 0.0) -> list:
    """``models``, then copies with the output deviation scaled by ``1 + p`` and ``1 / (1 + p)`` (``p > 0``),
    then copies with an input lag of ``lag`` seconds (``lag > 0``, :func:`lagged_model`)."""
    import copy

    out = list(models)
    if p:
        for g in (1.0 + p, 1.0 / (1.0 + p)):
            for m in models:
                c = copy.deepcopy(m)
                with torch.no_grad():
                    c.A2.mul_(g)
                out.append(c)
    if lag:
        out += [lagged_model(m, lag) for m in models]
    return out


def _model_cost(models, controller: NeuralODEController, refs: torch.Tensor, dt: float, hold: str = "linear") -> float:
    with torch.no_grad():
        costs = [float(torch.mean((refs - simulate_closed_loop(m, controller, refs, dt=dt, hold=hold)[0]) ** 2))
                 for m in models]
    c = float(np.mean(costs))
    return c if math.isfinite(c) else math.inf


def _model_pi_gains(models, u_min: float, u_max: float, lo: float, hi: float, refs: torch.Tensor, dt: float,
                    anti_windup: bool = False, feedthrough: bool = False, hold: str = "linear",
                    anti_windup_zone: float = 0.0):
    """PI gains minimising the ensemble's closed-loop MSE on ``refs``: a log grid, then two 3 x 3 refinements."""
    scale = (u_max - u_min) / (hi - lo)
    dtype = models[0].A1.dtype
    costs: dict = {}

    def cost(kp, ki):
        key = (round(math.log(kp), 9), round(math.log(ki), 9))
        if key not in costs:
            costs[key] = (_model_cost(models, pi_controller(kp, ki, u_min, u_max, dtype=dtype, anti_windup=anti_windup,
                                                       feedthrough=feedthrough, anti_windup_zone=anti_windup_zone),
                                         refs, dt, hold), kp, ki)
        return costs[key][0]

    for kp in scale * np.geomspace(0.03, 30.0, 7):
        for ki in scale * np.geomspace(0.03, 300.0, 7):
            cost(float(kp), float(ki))
    step = math.log(10.0) / 2
    for _ in range(2):
        step /= 2
        _, kp0, ki0 = min(costs.values())
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                cost(kp0 * math.exp(a * step), ki0 * math.exp(b * step))
    best, kp, ki = min(costs.values())
    return kp, ki, best


def ensemble_prediction(models, u: np.ndarray, dt: float, hold: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of the ensemble's open-loop predictions for inputs ``u`` ``(B, N)``.

    ``hold``: the models' input hold (``design(...).config["hold"]`` for a robust design).
    """
    dtype = models[0].A1.dtype
    with torch.no_grad():
        preds = np.stack([simulate_model(m, torch.as_tensor(np.asarray(u, float), dtype=dtype), dt=dt,
                                      hold=hold).double().numpy()
                          for m in models])
    return preds.mean(axis=0), preds.std(axis=0)


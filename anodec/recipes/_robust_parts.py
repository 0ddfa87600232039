"""The pieces of the robust recipe (:mod:`anodec.recipes.robust`): reachable band, reference pools,
the closed-loop-probing test, the ensemble fit, model perturbations, the model-based PI grid and the
ensemble's prediction. The recipe's options and steps are in :mod:`anodec.recipes.robust`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..controllers import NeuralODEController, pi_controller
from ..integration import simulate_closed_loop, simulate_model
from ..models import NeuralODEModel
from ..signals import spline_reference
from ..training import fit_model

__all__ = ["reachable_band", "reference_pool", "needs_closed_loop", "ensemble_prediction", "lagged_model", "perturbed_models"]

_POOL_TAG = 0x706F_6F6C  # "pool": the controller's training references
_LOOP_TAG = 0x6C6F_6F70  # "loop": the references of the closed-loop rig trials
_CLID_TAG = 0x636C_6964  # "clid": closed-loop identification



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


def _fit_ensemble(data: _Data, recipe: Any, dt: float, seed: int, steps: int, previous, progress: bool):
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


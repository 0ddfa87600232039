"""Reference feedforward planned through the learned models: a two-degree-of-freedom controller.

(About 700 lines and one job: its two controllers, :class:`FeedforwardPI` and :class:`PreviewPI`, share the planner's
loss, its compiled adjoint and the runtime, so they stay together; :class:`StaticInversePI`, the lab engineer's
feedforward the scoreboard measures them against, shares the runtime.)

The references this package tracks are planned trajectories, known before each trial. A
:class:`FeedforwardPI` uses that: before a trial (:meth:`FeedforwardRuntime.plan`, which
:func:`anodec.run_trial` calls with the whole reference) it optimises an input trajectory
``u_ff`` through the model ensemble, *in closed loop with its PI*, and then applies

``u_k = clip(u_ff,k + kp e_k + ki I_k, u_min, u_max)``,  ``e_k = r_k - phi_k``,

with the PI's conditional-integration anti-windup on the total command. Where the models are
right the PI has little left to do; where they are wrong it corrects, as it would without the
feedforward. The plan minimises, over the ensemble (each model simulated with the command held
over each period, as the rig applies it, one 3/8-rule RK4 step per period as the models were fitted),

``mean_m mean_k (r_k - phi_m,k)^2 + spread * mean_k var_m(phi_m,k) + smooth * mean_k (s du_ff,k)^2``

with ``s = (phi_max - phi_min) / (u_max - u_min)``: the tracking error every model predicts, the
ensemble's disagreement (a plan whose outcome the models do not agree on is not trusted), and the
plan's roughness. ``u_ff`` is bounded to ``+-(u_max - u_min)`` by a ``tanh``, and starts at zero:
the plain PI.

Planning costs about a second per reference (one thread); :meth:`FeedforwardPI.prepare` plans
many references in one batch and caches them, so trials on them start at once. A reference that
was not planned is planned when its trial starts.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from . import _repr
from .controllers import PID

__all__ = ["FeedforwardOptions", "FeedforwardPI", "FeedforwardRuntime", "plan_feedforward", "predict_closed_loop",
           "PreviewOptions", "PreviewPI", "PreviewPIRuntime", "fit_preview", "preview_horizon",
           "StaticInversePI", "StaticInversePIRuntime", "STATIC_LEVELS", "fit_static_inverse"]


@dataclass(frozen=True)
class FeedforwardOptions:
    """How :func:`plan_feedforward` optimises a plan.

    Attributes
    ----------
    iterations : int
        Adam steps on the plan.
    lr : float
        Adam's learning rate on the plan's ``tanh`` argument.
    spread : float
        Weight of the ensemble's variance of the predicted angle.
    smooth : float
        Weight of the plan's squared sample-to-sample change (scaled to angle units).
    """

    iterations: int = 150
    lr: float = 0.05
    spread: float = 1.0
    smooth: float = 0.1

    def __post_init__(self) -> None:
        if isinstance(self.iterations, bool) or int(self.iterations) != self.iterations or self.iterations < 0:
            raise ValueError(f"FeedforwardOptions.iterations must be an integer >= 0, got {self.iterations!r}")
        for name in ("lr", "spread", "smooth"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"FeedforwardOptions.{name} must be finite and >= 0, got {value!r}")


def _stack(models: Sequence[Any]) -> tuple[np.ndarray, ...]:
    """The ensemble's parameters stacked along a first axis (float64): ``W (E,L,L), bu (E,L), b1 (E,L), c (E,L), d (E,)``."""
    if not models:
        raise ValueError("the feedforward needs at least one model")
    n = models[0].latent_size
    if any(m.latent_size != n for m in models):
        raise ValueError(f"the ensemble's models must share one latent size, got {[m.latent_size for m in models]}")
    A1 = np.stack([m.A1.detach().double().numpy() for m in models])  # (E, L, L+1)
    return (np.ascontiguousarray(A1[:, :, :n]), np.ascontiguousarray(A1[:, :, n]),
            np.stack([m.b1.detach().double().numpy() for m in models]),
            np.stack([m.A2.detach().double().numpy()[0] for m in models]),
            np.array([float(m.b2.detach()[0]) for m in models]))


def _rollout(params: tuple[np.ndarray, ...], pid: PID, u_ff: torch.Tensor, refs: torch.Tensor, dt: float) -> torch.Tensor:
    """Predicted angles ``(E, R, N)`` of the sampled loop ``clip(u_ff + PI)`` on every model (command held per period).

    The float64 torch form of :func:`anodec._ff_kernel.rollout`, differentiable by autograd: the tests' reference.
    """
    W, bu, b1, c, d = (torch.as_tensor(p) for p in params)
    At = W.transpose(1, 2)
    E, L = bu.shape
    R, N = refs.shape
    xi = refs.new_zeros(E, R, L)
    integral = refs.new_zeros(E, R)
    bu_, b1_ = bu[:, None, :], b1[:, None, :]
    kp, ki, lo, hi = float(pid.kp), float(pid.ki), float(pid.u_min), float(pid.u_max)
    out = []
    h = dt
    for k in range(N):
        phi = torch.einsum("erl,el->er", xi, c) + d[:, None]
        out.append(phi)
        e = refs[None, :, k] - phi
        v = u_ff[None, :, k] + kp * e + ki * integral
        u = v.clamp(lo, hi)
        if pid.anti_windup:
            held = (((v > hi) & (e > 0)) | ((v < lo) & (e < 0))).detach()
            integral = integral + torch.where(held, torch.zeros_like(e), e * dt)
        else:
            integral = integral + e * dt
        if k == N - 1:
            break
        ub = u[..., None] * bu_ + b1_  # one 3/8-rule RK4 step with u held (anodec.integration.rk4_step)
        k1 = torch.tanh(torch.matmul(xi, At) + ub)
        k2 = torch.tanh(torch.matmul(xi + h * k1 / 3.0, At) + ub)
        k3 = torch.tanh(torch.matmul(xi + h * (k2 - k1 / 3.0), At) + ub)
        k4 = torch.tanh(torch.matmul(xi + h * (k1 - k2 + k3), At) + ub)
        xi = xi + h * (k1 + 3.0 * (k2 + k3) + k4) / 8.0
    return torch.stack(out, dim=-1)


def _fast_rollout(params: tuple[np.ndarray, ...], pid: PID, u_ff: np.ndarray, refs: np.ndarray, dt: float):
    from . import _ff_kernel

    W, bu, b1, c, d = params
    return _ff_kernel.rollout(W, bu, b1, c, d, np.ascontiguousarray(refs, dtype=np.float64),
                              np.ascontiguousarray(u_ff, dtype=np.float64), float(pid.kp), float(pid.ki),
                              float(pid.u_min), float(pid.u_max), float(dt), bool(pid.anti_windup))


def _loss(params, pid: PID, u_ff: np.ndarray, refs: np.ndarray, dt: float, scale: float,
          options: "FeedforwardOptions") -> tuple[np.ndarray, tuple]:
    """The plan's loss per reference ``(R,)``, and what :func:`_loss_and_grad` needs for the gradient."""
    rollout = _fast_rollout(params, pid, u_ff, refs, dt)
    phi = rollout[0]
    err = refs[None] - phi
    mean = phi.mean(axis=0, keepdims=True)
    du = scale * np.diff(u_ff, axis=1)
    loss = ((err ** 2).mean(axis=(0, 2)) + options.spread * ((phi - mean) ** 2).mean(axis=(0, 2))
            + options.smooth * (du ** 2).mean(axis=1))
    return loss, (rollout, err, mean, du)


def _loss_and_grad(params, pid: PID, u_ff: np.ndarray, refs: np.ndarray, dt: float, scale: float,
                   options: "FeedforwardOptions") -> tuple[np.ndarray, np.ndarray]:
    """The plan's loss per reference ``(R,)`` and the gradient of their sum with respect to ``u_ff`` ``(R, N)``.

    Every reference's loss and gradient depend on its own row only, so plans made in one batch are the
    plans made one at a time.
    """
    from . import _ff_kernel

    loss, ((phi, xs, us, lin, integ), err, mean, du) = _loss(params, pid, u_ff, refs, dt, scale, options)
    E, R, N = phi.shape
    g = (-2.0 * err + 2.0 * options.spread * (phi - mean)) / (E * N)
    W, bu, b1, c, _ = params
    gff = _ff_kernel.adjoint(W, bu, b1, c, float(pid.kp), float(pid.ki), float(dt), xs, us, lin, integ, g).sum(axis=0)
    gd = options.smooth * 2.0 * scale * du / (N - 1)
    gff[:, 1:] += gd
    gff[:, :-1] -= gd
    return loss, gff


def _check_pid(pid: PID) -> None:
    if not isinstance(pid, PID):
        raise TypeError(f"the feedforward's feedback must be a PID, got {type(pid).__name__}")
    if pid.kd != 0.0 or pid.feedforward != 0.0:
        raise ValueError(f"the feedforward's feedback must be a PI (kd=0, feedforward=0), got kd={pid.kd!r}, "
                         f"feedforward={pid.feedforward!r}")


def _as_refs(references: Any) -> np.ndarray:
    refs = np.asarray(references, float)
    if refs.ndim == 1:
        refs = refs[None]
    if refs.ndim != 2 or refs.shape[1] < 2 or not np.isfinite(refs).all():
        raise ValueError(f"references must be finite, of shape (N,) or (R, N) with N >= 2, got shape {refs.shape}")
    return refs


def predict_closed_loop(models: Sequence[Any], pid: PID, references: Any, dt: float,
                        u_ff: Any | None = None) -> np.ndarray:
    """The angles ``(E, R, N)`` each model predicts for ``clip(u_ff + PI)`` tracking ``references``.

    ``u_ff`` defaults to zero: the plain PI's closed loop on the models.
    """
    _check_pid(pid)
    refs = _as_refs(references)
    ff = np.zeros_like(refs) if u_ff is None else np.broadcast_to(np.asarray(u_ff, float), refs.shape)
    return _fast_rollout(_stack(models), pid, ff, refs, float(dt))[0]


def plan_feedforward(models: Sequence[Any], pid: PID, references: Any, dt: float, *,
                     phi_range: tuple[float, float], options: FeedforwardOptions = FeedforwardOptions()) -> np.ndarray:
    """Optimise the input trajectories ``u_ff`` ``(R, N)`` for ``references`` through the ensemble (module docstring).

    Deterministic: no random draw (the plan starts at zero). Each reference keeps its best iterate by its
    own loss, and stops improving where its loss turns non-finite (the plan before that is kept).

    Examples
    --------
    >>> from anodec.models import NeuralODEModel
    >>> from anodec.controllers import PID
    >>> models = [NeuralODEModel(3, seed=s) for s in range(2)]
    >>> ff = plan_feedforward(models, PID(kp=1.0, ki=5.0), np.full(50, 0.3), 0.01, phi_range=(-1.0, 1.0),
    ...                       options=FeedforwardOptions(iterations=5))
    >>> ff.shape
    (1, 50)
    """
    _check_pid(pid)
    refs = _as_refs(references)
    params = _stack(models)
    span_u = float(pid.u_max) - float(pid.u_min)
    scale = (float(phi_range[1]) - float(phi_range[0])) / span_u
    w = np.zeros_like(refs)
    m1, m2 = np.zeros_like(w), np.zeros_like(w)
    b1, b2, eps = 0.9, 0.999, 1e-8
    best, best_w = np.full(refs.shape[0], math.inf), w.copy()
    for step in range(1, int(options.iterations) + 2):
        t = np.tanh(w)
        loss, g = _loss_and_grad(params, pid, span_u * t, refs, float(dt), scale, options)
        better = loss < best  # each reference keeps its own best iterate (NaN never is better)
        best[better] = loss[better]
        best_w[better] = w[better]
        if step > options.iterations or not np.isfinite(loss).all():
            break
        g = g * span_u * (1.0 - t * t)
        m1 = b1 * m1 + (1 - b1) * g
        m2 = b2 * m2 + (1 - b2) * g * g
        w = w - options.lr * (m1 / (1 - b1 ** step)) / (np.sqrt(m2 / (1 - b2 ** step)) + eps)
    return span_u * np.tanh(best_w)


class _PIRange:
    """The command range of a controller built on a PI (``self.pid``): what evaluators and exports read."""

    pid: PID

    @property
    def u_min(self) -> float:
        return float(self.pid.u_min)

    @property
    def u_max(self) -> float:
        return float(self.pid.u_max)


def _key(reference: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(reference, dtype=np.float64).tobytes()).hexdigest()


@dataclass(eq=False)
class FeedforwardPI(_PIRange):
    """A PI with a reference feedforward planned through a model ensemble (module docstring).

    Parameters
    ----------
    pid : PID
        The feedback (a PI: ``kd = 0``).
    models : list of NeuralODEModel
        The ensemble the plans are optimised through (copied: later training does not change them).
    dt : float
        The sample period the plans are made for (s).
    phi_range : tuple of float
        ``(phi_min, phi_max)`` of the rig (rad): the units of the smoothness term.
    options : FeedforwardOptions
    """

    pid: PID
    models: list
    dt: float
    phi_range: tuple[float, float]
    options: FeedforwardOptions = FeedforwardOptions()
    _plans: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        import copy

        _check_pid(self.pid)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"FeedforwardPI.dt must be a positive number of seconds, got {self.dt!r}")
        self.models = [copy.deepcopy(m) for m in self.models]
        _stack(self.models)

    def __repr__(self) -> str:
        return (f"FeedforwardPI(kp={_repr.num(self.pid.kp)}, ki={_repr.num(self.pid.ki)}, {len(self.models)} models, "
                f"dt={_repr.num(self.dt)}, {len(self._plans)} plans cached)")

    def prepare(self, references: Any) -> None:
        """Plan every reference of ``references`` (``(R, N)``, or a list of 1-D arrays) in batches, and cache the plans."""
        by_length: dict[int, list[np.ndarray]] = {}
        for r in (references if isinstance(references, (list, tuple)) else list(_as_refs(references))):
            r = np.asarray(r, float)
            if _key(r) not in self._plans:
                by_length.setdefault(r.size, []).append(r)
        for refs in by_length.values():
            ff = plan_feedforward(self.models, self.pid, np.stack(refs), self.dt, phi_range=self.phi_range,
                                  options=self.options)
            for r, row in zip(refs, ff, strict=True):
                self._plans[_key(r)] = row

    def plan(self, reference: Any) -> np.ndarray:
        """The plan ``u_ff`` for one reference (planned now unless cached)."""
        r = _as_refs(reference)[0]
        key = _key(r)
        if key not in self._plans:
            self.prepare([r])
        return self._plans[key]

    def predict(self, reference: Any) -> np.ndarray:
        """The angles ``(E, N)`` the ensemble predicts for this controller on ``reference``."""
        r = _as_refs(reference)[0]
        return predict_closed_loop(self.models, self.pid, r[None], self.dt, self.plan(r)[None])[:, 0]

    def runtime(self, dt: float) -> "FeedforwardRuntime":
        """The sampled runtime; ``dt`` must be the period the plans are made for."""
        if not math.isclose(float(dt), self.dt, rel_tol=1e-9):
            raise ValueError(f"FeedforwardPI was planned for dt={self.dt!r} s, the runtime asks dt={dt!r} s")
        return FeedforwardRuntime(self)


class FeedforwardRuntime:
    """The sampled :class:`FeedforwardPI`: :meth:`plan` with the whole reference before the trial, then :meth:`step`.

    Without a plan (``plan`` never called, e.g. a caller that does not know the reference ahead)
    it is the plain PI. Past the end of its plan, the plan's last value is held.
    """

    def __init__(self, controller: FeedforwardPI) -> None:
        self.controller = controller
        self._pi = controller.pid.runtime(controller.dt)
        self._ff = np.zeros(1)
        self._k = 0

    def reset(self) -> None:
        """Zero the PI's state and the sample index (the plan stays)."""
        self._pi.reset()
        self._k = 0

    def plan(self, reference: Any) -> None:
        """Plan (or take from the cache) the feedforward for the trial's whole ``reference``."""
        self._ff = np.asarray(self.controller.plan(reference), float)
        self._k = 0

    def step(self, phi: float, reference: float) -> float:
        """``u_k = clip(u_ff,k + PI)`` with the PI's anti-windup on the total; advances the sample index."""
        return self._step(phi, reference)

    def _step(self, phi: float, reference: float) -> float:
        ff = float(self._ff[min(self._k, self._ff.size - 1)])
        self._k += 1
        return self._pi.step(phi, reference, offset=ff)


# ---------------------------------------------------------------------------
# the preview controller: a feedforward learned as a function of the reference window


@dataclass(frozen=True)
class PreviewOptions:
    """How :func:`fit_preview` trains a :class:`PreviewPI`.

    Attributes
    ----------
    iterations : int
        Adam steps.
    batch_size : int
        Training references per step.
    lr : float
        Adam's learning rate (the weights are in units of the command span).
    spread, smooth : float
        As :class:`FeedforwardOptions`.
    """

    iterations: int = 300
    batch_size: int = 16
    lr: float = 0.01
    spread: float = 1.0
    smooth: float = 0.1

    def __post_init__(self) -> None:
        for name in ("iterations", "batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < (0 if name == "iterations" else 1):
                raise ValueError(f"PreviewOptions.{name} must be an integer >= {0 if name == 'iterations' else 1}, got {value!r}")
        for name in ("lr", "spread", "smooth"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"PreviewOptions.{name} must be finite and >= 0, got {value!r}")


def _windows(refs: np.ndarray, horizon: int) -> np.ndarray:
    """``(R, N, horizon)``: the reference over ``[k, k + horizon)`` at every sample, its last value held past the end."""
    R, N = refs.shape
    idx = np.minimum(np.arange(N)[:, None] + np.arange(horizon)[None, :], N - 1)
    return refs[:, idx]


def _features(refs: np.ndarray, horizon: int, band: tuple[float, float]) -> np.ndarray:
    """``(R, N, 4 + horizon)``: ``1, s, s^2, s^3`` of the scaled reference now, then the scaled window."""
    mid, half = 0.5 * (band[0] + band[1]), 0.5 * (band[1] - band[0])
    s = (_windows(refs, horizon) - mid) / half
    now = s[..., :1]
    return np.concatenate([np.ones_like(now), now, now ** 2, now ** 3, s], axis=-1)


def preview_horizon(models: Sequence[Any], pid: PID, band: tuple[float, float], dt: float, n: int) -> int:
    """The preview horizon ``H`` (samples) from the models: twice the time the PI loop on the ensemble takes
    to reach 63 % of a step across the band's middle half, within ``[4, n // 5]``.

    It measures how far ahead a command must act for the loop to follow (the plant's lag and dead time
    under the feedback), from the data's models, not from the references to be tracked.
    """
    lo, hi = band[0] + 0.25 * (band[1] - band[0]), band[1] - 0.25 * (band[1] - band[0])
    settle = n // 2
    ref = np.concatenate([np.full(settle, lo), np.full(n - settle, hi)])[None]
    phi = predict_closed_loop(models, pid, ref, dt).mean(axis=0)[0]
    start = float(phi[settle - 1])
    target = start + 0.63 * (hi - start)
    reached = np.nonzero(phi[settle:] >= target)[0] if hi >= start else np.nonzero(phi[settle:] <= target)[0]
    t63 = int(reached[0]) if reached.size else n - settle
    return int(min(max(2 * t63, 4), max(4, n // 5)))


def fit_preview(models: Sequence[Any], pid: PID, references: np.ndarray, dt: float, *, horizon: int,
                band: tuple[float, float], phi_range: tuple[float, float], options: PreviewOptions = PreviewOptions(),
                seed: int = 0) -> np.ndarray:
    """Train the preview weights ``(4 + horizon,)`` on ``references`` ``(R, N)`` through the ensemble (closed loop).

    Each step draws ``batch_size`` references (seeded), plans with ``u_ff = span * features @ w`` and
    descends the planner's loss (:func:`plan_feedforward`'s) in ``w``. Returns the weights of the lowest
    loss on the whole pool, checked every 25 steps and at the end (the zero start included).
    """
    _check_pid(pid)
    refs = _as_refs(references)
    params = _stack(models)
    span_u = float(pid.u_max) - float(pid.u_min)
    scale = (float(phi_range[1]) - float(phi_range[0])) / span_u
    plan = FeedforwardOptions(spread=options.spread, smooth=options.smooth)
    feats = _features(refs, horizon, band)
    w = np.zeros(feats.shape[-1])
    m1, m2 = np.zeros_like(w), np.zeros_like(w)
    b1, b2, eps = 0.9, 0.999, 1e-8
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x9E37]))

    def pool_loss(weights: np.ndarray) -> float:
        loss, _ = _loss(params, pid, span_u * feats @ weights, refs, float(dt), scale, plan)
        return float(loss.mean())

    best, best_w = pool_loss(w), w.copy()
    for step in range(1, int(options.iterations) + 1):
        pick = rng.choice(refs.shape[0], size=min(options.batch_size, refs.shape[0]), replace=False)
        f = feats[pick]
        loss, g = _loss_and_grad(params, pid, span_u * f @ w, refs[pick], float(dt), scale, plan)
        if not np.isfinite(loss).all():
            break
        grad = span_u * np.einsum("rn,rnp->p", g, f) / len(pick)
        m1 = b1 * m1 + (1 - b1) * grad
        m2 = b2 * m2 + (1 - b2) * grad * grad
        w = w - options.lr * (m1 / (1 - b1 ** step)) / (np.sqrt(m2 / (1 - b2 ** step)) + eps)
        if step % 25 == 0 or step == options.iterations:
            value = pool_loss(w)
            if value < best:
                best, best_w = value, w.copy()
    return best_w


@dataclass(eq=False)
class PreviewPI(_PIRange):
    """A PI with a feedforward learned as a function of the reference over ``[t, t + H)``.

    ``u_k = clip(u_ff,k + kp e_k + ki I_k)`` with ``u_ff,k = (u_max - u_min) f(r_k .. r_{k+H-1}) . w``:
    a cubic in the (band-scaled) reference now and a linear filter on the window ahead
    (:func:`fit_preview` trains ``w`` in closed loop on the models). Unlike :class:`FeedforwardPI`
    it needs no model at run time: the board only needs the window.

    Parameters
    ----------
    pid : PID
        The feedback (a PI).
    weights : array_like
        ``(4 + horizon,)``.
    horizon : int
        ``H``, samples of preview.
    band : tuple of float
        The reference band the features are scaled to (rad).
    dt : float
        Sample period (s).
    """

    pid: PID
    weights: np.ndarray
    horizon: int
    band: tuple[float, float]
    dt: float

    def __post_init__(self) -> None:
        _check_pid(self.pid)
        self.weights = np.array(self.weights, dtype=float)
        if isinstance(self.horizon, bool) or int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"PreviewPI.horizon must be an integer >= 1, got {self.horizon!r}")
        self.horizon = int(self.horizon)
        if self.weights.shape != (4 + self.horizon,) or not np.isfinite(self.weights).all():
            raise ValueError(f"PreviewPI.weights must be {4 + self.horizon} finite numbers (4 + horizon), got shape "
                             f"{self.weights.shape}")
        if not (self.band[0] < self.band[1]):
            raise ValueError(f"PreviewPI.band must be (low, high) with low < high, got {self.band!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"PreviewPI.dt must be a positive number of seconds, got {self.dt!r}")

    def __repr__(self) -> str:
        return (f"PreviewPI(kp={_repr.num(self.pid.kp)}, ki={_repr.num(self.pid.ki)}, horizon={self.horizon} "
                f"({_repr.num(self.horizon * self.dt)} s), dt={_repr.num(self.dt)})")

    def feedforward(self, reference: Any) -> np.ndarray:
        """``u_ff`` ``(N,)`` for a whole reference."""
        r = _as_refs(reference)
        span = self.u_max - self.u_min
        return span * (_features(r, self.horizon, self.band) @ self.weights)[0]

    def runtime(self, dt: float) -> "PreviewPIRuntime":
        """The sampled runtime; ``dt`` must be the period the weights were trained for."""
        if not math.isclose(float(dt), self.dt, rel_tol=1e-9):
            raise ValueError(f"PreviewPI was trained for dt={self.dt!r} s, the runtime asks dt={dt!r} s")
        return PreviewPIRuntime(self)


class _ReferenceFeedforwardRuntime(FeedforwardRuntime):
    """A runtime whose feedforward is a function of the reference (``controller.feedforward(reference)``): from
    :meth:`plan`'s trajectory, or, without one, from the present reference alone (:meth:`_present`)."""

    def __init__(self, controller: Any) -> None:
        self.source = controller
        self._pi = controller.pid.runtime(controller.dt)
        self._ff = np.zeros(1)
        self._k = 0
        self._planned = False

    def reset(self) -> None:
        super().reset()
        self._planned = False

    def plan(self, reference: Any) -> None:
        """The feedforward over the whole trial from its reference."""
        self._ff = self.source.feedforward(reference)
        self._k = 0
        self._planned = True

    def _present(self, reference: float) -> np.ndarray:
        raise NotImplementedError

    def step(self, phi: float, reference: float) -> float:
        if not self._planned:
            self._ff = self._present(reference)
            self._k = 0
        return self._step(phi, reference)


class PreviewPIRuntime(_ReferenceFeedforwardRuntime):
    """The sampled :class:`PreviewPI`: the reference window from :meth:`plan`'s trajectory (held past its end; the
    same as sample by sample from the window); without one, the current reference held over the window."""

    def __init__(self, controller: PreviewPI) -> None:
        super().__init__(controller)
        self.preview = controller

    def _present(self, reference: float) -> np.ndarray:
        return self.preview.feedforward(np.full(self.preview.horizon + 1, float(reference)))[:1]


# ---------------------------------------------------------------------------
# the lab engineer's feedforward: the static map's inverse, ahead by the dead time (a baseline)


@dataclass(eq=False)
class StaticInversePI(_PIRange):
    """A PI plus the feedforward a lab engineer adds to it: the static map's inverse, shifted ahead by the dead time.

    ``u_k = clip(u_ss(r_{k+d}) + kp e_k + ki I_k)``: ``u_ss`` interpolates the steady commands measured at
    ``levels`` (held flat outside them), ``d`` is the dead time in samples. :func:`fit_static_inverse`
    measures both on the rig with the PI itself. It is the scoreboard's ``pi_ff`` baseline: no model,
    no training, the reference only read ``d`` samples ahead.

    Parameters
    ----------
    pid : PID
        The feedback (a PI).
    levels : array_like
        Angles (rad), increasing, at least two.
    commands : array_like
        The steady command at each level.
    delay : int
        ``d``, samples the reference is read ahead.
    dt : float
        Sample period (s).
    """

    pid: PID
    levels: np.ndarray
    commands: np.ndarray
    delay: int
    dt: float

    def __post_init__(self) -> None:
        _check_pid(self.pid)
        self.levels, self.commands = np.array(self.levels, dtype=float), np.array(self.commands, dtype=float)
        if self.levels.ndim != 1 or self.levels.size < 2 or self.commands.shape != self.levels.shape:
            raise ValueError(f"StaticInversePI.levels and .commands must be two 1-D arrays of one length >= 2, got shapes "
                             f"{self.levels.shape} and {self.commands.shape}")
        if not (np.isfinite(self.levels).all() and np.isfinite(self.commands).all()) or (np.diff(self.levels) <= 0).any():
            raise ValueError(f"StaticInversePI.levels must be finite and increasing, .commands finite; got levels "
                             f"{self.levels.tolist()}, commands {self.commands.tolist()}")
        if isinstance(self.delay, bool) or int(self.delay) != self.delay or self.delay < 0:
            raise ValueError(f"StaticInversePI.delay must be an integer >= 0 (samples), got {self.delay!r}")
        self.delay = int(self.delay)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"StaticInversePI.dt must be a positive number of seconds, got {self.dt!r}")

    def __repr__(self) -> str:
        return (f"StaticInversePI(kp={_repr.num(self.pid.kp)}, ki={_repr.num(self.pid.ki)}, {self.levels.size} levels, "
                f"delay={self.delay} ({_repr.num(self.delay * self.dt)} s), dt={_repr.num(self.dt)})")

    def feedforward(self, reference: Any) -> np.ndarray:
        """``u_ff`` ``(N,)`` for a whole reference (its last value held past the end)."""
        r = _as_refs(reference)[0]
        ahead = r[np.minimum(np.arange(r.size) + self.delay, r.size - 1)]
        return np.interp(ahead, self.levels, self.commands)

    def runtime(self, dt: float) -> "StaticInversePIRuntime":
        """The sampled runtime; ``dt`` must be the period the delay is counted in."""
        if not math.isclose(float(dt), self.dt, rel_tol=1e-9):
            raise ValueError(f"StaticInversePI was measured at dt={self.dt!r} s, the runtime asks dt={dt!r} s")
        return StaticInversePIRuntime(self)


class StaticInversePIRuntime(_ReferenceFeedforwardRuntime):
    """The sampled :class:`StaticInversePI`: the shifted reference from :meth:`plan`'s trajectory; without one,
    the present reference (no shift)."""

    def __init__(self, controller: StaticInversePI) -> None:
        super().__init__(controller)
        self.static = controller

    def _present(self, reference: float) -> np.ndarray:
        return np.interp([float(reference)], self.static.levels, self.static.commands)


#: the level fractions of the band :func:`fit_static_inverse` holds, one tuple per trial
STATIC_LEVELS = ((0.1, 0.3, 0.5, 0.7, 0.9), (0.8, 0.6, 0.4, 0.2))


def fit_static_inverse(rig: Any, pid: PID, *, band: tuple[float, float] | None = None, duration: float = 5.0,
                       settle_fraction: float = 0.4, tolerance: float = 0.05) -> tuple["StaticInversePI | None", dict]:
    """Measure the static map and the dead time on ``rig`` with ``pid`` in the loop: :class:`StaticInversePI`.

    Runs one closed-loop trial per tuple of :data:`STATIC_LEVELS`, a staircase of constant references
    at those fractions of ``band`` (default: the rig's angle range). At each level the last
    ``settle_fraction`` of its samples gives the steady command (their mean) if the angle's mean there is
    within ``tolerance`` of the band's span of the level and its two halves' means within half that of each
    other (still moving: not settled; a PI that limit-cycles about the level still gives its mean command); the dead time is the median, over the level
    changes, of the samples from the change until the angle has moved a tenth of the step.

    Returns
    -------
    (StaticInversePI or None, dict)
        The controller (None if fewer than two levels settled: no static map to invert, the PI alone
        is the baseline then) and what was measured: ``levels``, ``commands``, ``settled`` (per level held), ``delay``
        (samples), ``delay_s``,
        ``rig_time_s``.
    """
    from .pipeline import run_trial

    _check_pid(pid)
    lo, hi = (float(rig.phi_min), float(rig.phi_max)) if band is None else (float(band[0]), float(band[1]))
    if not lo < hi:
        raise ValueError(f"fit_static_inverse: band must be (low, high) with low < high, got {(lo, hi)!r}")
    dt = float(rig.dt)
    n = int(round(duration / dt))
    span = hi - lo
    found: list[tuple[float, float]] = []
    delays: list[int] = []
    settled: list[bool] = []
    rig_time = 0.0
    for fractions in STATIC_LEVELS:
        edges = np.linspace(0, n, len(fractions) + 1).astype(int)
        values = [lo + f * span for f in fractions]
        ref = np.empty(n)
        for a, b, v in zip(edges[:-1], edges[1:], values, strict=True):
            ref[a:b] = v
        trial = run_trial(rig, controller=pid, reference=ref)
        rig_time += n * dt
        for i, (a, b, v) in enumerate(zip(edges[:-1], edges[1:], values, strict=True)):
            tail = slice(b - max(1, int(settle_fraction * (b - a))), b)
            phi_tail = trial.phi[tail]
            half = phi_tail.size // 2
            drift = abs(float(np.mean(phi_tail[half:]) - np.mean(phi_tail[:half]))) if half else 0.0
            ok = bool(abs(float(np.mean(phi_tail)) - v) <= tolerance * span and drift <= 0.5 * tolerance * span)
            settled.append(ok)
            if ok:
                found.append((v, float(np.mean(trial.u[tail]))))
            if i > 0:
                step = v - values[i - 1]
                moved = np.nonzero(np.sign(step) * (trial.phi[a:b] - trial.phi[a - 1]) > 0.1 * abs(step))[0]
                if moved.size:
                    delays.append(int(moved[0]))
    delay = int(np.median(delays)) if delays else 0
    info: dict[str, Any] = {"levels": [f[0] for f in sorted(found)], "commands": [f[1] for f in sorted(found)],
                            "settled": settled, "delay": delay, "delay_s": delay * dt, "rig_time_s": rig_time}
    if len(found) < 2:
        return None, info
    found.sort()
    return StaticInversePI(pid, np.array([f[0] for f in found]), np.array([f[1] for f in found]), delay, dt), info

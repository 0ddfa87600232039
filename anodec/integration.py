"""Time integration: fixed-step RK4 and a torchdiffeq path, behind one interface.

Conventions (see ``docs/architecture.md``):

* RK4 is the 3/8 rule, the tableau of torchdiffeq's fixed-grid ``rk4``, with
  stages at ``t_k + (0, 1/3, 2/3, 1) dt``.
* Sampled signals (a recorded input ``u``, a reference) are linearly
  interpolated between samples by default (``hold="linear"``), so they are
  continuous and adaptive solvers can integrate them too. ``hold="zoh"``
  holds each sample over its period instead, as a plant or a rig applies its
  input; the closed loop is then the sampled loop as deployed (controller
  output, the angle it sees and the reference held over each step). The
  torchdiffeq reference integrates a held signal one sample period at a time,
  so the discontinuities fall on the integration interval ends.
* Latent states start at zero.

Backends
--------
``"fast"``
    Fused numba kernels with a hand-derived reverse pass (:mod:`anodec.kernels`).
``"torch"``
    A plain RK4 loop in eager torch (slow, obviously correct).
``"torchdiffeq"``
    :func:`torchdiffeq.odeint` with any of its solvers (``method=...``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ._hold import HOLDS
from ._hold import check_hold as _check_hold

__all__ = [
    "BACKENDS",
    "HOLDS",
    "rk4_step",
    "rk4_solve",
    "linear_interpolant",
    "simulate_model",
    "simulate_closed_loop",
    "model_rollout_torchdiffeq",
    "closed_loop_rollout_torchdiffeq",
]

BACKENDS = ("fast", "torch", "torchdiffeq")


def rk4_step(f: Callable[[float, torch.Tensor], torch.Tensor], t: float, x: torch.Tensor, dt: float) -> torch.Tensor:
    """One 3/8-rule RK4 step of ``dx/dt = f(t, x)``.

    Parameters
    ----------
    f : callable
        Right-hand side ``f(t, x)``.
    t : float
        Current time.
    x : torch.Tensor
        Current state.
    dt : float
        Step.

    Returns
    -------
    torch.Tensor
        The state at ``t + dt``.
    """
    k1 = f(t, x)
    k2 = f(t + dt / 3, x + dt * k1 / 3)
    k3 = f(t + 2 * dt / 3, x + dt * (k2 - k1 / 3))
    k4 = f(t + dt, x + dt * (k1 - k2 + k3))
    return x + dt * (k1 + 3 * (k2 + k3) + k4) / 8


def rk4_solve(f: Callable[[float, torch.Tensor], torch.Tensor], x0: torch.Tensor, n_steps: int, dt: float) -> torch.Tensor:
    """Integrate ``n_steps`` RK4 steps from ``x0``; return all ``n_steps + 1`` states stacked on dim 0."""
    states = [x0]
    x = x0
    for k in range(n_steps):
        x = rk4_step(f, k * dt, x, dt)
        states.append(x)
    return torch.stack(states)


def linear_interpolant(samples: torch.Tensor, dt: float) -> Callable[[float | torch.Tensor], torch.Tensor]:
    """Piecewise-linear interpolation of ``(B, N)`` samples at ``t_k = k dt``.

    Parameters
    ----------
    samples : torch.Tensor
        ``(B, N)`` samples.
    dt : float
        Sample period.

    Returns
    -------
    callable
        ``g(t) -> (B,)``; constant beyond the last sample.
    """
    n = samples.shape[1]

    def g(t: float | torch.Tensor) -> torch.Tensor:
        position = float(t.detach() if isinstance(t, torch.Tensor) else t) / dt
        index = min(max(int(position), 0), n - 2)
        s = min(max(position - index, 0.0), 1.0)
        return samples[:, index] * (1 - s) + samples[:, index + 1] * s

    return g


def _all_finite(x: torch.Tensor) -> bool:
    """``torch.isfinite(x).all()``; through numpy for CPU float tensors (about 3 us instead of 11 us per check)."""
    if x.is_cpu and (x.dtype is torch.float32 or x.dtype is torch.float64):
        return bool(np.isfinite(x.detach().numpy()).all())
    return bool(torch.isfinite(x).all())


def _check_signal(name: str, x: torch.Tensor) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape (B, N), got {type(x).__name__}")
    if x.ndim != 2 or x.shape[1] < 2:
        raise ValueError(f"{name} must have shape (B, N) with N >= 2 samples, got {tuple(x.shape)}")
    if not _all_finite(x):
        bad = torch.nonzero(~torch.isfinite(x))[0].tolist()
        raise ValueError(f"{name} contains NaN or inf (first at batch {bad[0]}, sample {bad[1]})")
    return x


def _check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


def _odeint(f, x0: torch.Tensor, n: int, dt: float, method: str, **odeint_kwargs) -> torch.Tensor:
    """:func:`torchdiffeq.odeint` on the grid ``t_k = k dt`` (times built in float64, cast to the state dtype)."""
    from torchdiffeq import odeint

    t = (torch.arange(n, dtype=torch.float64) * dt).to(x0.dtype)
    out = odeint(f, x0, t, method=method, **odeint_kwargs)
    assert isinstance(out, torch.Tensor)  # a tensor state gives a tensor (odeint returns tuples for tuple states)
    return out


def _odeint_held(f_of_step, x0: torch.Tensor, n: int, dt: float, method: str, **odeint_kwargs) -> torch.Tensor:
    """:func:`torchdiffeq.odeint` over ``[t_k, t_k+1]`` one period at a time, ``f_of_step(k, x_k)`` the right-hand side there."""
    from torchdiffeq import odeint

    t = (torch.arange(n, dtype=torch.float64) * dt).to(x0.dtype)
    xs = [x0]
    for k in range(n - 1):
        out = odeint(f_of_step(k, xs[-1]), xs[-1], t[k:k + 2], method=method, **odeint_kwargs)
        assert isinstance(out, torch.Tensor)
        xs.append(out[-1])
    return torch.stack(xs)


def _rk4_solve_held(f_of_step, x0: torch.Tensor, n_steps: int, dt: float) -> torch.Tensor:
    """:func:`rk4_solve` with the right-hand side ``f_of_step(k, x_k)`` of each step (held signals)."""
    states = [x0]
    for k in range(n_steps):
        states.append(rk4_step(f_of_step(k, states[-1]), k * dt, states[-1], dt))
    return torch.stack(states)


def model_rollout_torchdiffeq(A1: torch.Tensor, b1: torch.Tensor, A2: torch.Tensor, b2: torch.Tensor, u: torch.Tensor,
                              dt: float, *, method: str = "rk4", hold: str = "linear", **odeint_kwargs) -> torch.Tensor:
    """The model rollout by :func:`torchdiffeq.odeint`: the reference for :func:`anodec.kernels.model_rollout`.

    ``dxi/dt = tanh(A1 [xi; u(t)] + b1)``, ``phi_hat = A2 xi + b2``, ``xi(0) = 0``,
    ``u`` linearly interpolated (:func:`linear_interpolant`), or with
    ``hold="zoh"`` held over each period (integrated one period at a time).
    Plain autograd through torchdiffeq.

    Parameters
    ----------
    A1, b1, A2, b2 : torch.Tensor
        ``(L, L+1), (L,), (1, L), (1,)``.
    u : torch.Tensor
        ``(B, N)`` input samples at ``t_k = k dt``.
    dt : float
        Sample period (and RK4 step for ``method="rk4"``).
    method : str
        torchdiffeq solver.
    hold : {"linear", "zoh"}
        How ``u`` is applied between samples.
    **odeint_kwargs
        Extra arguments to :func:`torchdiffeq.odeint`.

    Returns
    -------
    torch.Tensor
        ``(B, N)`` outputs at the sample times.
    """
    zoh = _check_hold(hold)
    batch, n = u.shape
    x0 = torch.zeros(batch, A1.shape[0], dtype=A1.dtype)
    if zoh:
        def f_of_step(k, _x):
            uk = u[:, k]
            return lambda t, xi: torch.tanh(xi @ A1[:, :-1].T + uk[:, None] * A1[:, -1] + b1)

        xs = _odeint_held(f_of_step, x0, n, dt, method, **odeint_kwargs)
        return (xs @ A2.reshape(-1)).T + b2.reshape(-1)[0]
    u_of_t = linear_interpolant(u, dt)

    def f(t, xi):  # the same expression as NeuralODEModel.rhs
        return torch.tanh(xi @ A1[:, :-1].T + u_of_t(t)[:, None] * A1[:, -1] + b1)

    xs = _odeint(f, x0, n, dt, method, **odeint_kwargs)
    return (xs @ A2.reshape(-1)).T + b2.reshape(-1)[0]


def closed_loop_rollout_torchdiffeq(mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2, ref: torch.Tensor, dt: float,
                                    u_min: float, u_max: float, *, method: str = "rk4", hold: str = "linear",
                                    anti_windup: float = 0.0, cD: torch.Tensor | None = None,
                                    anti_windup_zone: float = 0.0, **odeint_kwargs) -> tuple[torch.Tensor, torch.Tensor]:
    """The closed loop by :func:`torchdiffeq.odeint`: the reference for :func:`anodec.kernels.closed_loop_rollout`.

    Joint state ``[xi_m; xi_c]`` from zero, ``phi_hat = mA2 xi_m + mb2``,
    ``u = (u_max-u_min)(0.5 tanh(cA2 xi_c + cb2) + 0.5) + u_min`` (clamped to
    the range against rounding), ``dxi_m/dt = tanh(mA1 [xi_m; u] + mb1)``,
    ``dxi_c/dt = cA1 [xi_c; phi_hat; ref(t)] + cb1``, ref linearly interpolated.
    With ``hold="zoh"``, the sampled loop: ``u`` and ``phi_hat`` at ``t_k``
    and ``ref_k`` held over ``[t_k, t_k+1]`` (integrated one period at a time).
    ``anti_windup`` adds ``anti_windup (tanh(v) - v)`` to controller state 0,
    ``v = cA2 xi_c + cb2`` (held from ``t_k`` with ``"zoh"``; with ``anti_windup_zone = c > 0``,
    ``anti_windup (clip(v, -c, c) - v)``); ``cD`` ``(1, 2)``
    adds direct feedthrough, ``v += cD [phi_hat; ref]``.

    Returns
    -------
    phi_hat, u : torch.Tensor
        ``(B, N)`` at the sample times.
    """
    zoh = _check_hold(hold)
    batch, n = ref.shape
    lm = mA1.shape[0]
    lc = cA1.shape[0]
    r_of_t = linear_interpolant(ref, dt)

    def pre(x, phi, r):
        v = x[:, lm:] @ cA2[0] + cb2[0]
        return v if cD is None else v + cD.reshape(-1)[0] * phi + cD.reshape(-1)[1] * r

    def outputs(x, r):
        phi = x[:, :lm] @ mA2[0] + mb2[0]
        v = pre(x, phi, r)
        u = torch.clamp((u_max - u_min) * (0.5 * torch.tanh(v) + 0.5) + u_min, u_min, u_max)
        return phi, u, v

    def rhs(x, phi, u, r, v):
        dm = torch.tanh(x[:, :lm] @ mA1[:, :lm].T + u[:, None] * mA1[:, lm] + mb1)
        xc = x[:, lm:]
        dc = xc @ cA1[:, :lc].T + phi[:, None] * cA1[:, lc] + r[:, None] * cA1[:, lc + 1] + cb1
        if anti_windup:
            sat = torch.clamp(v, -anti_windup_zone, anti_windup_zone) if anti_windup_zone > 0 else torch.tanh(v)
            dc = torch.cat([dc[:, :1] + (anti_windup * (sat - v))[:, None], dc[:, 1:]], dim=1)
        return torch.cat([dm, dc], dim=1)

    def f(t, x):
        r = r_of_t(t)
        phi, u, v = outputs(x, r)
        return rhs(x, phi, u, r, v)

    def f_of_step(k, xk):
        rk = ref[:, k]
        phi, u, vk = outputs(xk, rk)
        return lambda t, x: rhs(x, phi, u, rk, vk)

    x0 = torch.zeros(batch, lm + lc, dtype=mA1.dtype)
    if zoh:
        xs = _odeint_held(f_of_step, x0, n, dt, method, **odeint_kwargs)
    else:
        xs = _odeint(f, x0, n, dt, method, **odeint_kwargs)
    phi, u, _ = outputs(xs.reshape(-1, xs.shape[-1]), ref.T.reshape(-1))
    return phi.reshape(n, batch).T, u.reshape(n, batch).T


def simulate_model(model, u: torch.Tensor, *, dt: float = 0.01, backend: str = "fast", method: str = "rk4", hold: str = "linear",
                   **odeint_kwargs) -> torch.Tensor:
    """Simulate a :class:`~anodec.models.NeuralODEModel` driven by sampled inputs.

    Parameters
    ----------
    model : NeuralODEModel
        The model.
    u : torch.Tensor
        ``(B, N)`` input samples at ``t_k = k dt``.
    dt : float
        Sample period (s); also the RK4 step.
    backend : {"fast", "torch", "torchdiffeq"}
        Integrator.
    method : str
        torchdiffeq solver (``backend="torchdiffeq"`` only).
    hold : {"linear", "zoh"}
        ``u`` linearly interpolated between samples (the paper's recipe), or
        held over each period (zero-order hold, as the plant applies it; the
        last sample then has no effect).
    **odeint_kwargs
        Extra arguments to :func:`torchdiffeq.odeint` (``rtol``, ``atol``, ``options``).

    Returns
    -------
    torch.Tensor
        ``(B, N)`` predicted angles at the sample times.
    """
    _check_backend(backend)
    zoh = _check_hold(hold)
    u = _check_signal("u", u).to(model.A1.dtype)
    batch, n = u.shape
    if backend == "fast":
        from .kernels import model_rollout

        return model_rollout(model.A1, model.b1, model.A2, model.b2, u, dt, hold=hold)
    u_of_t = linear_interpolant(u, dt)

    def f(t, xi):
        return model.rhs(xi, u_of_t(t))

    if backend == "torchdiffeq":
        return model_rollout_torchdiffeq(model.A1, model.b1, model.A2, model.b2, u, dt, method=method, hold=hold,
                                         **odeint_kwargs)
    x0 = torch.zeros(batch, model.latent_size, dtype=u.dtype)
    if zoh:
        xs = _rk4_solve_held(lambda k, _x: (lambda t, xi: model.rhs(xi, u[:, k])), x0, n - 1, dt)
    else:
        xs = rk4_solve(f, x0, n - 1, dt)
    return model.output(xs.reshape(-1, model.latent_size)).reshape(n, batch).T


def _output_weights(controller) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``(A2, b2, D)`` of the controller's output map (a controller class without ``output_weights``: its tensors)."""
    if hasattr(controller, "output_weights"):
        return controller.output_weights()
    return controller.A2, controller.b2, getattr(controller, "D", None)


def simulate_closed_loop(
    model, controller, reference: torch.Tensor, *, dt: float = 0.01, backend: str = "fast", method: str = "rk4",
    hold: str = "linear", **odeint_kwargs
) -> tuple[torch.Tensor, torch.Tensor]:
    """Simulate the closed loop of a model and a neural-ODE controller.

    The joint state ``[xi_m; xi_c]`` starts at zero. With ``hold="linear"``
    (the paper's recipe) ``u`` is a continuous function of the controller
    state and the reference is linearly interpolated between samples. With
    ``hold="zoh"`` the loop is sampled exactly as deployed
    (:class:`~anodec.controllers.NeuralControllerRuntime` on a plant that
    holds its input): ``u_k`` and ``phi_hat_k`` at ``t_k`` and ``ref_k`` are
    held over each RK4 step.

    Parameters
    ----------
    model : NeuralODEModel
        The (frozen) plant model.
    controller : NeuralODEController
        The controller.
    reference : torch.Tensor
        ``(B, N)`` reference samples (constant rows in training).
    dt : float
        Sample period and RK4 step (s).
    backend : {"fast", "torch", "torchdiffeq"}
        Integrator.
    method : str
        torchdiffeq solver (``backend="torchdiffeq"`` only).
    hold : {"linear", "zoh"}
        Continuous loop or sampled loop (see above).
    **odeint_kwargs
        Extra arguments to :func:`torchdiffeq.odeint`.

    Returns
    -------
    phi_hat, u : torch.Tensor
        ``(B, N)`` predicted angles and commands at the sample times.
    """
    _check_backend(backend)
    zoh = _check_hold(hold)
    reference = _check_signal("reference", reference).to(controller.A1.dtype)
    batch, n = reference.shape
    if backend == "fast":
        from .kernels import closed_loop_rollout

        a2, b2, d = _output_weights(controller)
        return closed_loop_rollout(
            model.A1, model.b1, model.A2, model.b2,
            controller.A1, controller.b1, a2, b2,
            reference, dt, controller.u_min, controller.u_max, hold=hold,
            anti_windup=getattr(controller, "anti_windup", 0.0), cD=d,
            anti_windup_zone=getattr(controller, "anti_windup_zone", 0.0),
        )
    ref_of_t = linear_interpolant(reference, dt)
    lm = model.latent_size

    def f(t, x):
        xi_m, xi_c = x[:, :lm], x[:, lm:]
        phi = model.output(xi_m)
        r = ref_of_t(t)
        v = controller.preactivation(xi_c, phi, r)
        u = controller.command(v)
        return torch.cat([model.rhs(xi_m, u), controller.rhs(xi_c, phi, r, v)], dim=1)

    if backend == "torchdiffeq":
        a2, b2, d = _output_weights(controller)
        return closed_loop_rollout_torchdiffeq(
            model.A1, model.b1, model.A2, model.b2,
            controller.A1, controller.b1, a2, b2,
            reference, dt, controller.u_min, controller.u_max, method=method, hold=hold,
            anti_windup=getattr(controller, "anti_windup", 0.0), cD=d,
            anti_windup_zone=getattr(controller, "anti_windup_zone", 0.0), **odeint_kwargs,
        )
    x0 = torch.zeros(batch, lm + controller.latent_size, dtype=reference.dtype)
    if zoh:
        def f_of_step(k, xk):
            phi, r = model.output(xk[:, :lm]), reference[:, k]
            v = controller.preactivation(xk[:, lm:], phi, r)
            u = controller.command(v)
            return lambda t, x: torch.cat([model.rhs(x[:, :lm], u), controller.rhs(x[:, lm:], phi, r, v)], dim=1)

        xs = _rk4_solve_held(f_of_step, x0, n - 1, dt)
    else:
        xs = rk4_solve(f, x0, n - 1, dt)
    flat = xs.reshape(-1, xs.shape[-1])
    phi_flat = model.output(flat[:, :lm])
    u = controller.output(flat[:, lm:], phi_flat, reference.T.reshape(-1)).reshape(n, batch).T
    return phi_flat.reshape(n, batch).T, u

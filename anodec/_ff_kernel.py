"""Compiled forward and adjoint of the feedforward planner's loop (:mod:`anodec.feedforward`).

One lane is one model of the ensemble tracking one reference with ``clip(u_ff + PI)``, the
command held over each period and the model integrated by one RK4 step (the 3/8 rule) per period (the same
loop as :func:`anodec.feedforward._rollout`, the float64 torch reference the tests compare
with). :func:`rollout` returns the angles and what the adjoint needs; :func:`adjoint` turns
the loss's gradient with respect to the angles into its gradient with respect to ``u_ff``,
recomputing each RK4 step's stages from the stored state. The anti-windup's hold decision
is treated as a constant (as ``torch.where`` on a detached mask does).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from ._engine import _compiler  # noqa: F401 - points numba's cache at a writable folder before the decorators below

__all__ = ["rollout", "adjoint"]

_JIT: dict[str, Any] = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def _f(W, bu, b1, z, u, out):  # pragma: no cover - compiled
    L = z.size
    for i in range(L):
        acc = b1[i] + bu[i] * u
        for j in range(L):
            acc += W[i, j] * z[j]
        out[i] = np.tanh(acc)


@njit(**_JIT)
def _stages(W, bu, b1, x, u, h, z, k1, k2, k3, k4):  # pragma: no cover - compiled
    """The four slopes of one 3/8-rule RK4 step (the package's RK4, :func:`anodec.integration.rk4_step`)."""
    L = x.size
    _f(W, bu, b1, x, u, k1)
    for i in range(L):
        z[i] = x[i] + h * k1[i] / 3.0
    _f(W, bu, b1, z, u, k2)
    for i in range(L):
        z[i] = x[i] + h * (k2[i] - k1[i] / 3.0)
    _f(W, bu, b1, z, u, k3)
    for i in range(L):
        z[i] = x[i] + h * (k1[i] - k2[i] + k3[i])
    _f(W, bu, b1, z, u, k4)


@njit(**_JIT)
def rollout(W, bu, b1, c, d, refs, ff, kp, ki, lo, hi, dt, anti_windup):  # pragma: no cover - compiled
    """Angles ``(E, R, N)``, states ``(E, R, N, L)``, commands and the saturation and integration masks ``(E, R, N)``."""
    E, L = bu.shape
    R, N = refs.shape
    phi = np.empty((E, R, N))
    xs = np.empty((E, R, N, L))
    lin = np.zeros((E, R, N))  # 1 where the command is not clipped
    integ = np.zeros((E, R, N))  # 1 where the integral advances
    us = np.empty((E, R, N))
    k1 = np.empty(L)
    k2 = np.empty(L)
    k3 = np.empty(L)
    k4 = np.empty(L)
    z = np.empty(L)
    h = dt
    for m in range(E):
        for r in range(R):
            x = np.zeros(L)  # a fresh array per lane: xs[m, r, k] = x copies it
            integral = 0.0
            for k in range(N):
                xs[m, r, k] = x
                y = d[m]
                for i in range(L):
                    y += c[m, i] * x[i]
                phi[m, r, k] = y
                e = refs[r, k] - y
                v = ff[r, k] + kp * e + ki * integral
                u = v
                if v > hi:
                    u = hi
                elif v < lo:
                    u = lo
                else:
                    lin[m, r, k] = 1.0
                us[m, r, k] = u
                held = anti_windup and ((v > hi and e > 0) or (v < lo and e < 0))
                if not held:
                    integ[m, r, k] = 1.0
                    integral += e * dt
                if k == N - 1:
                    break
                _stages(W[m], bu[m], b1[m], x, u, h, z, k1, k2, k3, k4)
                for i in range(L):
                    x[i] += h * (k1[i] + 3.0 * (k2[i] + k3[i]) + k4[i]) / 8.0
    return phi, xs, us, lin, integ


@njit(**_JIT)
def _stage_vjp(W, bu, a, lam_k, lam_z, lam_u_acc):  # pragma: no cover - compiled
    """For ``a = tanh(W z + bu u + b1)``: add ``W^T (lam_k (1 - a^2))`` to ``lam_z``; return ``lam_u_acc + bu . (...)``."""
    L = a.size
    for i in range(L):
        g = lam_k[i] * (1.0 - a[i] * a[i])
        lam_u_acc += bu[i] * g
        for j in range(L):
            lam_z[j] += W[i, j] * g
    return lam_u_acc


@njit(**_JIT)
def adjoint(W, bu, b1, c, kp, ki, dt, xs, us, lin, integ, g):  # pragma: no cover - compiled
    """``dLoss/du_ff`` ``(E, R, N)`` per lane, from ``g = dLoss/dphi`` ``(E, R, N)`` and :func:`rollout`'s outputs."""
    E, L = bu.shape
    R, N = g.shape[1], g.shape[2]
    grad = np.zeros((E, R, N))
    a1 = np.empty(L)
    a2 = np.empty(L)
    a3 = np.empty(L)
    a4 = np.empty(L)
    z = np.empty(L)
    lz = np.empty(L)
    lk1 = np.empty(L)
    lk2 = np.empty(L)
    lk3 = np.empty(L)
    lk4 = np.empty(L)
    new_lam_x = np.empty(L)
    h = dt
    for m in range(E):
        Wm, bum, b1m = W[m], bu[m], b1[m]
        for r in range(R):
            lam_x = np.zeros(L)  # dLoss/dxi_{k+1}
            lam_i = 0.0  # dLoss/dI_{k+1}
            for k in range(N - 1, -1, -1):
                x = xs[m, r, k]
                lam_u = 0.0
                new_lam_x[:] = lam_x
                if k < N - 1:
                    u = us[m, r, k]  # the RK4 stages of step k, recomputed from the stored state
                    _stages(Wm, bum, b1m, x, u, h, z, a1, a2, a3, a4)
                    for i in range(L):
                        lk1[i] = (h / 8.0) * lam_x[i]
                        lk2[i] = (3.0 * h / 8.0) * lam_x[i]
                        lk3[i] = (3.0 * h / 8.0) * lam_x[i]
                        lk4[i] = (h / 8.0) * lam_x[i]
                    lz[:] = 0.0  # stage 4 at x + h (k1 - k2 + k3)
                    lam_u = _stage_vjp(Wm, bum, a4, lk4, lz, lam_u)
                    for i in range(L):
                        new_lam_x[i] += lz[i]
                        lk1[i] += h * lz[i]
                        lk2[i] -= h * lz[i]
                        lk3[i] += h * lz[i]
                    lz[:] = 0.0  # stage 3 at x + h (k2 - k1 / 3)
                    lam_u = _stage_vjp(Wm, bum, a3, lk3, lz, lam_u)
                    for i in range(L):
                        new_lam_x[i] += lz[i]
                        lk2[i] += h * lz[i]
                        lk1[i] -= (h / 3.0) * lz[i]
                    lz[:] = 0.0  # stage 2 at x + h k1 / 3
                    lam_u = _stage_vjp(Wm, bum, a2, lk2, lz, lam_u)
                    for i in range(L):
                        new_lam_x[i] += lz[i]
                        lk1[i] += (h / 3.0) * lz[i]
                    lz[:] = 0.0
                    lam_u = _stage_vjp(Wm, bum, a1, lk1, lz, lam_u)
                    for i in range(L):
                        new_lam_x[i] += lz[i]
                else:
                    new_lam_x[:] = 0.0
                dv = lam_u * lin[m, r, k]
                grad[m, r, k] = dv
                de = kp * dv + lam_i * integ[m, r, k] * dt
                dphi = g[m, r, k] - de
                lam_i = lam_i + ki * dv
                for i in range(L):
                    new_lam_x[i] += dphi * c[m, i]
                lam_x[:] = new_lam_x
    return grad

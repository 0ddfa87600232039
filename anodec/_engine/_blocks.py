"""The building blocks the compiled entry points are made of: the vectorising tanh and the RK4 stage helpers.

Each helper is compiled on its own with the ``alwaysinline`` pipeline
(``_INLINE``) and inlined by LLVM into every entry point that calls it
(:mod:`anodec._engine.model`, :mod:`anodec._engine.closed_loop`); ``_tanh`` is
inlined at numba-IR level. They work on one chunk of ``nl`` lanes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types
from numba.extending import intrinsic, overload

from ._compiler import _INLINE, stamped_njit
from .layout import _F0, _H, _H3, _H8, _H38, _ONE

__all__ = ["tanh_kernel"]


# --------------------------------------------------------------------------
# tanh that vectorises (no SVML needed)
# --------------------------------------------------------------------------
def _tanh(x):
    """tanh(x); numba specialises it per dtype (see :func:`_tanh_impl`)."""
    return math.tanh(x)


def _make_tanh(T, m: int, n: int, clamp: float):
    """Build the dtype-specific tanh: m squarings, n Taylor terms, |x| clamp."""
    one, two, cl, sc = T(1.0), T(2.0), T(clamp), T(2.0 / 2.0**m)
    c = [T(1.0 / (j + 2)) for j in range(n - 1)]
    # Straight-line code (no tuple loop) so LLVM vectorises it.
    src = ["def impl(x):", "    a = min(abs(x), cl)", "    r = a * sc", "    p = one"]
    src += [f"    p = one + r * c{j} * p" for j in range(n - 2, -1, -1)]
    src += ["    e = r * p"] + ["    e = e * (e + two)"] * m
    src += ["    return math.copysign(e / (e + two), x)"]
    env = dict(math=math, one=one, two=two, cl=cl, sc=sc, **{f"c{j}": v for j, v in enumerate(c)})
    exec("\n".join(src), env)  # noqa: S102 - fixed, local source
    return env["impl"]


_TANH32 = _make_tanh(np.float32, 6, 7, 9.0)  # r <= 0.28, truncation 3e-9 (rel.)
_TANH64 = _make_tanh(np.float64, 9, 9, 20.0)  # r <= 0.078, truncation 3e-17 (rel.)


@overload(_tanh, inline="always", jit_options=dict(fastmath=True))
def _tanh_impl(x):
    """tanh(x) = e / (e + 2) with e = expm1(2|x|), by halving and squaring.

    expm1 of the reduced argument r = 2|x| / 2^m comes from its Taylor series
    (relative accuracy, no cancellation near 0); each squaring
    e <- e (e + 2) maps expm1(r) to expm1(2r) and keeps relative accuracy.
    |x| is clamped where tanh rounds to 1 in the dtype.
    """
    if x == types.float32:
        return _TANH32
    if x == types.float64:
        return _TANH64
    return None


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma``), for three floats of one dtype.

    What LLVM's x86 backend makes of ``a * b + c`` under ``fastmath`` when the
    product has no other use (it contracts the pair into one FMA instruction),
    written out so that the SLP vectoriser cannot separate the two: where it
    packs the lanes' products and sums into different vectors (a shuffle in
    between), the backend leaves them unfused and the bits change (see
    :mod:`anodec._engine.closed_loop`).
    """
    if not (isinstance(a, types.Float) and a == b == c):
        return None

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return a(a, b, c), codegen


@stamped_njit(cache=True, fastmath=True, error_model="numpy")
def tanh_kernel(x, out):
    """Elementwise :func:`_tanh` (for tests)."""
    for i in range(x.shape[0]):
        out[i] = _tanh(x[i])


# --------------------------------------------------------------------------
# shared stage helpers (one chunk; nl lanes)
# --------------------------------------------------------------------------
@stamped_njit(**_INLINE)
def _stage_input(Xc, Kc, k, s, y, nx, cs, nl):
    """Stage-s input of the 3/8 rule from x_k = Xc[k] and the slopes Kc[k] (4, nx, W)."""
    h = cs[_H]
    h3 = cs[_H3]
    if s == 0:
        for i in range(nx):
            for b in range(nl):
                y[i, b] = Xc[k, i, b]
    elif s == 1:
        for i in range(nx):
            for b in range(nl):
                y[i, b] = Xc[k, i, b] + h3 * Kc[k, 0, i, b]
    elif s == 2:
        for i in range(nx):
            for b in range(nl):
                y[i, b] = Xc[k, i, b] + (h * Kc[k, 1, i, b] - h3 * Kc[k, 0, i, b])
    else:
        for i in range(nx):
            for b in range(nl):
                y[i, b] = Xc[k, i, b] + h * (Kc[k, 0, i, b] - Kc[k, 1, i, b] + Kc[k, 2, i, b])


@stamped_njit(**_INLINE)
def _interp(sT, k, s, out, cs, nl):
    """Signal at t_k + f_s dt, linear between samples k and k+1 (f_s = 0: held); sT (N, W)."""
    f = cs[_F0 + s]
    g = cs[_ONE] - f
    for b in range(nl):
        out[b] = g * sT[k, b] + f * sT[k + 1, b]


@stamped_njit(**_INLINE)
def _interp_adj(gT, k, s, g, cs, nl):
    """Adjoint of :func:`_interp`: scatter g into gT rows k, k+1."""
    f = cs[_F0 + s]
    q = cs[_ONE] - f
    for b in range(nl):
        gT[k, b] += q * g[b]
        gT[k + 1, b] += f * g[b]


@stamped_njit(**_INLINE)
def _rk4_combine(Xc, Kc, k, nx, cs, nl):
    """x_{k+1} = x_k + dt/8 (k1 + 3 k2 + 3 k3 + k4)."""
    h8 = cs[_H8]
    h38 = cs[_H38]
    for i in range(nx):
        for b in range(nl):
            Xc[k + 1, i, b] = Xc[k, i, b] + (h8 * (Kc[k, 0, i, b] + Kc[k, 3, i, b]) + h38 * (Kc[k, 1, i, b] + Kc[k, 2, i, b]))


@stamped_njit(**_INLINE)
def _seed_slopes(lam, gx, gk, nx, cs, nl):
    """Cotangents of x_k and of the four slopes from that of x_{k+1}."""
    h8 = cs[_H8]
    h38 = cs[_H38]
    for i in range(nx):
        for b in range(nl):
            g = lam[i, b]
            gx[i, b] = g
            gk[0, i, b] = h8 * g
            gk[1, i, b] = h38 * g
            gk[2, i, b] = h38 * g
            gk[3, i, b] = h8 * g


@stamped_njit(**_INLINE)
def _push(gx, gk, j, s, v, cs, nl):
    """Add a stage-input cotangent v (row j) to x and to the slopes it was built from."""
    h = cs[_H]
    h3 = cs[_H3]
    if s == 3:
        for b in range(nl):
            gx[j, b] += v[b]
            gk[0, j, b] += h * v[b]
            gk[1, j, b] -= h * v[b]
            gk[2, j, b] += h * v[b]
    elif s == 2:
        for b in range(nl):
            gx[j, b] += v[b]
            gk[1, j, b] += h * v[b]
            gk[0, j, b] -= h3 * v[b]
    elif s == 1:
        for b in range(nl):
            gx[j, b] += v[b]
            gk[0, j, b] += h3 * v[b]
    else:
        for b in range(nl):
            gx[j, b] += v[b]


@stamped_njit(**_INLINE)
def _tanh_layer(W, bias, y, us, Kc, k, s, L, z, nl):
    """Kc[k, s, i] = tanh(bias[i] + W[i, :L] y + W[i, L] us) for one chunk; z (L*W) scratch."""
    for i in range(L):
        wu = W[i, L]
        bi = bias[i]
        o = i * nl
        for b in range(nl):
            z[o + b] = bi + wu * us[b]
    for j in range(L):
        for i in range(L):
            wij = W[i, j]
            o = i * nl
            for b in range(nl):
                z[o + b] += wij * y[j, b]
    # one long runtime-length loop: the loop vectoriser handles the tanh chain
    for q in range(L * nl):
        z[q] = _tanh(z[q])
    for i in range(L):
        o = i * nl
        for b in range(nl):
            Kc[k, s, i, b] = z[o + b]


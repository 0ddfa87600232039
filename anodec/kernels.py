"""Fast fused RK4 rollouts with a hand-derived reverse pass.

The two training rollouts of ANODEC (the model on recorded inputs, and the
closed loop of model and controller) are written here as single numba kernels
with a discrete adjoint through the four RK4 stages, wrapped as
:class:`torch.autograd.Function` objects. Gradients are those of the discrete
RK4 solution (what backprop through torchdiffeq's fixed-grid ``rk4`` gives),
not of a continuous adjoint. The torchdiffeq reference they are tested
against is :func:`anodec.integration.model_rollout_torchdiffeq` /
:func:`anodec.integration.closed_loop_rollout_torchdiffeq`.

Conventions (binding, ``docs/architecture.md``):

* RK4 is the 3/8 rule (torchdiffeq's ``rk4`` / ``rk4_alt_step_func``), stages at
  ``t_k + (0, 1/3, 2/3, 1) dt``.
* Sampled signals (``u``, ``ref``) are linearly interpolated at stage times
  (``hold="linear"``), or held at sample k over step k (``hold="zoh"``: the
  interpolation weights in the constant vector are all zero; in the closed
  loop, ``u`` and ``phi`` are then also held at their stage-0 values, the
  sampled loop as deployed). Both holds run the same compiled entry points.
* Latent states start at zero; outputs are returned at the grid points.

Implementation notes
--------------------
* Layout is ``[chunk, ..., variable, lane]``: trajectories are the innermost,
  unit-stride dimension, so every inner loop is a SIMD loop over trajectories.
  A batch is cut into chunks of a fixed lane width that depends only on the
  batch size (:func:`_layout`), never on the number of threads; lanes are
  zero-padded. Padded lanes get zero output cotangents, so they add exactly
  nothing to the gradients.
* **One self-contained machine-code function per entry point.** Every helper
  is inlined at numba-IR level (``inline="always"``) into the four entry
  points (model forward/backward, closed loop forward/backward), which are
  built per lane width by a factory (the width is a closure constant, so the
  lane loops have a compile-time trip count and are fully unrolled and
  SLP-vectorised). The compiled code calls no other numba function. This is
  what makes results independent of the compile state: with helpers compiled
  as separate numba functions, each caller's object code carried its own
  (``linkonce_odr``) copy of every non-inlined helper, re-optimised in the
  caller's module, while the JIT linker resolves calls to the first
  definition of a symbol it has loaded. A process that compiled the kernels
  ran the helpers' stand-alone compilations, a process that loaded them from
  numba's cache ran the copies inside the cached entry object, and under
  ``fastmath`` the two are not bit-identical (issue 12, item 7).
* The entry points are compiled with ``noalias`` array arguments (scratch
  rows are separate arguments, allocated by the Python wrappers) and without
  numba's reference counting (they allocate nothing): with either missing,
  LLVM leaves the loops scalar or atomic incref/decref pairs dominate
  (measured 3-4x slower).
* ``tanh`` is a branch-free ``expm1`` by argument halving and squaring
  (:func:`_tanh`, specialised per dtype). numba's ``math.tanh`` is a scalar
  libm call that blocks vectorisation unless Intel SVML is installed; this one
  vectorises and is accurate to <= 7 ulp in float64 and float32.
* Work buffers are pooled per shape and dtype, so a training loop allocates
  nothing large after its first step.
* Compilation is lazy: an entry point is built and compiled the first time a
  rollout needs its (kind, lane width, dtype); numba's on-disk cache keeps
  it (``cache=True``). When the package folder is not writable, the cache
  goes to a user cache folder (see :func:`_ensure_cache_dir`). The
  closed-loop kernels a design needs next compile in the background while
  its model trains, in a separate process when the cache is writable
  (:func:`_prefetch_closed_loop`).
* Weight gradients are accumulated per lane and reduced once at the end (in
  float64, over chunks and lanes in a fixed order).
* Chunks can be split over threads (:func:`set_num_threads`, default 1); the
  kernels release the GIL. Since the chunking does not depend on the number
  of threads, results are bit-identical for any thread count.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from numba import njit, types
from numba.core import lowering as _lowering
from numba.core.compiler import Compiler, DefaultPassBuilder
from numba.core.compiler_machinery import register_pass
from numba.core.typed_passes import NativeLowering
from numba.extending import overload

from ._folding import fold_linear_rk4  # re-exported: the deployed controller step lives there
from ._hold import HOLDS
from ._hold import check_hold as _check_hold


def _writable(folder: str) -> bool:
    """Whether files can be created in ``folder`` (created if missing), tested by creating one."""
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return False
    return True


_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def _ensure_cache_dir() -> str | None:
    """Point numba's cache at a user-writable folder if the package folder is read-only.

    numba writes its cache next to the source file (``anodec/__pycache__``).
    Unless ``NUMBA_CACHE_DIR`` is set, when that folder cannot be written (a
    read-only site-packages or image) the cache goes to
    ``$XDG_CACHE_HOME/anodec/numba`` (default ``~/.cache/anodec/numba``):
    ``NUMBA_CACHE_DIR`` is set for this process (and numba's config, if numba
    is already imported).

    Returns
    -------
    str or None
        The folder chosen, or None when numba's default (or the user's
        ``NUMBA_CACHE_DIR``) is kept.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(os.path.join(_PACKAGE_DIR, "__pycache__")):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    folder = os.path.join(base, "anodec", "numba")
    os.environ["NUMBA_CACHE_DIR"] = folder
    config = sys.modules.get("numba.core.config")
    if config is not None:
        config.CACHE_DIR = folder
    return folder


_ensure_cache_dir()  # before the first @njit(cache=True): numba picks its cache folder at decoration


__all__ = [
    "model_rollout",
    "closed_loop_rollout",
    "fold_linear_rk4",
    "set_num_threads",
    "get_num_threads",
    "warmup",
    "LANES",
    "HOLDS",
]


class _NoAliasCompiler(Compiler):
    """numba's default pipeline with ``noalias`` on array arguments.

    Without it LLVM must assume any two arrays may overlap and the SLP
    vectoriser leaves the fixed-width lane loops scalar (about 4x slower).
    Every kernel below is only ever called with distinct (or disjoint, or
    read-only) arrays, which is what ``noalias`` promises.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.state.flags.noalias = True


class _AlwaysInlineLower(_lowering.Lower):
    """Lowering that marks the function ``alwaysinline`` for LLVM."""

    def post_lower(self):
        super().post_lower()
        self.function.attributes.add("alwaysinline")


@register_pass(mutates_CFG=True, analysis_only=False)
class _AlwaysInlineNativeLowering(NativeLowering):
    _name = "anodec_alwaysinline_native_lowering"

    @property
    def lowering_class(self):
        return _AlwaysInlineLower


class _HelperCompiler(_NoAliasCompiler):
    """The ``noalias`` pipeline, and the function is marked ``alwaysinline`` for LLVM.

    The helpers are compiled on their own (with ``noalias`` arguments and a
    runtime lane count, so LLVM vectorises them in isolation) and LLVM then
    inlines them into every entry point that links them, without exception:
    the entry point's machine code calls no other numba function, so what it
    computes cannot depend on which copy of a helper the JIT linker binds a
    call to (see the module notes).
    """

    def define_pipelines(self):
        pm = DefaultPassBuilder.define_nopython_pipeline(self.state)
        pm.passes = [(_AlwaysInlineNativeLowering, d) if p is NativeLowering else (p, d) for p, d in pm.passes]
        pm.finalize()
        return [pm]


# Entry points: compiled, cached, GIL released, no reference counting (they
# allocate nothing; otherwise every array view costs an atomic incref/decref
# pair inside the stage loop: measured ~45% of the time).
_JIT = dict(cache=True, fastmath=True, nogil=True, error_model="numpy", boundscheck=False,
            pipeline_class=_NoAliasCompiler, _nrt=False)
# Helpers: inlined into the entry points at numba-IR level, never compiled on
# their own (see the module notes: self-contained entry points).
_INLINE = dict(cache=True, fastmath=True, nogil=True, error_model="numpy", boundscheck=False,
               pipeline_class=_HelperCompiler, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)

#: Lane padding quantum (one AVX register of float32).
LANES = 8

# Layout of the per-call constant vector ``cs`` (cast to the input dtype so
# float32 kernels never promote to float64 through Python float literals).
# ``_F0.._F3`` are the interpolation weights of sample k+1 at the four stages
# (the stage times / dt for linear interpolation, all zero for a zero-order
# hold); ``_HOLD`` is 1 in the sampled closed loop (controller output and the
# angle it sees held over the step, see :func:`closed_loop_rollout`), else 0.
# ``_AW`` is the back-calculation anti-windup gain on the controller's state 0
# (``dxi_0/dt += aw (tanh(v) - v)``, ``v`` the output pre-activation; 0: off);
# ``_AWC`` > 0 replaces ``tanh(v)`` there by ``clip(v, -AWC, AWC)`` (the leak-free form),
# with ``_AWT = tanh(AWC)``: the kernels test ``|tanh(v)| > AWT``, which forward and
# reverse pass both hold, so they take the same branch (in float32 tanh rounds to 1 from
# about |v| = 9, so a zone that wide never acts there, where the torch reference would clip).
# The form is a separate compiled entry point (``"cfz"``, ``"cbz"``), chosen in Python.
# ``_FT`` is 1 when the controller output has direct feedthrough of phi and ref
# (``v = cA2 xi_c + d0 phi + d1 ref + cb2``), else 0.
_H, _H3, _H8, _H38, _F0, _F1, _F2, _F3, _ONE, _C0, _C1, _ZERO, _HOLD, _AW, _FT, _AWC, _AWT = range(17)
_NCS = 17

def _consts(dt: float, dtype: np.dtype, c0: float = 0.0, c1: float = 0.0, zoh: bool = False,
            aw: float = 0.0, ft: bool = False, awz: float = 0.0) -> np.ndarray:
    cs = np.zeros(_NCS, dtype=np.float64)
    cs[_H] = dt
    cs[_H3] = dt / 3.0
    cs[_H8] = dt / 8.0
    cs[_H38] = 3.0 * dt / 8.0
    if not zoh:  # zoh: all zero, every stage sees sample k
        cs[_F0], cs[_F1], cs[_F2], cs[_F3] = 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0  # stage times / dt
    cs[_ONE] = 1.0
    cs[_C0] = c0
    cs[_C1] = c1
    cs[_HOLD] = 1.0 if zoh else 0.0
    cs[_AW] = aw
    cs[_FT] = 1.0 if ft else 0.0
    cs[_AWC] = awz
    cs[_AWT] = math.tanh(awz)
    return cs.astype(dtype)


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


@njit(cache=True, fastmath=True, error_model="numpy")
def tanh_kernel(x, out):
    """Elementwise :func:`_tanh` (for tests)."""
    for i in range(x.shape[0]):
        out[i] = _tanh(x[i])


# --------------------------------------------------------------------------
# shared stage helpers (one chunk; nl lanes)
# --------------------------------------------------------------------------
@njit(**_INLINE)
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


@njit(**_INLINE)
def _interp(sT, k, s, out, cs, nl):
    """Signal at t_k + f_s dt, linear between samples k and k+1 (f_s = 0: held); sT (N, W)."""
    f = cs[_F0 + s]
    g = cs[_ONE] - f
    for b in range(nl):
        out[b] = g * sT[k, b] + f * sT[k + 1, b]


@njit(**_INLINE)
def _interp_adj(gT, k, s, g, cs, nl):
    """Adjoint of :func:`_interp`: scatter g into gT rows k, k+1."""
    f = cs[_F0 + s]
    q = cs[_ONE] - f
    for b in range(nl):
        gT[k, b] += q * g[b]
        gT[k + 1, b] += f * g[b]


@njit(**_INLINE)
def _rk4_combine(Xc, Kc, k, nx, cs, nl):
    """x_{k+1} = x_k + dt/8 (k1 + 3 k2 + 3 k3 + k4)."""
    h8 = cs[_H8]
    h38 = cs[_H38]
    for i in range(nx):
        for b in range(nl):
            Xc[k + 1, i, b] = Xc[k, i, b] + (h8 * (Kc[k, 0, i, b] + Kc[k, 3, i, b]) + h38 * (Kc[k, 1, i, b] + Kc[k, 2, i, b]))


@njit(**_INLINE)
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


@njit(**_INLINE)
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


@njit(**_INLINE)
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


# --------------------------------------------------------------------------
# model rollout: dxi/dt = tanh(W [xi; u] + b1), phi = a2 . xi + b2
# --------------------------------------------------------------------------


@njit(**_INLINE)
def _cl_scalars(y, ma2, mb2, ca2, cb2, cd, rs, L, Lc, ph, tn, us, pv, cs, nl):
    """phi, tanh(controller pre-activation) (pre-activation in pv) and u at a stage input y (one chunk).

    With feedthrough (``cs[_FT]``) the pre-activation adds ``cd[0] phi + cd[1] rs``.
    """
    c0 = cs[_C0]
    c1 = cs[_C1]
    for b in range(nl):
        ph[b] = mb2[0]
        tn[b] = cb2[0]
    for i in range(L):
        ai = ma2[i]
        for b in range(nl):
            ph[b] += ai * y[i, b]
    for i in range(Lc):
        ci = ca2[i]
        for b in range(nl):
            tn[b] += ci * y[L + i, b]
    if cs[_FT] != cs[_ZERO]:
        d0 = cd[0]
        d1 = cd[1]
        for b in range(nl):
            tn[b] += d0 * ph[b] + d1 * rs[b]
    for b in range(nl):
        pv[b] = tn[b]
    for b in range(nl):
        tn[b] = _tanh(tn[b])
    for b in range(nl):
        us[b] = c0 + c1 * tn[b]


def _make_model_fwd(fixed: int):
    """Build the forward model rollout entry point for lane width ``fixed`` (0: runtime width)."""

    def model_fwd(W, b1, a2, b2, uT, cs, X, K, phiT, c_lo, c_hi,
            y, us, z):
        """Forward model rollout of chunks [c_lo, c_hi).

        uT (C, N, W) inputs; fills X (C, N, L, W) grid states,
        K (C, N-1, 4, L, W) stage slopes and phiT (C, N, W) outputs. ``nl``
        is the lane count W (a compile-time constant unless ``fixed`` is 0,
        see :func:`_layout`).
        """
        if fixed == 0:
            nl = X.shape[3]
        else:  # an int64, not a literal: the helpers compile once, for a runtime width
            nl = fixed + 0 * X.shape[3]
        N = uT.shape[1]
        L = W.shape[0]
        for c in range(c_lo, c_hi):
            Xc = X[c]
            Kc = K[c]
            uc = uT[c]
            for i in range(L):
                for b in range(nl):
                    Xc[0, i, b] = cs[_ZERO]
            for k in range(N - 1):
                for s in range(4):
                    _stage_input(Xc, Kc, k, s, y, L, cs, nl)
                    _interp(uc, k, s, us, cs, nl)
                    _tanh_layer(W, b1, y, us, Kc, k, s, L, z, nl)
                _rk4_combine(Xc, Kc, k, L, cs, nl)
            ph = phiT[c]
            for k in range(N):
                for b in range(nl):
                    ph[k, b] = b2[0]
                for i in range(L):
                    ai = a2[i]
                    for b in range(nl):
                        ph[k, b] += ai * Xc[k, i, b]

    return njit(**_JIT)(model_fwd)


def _make_model_bwd(fixed: int):
    """Build the discrete adjoint of the model rollout entry point for lane width ``fixed`` (0: runtime width)."""

    def model_bwd(W, a2, uT, cs, X, K, gphiT, want_u, gW, gb1, ga2, gb2, guT, c_lo, c_hi,
            lam, gx, gk, y, dz, v, us, gu):
        """Discrete adjoint of :func:`_model_fwd` for chunks [c_lo, c_hi).

        Per-lane gradients (zeroed here): gW (C, L, L+1, W), gb1 (C, L, W),
        ga2 (C, L, W), gb2 (C, W); if ``want_u`` also guT (C, N, W).
        """
        if fixed == 0:
            nl = X.shape[3]
        else:  # an int64, not a literal: the helpers compile once, for a runtime width
            nl = fixed + 0 * X.shape[3]
        N = uT.shape[1]
        L = W.shape[0]
        one = cs[_ONE]
        zero = cs[_ZERO]
        for c in range(c_lo, c_hi):
            Xc = X[c]
            Kc = K[c]
            uc = uT[c]
            gp = gphiT[c]
            gWc = gW[c]
            gb1c = gb1[c]
            ga2c = ga2[c]
            gb2c = gb2[c]
            gWc[...] = zero
            gb1c[...] = zero
            ga2c[...] = zero
            gb2c[...] = zero
            if want_u:
                guc = guT[c]
                guc[...] = zero
            else:
                guc = guT[0]
            for i in range(L):
                for b in range(nl):
                    lam[i, b] = zero
            for k in range(N - 1, -1, -1):
                if k < N - 1:
                    _seed_slopes(lam, gx, gk, L, cs, nl)
                    for s in range(3, -1, -1):
                        _stage_input(Xc, Kc, k, s, y, L, cs, nl)
                        _interp(uc, k, s, us, cs, nl)
                        for i in range(L):
                            for b in range(nl):
                                kk = Kc[k, s, i, b]
                                dz[i, b] = gk[s, i, b] * (one - kk * kk)
                        for i in range(L):
                            for j in range(L):
                                for b in range(nl):
                                    gWc[i, j, b] += dz[i, b] * y[j, b]
                            for b in range(nl):
                                gWc[i, L, b] += dz[i, b] * us[b]
                                gb1c[i, b] += dz[i, b]
                        if want_u:
                            for b in range(nl):
                                gu[b] = zero
                            for i in range(L):
                                wu = W[i, L]
                                for b in range(nl):
                                    gu[b] += wu * dz[i, b]
                            _interp_adj(guc, k, s, gu, cs, nl)
                        for j in range(L):
                            for b in range(nl):
                                v[b] = zero
                            for i in range(L):
                                wij = W[i, j]
                                for b in range(nl):
                                    v[b] += wij * dz[i, b]
                            _push(gx, gk, j, s, v, cs, nl)
                else:
                    for i in range(L):
                        for b in range(nl):
                            gx[i, b] = zero
                # output phi_k = a2 . x_k + b2
                for b in range(nl):
                    gb2c[b] += gp[k, b]
                for i in range(L):
                    ai = a2[i]
                    for b in range(nl):
                        g = gp[k, b]
                        lam[i, b] = gx[i, b] + ai * g
                        ga2c[i, b] += g * Xc[k, i, b]

    return njit(**_JIT)(model_bwd)


def _make_cl_fwd(fixed: int, zone: bool = False):
    """Build the forward closed-loop rollout entry point for lane width ``fixed`` (0: runtime width).

    ``zone``: the leak-free anti-windup form (``_AWC``), a separate entry point, so that the
    other one compiles exactly as before it existed (``fastmath``: any new branch in the loop
    could change its instruction selection, and with it the rounding of every result).
    """

    def cl_fwd(mW, mb1, ma2, mb2, cW, cb1, ca2, cb2, cd, rT, cs, X, K, TN, PH, phiT, uoT, TG, c_lo, c_hi,
            y, z, rs, ph, tn, us, pv):
        """Forward closed-loop rollout of chunks [c_lo, c_hi).

        rT (C, N, W) references; fills X (C, N, L+Lc, W) grid states,
        K (C, N-1, 4, L+Lc, W) stage slopes, TN/PH (C, N-1, 4, W) stage tanh and
        phi, phiT/uoT (C, N, W) outputs and TG (C, N, W) the controller tanh at
        the grid points.
        """
        if fixed == 0:
            nl = X.shape[3]
        else:  # an int64, not a literal: the helpers compile once, for a runtime width
            nl = fixed + 0 * X.shape[3]
        N = rT.shape[1]
        L = mW.shape[0]
        Lc = cW.shape[0]
        nx = L + Lc
        c0 = cs[_C0]
        c1 = cs[_C1]
        held = cs[_HOLD] != cs[_ZERO]
        aw = cs[_AW]
        use_aw = aw != cs[_ZERO]
        awc = cs[_AWC]
        awt = cs[_AWT]
        for c in range(c_lo, c_hi):
            Xc = X[c]
            Kc = K[c]
            rc = rT[c]
            TNc = TN[c]
            PHc = PH[c]
            for i in range(nx):
                for b in range(nl):
                    Xc[0, i, b] = cs[_ZERO]
            for k in range(N - 1):
                for s in range(4):
                    _stage_input(Xc, Kc, k, s, y, nx, cs, nl)
                    _interp(rc, k, s, rs, cs, nl)
                    if s == 0 or not held:  # held: ph, tn, us keep their stage-0 (x_k) values
                        _cl_scalars(y, ma2, mb2, ca2, cb2, cd, rs, L, Lc, ph, tn, us, pv, cs, nl)
                    for b in range(nl):
                        TNc[k, s, b] = tn[b]
                        PHc[k, s, b] = ph[b]
                    _tanh_layer(mW, mb1, y, us, Kc, k, s, L, z, nl)
                    # controller slopes (linear in [xi_c; phi; ref])
                    for i in range(Lc):
                        wp = cW[i, Lc]
                        wr = cW[i, Lc + 1]
                        bi = cb1[i]
                        for b in range(nl):
                            z[b] = bi + wp * ph[b] + wr * rs[b]
                        for j in range(Lc):
                            wij = cW[i, j]
                            for b in range(nl):
                                z[b] += wij * y[L + j, b]
                        if zone and i == 0 and use_aw:  # leak-free: zero while |v| <= awc
                            for b in range(nl):
                                if tn[b] > awt:
                                    z[b] += aw * (awc - pv[b])
                                elif tn[b] < -awt:
                                    z[b] += aw * (-awc - pv[b])
                        elif i == 0 and use_aw:  # back-calculation: pulls xi_0 back while tanh saturates
                            for b in range(nl):
                                z[b] += aw * (tn[b] - pv[b])
                        for b in range(nl):
                            Kc[k, s, L + i, b] = z[b]
                _rk4_combine(Xc, Kc, k, nx, cs, nl)
            # outputs at the grid points: stage 0 of step k sits at x_k
            pc = phiT[c]
            uc = uoT[c]
            tg = TG[c]
            for k in range(N - 1):
                for b in range(nl):
                    pc[k, b] = PHc[k, 0, b]
                    tg[k, b] = TNc[k, 0, b]
                    uc[k, b] = c0 + c1 * TNc[k, 0, b]
            Xl = Xc[N - 1]
            for i in range(nx):
                for b in range(nl):
                    y[i, b] = Xl[i, b]
            for b in range(nl):
                rs[b] = rc[N - 1, b]
            _cl_scalars(y, ma2, mb2, ca2, cb2, cd, rs, L, Lc, ph, tn, us, pv, cs, nl)
            for b in range(nl):
                pc[N - 1, b] = ph[b]
                tg[N - 1, b] = tn[b]
                uc[N - 1, b] = us[b]

    return njit(**_JIT)(cl_fwd)


def _make_cl_bwd(fixed: int, zone: bool = False):
    """Build the discrete adjoint of the closed loop entry point for lane width ``fixed`` (0: runtime width).

    ``zone``: as in :func:`_make_cl_fwd`.
    """

    def cl_bwd(mW, ma2, cW, ca2, cd, rT, cs, X, K, TN, PH, TG, PO, gphiT, guoT, want_m, want_r,
                gmW, gmb1, gma2, gmb2, gcW, gcb1, gca2, gcb2, gcd, grT, c_lo, c_hi,
            lam, gx, gk, y, dz, v, gu, gp, gr, gs, rs, gq):
        """Discrete adjoint of :func:`_cl_fwd` for chunks [c_lo, c_hi).

        Per-lane gradients (zeroed here): controller gcW (C, Lc, Lc+2, W),
        gcb1, gca2 (C, Lc, W), gcb2 (C, W); model (if ``want_m``)
        gmW (C, L, L+1, W), gmb1, gma2 (C, L, W), gmb2 (C, W); reference
        (if ``want_r``) grT (C, N, W); feedthrough gcd (C, 2, W), zeroed
        and left zero without it. PO (C, N, W) are the forward's phi outputs.
        """
        if fixed == 0:
            nl = X.shape[3]
        else:  # an int64, not a literal: the helpers compile once, for a runtime width
            nl = fixed + 0 * X.shape[3]
        N = rT.shape[1]
        L = mW.shape[0]
        Lc = cW.shape[0]
        nx = L + Lc
        one = cs[_ONE]
        zero = cs[_ZERO]
        c0 = cs[_C0]
        c1 = cs[_C1]
        held = cs[_HOLD] != zero
        aw = cs[_AW]
        use_aw = aw != zero
        awt = cs[_AWT]
        use_ft = cs[_FT] != zero
        d0 = cd[0]
        d1 = cd[1]
        for c in range(c_lo, c_hi):
            Xc = X[c]
            Kc = K[c]
            rc = rT[c]
            TNc = TN[c]
            PHc = PH[c]
            tg = TG[c]
            poc = PO[c]
            gcdc = gcd[c]
            gcdc[...] = zero
            gpo = gphiT[c]
            guo = guoT[c]
            gcWc = gcW[c]
            gcb1c = gcb1[c]
            gca2c = gca2[c]
            gcb2c = gcb2[c]
            gcWc[...] = zero
            gcb1c[...] = zero
            gca2c[...] = zero
            gcb2c[...] = zero
            if want_m:
                gmWc = gmW[c]
                gmb1c = gmb1[c]
                gma2c = gma2[c]
                gmb2c = gmb2[c]
                gmWc[...] = zero
                gmb1c[...] = zero
                gma2c[...] = zero
                gmb2c[...] = zero
            else:
                gmWc = gmW[0]
                gmb1c = gmb1[0]
                gma2c = gma2[0]
                gmb2c = gmb2[0]
            if want_r:
                grc = grT[c]
                grc[...] = zero
            else:
                grc = grT[0]
            for i in range(nx):
                for b in range(nl):
                    lam[i, b] = zero
            for k in range(N - 1, -1, -1):
                if k < N - 1:
                    _seed_slopes(lam, gx, gk, nx, cs, nl)
                    for s in range(3, -1, -1):
                        _stage_input(Xc, Kc, k, s, y, nx, cs, nl)
                        _interp(rc, k, s, rs, cs, nl)
                        # model part: dz = gk_m (1 - k^2); gu = wu . dz
                        for b in range(nl):
                            gu[b] = zero
                        for i in range(L):
                            wu = mW[i, L]
                            for b in range(nl):
                                kk = Kc[k, s, i, b]
                                d = gk[s, i, b] * (one - kk * kk)
                                dz[i, b] = d
                                gu[b] += wu * d
                        if want_m:
                            for i in range(L):
                                for j in range(L):
                                    for b in range(nl):
                                        gmWc[i, j, b] += dz[i, b] * y[j, b]
                                for b in range(nl):
                                    gmWc[i, L, b] += dz[i, b] * (c0 + c1 * TNc[k, s, b])
                                    gmb1c[i, b] += dz[i, b]
                        # controller part: slopes are linear in [xi_c; phi; r]
                        for b in range(nl):
                            gp[b] = zero
                            gr[b] = zero
                        for i in range(Lc):
                            wp = cW[i, Lc]
                            wr = cW[i, Lc + 1]
                            for b in range(nl):
                                g = gk[s, L + i, b]
                                gp[b] += wp * g
                                gr[b] += wr * g
                                gcWc[i, Lc, b] += g * PHc[k, s, b]
                                gcWc[i, Lc + 1, b] += g * rs[b]
                                gcb1c[i, b] += g
                            for j in range(Lc):
                                for b in range(nl):
                                    gcWc[i, j, b] += gk[s, L + i, b] * y[L + j, b]
                        # cotangent of the output pre-activation v (u = c0 + c1 tanh(v))
                        if zone and use_aw:  # d/dv aw (clip(v) - v) = -aw where clipped, else 0
                            for b in range(nl):
                                t = TNc[k, s, b]
                                gs[b] = gu[b] * c1 * (one - t * t)
                                if t > awt or t < -awt:
                                    gs[b] -= aw * gk[s, L, b]
                                gcb2c[b] += gs[b]
                        elif use_aw:  # d/dv aw (tanh v - v) = -aw tanh(v)^2
                            for b in range(nl):
                                t = TNc[k, s, b]
                                gs[b] = gu[b] * c1 * (one - t * t) - aw * t * t * gk[s, L, b]
                                gcb2c[b] += gs[b]
                        else:
                            for b in range(nl):
                                t = TNc[k, s, b]
                                gs[b] = gu[b] * c1 * (one - t * t)
                                gcb2c[b] += gs[b]
                        if use_ft:  # v also holds d0 phi + d1 r of this stage
                            for b in range(nl):
                                gp[b] += d0 * gs[b]
                                gr[b] += d1 * gs[b]
                                gcdc[0, b] += gs[b] * PHc[k, s, b]
                                gcdc[1, b] += gs[b] * rs[b]
                        if want_r:
                            _interp_adj(grc, k, s, gr, cs, nl)
                        if held and s > 0:
                            # sampled loop: phi and u of this stage are those of x_k
                            # (stage 0), so their cotangents go to x_k, not to y
                            if want_m:
                                for b in range(nl):
                                    gmb2c[b] += gp[b]
                                for i in range(L):
                                    for b in range(nl):
                                        gma2c[i, b] += gp[b] * Xc[k, i, b]
                            for i in range(Lc):
                                for b in range(nl):
                                    gca2c[i, b] += gs[b] * Xc[k, L + i, b]
                            for j in range(L):
                                aj = ma2[j]
                                for b in range(nl):
                                    gx[j, b] += aj * gp[b]
                                    v[b] = zero
                                for i in range(L):
                                    wij = mW[i, j]
                                    for b in range(nl):
                                        v[b] += wij * dz[i, b]
                                _push(gx, gk, j, s, v, cs, nl)
                            for j in range(Lc):
                                aj = ca2[j]
                                for b in range(nl):
                                    gx[L + j, b] += aj * gs[b]
                                    v[b] = zero
                                for i in range(Lc):
                                    wij = cW[i, j]
                                    for b in range(nl):
                                        v[b] += wij * gk[s, L + i, b]
                                _push(gx, gk, L + j, s, v, cs, nl)
                            continue
                        if want_m:
                            for b in range(nl):
                                gmb2c[b] += gp[b]
                            for i in range(L):
                                for b in range(nl):
                                    gma2c[i, b] += gp[b] * y[i, b]
                        for i in range(Lc):
                            for b in range(nl):
                                gca2c[i, b] += gs[b] * y[L + i, b]
                        # stage-input cotangent, model rows then controller rows
                        for j in range(L):
                            aj = ma2[j]
                            for b in range(nl):
                                v[b] = aj * gp[b]
                            for i in range(L):
                                wij = mW[i, j]
                                for b in range(nl):
                                    v[b] += wij * dz[i, b]
                            _push(gx, gk, j, s, v, cs, nl)
                        for j in range(Lc):
                            aj = ca2[j]
                            for b in range(nl):
                                v[b] = aj * gs[b]
                            for i in range(Lc):
                                wij = cW[i, j]
                                for b in range(nl):
                                    v[b] += wij * gk[s, L + i, b]
                            _push(gx, gk, L + j, s, v, cs, nl)
                else:
                    for i in range(nx):
                        for b in range(nl):
                            gx[i, b] = zero
                # outputs at grid point k
                for b in range(nl):
                    t = tg[k, b]
                    gs[b] = guo[k, b] * c1 * (one - t * t)
                    gcb2c[b] += gs[b]
                if use_ft:  # u_k also sees phi_k and r_k
                    for b in range(nl):
                        gq[b] = gpo[k, b] + d0 * gs[b]
                        gcdc[0, b] += gs[b] * poc[k, b]
                        gcdc[1, b] += gs[b] * rc[k, b]
                    if want_r:
                        for b in range(nl):
                            grc[k, b] += d1 * gs[b]
                else:
                    for b in range(nl):
                        gq[b] = gpo[k, b]
                for i in range(L):
                    ai = ma2[i]
                    for b in range(nl):
                        lam[i, b] = gx[i, b] + ai * gq[b]
                if want_m:
                    for b in range(nl):
                        gmb2c[b] += gq[b]
                    for i in range(L):
                        for b in range(nl):
                            gma2c[i, b] += gq[b] * Xc[k, i, b]
                for i in range(Lc):
                    ai = ca2[i]
                    for b in range(nl):
                        lam[L + i, b] = gx[L + i, b] + ai * gs[b]
                        gca2c[i, b] += gs[b] * Xc[k, L + i, b]

    return njit(**_JIT)(cl_bwd)


_MAKERS = {"mf": _make_model_fwd, "mb": _make_model_bwd, "cf": _make_cl_fwd, "cb": _make_cl_bwd,
           "cfz": lambda fixed: _make_cl_fwd(fixed, True), "cbz": lambda fixed: _make_cl_bwd(fixed, True)}
_ENTRIES: dict = {}
_ENTRIES_LOCK = threading.Lock()


def _entry(kind: str, width: int):
    """The compiled entry point ``kind`` (``"mf"``, ``"mb"``, ``"cf"``, ``"cb"``; ``"cfz"``, ``"cbz"``: the
    closed loop with the anti-windup zone) for a lane width.

    Built on first use; numba compiles it on its first call per dtype (or
    loads it from its cache).
    """
    key = (kind, width)
    fn = _ENTRIES.get(key)
    if fn is None:
        with _ENTRIES_LOCK:
            fn = _ENTRIES.get(key)
            if fn is None:
                fn = _ENTRIES[key] = _MAKERS[kind](width if width in _FIXED_WIDTHS else 0)
    return fn


#: Lane widths with a compiled-in trip count; any other width uses the runtime-width entry.
_FIXED_WIDTHS = (LANES, 64)
#: Chunk width for batches of more than ``3 * LANES`` trajectories.
_WIDE = 64


def _layout(batch: int) -> tuple[int, int]:
    """Chunks and lanes per chunk for a batch of ``batch`` trajectories.

    Up to 24 trajectories: chunks of 8 lanes (one AVX register of float32);
    more: chunks of 64 lanes, which amortise the weight loads of every stage
    over more trajectories (measured during development on the shared
    2-core machine, f32, one thread, forward + backward: closed loop with 50
    references 7.4-8.2 ms as one 64-lane chunk against 11.0-11.8 ms as two
    32-lane chunks and about 13 ms as seven 8-lane ones; model with 47
    trials 4.7 ms against 8.2 ms as 8-lane chunks).
    The layout depends on the batch size only, never on the number of
    threads, so the arithmetic and the order of the gradient reductions are
    the same for any thread count.
    """
    w = LANES if batch <= 3 * LANES else _WIDE
    return -(-batch // w), w


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


def _to_lanes(x: np.ndarray, nch: int, w: int) -> np.ndarray:
    """(B, N) -> (C, N, w) contiguous, zero-padded to C*w trajectories."""
    B, N = x.shape
    out = np.zeros((nch, N, w), dtype=x.dtype)
    full = B // w
    if full:
        out[:full] = x[:full * w].reshape(full, w, N).transpose(0, 2, 1)
    rest = B - full * w
    if rest:
        out[full, :, :rest] = x[full * w:].T
    return out


def _from_lanes(a: np.ndarray, B: int) -> torch.Tensor:
    """(C, N, W) -> (B, N) tensor."""
    nch, N, w = a.shape
    return torch.from_numpy(a.transpose(0, 2, 1).reshape(nch * w, N)[:B])


def _lane_sum(a: np.ndarray) -> np.ndarray:
    """Sum per-lane accumulators (C, ..., W) over chunks and lanes, in float64.

    The order of the additions is fixed by the array shape, which depends on
    the batch size only (:func:`_layout`), not on the number of threads.
    """
    return np.asarray(a.sum(axis=(0, a.ndim - 1), dtype=np.float64))


def _check_dtype(*ts: torch.Tensor) -> torch.dtype:
    dt = ts[0].dtype
    if dt is not torch.float32 and dt is not torch.float64:
        raise TypeError(f"fast kernels support float32 and float64, got {dt}")
    for t in ts:
        if t.dtype is not dt:
            raise TypeError(f"all tensors must share one dtype ({dt}), got {t.dtype}")
        if not t.is_cpu:
            raise ValueError("fast kernels run on CPU tensors only")
    return dt


def _scratch(npd, *shapes):
    return [np.empty(s, npd) for s in shapes]


# --------------------------------------------------------------------------
# autograd functions
# --------------------------------------------------------------------------
class _ModelRollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, A1, b1, A2, b2, u, dt, zoh):
        B, N = u.shape
        L = A1.shape[0]
        W, bb1, a2, bb2 = _np(A1), _np(b1), _np(A2).reshape(-1), _np(b2).reshape(-1)
        npd = W.dtype
        nch, w = _layout(B)
        cs = _consts(dt, npd, zoh=zoh)
        uL = _to_lanes(u.detach().numpy(), nch, w)
        lease = _Lease(("m", L, N, nch, w, npd.str), lambda: (
            np.empty((nch, N, L, w), npd), np.empty((nch, max(N - 1, 0), 4, L, w), npd)))
        X, K = lease.bufs
        phiL = np.empty((nch, N, w), npd)
        if any(ctx.needs_input_grad[:4]):  # a model in training: its controller's kernels come next
            _prefetch_closed_loop(A1.dtype, early=True)
        fn = _entry("mf", w)
        _run_chunks(lambda lo, hi: fn(W, bb1, a2, bb2, uL, cs, X, K, phiL, lo, hi,
                                      *_scratch(npd, (L, w), w, L * w)), nch)
        ctx.save_for_backward(A1, b1, A2, b2)
        ctx.state = (lease, uL, cs, B, N, L, nch, W, a2)
        return _from_lanes(phiL, B)

    @staticmethod
    def backward(ctx, gphi):
        A1, b1, A2, b2 = ctx.saved_tensors  # (autograd's check that they were not modified in place)
        lease, uL, cs, B, N, L, nch, W, a2 = ctx.state  # the forward's arrays of A1, A2
        X, K = lease.bufs
        w = X.shape[3]
        npd = W.dtype
        dtp = A1.dtype
        ni = ctx.needs_input_grad
        want_u = bool(ni[4])
        gL = _to_lanes(gphi.detach().to(dtp).numpy(), nch, w)
        gW = np.empty((nch, L, L + 1, w), npd)
        gb1 = np.empty((nch, L, w), npd)
        ga2 = np.empty((nch, L, w), npd)
        gb2 = np.empty((nch, w), npd)
        gu = np.empty((nch, N, w), npd) if want_u else np.empty((1, 1, w), npd)
        fn = _entry("mb", w)
        _run_chunks(lambda lo, hi: fn(W, a2, uL, cs, X, K, gL, want_u, gW, gb1, ga2, gb2, gu, lo, hi,
                                      *_scratch(npd, (L, w), (L, w), (4, L, w), (L, w), (L, w), w, w, w)), nch)
        _prefetch_closed_loop(dtp)  # a thread only after this compile: numba compiles under one global lock

        def out(i, g, shape):  # float64 sums rounded to the dtype (numpy's cast: the same rounding as torch's)
            return torch.from_numpy(_lane_sum(g).astype(npd).reshape(shape)) if ni[i] else None

        return (out(0, gW, A1.shape), out(1, gb1, b1.shape), out(2, ga2, A2.shape), out(3, gb2, b2.shape),
                _from_lanes(gu, B) if want_u else None, None, None)


class _ClosedLoopRollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2, ref, dt, u_min, u_max, zoh, aw, cD, awz):
        B, N = ref.shape
        L, Lc = mA1.shape[0], cA1.shape[0]
        nx = L + Lc
        mW, mbb1, ma2, mbb2 = _np(mA1), _np(mb1), _np(mA2).reshape(-1), _np(mb2).reshape(-1)
        cW, cbb1, ca2, cbb2 = _np(cA1), _np(cb1), _np(cA2).reshape(-1), _np(cb2).reshape(-1)
        npd = mW.dtype
        nch, w = _layout(B)
        cs = _consts(dt, npd, 0.5 * (u_max + u_min), 0.5 * (u_max - u_min), zoh=zoh, aw=aw, ft=cD is not None,
                     awz=awz)
        cd = np.zeros(2, npd) if cD is None else _np(cD).reshape(-1).copy()
        rL = _to_lanes(ref.detach().numpy(), nch, w)
        n1 = max(N - 1, 0)
        lease = _Lease(("c", L, Lc, N, nch, w, npd.str), lambda: (
            np.empty((nch, N, nx, w), npd), np.empty((nch, n1, 4, nx, w), npd),
            np.empty((nch, n1, 4, w), npd), np.empty((nch, n1, 4, w), npd), np.empty((nch, N, w), npd)))
        X, K, TN, PH, TG = lease.bufs
        phiL = np.empty((nch, N, w), npd)
        uL = np.empty((nch, N, w), npd)
        if _PREFETCH_PROCS and not awz:
            _await_prefetch((mA1.dtype, w))
        fn = _entry("cfz" if awz else "cf", w)
        _run_chunks(lambda lo, hi: fn(mW, mbb1, ma2, mbb2, cW, cbb1, ca2, cbb2, cd, rL, cs, X, K, TN, PH, phiL, uL, TG,
                                      lo, hi, *_scratch(npd, (nx, w), L * w, w, w, w, w, w)), nch)
        ctx.save_for_backward(mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2)
        ctx.state = (lease, rL, cs, B, N, L, Lc, nch, cd, phiL, cD is not None, awz > 0)
        return _from_lanes(phiL, B), _from_lanes(uL, B)

    @staticmethod
    def backward(ctx, gphi, gu):
        mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2 = ctx.saved_tensors
        lease, rL, cs, B, N, L, Lc, nch, cd, phiL, has_d, zone = ctx.state
        X, K, TN, PH, TG = lease.bufs
        w = X.shape[3]
        nx = L + Lc
        mW, ma2 = _np(mA1), _np(mA2).reshape(-1)
        cW, ca2 = _np(cA1), _np(cA2).reshape(-1)
        npd = mW.dtype
        dtp = mA1.dtype
        ni = ctx.needs_input_grad
        want_m = any(ni[:4])
        want_r = bool(ni[8])
        gpL = np.zeros((nch, N, w), npd) if gphi is None else _to_lanes(gphi.detach().to(dtp).numpy(), nch, w)
        guL = np.zeros((nch, N, w), npd) if gu is None else _to_lanes(gu.detach().to(dtp).numpy(), nch, w)
        gcW = np.empty((nch, Lc, Lc + 2, w), npd)
        gcb1 = np.empty((nch, Lc, w), npd)
        gca2 = np.empty((nch, Lc, w), npd)
        gcb2 = np.empty((nch, w), npd)
        mc = nch if want_m else 1
        gmW = np.empty((mc, L, L + 1, w), npd)
        gmb1 = np.empty((mc, L, w), npd)
        gma2 = np.empty((mc, L, w), npd)
        gmb2 = np.empty((mc, w), npd)
        gr = np.empty((nch if want_r else 1, N, w), npd)
        gcd = np.empty((nch, 2, w), npd)
        fn = _entry("cbz" if zone else "cb", w)
        _run_chunks(lambda lo, hi: fn(mW, ma2, cW, ca2, cd, rL, cs, X, K, TN, PH, TG, phiL, gpL, guL, want_m, want_r,
                                      gmW, gmb1, gma2, gmb2, gcW, gcb1, gca2, gcb2, gcd, gr, lo, hi,
                                      *_scratch(npd, (nx, w), (nx, w), (4, nx, w), (nx, w), (L, w),
                                                w, w, w, w, w, w, w)), nch)
        accs = (gmW, gmb1, gma2, gmb2, gcW, gcb1, gca2, gcb2)
        shapes = (mA1.shape, mb1.shape, mA2.shape, mb2.shape, cA1.shape, cb1.shape, cA2.shape, cb2.shape)
        grads = [torch.from_numpy(np.asarray(_lane_sum(a))).to(dtp).reshape(s) if ni[i] else None
                 for i, (a, s) in enumerate(zip(accs, shapes))]
        g_d = torch.from_numpy(np.asarray(_lane_sum(gcd))).to(dtp).reshape(1, 2) if has_d and ni[14] else None
        return (*grads, _from_lanes(gr, B) if want_r else None, None, None, None, None, None, g_d, None)


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------
def model_rollout(A1: torch.Tensor, b1: torch.Tensor, A2: torch.Tensor, b2: torch.Tensor,
                  u: torch.Tensor, dt: float, hold: str = "linear") -> torch.Tensor:
    """Roll out the neural-ODE model on sampled inputs (fused RK4, fast backward).

    ``dxi/dt = tanh(A1 [xi; u(t)] + b1)``, ``phi_hat = A2 xi + b2``,
    ``xi(0) = 0``; u linearly interpolated (``hold="linear"``) or held at
    ``u_k`` over ``[t_k, t_k+1)`` (``hold="zoh"``, as a plant or rig applies
    it), 3/8-rule RK4 with step ``dt``.

    Parameters
    ----------
    A1 : torch.Tensor
        ``(L, L+1)`` acting on ``[xi; u]``.
    b1 : torch.Tensor
        ``(L,)``.
    A2 : torch.Tensor
        ``(1, L)``.
    b2 : torch.Tensor
        ``(1,)``.
    u : torch.Tensor
        ``(B, N)`` input samples at ``t_k = k dt``.
    dt : float
        Sample period and RK4 step.
    hold : {"linear", "zoh"}
        How ``u`` is applied between samples (with ``"zoh"`` the last sample
        has no effect).

    Returns
    -------
    torch.Tensor
        ``(B, N)`` outputs at the grid points (``phi_hat[:, 0] == b2``).
        Differentiable w.r.t. ``A1, b1, A2, b2`` and ``u``.
    """
    zoh = _check_hold(hold)
    _check_dtype(A1, b1, A2, b2, u)
    if u.dim() != 2:
        raise ValueError(f"u must be (B, N), got shape {tuple(u.shape)}")
    L = A1.shape[0]
    if A1.shape != (L, L + 1) or b1.numel() != L or A2.numel() != L or b2.numel() != 1:
        raise ValueError("model tensors must be A1 (L, L+1), b1 (L,), A2 (1, L), b2 (1,)")
    return _ModelRollout.apply(A1, b1, A2, b2, u, float(dt), zoh)


def closed_loop_rollout(mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2, ref: torch.Tensor, dt: float,
                        u_min: float, u_max: float, hold: str = "linear",
                        anti_windup: float = 0.0, cD: torch.Tensor | None = None,
                        anti_windup_zone: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll out the closed loop of model and neural-ODE controller (fused RK4).

    Joint ODE in ``[xi_m; xi_c]`` from zero:
    ``phi_hat = mA2 xi_m + mb2``,
    ``u = (u_max-u_min)(0.5 tanh(cA2 xi_c + cb2) + 0.5) + u_min``,
    ``dxi_m/dt = tanh(mA1 [xi_m; u] + mb1)``,
    ``dxi_c/dt = cA1 [xi_c; phi_hat; ref(t)] + cb1``, plus
    ``anti_windup (tanh(v) - v)`` on the controller's state 0 with
    ``v = cA2 xi_c + cb2`` (back-calculation: with ``anti_windup > 0`` an
    integrator in state 0 stops winding up while the output saturates;
    ``anti_windup (clip(v, -c, c) - v)`` with ``anti_windup_zone = c > 0``).
    With ``cD`` (``(1, 2)``, direct feedthrough) ``v`` also holds
    ``cD [phi_hat; ref]`` of the same instant.

    With ``hold="linear"`` this is one continuous ODE (``u`` and ``phi_hat``
    evaluated at every RK4 stage, ref linearly interpolated). With
    ``hold="zoh"`` it is the sampled loop as deployed
    (:class:`~anodec.controllers.NeuralControllerRuntime` on a plant that
    holds its input): in each step, ``u_k``, ``phi_hat_k`` (both at ``t_k``)
    and ``ref_k`` are held over the four stages.

    Parameters
    ----------
    mA1, mb1, mA2, mb2 : torch.Tensor
        Model tensors ``(L, L+1), (L,), (1, L), (1,)``.
    cA1, cb1, cA2, cb2 : torch.Tensor
        Controller tensors ``(Lc, Lc+2), (Lc,), (1, Lc), (1,)``.
    ref : torch.Tensor
        ``(B, N)`` reference samples.
    dt : float
        Sample period and RK4 step.
    u_min, u_max : float
        Command range.
    hold : {"linear", "zoh"}
        Continuous loop or sampled loop (see above).
    anti_windup : float
        Back-calculation gain on controller state 0 (1/s; 0: none, the paper's class).
    cD : torch.Tensor or None
        Feedthrough weights ``(1, 2)`` on ``[phi_hat; ref]`` (None: none, the paper's class).
    anti_windup_zone : float
        0: the term ``tanh(v) - v``; ``c > 0``: ``clip(v, -c, c) - v`` (zero while ``|v| <= c``).

    Returns
    -------
    phi_hat, u : torch.Tensor
        ``(B, N)`` at the grid points. Differentiable w.r.t. all eight (nine with ``cD``)
        parameter tensors (each only if it requires grad) and ``ref``.
    """
    zoh = _check_hold(hold)
    _check_dtype(mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2, ref)
    if ref.dim() != 2:
        raise ValueError(f"ref must be (B, N), got shape {tuple(ref.shape)}")
    L, Lc = mA1.shape[0], cA1.shape[0]
    if mA1.shape != (L, L + 1) or mb1.numel() != L or mA2.numel() != L or mb2.numel() != 1:
        raise ValueError("model tensors must be A1 (L, L+1), b1 (L,), A2 (1, L), b2 (1,)")
    if cA1.shape != (Lc, Lc + 2) or cb1.numel() != Lc or cA2.numel() != Lc or cb2.numel() != 1:
        raise ValueError("controller tensors must be A1 (Lc, Lc+2), b1 (Lc,), A2 (1, Lc), b2 (1,)")
    aw = float(anti_windup)
    if not math.isfinite(aw) or aw < 0:
        raise ValueError(f"anti_windup must be a finite gain >= 0 (1/s), got {anti_windup!r}")
    awz = float(anti_windup_zone)
    if not math.isfinite(awz) or awz < 0:
        raise ValueError(f"anti_windup_zone must be a finite pre-activation >= 0, got {anti_windup_zone!r}")
    if cD is not None:
        _check_dtype(mA1, cD)
        if cD.numel() != 2:
            raise ValueError(f"controller feedthrough cD must have 2 entries (phi, ref), got shape {tuple(cD.shape)}")
    return _ClosedLoopRollout.apply(mA1, mb1, mA2, mb2, cA1, cb1, cA2, cb2, ref, float(dt),
                                    float(u_min), float(u_max), zoh, aw, cD, awz)


def warmup(dtypes=(np.float32,), model_batches=(5,), closed_loop_batches=(16, 50)) -> None:
    """Compile (or load from numba's cache) the kernels a training run uses.

    Only the entry points of the lane layouts of the given batch sizes
    (:func:`_layout`) are compiled; everything else compiles lazily on first
    use. The defaults cover ``design()`` with the paper's settings (model:
    5 training trials and 1 validation trial, one 8-lane chunk; controller:
    50 references per step and 25 validation references, one 64-lane chunk)
    and with the robust recipe (16 references per step and 24 validation
    references: 8-lane chunks). ``anodec warmup`` calls it.

    Parameters
    ----------
    dtypes : sequence of numpy dtypes
        Floating-point types (``design()`` trains in float32).
    model_batches, closed_loop_batches : sequence of int
        Batch sizes to prepare the model and the closed-loop kernels for.
    """
    for d in dtypes:
        td = torch.float32 if np.dtype(d) == np.float32 else torch.float64
        g = torch.Generator().manual_seed(0)
        A1 = torch.randn(2, 3, dtype=td, generator=g, requires_grad=True)
        b1, A2, b2 = (torch.zeros(s, dtype=td, requires_grad=True) for s in ((2,), (1, 2), (1,)))
        for nb in model_batches:
            u = torch.randn(nb, 4, dtype=td, generator=g)
            model_rollout(A1, b1, A2, b2, u, 0.01).sum().backward()
        for nb in closed_loop_batches:
            _warm_closed_loop(td, nb)


def _warm_closed_loop(td: torch.dtype, batch: int) -> None:
    """One tiny closed-loop forward and backward at ``batch`` (compiles or loads its entry points)."""
    g = torch.Generator().manual_seed(0)
    mp = [torch.zeros(s, dtype=td) for s in ((2, 3), (2,), (1, 2), (1,))]
    cp = [torch.zeros(s, dtype=td, requires_grad=True) for s in ((2, 4), (2,), (1, 2), (1,))]
    r = torch.rand(batch, 3, dtype=td, generator=g)
    p, _ = closed_loop_rollout(*mp, *cp, r, 0.01, -1.0, 1.0)
    p.sum().backward()


_PREFETCH_THREADS: list = []
_PREFETCH_PROCS: dict = {}  # (torch dtype, lane width) -> (the process compiling those closed-loop kernels, start)
_PREFETCHED: set = set()  # (torch dtype, lane width) prefetched in this process
_NO_PROCESS: set = set()  # (torch dtype, lane width) for which a thread does it (cached, or no process possible)
#: What each background compile did: dtype, "process" or "thread", wall seconds from its start to the end of the
#: thread, or for a process to the foreground's first closed loop of that layout (or exit), and the exit code.
_PREFETCH_LOG: list = []
_PREFETCH_BATCH = 50  # the paper recipe's controller batch (validation: 25, the same 64-lane layout)
_PREFETCH_CHILD = (
    "import sys, torch\n"
    "torch.set_num_threads(1)\n"
    "from anodec import kernels\n"
    "kernels._warm_closed_loop(getattr(torch, sys.argv[1]), int(sys.argv[2]))\n"
)


def _prefetch_closed_loop(td: torch.dtype, early: bool = False) -> None:
    """Compile the closed-loop kernels of a controller design in the background.

    Called when a model is first trained with the fast kernels: ``design()``
    trains a controller next, and its
    kernels (the paper recipe's training batch 50 and validation batch 25:
    one 64-lane chunk; the robust recipe's 16 and 24: 8-lane chunks, see
    :func:`_prefetch_for`) then compile on the second core while the model
    trains, instead of blocking the controller phase.

    When numba's cache folder is writable and the kernels are not in it, the
    compile runs in a separate Python process that fills the cache, started
    at the model's first training forward pass (``early``), so it overlaps
    the foreground's compile of the model kernels too; the foreground's
    first closed loop of that layout waits for it and loads the kernels from
    the cache. A process, not a thread: numba's compiler runs mostly in
    Python and holds the GIL, so a compiling thread slows the model
    training it overlaps (``benchmarks/first_run.md``). Otherwise (cache
    already filled, folder not writable, no ``sys.executable``, or
    ``ANODEC_KERNEL_PREFETCH=thread``) a thread compiles or loads them, from
    the model's first backward pass on (numba compiles under one global
    lock, so a thread started earlier would hold up the model kernels). ``ANODEC_KERNEL_PREFETCH=0`` switches the
    prefetch off. Either way the code is the same: the entry points are
    self-contained, and loaded and compiled kernels give the same bits
    (``tests/test_determinism.py``).
    """
    batch = _PREFETCH_BATCH
    key = (td, _layout(batch)[1])
    mode = os.environ.get("ANODEC_KERNEL_PREFETCH", "1")
    if key in _PREFETCHED or mode == "0":
        return
    t0 = time.perf_counter()
    if key not in _NO_PROCESS:  # decided once per layout: a process, or a thread later
        proc = None if mode == "thread" or _closed_loop_cached(td, batch) else _spawn_prefetch(td, batch)
        if proc is not None:
            _PREFETCHED.add(key)
            _PREFETCH_PROCS[key] = (proc, t0)
            return
        _NO_PROCESS.add(key)
    if early:
        return
    _PREFETCHED.add(key)

    def run():
        try:
            _warm_closed_loop(td, batch)
        except Exception:  # a prefetch only: the foreground compiles on demand and reports errors
            pass
        _PREFETCH_LOG.append((str(td), "thread", time.perf_counter() - t0, 0))

    t = threading.Thread(target=run, name="anodec-kernels-prefetch", daemon=True)
    _PREFETCH_THREADS.append(t)
    t.start()


def _closed_loop_cached(td: torch.dtype, batch: int) -> bool:
    """Whether numba's cache holds the closed-loop forward and backward entry points for ``batch`` and ``td``.

    Reads numba's cache index (the same check numba makes before it
    compiles); any doubt answers False.
    """
    npname = "float32" if td is torch.float32 else "float64"
    w = _layout(batch)[1]
    try:
        for kind in ("cf", "cb"):
            fn = _entry(kind, w)
            cache, codegen = fn._cache, fn.targetctx.codegen()
            index = cache._cache_file._load_index()
            if not any(key[1] == codegen.magic_tuple() and key == cache._index_key(key[0], codegen)
                       and npname in str(key[0][0]) for key in index):
                return False
    except Exception:
        return False
    return True


def _spawn_prefetch(td: torch.dtype, batch: int):
    """Start a Python process that compiles the closed-loop kernels into numba's cache (None: not possible)."""
    from numba.core import config

    if not sys.executable:
        return None
    package_parent = os.path.dirname(_PACKAGE_DIR)
    cache = config.CACHE_DIR or ""  # numba's own setting (from NUMBA_CACHE_DIR, or _ensure_cache_dir)
    if not _writable(cache or os.path.join(_PACKAGE_DIR, "__pycache__")):
        return None
    env = dict(os.environ, ANODEC_KERNEL_PREFETCH="0", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(p for p in (package_parent, os.environ.get("PYTHONPATH")) if p))
    if cache:
        env["NUMBA_CACHE_DIR"] = cache
    try:  # cwd: the folder holding this package, so the child imports this very copy of it
        return subprocess.Popen([sys.executable, "-c", _PREFETCH_CHILD, str(td).rsplit(".", 1)[-1], str(batch)],
                                cwd=package_parent, env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None


#: Seconds the foreground waits for a compile process before it stops it and compiles itself.
_PREFETCH_TIMEOUT_S = 600.0


def _await_prefetch(key: tuple) -> None:
    """Wait for the process compiling the closed-loop kernels of ``key`` = (dtype, lane width), if one runs
    (numba then loads them from its cache; if it failed or timed out, the caller compiles them).

    An interrupt while waiting (Ctrl-C) stops the process: numba writes its
    cache files whole (a temporary file, then a rename), so a stopped
    compile leaves no partial entry.
    """
    entry = _PREFETCH_PROCS.pop(key, None)
    if entry is None:
        return
    proc, t0 = entry
    try:
        rc = proc.wait(timeout=_PREFETCH_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    _PREFETCH_LOG.append((str(key[0]), "process", time.perf_counter() - t0, rc))


@contextlib.contextmanager
def _prefetch_for(batch: int):
    """Within the block, the background compile prepares the closed-loop layout of ``batch`` references
    (``design()`` with the robust recipe: its controller batch)."""
    global _PREFETCH_BATCH
    previous, _PREFETCH_BATCH = _PREFETCH_BATCH, int(batch)
    try:
        yield
    finally:
        _PREFETCH_BATCH = previous


@atexit.register
def _join_prefetch() -> None:
    """Wait for background compilations (never leave numba mid-compile at exit)."""
    while _PREFETCH_THREADS:
        _PREFETCH_THREADS.pop().join()
    for key in list(_PREFETCH_PROCS):
        _await_prefetch(key)


# --------------------------------------------------------------------------
# threads and work-buffer pool
# --------------------------------------------------------------------------
_THREADS = 1
_EXECUTOR: ThreadPoolExecutor | None = None
_POOL: dict = {}
_POOL_LOCK = threading.Lock()
_POOL_DEPTH = 4


def set_num_threads(n: int) -> None:
    """Split the lane chunks of each rollout over ``n`` threads (default 1).

    Parameters
    ----------
    n : int
        Number of threads. The kernels release the GIL. Keep 1 when two
        training processes share two cores.
    """
    global _THREADS, _EXECUTOR
    n = int(n)
    if n < 1:
        raise ValueError("n must be >= 1")
    _THREADS = n
    if _EXECUTOR is not None:
        _EXECUTOR.shutdown(wait=True)
        _EXECUTOR = None
    if n > 1:
        _EXECUTOR = ThreadPoolExecutor(max_workers=n, thread_name_prefix="anodec-kernels")


def get_num_threads() -> int:
    """Number of threads a rollout uses (see :func:`set_num_threads`)."""
    return _THREADS


def _run_chunks(fn, nchunks: int) -> None:
    """Call ``fn(c_lo, c_hi)`` over a split of the chunks across the threads."""
    n = max(1, min(_THREADS, nchunks))
    if n == 1 or _EXECUTOR is None:
        fn(0, nchunks)
        return
    edges = np.linspace(0, nchunks, n + 1).round().astype(int)
    futs = [_EXECUTOR.submit(fn, int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    for f in futs:
        f.result()


class _Lease:
    """Pooled work buffers of one rollout, returned to the pool when collected.

    The autograd context keeps the lease alive until its graph is freed, so a
    second forward before the first backward never reuses live buffers.
    """

    __slots__ = ("key", "bufs")

    def __init__(self, key: tuple, make):
        self.key = key
        with _POOL_LOCK:
            free = _POOL.get(key)
            self.bufs = free.pop() if free else None
        if self.bufs is None:
            self.bufs = make()

    def __del__(self):
        try:
            with _POOL_LOCK:
                free = _POOL.setdefault(self.key, [])
                if len(free) < _POOL_DEPTH:
                    free.append(self.bufs)
        except Exception:  # interpreter shutdown: module globals already gone
            pass

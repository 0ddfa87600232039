"""The numba side of :mod:`anodec.kernels`: the compiled RK4 entry points and what they are built from.

(Over 1,000 lines, one job: the compiled kernels. About 170 lines are the numba compiler customisation (the SLP
vectoriser pipeline) and could move to a module of their own; the model and closed-loop backward kernels share
structure that is not factored out (issue 26, item 3).)

This module imports numpy and numba only (no torch, nothing else of
anodec), so a separate Python process can compile the entry points into
numba's cache quickly (:func:`compile_entries`, what the background compile
of :mod:`anodec.kernels` runs). The design notes are in the docstring of
:mod:`anodec.kernels`, which wraps these entry points as autograd functions.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import threading

import numpy as np
from numba import njit, types
from numba.core import lowering as _lowering
from numba.core.compiler import Compiler, DefaultPassBuilder
from numba.core.compiler_machinery import register_pass
from numba.core.typed_passes import NativeLowering
from numba.extending import overload

__all__ = ["LANES", "compile_entries", "CHILD_PROGRAM"]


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


def _nopython_pipeline_lowered_by(state, lowering):
    """numba's nopython pipeline with its ``NativeLowering`` pass replaced by ``lowering`` (a subclass)."""
    pm = DefaultPassBuilder.define_nopython_pipeline(state)
    pm.passes = [(lowering, d) if p is NativeLowering else (p, d) for p, d in pm.passes]
    pm.finalize()
    return pm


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
        return [_nopython_pipeline_lowered_by(self.state, _AlwaysInlineNativeLowering)]


@register_pass(mutates_CFG=True, analysis_only=False)
class _SLPNativeLowering(NativeLowering):
    """numba's lowering with LLVM's SLP vectoriser on while this function's own module is optimised.

    numba switches the SLP vectoriser off by default (``NUMBA_SLP_VECTORIZE=0``),
    so the fixed-width (8-lane) loops, fully unrolled, stay scalar where the
    loop vectoriser does not reach them. It is on only inside this pass: the
    helpers were compiled before (while the entry point was typed) with the
    default, so what is linked in does not depend on which entry point
    compiled first. numba compiles under one global lock, so no other
    compilation sees the setting.
    """

    _name = "anodec_slp_native_lowering"

    def run_pass(self, state):
        from numba.core import config

        previous, config.SLP_VECTORIZE = config.SLP_VECTORIZE, 1
        try:
            return super().run_pass(state)
        finally:
            config.SLP_VECTORIZE = previous


class _SLPCompiler(_NoAliasCompiler):
    """The ``noalias`` pipeline with the SLP vectoriser on for the entry point's own optimisation.

    Used for the model entry points and the 64-lane closed-loop ones: there
    it makes the same bits as numba's default pipeline (the lanes are
    independent, and the vectoriser packs the lanes' identical scalar
    operations into vector ones; ``tests/test_kernels.py`` compares the two
    pipelines' outputs and gradients bit for bit) and the model's 8-lane
    backward kernel about twice as fast (``benchmarks/step_breakdown.md``).
    The 8-lane closed-loop entry points (the robust recipe's) keep numba's
    default: with the vectoriser on, some of their float32 results change in
    the last bits, and with them every committed result of the robust
    recipe.
    """

    def define_pipelines(self):
        return [_nopython_pipeline_lowered_by(self.state, _SLPNativeLowering)]


# Entry points: compiled, cached, GIL released, no reference counting (they
# allocate nothing; otherwise every array view costs an atomic incref/decref
# pair inside the stage loop: measured ~45% of the time).
_JIT = dict(cache=True, fastmath=True, nogil=True, error_model="numpy", boundscheck=False,
            pipeline_class=_NoAliasCompiler, _nrt=False)
# The model entry points: the same, with the SLP vectoriser (see :class:`_SLPCompiler`).
_JIT_SLP = dict(_JIT, pipeline_class=_SLPCompiler)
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


def _make_model_fwd(fixed: int, jit: dict | None = None):
    """Build the forward model rollout entry point for lane width ``fixed`` (0: runtime width).

    ``jit``: numba's options (default ``_JIT_SLP``; the tests build the default pipeline's entry point too).
    """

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

    return njit(**(_JIT_SLP if jit is None else jit))(model_fwd)


def _make_model_bwd(fixed: int, jit: dict | None = None):
    """Build the discrete adjoint of the model rollout entry point for lane width ``fixed`` (0: runtime width).

    ``jit``: as in :func:`_make_model_fwd`.
    """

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

    return njit(**(_JIT_SLP if jit is None else jit))(model_bwd)


def _cl_jit(fixed: int) -> dict:
    """numba's options for a closed-loop entry point: the SLP vectoriser for the 64-lane layout, where it gives
    the same bits (``tests/test_kernels.py``), not for the others (see :class:`_SLPCompiler`)."""
    return _JIT_SLP if fixed == _WIDE else _JIT


def _make_cl_fwd(fixed: int, zone: bool = False, jit: dict | None = None):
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

    return njit(**(_cl_jit(fixed) if jit is None else jit))(cl_fwd)


def _make_cl_bwd(fixed: int, zone: bool = False, jit: dict | None = None):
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

    return njit(**(_cl_jit(fixed) if jit is None else jit))(cl_bwd)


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


# --------------------------------------------------------------------------
# compiling without torch (the background compile process)
# --------------------------------------------------------------------------
def _example_args(kind: str, npd: np.dtype, batch: int, L: int = 2, Lc: int = 2, N: int = 4) -> tuple:
    """Small arguments of exactly the types :mod:`anodec.kernels` passes to entry point ``kind`` for ``batch``
    trajectories (C-contiguous arrays of ``npd``, Python ints and bools), so a call compiles, or loads, the
    same specialisation the training run uses (``tests/test_prefetch.py`` checks that it adds none)."""
    nch, w = _layout(batch)
    n1, nx = N - 1, L + Lc

    def e(*shape):
        return np.zeros(shape, npd)

    cs = _consts(0.01, npd)
    if kind == "mf":
        return (e(L, L + 1), e(L), e(L), e(1), e(nch, N, w), cs, e(nch, N, L, w), e(nch, n1, 4, L, w), e(nch, N, w),
                0, nch, e(L, w), e(w), e(L * w))
    if kind == "mb":
        return (e(L, L + 1), e(L), e(nch, N, w), cs, e(nch, N, L, w), e(nch, n1, 4, L, w), e(nch, N, w), False,
                e(nch, L, L + 1, w), e(nch, L, w), e(nch, L, w), e(nch, w), e(1, 1, w), 0, nch,
                e(L, w), e(L, w), e(4, L, w), e(L, w), e(L, w), e(w), e(w), e(w))
    if kind in ("cf", "cfz"):
        return (e(L, L + 1), e(L), e(L), e(1), e(Lc, Lc + 2), e(Lc), e(Lc), e(1), e(2), e(nch, N, w), cs,
                e(nch, N, nx, w), e(nch, n1, 4, nx, w), e(nch, n1, 4, w), e(nch, n1, 4, w), e(nch, N, w),
                e(nch, N, w), e(nch, N, w), 0, nch, e(nx, w), e(L * w), e(w), e(w), e(w), e(w), e(w))
    if kind in ("cb", "cbz"):
        return (e(L, L + 1), e(L), e(Lc, Lc + 2), e(Lc), e(2), e(nch, N, w), cs, e(nch, N, nx, w),
                e(nch, n1, 4, nx, w), e(nch, n1, 4, w), e(nch, n1, 4, w), e(nch, N, w), e(nch, N, w), e(nch, N, w),
                e(nch, N, w), False, False, e(1, L, L + 1, w), e(1, L, w), e(1, L, w), e(1, w),
                e(nch, Lc, Lc + 2, w), e(nch, Lc, w), e(nch, Lc, w), e(nch, w), e(nch, 2, w), e(1, N, w), 0, nch,
                e(nx, w), e(nx, w), e(4, nx, w), e(nx, w), e(L, w), e(w), e(w), e(w), e(w), e(w), e(w), e(w))
    raise ValueError(f"unknown entry point kind {kind!r}")


def compile_entries(kinds, dtype, batch: int) -> None:
    """Compile (or load from numba's cache) the entry points ``kinds`` for ``batch`` trajectories of ``dtype``.

    What the background compile process of :mod:`anodec.kernels` runs: one
    small call of each entry point (the forward's outputs feed nothing, so the
    values do not matter, only the types).
    """
    npd = np.dtype(dtype)
    w = _layout(batch)[1]
    for kind in kinds:
        _entry(kind, w)(*_example_args(kind, npd, batch))


def _child_main(argv: list[str]) -> int:
    """The background compile process: ``argv`` holds jobs ``KINDS:DTYPE:BATCH`` (``KINDS`` comma-separated),
    done in order; after each one, its text is printed on a line of its own."""
    for job in argv:
        kinds, dtype, batch = job.split(":")
        compile_entries(kinds.split(","), dtype, int(batch))
        print(job, flush=True)
    return 0


#: The background compile process's program (``python -c``; argv: the package folder, then the jobs). It
#: imports this module alone, without ``anodec/__init__`` (which imports torch: seconds on the critical path),
#: under its own name, so numba's cache entries are those the foreground looks up.
CHILD_PROGRAM = (
    "import sys, types\n"
    "pkg = types.ModuleType('anodec')\n"
    "pkg.__path__ = [sys.argv[1]]\n"
    "sys.modules['anodec'] = pkg\n"
    "from anodec import _rk4\n"
    "sys.exit(_rk4._child_main(sys.argv[2:]))\n"
)

"""The closed loop's compiled entry points: the RK4 rollout of model and controller and its discrete adjoint.

The joint ODE in ``[xi_m; xi_c]`` of :func:`anodec.kernels.closed_loop_rollout`
(the model's tanh layer driven by the controller's output ``u = c0 + c1
tanh(v)``; the controller linear in ``[xi_c; phi; ref]``, with the
back-calculation anti-windup, its leak-free zone form and the feedthrough as
options in the constant vector), on lane chunks. :func:`_make_cl_fwd` and
:func:`_make_cl_bwd` build them per lane width and form (see
:mod:`anodec._engine.entries`).

The adjoint's body (about 240 lines) repeats the model adjoint's pattern for
the model rows instead of sharing a helper with :mod:`anodec._engine.model`:
factoring it out would re-order what LLVM sees, and every committed result
depends on these bits.

A few products and sums of the adjoint are written as :func:`~._blocks._fma`
(the output cotangent ``c1 (1 - t^2)`` at the grid points and the
feedthrough's terms): numba's default pipeline leaves the 8 lanes scalar and
LLVM's x86 backend contracts each of these into one FMA instruction; the SLP
vectoriser packs some lanes' products into one vector and their sums into
another, with a shuffle in between, which the backend does not contract, so
two of the eight lanes rounded twice. Written as FMAs they round once in both
pipelines: the same bits as before, and the SLP vectoriser may pack them.
"""

from __future__ import annotations

from ._blocks import _fma, _interp, _interp_adj, _push, _rk4_combine, _seed_slopes, _stage_input, _tanh, _tanh_layer
from ._compiler import _INLINE, _JIT, _JIT_SLP, stamped_njit
from .layout import _AW, _AWC, _AWT, _C0, _C1, _FT, _HOLD, _ONE, _WIDE, _ZERO, LANES

__all__: list[str] = []


@stamped_njit(**_INLINE)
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


def _cl_jit(fixed: int) -> dict:
    """numba's options for a closed-loop entry point: the SLP vectoriser for the fixed widths (the 8- and 64-lane
    layouts), where it gives the same bits as numba's default pipeline (``tests/test_kernels.py``), not for the
    runtime-width entry (see :class:`~anodec._engine._compiler._SLPCompiler`)."""
    return _JIT_SLP if fixed in (LANES, _WIDE) else _JIT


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

    return stamped_njit(**(_cl_jit(fixed) if jit is None else jit))(cl_fwd)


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
                                gp[b] = _fma(d0, gs[b], gp[b])
                                gr[b] = _fma(d1, gs[b], gr[b])
                                gcdc[0, b] = _fma(gs[b], PHc[k, s, b], gcdc[0, b])
                                gcdc[1, b] = _fma(gs[b], rs[b], gcdc[1, b])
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
                    gs[b] = guo[k, b] * c1 * _fma(-t, t, one)
                    gcb2c[b] += gs[b]
                if use_ft:  # u_k also sees phi_k and r_k
                    for b in range(nl):
                        gq[b] = _fma(d0, gs[b], gpo[k, b])
                        gcdc[0, b] = _fma(gs[b], poc[k, b], gcdc[0, b])
                        gcdc[1, b] = _fma(gs[b], rc[k, b], gcdc[1, b])
                    if want_r:
                        for b in range(nl):
                            grc[k, b] = _fma(d1, gs[b], grc[k, b])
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

    return stamped_njit(**(_cl_jit(fixed) if jit is None else jit))(cl_bwd)

"""The model's compiled entry points: the RK4 rollout on recorded inputs and its discrete adjoint.

``dxi/dt = tanh(W [xi; u] + b1)``, ``phi = a2 . xi + b2``, ``xi(0) = 0``, on
lane chunks (:mod:`anodec._engine.layout`). :func:`_make_model_fwd` and
:func:`_make_model_bwd` build them per lane width (see
:mod:`anodec._engine.entries`); :mod:`anodec.kernels` wraps them as an
autograd function and as the model-learning objective.
"""

from __future__ import annotations

from ._blocks import _interp, _interp_adj, _push, _rk4_combine, _seed_slopes, _stage_input, _tanh_layer
from ._compiler import _JIT_SLP, stamped_njit
from .layout import _ONE, _ZERO

__all__: list[str] = []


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

    return stamped_njit(**(_JIT_SLP if jit is None else jit))(model_fwd)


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

    return stamped_njit(**(_JIT_SLP if jit is None else jit))(model_bwd)

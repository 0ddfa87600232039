"""Fast fused RK4 rollouts with a hand-derived reverse pass.

The two training rollouts of ANODEC (the model on recorded inputs, and the
closed loop of model and controller) are single numba kernels with a
discrete adjoint through the four RK4 stages (:mod:`anodec._engine`), wrapped
here as :class:`torch.autograd.Function` objects. Gradients are those of the discrete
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

Where things are
----------------
This module is the torch side: the ``torch.autograd.Function`` wrappers, the
model-learning objective, the lane conversions and the gradient reductions
(per-lane accumulators summed once, in float64, over chunks and lanes in a
fixed order). The compiled kernels, numba's compiler customisation, the
thread split and pooled work buffers (:func:`set_num_threads`, re-exported
here) and the compile scheduler are the private subpackage
:mod:`anodec._engine`, whose docstring holds the implementation notes
(self-contained entry points, ``noalias``, the vectorising ``tanh``, numba's
cache, the background compile). Chunks can be split over threads (default
1); since the chunking does not depend on the number of threads, results are
bit-identical for any thread count.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ._engine import scheduler
from ._engine._blocks import tanh_kernel  # noqa: F401 - re-exported for the tests
from ._engine._compiler import _ensure_cache_dir, _writable  # noqa: F401 - re-exported
from ._engine.chunks import _Lease, _run_chunks, get_num_threads, set_num_threads
from ._engine.entries import _ENTRIES, _entry  # noqa: F401 - re-exported for the benchmarks
from ._engine.layout import LANES, _consts, _layout
from ._engine.scheduler import (  # noqa: F401 - the compile scheduler's entry points, re-exported
    _PREFETCH_LOG,
    _await_closed_loop,
    _await_model_backward,
    _closed_loop_cached,
    _join_prefetch,
    _prefetch_closed_loop,
    _prefetch_for,
    _prefetch_mode,
)
from ._folding import fold_linear_rk4  # re-exported: the deployed controller step lives there
from ._hold import HOLDS
from ._hold import check_hold as _check_hold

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
def _model_forward(W, bb1, a2, bb2, uL, cs, td: torch.dtype, batch: int, train: bool):
    """Run the model's forward entry point on lane-laid inputs: ``(lease, phiL)``.

    ``lease`` holds the states the backward reads; ``train``: the parameters
    are being trained (start the background compile of what comes next).
    """
    nch, N, w = uL.shape
    L, npd = W.shape[0], W.dtype
    lease = _Lease(("m", L, N, nch, w, npd.str), lambda: (
        np.empty((nch, N, L, w), npd), np.empty((nch, max(N - 1, 0), 4, L, w), npd)))
    X, K = lease.bufs
    phiL = np.empty((nch, N, w), npd)
    if train:  # a model in training: its backward, then its controller's kernels
        scheduler._prefetch_closed_loop(td, early=True, model_batch=batch)
    fn = _entry("mf", w)
    _run_chunks(lambda lo, hi: fn(W, bb1, a2, bb2, uL, cs, X, K, phiL, lo, hi,
                                  *_scratch(npd, (L, w), w, L * w)), nch)
    return lease, phiL


def _model_backward(W, a2, uL, cs, lease, gL, want_u: bool, td: torch.dtype):
    """Run the model's backward entry point: per-lane accumulators ``(gW, gb1, ga2, gb2, gu)``."""
    X, K = lease.bufs
    nch, N, L, w = X.shape
    npd = W.dtype
    gW = np.empty((nch, L, L + 1, w), npd)
    gb1 = np.empty((nch, L, w), npd)
    ga2 = np.empty((nch, L, w), npd)
    gb2 = np.empty((nch, w), npd)
    gu = np.empty((nch, N, w), npd) if want_u else np.empty((1, 1, w), npd)
    if scheduler._MODEL_PROCS:
        scheduler._await_model_backward((td, w))
    fn = _entry("mb", w)
    _run_chunks(lambda lo, hi: fn(W, a2, uL, cs, X, K, gL, want_u, gW, gb1, ga2, gb2, gu, lo, hi,
                                  *_scratch(npd, (L, w), (L, w), (4, L, w), (L, w), (L, w), w, w, w)), nch)
    scheduler._prefetch_closed_loop(td)  # a thread only after this compile: numba compiles under one global lock
    return gW, gb1, ga2, gb2, gu


def _lane_grad(acc: np.ndarray, shape) -> torch.Tensor:
    """A parameter's gradient from its per-lane accumulators: float64 sums rounded to the dtype (numpy's cast:
    the same rounding as torch's)."""
    return torch.from_numpy(_lane_sum(acc).astype(acc.dtype).reshape(shape))


class _ModelRollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, A1, b1, A2, b2, u, dt, zoh):
        B = u.shape[0]
        W, bb1, a2, bb2 = _np(A1), _np(b1), _np(A2).reshape(-1), _np(b2).reshape(-1)
        cs = _consts(dt, W.dtype, zoh=zoh)
        uL = _to_lanes(u.detach().numpy(), *_layout(B))
        lease, phiL = _model_forward(W, bb1, a2, bb2, uL, cs, A1.dtype, B, train=any(ctx.needs_input_grad[:4]))
        ctx.save_for_backward(A1, b1, A2, b2)
        ctx.state = (lease, uL, cs, B, W, a2)
        return _from_lanes(phiL, B)

    @staticmethod
    def backward(ctx, gphi):
        A1, b1, A2, b2 = ctx.saved_tensors  # (autograd's check that they were not modified in place)
        lease, uL, cs, B, W, a2 = ctx.state  # the forward's arrays of A1, A2
        dtp = A1.dtype
        ni = ctx.needs_input_grad
        want_u = bool(ni[4])
        gL = _to_lanes(gphi.detach().to(dtp).numpy(), uL.shape[0], uL.shape[2])
        gW, gb1, ga2, gb2, gu = _model_backward(W, a2, uL, cs, lease, gL, want_u, dtp)
        grads = [_lane_grad(g, p.shape) if ni[i] else None for i, (g, p) in enumerate(zip((gW, gb1, ga2, gb2),
                                                                                         (A1, b1, A2, b2)))]
        return (*grads, _from_lanes(gu, B) if want_u else None, None, None)


class _ModelObjective:
    """The model-learning loss on fixed data and its parameter gradients, without autograd.

    ``objective(A1, b1, A2, b2)`` returns ``(loss, [gA1, gb1, gA2, gb2])``: the
    value and the gradients that ``anodec.training.model_loss(...)`` and its
    ``backward()`` give (``grads`` is None when the loss is not finite). It
    runs the same kernels as :func:`model_rollout`, lays the inputs into lanes
    once instead of every step, and forms the output cotangent with the
    operations of torch's autograd formulas (``MeanBackward``/``DivBackward``,
    ``SumBackward``, ``MulBackward``, ``PowBackward``), so the gradients are the
    same bits (``tests/test_training.py``). Used by
    :func:`~anodec.training.fit_model` with ``backend="fast"``.

    Parameters
    ----------
    u, phi : torch.Tensor
        ``(B, N)`` inputs and measured outputs, one dtype (float32 or float64).
    dt : float
        Sample period and RK4 step.
    hold : {"linear", "zoh"}
        How ``u`` is applied between samples.
    weights : torch.Tensor, optional
        ``(B, N)`` sample weights: the weighted mean instead of the mean.
    loss : {"squared", "absolute"}
        The error norm (``anodec.training.LOSSES``).
    """

    def __init__(self, u: torch.Tensor, phi: torch.Tensor, dt: float, hold: str = "linear",
                 weights: torch.Tensor | None = None, loss: str = "squared") -> None:
        zoh = _check_hold(hold)
        if loss not in ("squared", "absolute"):
            raise ValueError(f"loss must be 'squared' or 'absolute', got {loss!r}")
        self._abs = loss == "absolute"
        self._td = _check_dtype(u, phi, *(() if weights is None else (weights,)))
        if u.dim() != 2 or phi.shape != u.shape or (weights is not None and weights.shape != u.shape):
            raise ValueError(f"u, phi (and weights) must share one (B, N) shape, got {tuple(u.shape)}, "
                             f"{tuple(phi.shape)}" + ("" if weights is None else f", {tuple(weights.shape)}"))
        self._batch = u.shape[0]
        npd = np.dtype(np.float32 if self._td is torch.float32 else np.float64)
        self._cs = _consts(float(dt), npd, zoh=zoh)
        self._uL = _to_lanes(_np(u), *_layout(self._batch))
        self._phi = phi.detach()
        self._w = None if weights is None else weights.detach()
        one = torch.ones((), dtype=self._td)
        with torch.no_grad():
            if self._w is None:  # MeanBackward: the incoming 1 divided by the number of samples
                self._coef = (one / phi.numel()).numpy()
            else:  # DivBackward (1 / sum w), SumBackward (expand), MulBackward (times w)
                self._coef = ((one / self._w.sum()) * self._w).numpy()

    def __call__(self, A1: torch.Tensor, b1: torch.Tensor, A2: torch.Tensor, b2: torch.Tensor):
        W, bb1, a2, bb2 = _np(A1), _np(b1), _np(A2).reshape(-1), _np(b2).reshape(-1)
        lease, phiL = _model_forward(W, bb1, a2, bb2, self._uL, self._cs, self._td, self._batch, train=True)
        with torch.no_grad():
            diff = _from_lanes(phiL, self._batch) - self._phi
            err = torch.abs(diff) if self._abs else diff**2
            loss = float(torch.mean(err) if self._w is None else torch.sum(self._w * err) / self._w.sum())
        if not math.isfinite(loss):
            return loss, None
        if self._abs:  # AbsBackward: grad * sgn(diff)
            g = self._coef * np.sign(diff.numpy())
        else:
            g = self._coef * (W.dtype.type(2) * diff.numpy())  # PowBackward: grad * (2 * diff ** 1)
        gL = _to_lanes(g, self._uL.shape[0], self._uL.shape[2])
        accs = _model_backward(W, a2, self._uL, self._cs, lease, gL, False, self._td)[:4]
        return loss, [_lane_grad(acc, p.shape) for acc, p in zip(accs, (A1, b1, A2, b2))]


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
        if scheduler._PREFETCH_PROCS and not awz:
            scheduler._await_closed_loop((mA1.dtype, w), forward=True)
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
        if scheduler._PREFETCH_PROCS and not zone:
            scheduler._await_closed_loop((dtp, w), forward=False)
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

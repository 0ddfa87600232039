"""Folding a linear RK4 step into matrices: shared by the controller runtime and the kernels."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["fold_linear_rk4", "fold_linear_rk4_torch"]


def fold_linear_rk4(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Fold one 3/8-rule RK4 step of ``dx/dt = A x + B w`` (``w`` held) into matrices.

    For a linear ODE every RK4 stage is linear in ``(x, w)``, so the step is
    ``x_{k+1} = M x_k + N w_k`` with ``M = P(A dt)``,
    ``N = dt (I + A dt/2 + (A dt)^2/6 + (A dt)^3/24) B`` and
    ``P(Z) = I + Z + Z^2/2 + Z^3/6 + Z^4/24`` (the same for every 4-stage,
    4th-order explicit RK method on linear, autonomous systems).

    Parameters
    ----------
    A : numpy.ndarray
        ``(n, n)`` state matrix.
    B : numpy.ndarray
        ``(n, m)`` input matrix.
    dt : float
        Step (s).

    Returns
    -------
    M, N : numpy.ndarray
        ``(n, n)`` and ``(n, m)``.
    """
    return _fold(A, B, dt, np.eye(A.shape[0]))


def fold_linear_rk4_torch(A: torch.Tensor, B: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`fold_linear_rk4` in torch, differentiable w.r.t. ``A`` and ``B`` (same formula, same order)."""
    return _fold(A, B, dt, torch.eye(A.shape[0], dtype=A.dtype))


def _fold(A, B, dt: float, eye):
    """The formula of :func:`fold_linear_rk4` for NumPy arrays or torch tensors (``eye``: the identity of either)."""
    Z = A * dt
    Z2 = Z @ Z
    Z3 = Z2 @ Z
    M = eye + Z + Z2 / 2 + Z3 / 6 + Z3 @ Z / 24
    N = dt * (eye + Z / 2 + Z2 / 6 + Z3 / 24) @ B
    return M, N

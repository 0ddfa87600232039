"""The data layout the compiled kernels and their callers agree on: lane chunks and the constant vector.

A batch of trajectories is cut into chunks of ``w`` lanes (:func:`_layout`,
from the batch size alone); every kernel also takes a small vector ``cs`` of
per-call constants (:func:`_consts`), whose slots are named here. numpy only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LANES"]

#: Lane padding quantum (one AVX register of float32).
LANES = 8
#: Chunk width for batches of more than ``3 * LANES`` trajectories.
_WIDE = 64

# Layout of the per-call constant vector ``cs`` (cast to the input dtype so
# float32 kernels never promote to float64 through Python float literals).
# ``_F0.._F3`` are the interpolation weights of sample k+1 at the four stages
# (the stage times / dt for linear interpolation, all zero for a zero-order
# hold); ``_HOLD`` is 1 in the sampled closed loop (controller output and the
# angle it sees held over the step, see :func:`anodec.kernels.closed_loop_rollout`), else 0.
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

"""A plant dominated by dead time: two lags behind an 80 ms transport delay."""

from __future__ import annotations

from collections import deque

import numpy as np

from ._sim import SimulatedRig, zoh

__all__ = ["DeadTimeRig"]


class DeadTimeRig(SimulatedRig):
    """Second-order lag behind a transport delay (a :class:`anodec.rig.Rig`).

    ``phi = K / ((tau1 s + 1)(tau2 s + 1)) e^{-L s} u`` with ``K = 1/6 rad``
    per unit, ``tau1 = 0.25 s``, ``tau2 = 0.05 s`` and dead time ``L = 80 ms``
    (8 samples), discretised exactly (zero-order hold). ``reset()`` starts at
    rest at ``phi = 0`` with ``u = 0`` in the delay line.

    Parameters
    ----------
    seed : int
        Sensor-noise seed.
    noise_deg : float
        Sensor noise (deg).
    """

    dt = 0.01
    u_min, u_max = -6.0, 6.0
    phi_min, phi_max = -1.0, 1.0
    gain = 1.0 / 6.0
    tau1, tau2 = 0.25, 0.05
    delay = 0.08

    def __init__(self, seed: int = 0, *, noise_deg: float = 0.1) -> None:
        super().__init__(seed, noise_deg=noise_deg)
        A = np.array([[-1 / self.tau2, 0.0], [1 / self.tau1, -1 / self.tau1]])
        B = np.array([self.gain / self.tau2, 0.0])
        Ad, Bd = zoh(A, B, self.dt)
        self._ad = [float(v) for v in Ad.ravel()]
        self._bd = [float(v) for v in Bd]
        self._nd = int(round(self.delay / self.dt))

    def _initial_state(self) -> float:
        self._x1 = self._x2 = 0.0
        self._line = deque([0.0] * self._nd)
        return 0.0

    def _advance(self, u: float) -> float:
        self._line.append(u)
        ud = self._line.popleft()
        a, b = self._ad, self._bd
        x1, x2 = self._x1, self._x2
        self._x1 = a[0] * x1 + a[1] * x2 + b[0] * ud
        self._x2 = a[2] * x1 + a[3] * x2 + b[1] * ud
        return self._x2

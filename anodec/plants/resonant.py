"""A lightly damped, fast resonance: a flexible link behind a fast motor."""

from __future__ import annotations

import math

import numpy as np

from ._sim import SimulatedRig, zoh

__all__ = ["ResonantLinkRig"]


class ResonantLinkRig(SimulatedRig):
    """Flexible link with a lightly damped 6 Hz mode (a :class:`anodec.rig.Rig`).

    Motor ``v' = (u - v) / tau_m`` (``tau_m = 20 ms``) drives the link tip
    through a spring: ``phi'' = w_n^2 (K v - phi) - 2 zeta w_n phi'`` with
    ``f_n = 6 Hz``, ``zeta = 0.03``, ``K = 1/6 rad`` per unit. Linear,
    discretised exactly (zero-order hold). High-gain feedback or sharp
    reference steps ring for about a second. ``reset()`` starts at rest at 0.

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
    tau_m = 0.02
    f_n = 6.0
    zeta = 0.03

    def __init__(self, seed: int = 0, *, noise_deg: float = 0.1) -> None:
        super().__init__(seed, noise_deg=noise_deg)
        wn = 2 * math.pi * self.f_n
        A = np.array([[-1 / self.tau_m, 0.0, 0.0], [0.0, 0.0, 1.0], [wn**2 * self.gain, -(wn**2), -2 * self.zeta * wn]])
        B = np.array([1 / self.tau_m, 0.0, 0.0])
        Ad, Bd = zoh(A, B, self.dt)
        self._ad = [[float(v) for v in row] for row in Ad]
        self._bd = [float(v) for v in Bd]

    def _initial_state(self) -> float:
        self._x = [0.0, 0.0, 0.0]
        return 0.0

    def _advance(self, u: float) -> float:
        a, b, x = self._ad, self._bd, self._x
        self._x = [a[i][0] * x[0] + a[i][1] * x[1] + a[i][2] * x[2] + b[i] * u for i in range(3)]
        phi = self._x[1]
        if phi > self.phi_max or phi < self.phi_min:
            # end stop: clamp and stop the link
            phi = min(max(phi, self.phi_min), self.phi_max)
            self._x[1], self._x[2] = phi, 0.0
        return phi

"""A geared joint with strong backlash (rate-independent play hysteresis)."""

from __future__ import annotations

import math

from ._sim import SimulatedRig

__all__ = ["BacklashRig"]


class BacklashRig(SimulatedRig):
    """A position servo driving the load through a gear with play (a :class:`anodec.rig.Rig`).

    The motor angle follows ``m' = (K u - m) / tau_m`` (``K = 0.2 rad`` per
    unit, ``tau_m = 0.1 s``, exact), and the load angle ``phi`` is the play
    operator of ``m`` with half-width ``b = 0.1 rad``: it stays put until the
    motor has crossed the gap, then is dragged along at ``m -+ b``. The play is
    rate-independent hysteresis 0.2 rad wide (10 % of the range); Coulomb
    friction holds the load where the gear left it. 5 substeps per period.
    ``reset()`` starts at rest at ``phi = m = 0``.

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
    gain = 0.2
    tau_m = 0.1
    play = 0.1
    substeps = 5

    def __init__(self, seed: int = 0, *, noise_deg: float = 0.1) -> None:
        super().__init__(seed, noise_deg=noise_deg)
        self._am = math.exp(-self.dt / self.substeps / self.tau_m)

    def _initial_state(self) -> float:
        self._m = 0.0
        self._phi = 0.0
        return 0.0

    def _advance(self, u: float) -> float:
        m, phi, am, b = self._m, self._phi, self._am, self.play
        target = self.gain * u
        for _ in range(self.substeps):
            m = target + am * (m - target)
            if m - phi > b:
                phi = m - b
            elif phi - m > b:
                phi = m + b
        phi = min(max(phi, self.phi_min), self.phi_max)
        self._m, self._phi = m, phi
        return phi

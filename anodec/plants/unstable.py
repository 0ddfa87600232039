"""An open-loop-unstable joint: an inverted pendulum driven through a lagging actuator."""

from __future__ import annotations

import math

from ._sim import SimulatedRig

__all__ = ["InvertedPendulumRig"]


class InvertedPendulumRig(SimulatedRig):
    """Inverted pendulum on a torque actuator, open-loop unstable (a :class:`anodec.rig.Rig`).

    ``phi'' = a sin(phi) - c phi' + b v`` with the actuator ``v' = (u - v) / tau_a``;
    stiff end stops at ``+-1 rad`` (the angle is clamped there and the outward
    velocity removed). Upright (``phi = 0``) is an unstable equilibrium with the
    pole ``~ sqrt(a) = 4.5 rad/s`` (time constant 0.22 s): without feedback the
    pendulum falls onto a stop within about a second. ``reset()`` starts nearly upright,
    at rest, tilted by 0.3-1.1 deg (either side, drawn from the trial's seed). Integrated with semi-implicit Euler at 1 ms (10 substeps).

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
    a = 20.0  # 1/s^2, gravity over inertia
    c = 10.0  # 1/s, viscous damping over inertia
    b = 5.0  # rad/(s^2 unit u)
    tau_a = 0.02  # s, actuator lag
    substeps = 10

    def _initial_state(self) -> float:
        # a small tilt, drawn from the trial's noise stream, so that it falls without feedback
        tilt = float(self._rng.uniform(0.005, 0.02)) * (1.0 if self._rng.random() < 0.5 else -1.0)
        self._phi, self._w, self._v = tilt, 0.0, 0.0
        return tilt

    def _advance(self, u: float) -> float:
        h = self.dt / self.substeps
        phi, w, v = self._phi, self._w, self._v
        a, c, b = self.a, self.c, self.b
        av = h / (self.tau_a + h)
        for _ in range(self.substeps):
            v += av * (u - v)
            w += h * (a * math.sin(phi) - c * w + b * v)
            phi += h * w
            if phi > self.phi_max:
                phi = self.phi_max
                w = min(w, 0.0)
            elif phi < self.phi_min:
                phi = self.phi_min
                w = max(w, 0.0)
        self._phi, self._w, self._v = phi, w, v
        return phi

"""Shared machinery of the suite's simulated plants: seeded sensor noise, clipping, end stops."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SimulatedRig", "finite_command"]

_BLOCK = 1024


def finite_command(u, plant: str) -> float:
    """``float(u)``, or a ValueError naming ``plant`` if it is NaN or inf (as the rig driver's safe stop refuses it)."""
    u = float(u)
    if not math.isfinite(u):
        raise ValueError(f"{plant}.step(u): u={u!r} is not finite (NaN or inf); expected a finite command (bar), "
                         "it is not applied")
    return u


class SimulatedRig:
    """Base class of the suite's cheap simulated plants (a :class:`anodec.rig.Rig`).

    Subclasses set the class attributes ``dt, u_min, u_max, phi_min, phi_max``
    and implement ``_initial_state()`` (rest state, returns the true angle) and
    ``_advance(u) -> true angle`` (one period with ``u`` held).

    Parameters
    ----------
    seed : int
        Seeds the sensor noise: the ``n``-th ``reset()`` draws from
        ``SeedSequence(seed, spawn_key=(n,))``, so a trial does not depend on
        what ran before it.
    noise_deg : float
        Standard deviation of white sensor noise (deg).
    """

    dt: float = 0.01
    u_min: float = -6.0
    u_max: float = 6.0
    phi_min: float = -1.0
    phi_max: float = 1.0

    def __init__(self, seed: int = 0, *, noise_deg: float = 0.1) -> None:
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not (math.isfinite(noise_deg) and noise_deg >= 0):
            raise ValueError(f"noise_deg must be a finite number >= 0, got {noise_deg!r}")
        self.seed = int(seed)
        self.noise_std = math.radians(noise_deg)
        self._n_resets = 0
        self._ready = False
        self._phi_true = 0.0

    # -- subclass hooks ---------------------------------------------------------
    def _initial_state(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def _advance(self, u: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- Rig protocol -------------------------------------------------------------
    def _noise(self) -> float:
        if self._pos >= _BLOCK:
            self._buf = self._rng.standard_normal(_BLOCK)
            self._pos = 0
        v = self._buf[self._pos]
        self._pos += 1
        return float(v)

    def reset(self) -> float:
        """Restart from the plant's rest state; return the measured angle (rad)."""
        n = self._n_resets
        self._n_resets += 1
        self._rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(n,)))
        self._pos = _BLOCK
        self._phi_true = float(self._initial_state())
        self._ready = True
        return self._phi_true + self.noise_std * self._noise()

    def step(self, u: float) -> float:
        """Hold ``u`` (clipped to ``[u_min, u_max]``) for one period; return the measured angle (rad).

        NaN or inf is a ValueError (nothing is applied), not a command at a limit.
        """
        if not self._ready:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        u = min(max(finite_command(u, type(self).__name__), self.u_min), self.u_max)
        self._phi_true = float(self._advance(u))
        return self._phi_true + self.noise_std * self._noise()

    @property
    def true_angle(self) -> float:
        """The simulated angle without sensor noise (rad)."""
        return self._phi_true


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``x+ = Ad x + Bd u`` of ``x' = A x + B u``."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * dt
    M[:n, n] = B.ravel() * dt
    E = expm(M)
    return E[:n, :n], E[:n, n]

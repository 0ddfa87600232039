"""Shared fixtures: small plants that satisfy the Rig protocol."""

from __future__ import annotations

import importlib.util
import math
import os

import numpy as np
import pytest

# The fast kernels are the training default; the plain torch loop is the fallback.
FAST = importlib.util.find_spec("anodec.kernels") is not None
BACKEND = os.environ.get("ANODEC_TEST_BACKEND", "fast" if FAST else "torch")


class FirstOrderPlant:
    """``tau dphi/dt = -phi + gain * u``, saturated start at ``phi_max``; a ten-line rig."""

    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0

    def __init__(self, tau: float = 0.2, gain: float = 0.15) -> None:
        self.tau, self.gain = tau, gain

    def reset(self) -> float:
        self.phi = 0.9
        return self.phi

    def step(self, u: float) -> float:
        a = math.exp(-self.dt / self.tau)
        self.phi = a * self.phi + (1 - a) * self.gain * u
        return self.phi


class NonlinearPlant(FirstOrderPlant):
    """A small nonlinear plant: saturating gain and a cubic spring."""

    def step(self, u: float) -> float:
        for _ in range(10):
            dphi = (-self.phi - 0.5 * self.phi**3 + self.gain * 6 * math.tanh(u / 4)) / self.tau
            self.phi += self.dt / 10 * dphi
        return self.phi


class NaNPlant(FirstOrderPlant):
    """Returns NaN after a few steps, like a broken sensor."""

    def reset(self) -> float:
        self.k = 0
        return super().reset()

    def step(self, u: float) -> float:
        self.k += 1
        return float("nan") if self.k > 3 else super().step(u)


@pytest.fixture
def first_order() -> FirstOrderPlant:
    return FirstOrderPlant()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)

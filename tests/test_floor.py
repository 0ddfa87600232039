"""The scoreboard's transient floor and excess ratio (anodec.bench.floor)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from anodec.bench.floor import excess_ratio_seeds, excess_ratios, transient_floor


class Integrator:
    """phi' = u from the saturated start 0.9: at full command the angle moves 0.01 rad per sample."""

    dt, u_min, u_max, phi_min, phi_max = 0.01, -1.0, 1.0, -1.0, 1.0

    def reset(self) -> float:
        self.phi = 0.9
        return self.phi

    def step(self, u: float) -> float:
        self.phi += self.dt * u
        return self.phi


def test_floor_of_a_step_on_an_integrator_is_the_ramp_error():
    n = 500
    floor = transient_floor(Integrator, np.zeros(n))
    # error 0.9, 0.89, ... down to the crossing after 90 samples, zero after
    e = 0.9 - 0.01 * np.arange(90)
    assert floor == pytest.approx(math.degrees(math.sqrt(np.sum(e**2) / n)), rel=1e-9)
    assert transient_floor(Integrator, np.full(n, 0.9)) == 0.0  # already there
    # the lower of the two full commands: a reference above the start is reached with u_max
    assert transient_floor(Integrator, np.full(n, 0.95)) == pytest.approx(math.degrees(math.sqrt(np.sum((0.05 - 0.01 * np.arange(5)) ** 2) / n)))


def test_excess_ratio_is_one_for_the_baseline_and_zero_at_the_floor():
    floors = {"p": {("step", 0): 2.0, ("step", 1): 4.0}}  # mean floor 3
    rows = []
    for seed in (0, 1):
        for i in (0, 1):
            rows += [("p", seed, "pi_tuned", "step", i, 7.0), ("p", seed, "better", "step", i, 5.0), ("p", seed, "floor", "step", i, 3.0)]
    quality = pd.DataFrame(rows, columns=["plant", "seed", "method", "references", "index", "rmse"])
    r = excess_ratios(quality, floors)
    assert r["pi_tuned"]["p"] == 1.0 and r["better"]["p"] == pytest.approx(0.5) and r["floor"]["p"] == 0.0
    assert excess_ratios(quality, {}) == {}  # no floors: left out
    seeds = excess_ratio_seeds(quality, floors)
    assert seeds["better"]["p"] == {0: pytest.approx(0.5), 1: pytest.approx(0.5)} and set(seeds["pi_tuned"]["p"].values()) == {1.0}

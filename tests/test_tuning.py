"""tune_pid: the relay + rule + budgeted search auto-tuner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from anodec import PID, tune_pid
from anodec.plants import DeadTimeRig, InvertedPendulumRig, ResonantLinkRig
from anodec.tuning import LIMIT_MARGIN, pi_trial_cost


class FOPDT:
    """A noise-free first-order lag with 50 ms dead time (a PI has a finite best here, limited by the delay)."""

    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0

    def __init__(self, tau: float = 0.3, gain: float = 1.0 / 6.0, delay: int = 5) -> None:
        self.a, self.gain, self.delay = math.exp(-self.dt / tau), gain, delay

    def reset(self) -> float:
        self.phi = 0.0
        self.line = [0.0] * self.delay
        return self.phi

    def step(self, u: float) -> float:
        self.line.append(u)
        ud = self.line.pop(0)
        self.phi = self.a * self.phi + (1 - self.a) * self.gain * ud
        return self.phi


def _refs(n: int = 300, seed: int = 99):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(4):
        r = np.full(n, rng.uniform(-0.5, 0.5))
        r[n // 2 :] = rng.uniform(-0.5, 0.5)
        out.append(r)
    return out


def _mean_cost(rig, pid, refs):
    return float(np.mean([pi_trial_cost(rig, pid, r)[0] for r in refs]))


def test_tuner_close_to_the_grid_optimum_on_a_first_order_plant_with_delay():
    refs = _refs()
    kps, kis = np.geomspace(2, 100, 12), np.geomspace(2, 400, 12)
    grid = {(kp, ki): _mean_cost(FOPDT(), PID(kp, ki), refs) for kp in kps for ki in kis}
    (kp_best, ki_best), best = min(grid.items(), key=lambda kv: kv[1])
    assert 2 < kp_best < 100 and 2 < ki_best < 400, "the grid optimum must lie inside the grid for the test to mean anything"
    pid = tune_pid(FOPDT(), seed=0, budget_s=60.0)
    tuned = _mean_cost(FOPDT(), pid, refs)
    worst = max(grid.values())
    assert tuned <= 1.25 * best, (tuned, best, pid)
    assert tuned < 0.5 * worst
    assert pid.tuning.rule.startswith("tyreus")
    assert math.isfinite(pid.tuning.ku) and pid.tuning.tu > 0


def test_budget_and_bookkeeping():
    pid = tune_pid(DeadTimeRig(0), seed=1, budget_s=20.0)
    r = pid.tuning
    assert 0 < r.rig_time_s <= 20.0 + 1e-9
    assert r.trials >= 3 and len(r.history) >= 2
    assert pid.kd == 0.0 and pid.anti_windup
    assert (pid.u_min, pid.u_max) == (-6.0, 6.0)
    assert r.best_cost == min(h["cost"] for h in r.history)


def test_deterministic_for_a_seed_and_seed_changes_the_draws():
    a = tune_pid(DeadTimeRig(0), seed=3, budget_s=20.0)
    b = tune_pid(DeadTimeRig(0), seed=3, budget_s=20.0)
    c = tune_pid(DeadTimeRig(0), seed=4, budget_s=20.0)
    assert (a.kp, a.ki) == (b.kp, b.ki)
    assert a.tuning.history == b.tuning.history
    assert a.tuning.history != c.tuning.history


class Recorder:
    """Wraps a rig; records every trial's angles."""

    def __init__(self, rig) -> None:
        self.rig = rig
        self.dt, self.u_min, self.u_max, self.phi_min, self.phi_max = rig.dt, rig.u_min, rig.u_max, rig.phi_min, rig.phi_max
        self.trials: list[list[float]] = []

    def reset(self) -> float:
        phi = self.rig.reset()
        self.trials.append([phi])
        return phi

    def step(self, u: float) -> float:
        phi = self.rig.step(u)
        self.trials[-1].append(phi)
        return phi


@pytest.mark.parametrize("plant", [InvertedPendulumRig, ResonantLinkRig])
def test_trials_that_reach_a_limit_are_stopped_and_counted(plant):
    rec = Recorder(plant(0))
    pid = tune_pid(rec, seed=0, budget_s=30.0)
    m = LIMIT_MARGIN * 2.0
    stopped = 0
    for phis in rec.trials:
        phis = np.abs(np.asarray(phis))
        at_limit = np.flatnonzero(phis > 1.0 - m)
        # a trial ends at the first sample in the limit band (these plants start at rest at 0, inside it)
        assert at_limit.size <= 1, "a tuning trial went on after reaching the angle limit"
        stopped += at_limit.size
    assert stopped == pid.tuning.aborted
    assert len(rec.trials) == pid.tuning.trials
    if plant is ResonantLinkRig:
        assert pid.tuning.aborted > 0, "the full-amplitude relay rings the resonance into the stops"


def test_open_loop_unstable_plant_is_stabilised():
    pid = tune_pid(InvertedPendulumRig(0), seed=0, budget_s=30.0)
    ref = np.full(500, 0.3)
    ref[250:] = -0.3
    rmse, _ = pi_trial_cost(InvertedPendulumRig(5), pid, ref)
    assert rmse < 10.0, (rmse, pid)
    # the paper's gains cannot hold it: the comparison is not trivial
    assert pi_trial_cost(InvertedPendulumRig(5), PID(2.0, 30.0), ref)[0] > 2 * rmse


def test_bad_input():
    with pytest.raises(ValueError, match="budget_s"):
        tune_pid(DeadTimeRig(0), budget_s=1.0)
    with pytest.raises(ValueError, match="first_step"):
        tune_pid(DeadTimeRig(0), budget_s=20.0, first_step=1.0)

    class NaNRig(FOPDT):
        def step(self, u):
            return math.nan

    with pytest.raises(RuntimeError, match="non-finite|finite angle"):
        tune_pid(NaNRig(), budget_s=20.0)
    with pytest.raises(TypeError):
        tune_pid(object(), budget_s=20.0)

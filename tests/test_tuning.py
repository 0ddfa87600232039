"""tune_pid: the relay + rule + budgeted search auto-tuner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from anodec import PID, tune_pid
from anodec.errors import PoorTuningError, TuningWarning
from anodec.plants import DeadTimeRig, InvertedPendulumRig, ResonantLinkRig
from anodec.tuning import CHATTER_LIMIT, HOLD_MARGIN, LIMIT_MARGIN, NOISE_FRACTION, _training_references, pi_trial_cost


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


# --- failing loudly: relay retries, gain bounds, the hold-still check -------------------------------------------


class Tank:
    """The README's plant: a first-order tank behind a saturating valve, saturated start state."""

    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0

    def reset(self) -> float:
        self.phi = 0.9
        return self.phi

    def step(self, u: float) -> float:
        self.phi += self.dt * (math.tanh(u / 3) - self.phi) / 0.3
        return self.phi


class Deadband(Tank):
    """A first-order lag behind a valve that does nothing for ``|u| <= 3.5``: a quarter-range relay never moves it."""

    def reset(self) -> float:
        self.phi = -0.9
        return self.phi

    def step(self, u: float) -> float:
        v = math.copysign(max(abs(u) - 3.5, 0.0), u) / 2.5
        self.phi += self.dt * (v - self.phi) / 0.2
        return self.phi


class Drift(Deadband):
    """An integrator with an offset: at mid command it drifts up at 1 rad/s; ``u = -3`` only stops it."""

    def step(self, u: float) -> float:
        self.phi = min(max(self.phi + self.dt * (u + 3.0) / 3.0, -1.0), 1.0)
        return self.phi


class Stuck(Deadband):
    """An output that does not respond to the input: no PI can beat holding still."""

    def step(self, u: float) -> float:
        return self.phi


class NoisyFOPDT(FOPDT):
    """:class:`FOPDT` seen through a sensor with seeded white noise of std ``sigma``."""

    def __init__(self, sigma: float, seed: int = 0) -> None:
        super().__init__()
        self.sigma, self.rng = sigma, np.random.default_rng(seed)

    def reset(self) -> float:
        return super().reset() + self.sigma * float(self.rng.standard_normal())

    def step(self, u: float) -> float:
        return super().step(u) + self.sigma * float(self.rng.standard_normal())


def _command_chatter(pid, rig, ref) -> float:
    """Mean |u_k - u_(k-1)| over the command range, after the first 100 samples of each half of ``ref``."""
    rt = pid.runtime(rig.dt)
    rt.reset()
    phi, us = rig.reset(), []
    for r in ref:
        us.append(rt.step(phi, float(r)))
        phi = rig.step(us[-1])
    us = np.asarray(us)
    half = ref.size // 2
    settled = np.r_[us[100:half], us[half + 100:]]
    return float(np.mean(np.abs(np.diff(settled)))) / (rig.u_max - rig.u_min)


def test_relay_that_never_reaches_the_set_point_is_retried_with_a_larger_amplitude():
    pid = tune_pid(Deadband(), seed=0, budget_s=30.0)
    r = pid.tuning
    assert [a["outcome"] for a in r.relay_attempts] == ["no switch (never reached the set point)", "oscillated"]
    assert r.relay_attempts[1]["amplitude"] == 2 * r.relay_attempts[0]["amplitude"] == 6.0
    assert r.rule == "tyreus-luyben, then ziegler-nichols (relay attempt 2)" and math.isfinite(r.ku)
    # the range rule the tuner fell back on before retries were added tracks far worse on this plant
    ref = np.full(400, 0.5)
    ref[200:] = -0.3
    fallback = PID(kp=0.2 * 12.0 / 2.0, ki=0.2 * 12.0 / 2.0 / 0.5)
    assert pi_trial_cost(Deadband(), pid, ref)[0] < 0.6 * pi_trial_cost(Deadband(), fallback, ref)[0]


def test_relay_that_drifts_against_its_push_is_retried_with_a_moved_centre():
    pid = tune_pid(Drift(), seed=0, budget_s=30.0)
    r = pid.tuning
    first, second = r.relay_attempts
    assert first["outcome"].startswith("drift against the relay") and first["centre"] == 0.0
    assert second["outcome"] == "oscillated" and second["centre"] == -first["amplitude"]
    assert r.rule.endswith("(relay attempt 2)") and math.isfinite(r.ku) and r.trials >= 3
    assert r.best_cost < 0.6 * r.hold_still_cost


def test_a_relay_that_can_do_nothing_falls_back_and_says_why():
    with pytest.warns(TuningWarning):
        pid = tune_pid(Stuck(), seed=0, budget_s=30.0)
    r = pid.tuning
    assert [a["amplitude"] for a in r.relay_attempts] == [3.0, 6.0]
    assert r.relay_attempts[-1]["outcome"].endswith("at the full command range")
    assert r.rule == "range-fallback (2 relay attempts, none oscillated)" and math.isnan(r.ku)


def test_gains_on_the_readme_tank_do_not_chatter_the_valve():
    before = PID(kp=1403.7, ki=28073.6)  # what the tuner returned here before the chatter check
    ref = np.concatenate([np.full(250, 0.4), np.full(250, -0.3)])  # the README's reference
    assert _command_chatter(before, Tank(), ref) > 0.3, "the old gains are a relay in effect: the test can fail"
    pid = tune_pid(Tank(), seed=0, budget_s=30.0)
    r = pid.tuning
    assert r.chattered >= 1 and all(h["chatter"] <= CHATTER_LIMIT for h in r.history if math.isfinite(h["cost"]))
    assert _command_chatter(pid, Tank(), ref) < 0.01
    assert pid.kp < 0.2 * before.kp and pid.ki < 0.2 * before.ki
    # and it tracks as well as the relay did
    assert pi_trial_cost(Tank(), pid, ref)[0] < 1.1 * pi_trial_cost(Tank(), before, ref)[0]


def test_gains_are_bounded_by_the_sensor_noise():
    sigma = 0.02
    pid = tune_pid(NoisyFOPDT(sigma), seed=0, budget_s=60.0)
    r = pid.tuning
    assert 0.7 * sigma < r.noise < 1.4 * sigma, r.noise
    assert r.kp_max == pytest.approx(NOISE_FRACTION * 12.0 / r.noise) and r.ki_max == pytest.approx(r.kp_max / 0.01)
    assert pid.kp <= r.kp_max and pid.ki <= r.ki_max
    assert all(h["kp"] <= r.kp_max and h["ki"] <= r.ki_max for h in r.history)
    assert r.beyond_bounds > 0 or "noise bound" in r.rule, "the bound must bind here for the test to mean anything"
    quiet = tune_pid(FOPDT(), seed=0, budget_s=60.0).tuning
    assert quiet.noise < 0.1 * sigma and quiet.beyond_bounds == 0


def test_a_plant_no_pi_can_move_warns_with_both_numbers_or_raises():
    with pytest.warns(TuningWarning, match=r"no better than holding the start angle: RMSE [\d.]+ deg against [\d.]+ deg"):
        pid = tune_pid(Stuck(), seed=0, budget_s=30.0)
    r = pid.tuning
    assert r.best_cost == pytest.approx(r.hold_still_cost) and r.best_median == pytest.approx(r.hold_still_median)
    with pytest.raises(PoorTuningError, match="kp=1.2, ki=2.4") as info:
        tune_pid(Stuck(), seed=0, budget_s=30.0, on_poor="raise")
    assert isinstance(info.value, RuntimeError) and info.value.pid.tuning.hold_still_cost == r.hold_still_cost


def test_hold_still_cost_is_that_of_holding_the_start_angle_and_a_good_tuning_is_quiet():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pid = tune_pid(FOPDT(), seed=0, budget_s=20.0, on_poor="raise")
    r = pid.tuning
    refs = _training_references(FOPDT(), 0, 300, 1)
    assert r.hold_still_cost == pytest.approx(np.degrees(np.sqrt(np.mean((refs[0] - 0.0) ** 2))))  # FOPDT starts at 0
    assert r.best_cost < HOLD_MARGIN * r.hold_still_cost


@pytest.mark.parametrize("value", ["ignore", None, "WARN"])
def test_bad_on_poor_is_a_clear_value_error(value):
    with pytest.raises(ValueError, match=f"on_poor must be 'warn' or 'raise', got {value!r}"):
        tune_pid(DeadTimeRig(0), budget_s=20.0, on_poor=value)

"""Plant B (twin spec section 9): Rig protocol, prototype numbers, determinism, a short design run."""

from __future__ import annotations

import time

import numpy as np
import pytest

import anodec
from anodec.plants.plant_b import BendingActuatorTwin, PlantBParams, plant_b_checks, plant_b_reference

from .conftest import BACKEND


@pytest.fixture(scope="module")
def checks() -> dict:
    return plant_b_checks(n_refs=3, duration=20.0)


def test_is_a_rig() -> None:
    tw = BendingActuatorTwin()
    anodec.check_rig(tw)
    assert isinstance(tw, anodec.Rig)
    assert (tw.dt, tw.u_min, tw.u_max, tw.phi_min, tw.phi_max) == (0.01, -6.0, 6.0, 0.0, 1.5)


def test_reset_saturates_near_phi_max() -> None:
    tw = BendingActuatorTwin(0)
    phi0 = tw.reset()
    assert 1.3 < phi0 < tw.phi_max
    assert tw.last_pressure == pytest.approx(tw.params.p_max, rel=1e-3)
    # holding u_max keeps it there (only slow creep remains)
    phi = [tw.step(6.0) for _ in range(100)]
    assert abs(phi[-1] - phi0) < 0.03


def test_one_sided_range() -> None:
    tw = BendingActuatorTwin(0)
    y = tw.simulate_open_loop(np.full(600, -6.0), measured=False)
    assert y[-1] == pytest.approx(tw.params.theta_max * tw.params.w, abs=0.02)  # vented, falling branch
    y = tw.simulate_open_loop(np.full(600, 6.0), precondition=False, measured=False)
    assert tw.phi_min < y[-1] < tw.phi_max


def test_transport_delay_and_latency() -> None:
    tw = BendingActuatorTwin(0, params=PlantBParams(noise_deg=0.0, quant_deg=0.0))
    u = np.concatenate([np.full(50, -6.0), np.full(20, 6.0)])
    y = tw.simulate_open_loop(u, precondition=False, measured=False)
    assert np.all(y[: 50 + 4] == 0.0)  # 40 ms dead time: nothing moves before t_50 + 0.04 s
    assert y[50 + 6] > 0.0
    m = tw.simulate_open_loop(u, precondition=False)
    assert np.allclose(m[2:], y[:-2])  # 20 ms sensor latency = 2 samples


def test_prototype_numbers(checks: dict) -> None:
    # spec 9 prototype: loop width 15 % of span; u -6 -> 0: 28 % overshoot, t90 230 ms
    assert 0.12 <= checks["loop_width"] <= 0.20
    assert 0.20 <= checks["overshoot"] <= 0.40
    assert 0.18 <= checks["t90_s"] <= 0.30


def test_pi_baseline(checks: dict) -> None:
    # spec 9 prototype: PI (kp 2, ki 30) on steps / splines, A 0.5, offset 0.75: 10-13 / 6-8 deg
    assert 7.0 <= checks["pi_step_deg"] <= 15.0
    assert 4.0 <= checks["pi_spline_deg"] <= 10.0


def test_deterministic_per_seed() -> None:
    u = 6 * np.sin(np.arange(300) * 0.05)
    a = BendingActuatorTwin(3).simulate_open_loop(u)
    b = BendingActuatorTwin(3).simulate_open_loop(u)
    c = BendingActuatorTwin(4).simulate_open_loop(u)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # step() and the batch path agree; trial n does not depend on what ran before
    tw = BendingActuatorTwin(3)
    tw.simulate_open_loop(np.zeros(10))
    s = [tw.reset(trial=0)] + [tw.step(v) for v in u]
    assert np.array_equal(np.asarray(s), a)
    r1 = BendingActuatorTwin(1, randomize=True)
    r2 = BendingActuatorTwin(1, randomize=True)
    assert r1.params == r2.params != PlantBParams()


def test_fast() -> None:
    tw = BendingActuatorTwin(0)
    tw.simulate_open_loop(np.zeros(10))  # compile / load cache
    start = time.perf_counter()
    tw.reset()
    for _ in range(500):
        tw.step(1.0)
    assert time.perf_counter() - start < 0.1


def test_errors() -> None:
    with pytest.raises(RuntimeError, match="before reset"):
        BendingActuatorTwin().step(0.0)
    tw = BendingActuatorTwin()
    tw.reset()
    with pytest.raises(ValueError, match="NaN"):
        tw.step(float("nan"))
    with pytest.raises(ValueError, match=r"BendingActuatorTwin.step\(u\): u=inf is not finite"):
        tw.step(float("inf"))
    with pytest.raises(ValueError, match="seed"):
        BendingActuatorTwin(-1)
    with pytest.raises(ValueError, match="tau_fill"):
        BendingActuatorTwin(params=PlantBParams(tau_fill=0.0))
    with pytest.raises(ValueError, match="family"):
        plant_b_reference("ramp", 0)


def test_references() -> None:
    for fam in ("step", "spline"):
        r = plant_b_reference(fam, 2, 10.0)
        assert r.shape == (1000,)
        assert 0.25 - 1e-12 <= r.min() and r.max() <= 1.25 + 1e-12
        assert np.array_equal(r, plant_b_reference(fam, 2, 10.0))


class _Zero:
    def reset(self) -> None:
        pass

    def step(self, phi: float, reference: float) -> float:
        return 0.0


def test_design_smoke() -> None:
    """A short ANODEC run on the unseen plant tracks constant references better than u = 0."""
    res = anodec.design(BendingActuatorTwin(), recipe="paper", model_steps=1000, controller_steps=300, trial_duration=3.0,
                        model_lr=1e-2, controller_lr=1e-2, backend=BACKEND, progress=False)
    assert res.model_fit.best_val_loss < 0.1 * res.model_fit.history["val_loss"][0]
    tw = BendingActuatorTwin(0)
    ours, zero = [], []
    for level in (0.4, 0.6, 0.8, 1.0, 1.2):
        ref = np.full(300, level)
        ours.append(anodec.evaluate(tw, res.controller, ref).rmse_deg)
        zero.append(anodec.evaluate(tw, _Zero(), ref).rmse_deg)
    assert np.mean(ours) < 0.8 * np.mean(zero)

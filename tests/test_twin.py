"""The digital twin: Rig protocol, determinism, speed, physics sanity, disturbances, raw data."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from anodec.plants.twin import Disturbance, PneumaticArmTwin, TwinParams, sarosi_force, setup_params
from anodec.protocols import Rig, check_rig


@pytest.fixture(scope="module")
def twin1():
    tw = PneumaticArmTwin(1, 0)
    tw.reset()
    tw.step(0.0)  # compile / load the numba cache once
    return tw


def test_rig_protocol(twin1):
    assert isinstance(twin1, Rig)
    check_rig(twin1)
    assert (twin1.dt, twin1.u_min, twin1.u_max, twin1.phi_min, twin1.phi_max) == (0.01, -6.0, 6.0, -1.0, 1.0)


def test_reset_saturates_near_phi_max(twin1):
    phi0 = twin1.reset()
    assert 0.85 < phi0 <= 1.0
    p1, p2 = twin1.last_pressures
    assert p1 == pytest.approx(6.0, abs=0.05) and p2 == pytest.approx(0.0, abs=0.05)
    assert twin1.t == 0.0
    twin1.step(0.0)
    assert twin1.t == pytest.approx(0.01)


def test_step_clips_and_rejects_nan(twin1):
    twin1.reset(trial=0)
    a = [twin1.step(100.0) for _ in range(50)]
    twin1.reset(trial=0)
    b = [twin1.step(6.0) for _ in range(50)]
    assert a == b
    with pytest.raises(ValueError, match="NaN"):
        twin1.step(float("nan"))
    for bad in (math.inf, -math.inf):  # not u_max / u_min: refused, as the rig driver's safe stop refuses it
        with pytest.raises(ValueError, match=r"PneumaticArmTwin.step\(u\): u=-?inf is not finite"):
            twin1.step(bad)
    with pytest.raises(RuntimeError, match="before reset"):
        PneumaticArmTwin(1, 0).step(0.0)


def test_deterministic_per_seed_and_batch_equals_steps():
    u = 4 * np.sin(np.arange(300) * 0.03)
    a = PneumaticArmTwin(1, 5)
    b = PneumaticArmTwin(1, 5)
    ya = [a.reset()] + [a.step(v) for v in u]
    yb = b.simulate_open_loop(u, trial=0)
    np.testing.assert_array_equal(ya, yb)
    yc = PneumaticArmTwin(1, 6).simulate_open_loop(u)
    assert not np.array_equal(yb, yc)  # another seed: another sensor offset and noise
    # trial n is the same whatever ran before
    a.reset()
    a.reset()
    y2 = a.simulate_open_loop(u)  # fourth reset -> stream 3
    np.testing.assert_array_equal(y2, PneumaticArmTwin(1, 5).simulate_open_loop(u, trial=3))


def test_sensor_quantisation_and_noise(twin1):
    q = 2 * np.pi / 4096
    y = twin1.simulate_open_loop(np.full(300, 6.0))
    np.testing.assert_allclose(y / q, np.round(y / q), atol=1e-9)
    truth = twin1.simulate_open_loop(np.full(300, 6.0), measured=False)
    err = np.degrees(y - truth)
    assert abs(err.mean() - np.degrees(twin1.sensor_offset)) < 0.05
    assert abs(np.degrees(twin1.sensor_offset)) <= 0.35
    assert 0.03 < err.std() < 0.08  # 0.05 deg noise plus quantisation (0.088/sqrt(12))


def test_speed_5s_trial(twin1):
    t0 = time.perf_counter()
    twin1.reset()
    for _ in range(500):
        twin1.step(1.0)
    assert time.perf_counter() - t0 < 0.5


def test_params_hash_and_table():
    q = setup_params(2)
    assert q.load_mass == 0.6 and q.load_arm == 0.25 and q.gravity_torque == pytest.approx(1.77, abs=0.01)
    assert q.total_inertia == pytest.approx(0.0445)
    assert PneumaticArmTwin(1).param_hash != PneumaticArmTwin(2).param_hash
    assert PneumaticArmTwin(1, 0).param_hash == PneumaticArmTwin(1, 9).param_hash
    r = PneumaticArmTwin(1, 1, randomize=True)
    assert r.param_hash != PneumaticArmTwin(1, 1).param_hash
    assert r.param_hash == PneumaticArmTwin(1, 1, randomize=True).param_hash
    for f in dataclasses.fields(TwinParams):
        assert f.metadata["unit"] is not None and f.metadata["source"], f.name
    with pytest.raises(ValueError, match="unknown TwinParams field"):
        setup_params(1, nope=1)
    with pytest.raises(ValueError, match="setup must be 1 or 2"):
        PneumaticArmTwin(3)


def test_force_map_values():
    assert float(sarosi_force(6.0, 0.0)) == pytest.approx(498.0, abs=1.0)
    assert float(sarosi_force(0.0, 0.05)) == 0.0
    # linear extrapolation for extension is continuous at eps = 0
    assert float(sarosi_force(3.0, -1e-9)) == pytest.approx(float(sarosi_force(3.0, 1e-9)), rel=1e-6)


def test_symmetry_and_end_stops():
    tw = PneumaticArmTwin(1, 0)
    up = tw.simulate_open_loop(np.full(500, 6.0), precondition=False, measured=False)
    dn = tw.simulate_open_loop(np.full(500, -6.0), precondition=False, measured=False)
    assert up[-1] == pytest.approx(-dn[-1], abs=1e-9)
    assert 0.9 < up[-1] < 1.0
    # a strong external push is stopped near +-1 rad
    tw.set_disturbances([Disturbance(0.0, 2.0, torque=8.0)])
    y = tw.simulate_open_loop(np.full(200, 6.0), measured=False)
    assert 1.0 < y.max() < 1.06


def test_setup2_gravity_reduces_range():
    y = PneumaticArmTwin(2, 0).simulate_open_loop(np.full(300, 6.0), measured=False)
    assert 0.7 < y[-1] < 0.9


def test_disturbances_poke_and_grab():
    u = np.full(400, 2.0)
    base = PneumaticArmTwin(1, 0).simulate_open_loop(u, measured=False)
    poke = PneumaticArmTwin(1, 0, disturbances=[Disturbance.poke(1.0, torque=-1.5)]).simulate_open_loop(
        u, measured=False)
    np.testing.assert_array_equal(base[:100], poke[:100])
    assert poke[115] < base[115] - 0.05  # pushed away
    tw = PneumaticArmTwin(1, 0)
    tw.set_disturbances([Disturbance.grab(0.5, duration=1.0, stiffness=200.0, damping=2.0)])
    g = tw.simulate_open_loop(np.concatenate([np.full(50, 6.0), np.full(350, -6.0)]), measured=False)
    assert abs(g[140] - g[55]) < 0.15 and g[250] < g[140] - 0.5  # held, then released
    with pytest.raises(ValueError, match="duration"):
        Disturbance(0.0, 0.0)


def test_pressures_follow_command():
    tw = PneumaticArmTwin(1, 0)
    _, p = tw.simulate_open_loop(np.full(100, 2.0), precondition=False, return_pressures=True)
    assert p[-1] == pytest.approx([4.0, 2.0], abs=0.01)

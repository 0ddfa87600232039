"""The plant suite: Rig protocol, determinism, the dynamics each plant is there for, references, MujocoRig."""

from __future__ import annotations

import math

import numpy as np
import pytest

from anodec import check_rig
from anodec.plants import (
    PLANTS,
    BacklashRig,
    DeadTimeRig,
    InvertedPendulumRig,
    ResonantLinkRig,
    evaluation_references,
    make_plant,
    plant_names,
)
from anodec.plants.suite import REFERENCE_COUNTS, paper_pi_fits
from anodec.tuning import _training_references

AVAILABLE = plant_names(available_only=True)


def _run(rig, u):
    out = [rig.reset()]
    out += [rig.step(v) for v in u]
    return np.asarray(out)


@pytest.mark.parametrize("name", AVAILABLE)
def test_rig_protocol_and_determinism(name):
    a, b, c = make_plant(name, 0), make_plant(name, 0), make_plant(name, 1)
    check_rig(a)
    u = np.sin(np.arange(200) * 0.05) * 0.5 * (a.u_max - a.u_min) + 0.5 * (a.u_max + a.u_min)
    ya, yb, yc = _run(a, u), _run(b, u), _run(c, u)
    assert np.isfinite(ya).all()
    np.testing.assert_array_equal(ya, yb)
    assert not np.array_equal(ya, yc), "another seed must give other sensor noise"
    # the n-th trial does not depend on what ran in the trials before it
    _run(a, -u)  # a's trial 1: another input
    fresh = make_plant(name, 0)
    fresh.reset()
    fresh.reset()
    np.testing.assert_array_equal(_run(a, u), _run(fresh, u))  # both trial 2


@pytest.mark.parametrize("name", AVAILABLE)
def test_non_finite_commands_are_refused(name):
    rig = make_plant(name, 0)
    rig.reset()
    for bad in (math.nan, math.inf, -math.inf):  # an error, as the rig driver's safe stop: never a command at a limit
        with pytest.raises(ValueError, match=r"step\(u\): u=.* is not finite"):
            rig.step(bad)
    assert math.isfinite(rig.step(0.0))  # nothing was applied: the plant goes on


@pytest.mark.parametrize("name", AVAILABLE)
def test_evaluation_references(name):
    spec = PLANTS[name]
    refs = evaluation_references(name)
    assert len(refs) == sum(REFERENCE_COUNTS.values()) >= 16
    assert {f for f, _, _ in refs} == {"step", "double_step", "spline"}
    lo, hi = spec.band
    rig = make_plant(name, 0)
    assert rig.phi_min <= lo < hi <= rig.phi_max
    n = int(round(spec.duration / rig.dt))
    for family, _, r in refs:
        assert r.shape == (n,)
        assert lo - 1e-12 <= r.min() and r.max() <= hi + 1e-12
        if family == "double_step":
            assert np.unique(r).size == 2
    again = evaluation_references(name)
    for (_, _, r1), (_, _, r2) in zip(refs, again):
        np.testing.assert_array_equal(r1, r2)
    # never the tuner's training references
    train = _training_references(rig, 0, n, 4)
    assert not any(np.allclose(t, r) for t in train for _, _, r in refs)


@pytest.mark.parametrize("name", [n for n in AVAILABLE if n != "unstable"])
def test_band_is_reachable(name):
    """Holding u_min and u_max brackets the reference band (the unstable plant is checked in closed loop below)."""
    lo, hi = PLANTS[name].band
    rig = make_plant(name, 0)
    n = int(round(4.0 / rig.dt))
    ends = []
    for u in (rig.u_min, rig.u_max):
        rig.reset()
        for _ in range(n):
            phi = rig.step(u)
        ends.append(phi)
    assert min(ends) < lo and max(ends) > hi, (ends, (lo, hi))


def test_unstable_plant_falls_open_loop():
    rig = InvertedPendulumRig(0)
    y = _run(rig, np.zeros(300))
    assert abs(rig.true_angle) == pytest.approx(1.0)
    assert np.abs(y[:10]).max() < 0.05  # starts upright
    # linearised pole sqrt(a) ... with damping: s^2 + c s - a = 0 has a root in the right half plane
    assert (-rig.c + math.sqrt(rig.c**2 + 4 * rig.a)) / 2 > 1.0


def test_dead_time_plant_does_not_move_before_its_delay():
    rig = DeadTimeRig(0, noise_deg=0.0)
    y = _run(rig, np.full(30, 6.0))
    delay = int(round(rig.delay / rig.dt))
    assert delay * rig.dt >= 0.05
    assert np.all(y[: delay + 1] == 0.0)
    assert y[delay + 2] > 0.0


def test_backlash_plant_holds_its_angle_on_reversal():
    rig = BacklashRig(0, noise_deg=0.0)
    y = _run(rig, np.r_[np.full(200, 4.0), np.full(40, 2.0)])
    # after reversing, the load stays until the motor has crossed the gap of 2 * play
    assert y[200] == pytest.approx(y[205], abs=1e-12)  # the motor needs ~70 ms to cross the gap
    assert y[-1] < y[200]
    # rate independence: the same input path, ten times slower, ends at the same angle after settling
    slow = _run(BacklashRig(0, noise_deg=0.0), np.r_[np.repeat(np.linspace(0, 4, 20), 10), np.full(300, 4.0)])
    fast = _run(BacklashRig(0, noise_deg=0.0), np.r_[np.linspace(0, 4, 20), np.full(480, 4.0)])
    assert slow[-1] == pytest.approx(fast[-1], abs=1e-9)


def test_resonant_plant_rings():
    rig = ResonantLinkRig(0, noise_deg=0.0)
    y = _run(rig, np.full(300, 3.0))
    final = 0.5
    assert y.max() > 1.6 * final  # > 60 % overshoot (zeta 0.03)
    assert y[-1] == pytest.approx(final, abs=0.05)


def test_paper_pi_applies_only_to_the_twins_ranges():
    assert paper_pi_fits(make_plant("twin_setup1", 0))
    assert paper_pi_fits(DeadTimeRig(0))

    class Other:
        u_min, u_max, phi_min, phi_max = 0.0, 1.0, -0.2, 1.7

    assert not paper_pi_fits(Other())


def test_unknown_plant():
    with pytest.raises(ValueError, match="unknown plant 'nope'"):
        make_plant("nope")
    with pytest.raises(ValueError, match="unknown plant"):
        evaluation_references("nope")


# -- MuJoCo ---------------------------------------------------------------------------------

PENDULUM_XML = """<mujoco><compiler angle="radian"/><option timestep="0.005"/>
<worldbody><body name="link"><joint name="hinge" type="hinge" axis="0 1 0" range="-1 1" damping="0.2"/>
<geom type="capsule" fromto="0 0 0 0 0 -0.2" size="0.01" mass="0.1"/>
<body name="slider_body" pos="0 0 -0.2"><joint name="slide" type="slide" axis="1 0 0"/><geom type="sphere" size="0.01" mass="0.01"/></body>
</body></worldbody>
<actuator><motor name="m" joint="hinge" ctrlrange="-0.5 0.5"/></actuator></mujoco>"""


def test_mujoco_rig_generic_adapter():
    pytest.importorskip("mujoco")
    from anodec.plants import MujocoRig

    rig = MujocoRig(PENDULUM_XML, actuator="m", joint="hinge", dt=0.02, reset_angle=0.3)
    check_rig(rig)
    assert rig.substeps == 4
    assert (rig.u_min, rig.u_max, rig.phi_min, rig.phi_max) == (-0.5, 0.5, -1.0, 1.0)
    assert rig.reset() == pytest.approx(0.3)  # reset to the given state, no preconditioning
    y = [rig.step(0.0) for _ in range(50)]
    assert max(abs(v - 0.3) for v in y) > 0.02  # gravity moves it
    with pytest.raises(ValueError, match="actuator 'x' not in the model"):
        MujocoRig(PENDULUM_XML, actuator="x", joint="hinge")
    with pytest.raises(ValueError, match="must be a hinge"):
        MujocoRig(PENDULUM_XML, actuator="m", joint="slide", phi_min=-1, phi_max=1)
    with pytest.raises(ValueError, match="multiple of the model timestep"):
        MujocoRig(PENDULUM_XML, actuator="m", joint="hinge", dt=0.0125)
    with pytest.raises(ValueError, match="no MJCF file"):
        MujocoRig("does/not/exist.xml", actuator="m", joint="hinge")
    with pytest.raises(ValueError, match="NaN"):
        rig.step(math.nan)


def test_mujoco_commands_are_clipped():
    pytest.importorskip("mujoco")
    from anodec.plants import MujocoRig

    a = MujocoRig(PENDULUM_XML, actuator="m", joint="hinge", dt=0.02)
    b = MujocoRig(PENDULUM_XML, actuator="m", joint="hinge", dt=0.02)
    ya = _run(a, np.full(20, 100.0))
    yb = _run(b, np.full(20, 0.5))
    np.testing.assert_array_equal(ya, yb)


def test_mujoco_tendon_elbow():
    pytest.importorskip("mujoco")
    from anodec.plants import tendon_elbow

    rig = tendon_elbow(0)
    assert (rig.u_min, rig.u_max) == (0.0, 1.0)
    lo = _run(rig, np.zeros(200))[-1]
    hi = _run(rig, np.ones(200))[-1]
    mid = _run(rig, np.full(200, 0.4))[-1]
    assert lo < 0.1 < 1.0 < hi and lo < mid < hi  # the muscle pulls one way only; gravity and the spring return it
    np.testing.assert_array_equal(_run(tendon_elbow(3), np.full(50, 0.5)), _run(tendon_elbow(3), np.full(50, 0.5)))

"""The UDP driver's options as one value (:class:`anodec.rig.UdpRigOptions`): checks, defaults, keywords.

No emulator: every case here is refused or decided before the driver opens a socket (the driver built both ways
is in ``test_rig_udp.py``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing

import pytest

from anodec.rig import DEFAULT_LIMITS, UdpRig, UdpRigOptions, _udp_options
from anodec.rig import protocol as P

KEY = bytes(range(100, 132))

#: one bad value per option; the error must name the option (or, for a contradiction, the options involved)
BAD = {
    "setup": 1.5,
    "dt": math.nan,
    "u_min": "-6",
    "u_max": math.inf,
    "phi_min": [0.0],
    "phi_max": True,
    "limits": {"dt": "fast"},
    "stale_timeout": 0,
    "max_missed_deadlines": 2.5,
    "miss_tolerance": -0.001,
    "rate_limit": 0.0,
    "angle_limits": (0.5, -0.5),
    "frozen_timeout": -1.0,
    "saturation_time": -0.1,
    "saturation_u": 7.0,
    "stop_action": "explode",
    "command_mode": "voltage",
    "p_mean": 0.0,
    "watchdog": 0xFFFFFFFF / 1000,
    "recorder": 3,
    "spin": -1e-3,
    "connect_timeout": 0,
    "ack_timeout": math.nan,
    "meta": ["lab", "B"],
    "max_echo_age": True,
    "key": 1234,
    "key_file": 5,
    "insecure": "yes",
    "handle_sigterm": 1,
}


def test_every_option_has_a_bad_value_here():
    assert set(BAD) == {f.name for f in dataclasses.fields(UdpRigOptions)}


@pytest.mark.parametrize("name", sorted(BAD))
def test_a_bad_option_is_refused_naming_it(name):
    with pytest.raises(ValueError, match=rf"^(limits\[')?{name}\b|^unsafe ARM parameters: {name}"):
        UdpRigOptions(**{name: BAD[name]})


@pytest.mark.parametrize("kw, fragment", [
    (dict(u_min=5, u_max=1), "u_min must be < u_max"),
    (dict(phi_min=1.0, limits={"phi_max": 0.5}), "phi_min must be < phi_max"),
    (dict(limits={"dt": -0.01}), "dt must be > 0 s"),
    (dict(limits={"dtt": 0.01}), "limits has unknown keys ['dtt']"),
    (dict(u_min=-1e6, u_max=1e6), "outside the hardware limits"),
    (dict(u_max=2.0, saturation_u=3.0), "saturation_u=3.0 must lie in [u_min, u_max]=[-6.0, 2.0]"),
])
def test_options_that_contradict_each_other_are_refused(kw, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        UdpRigOptions(**kw)


def test_derived_defaults_and_precedence():
    r = UdpRigOptions().resolved()
    assert (r.dt, r.u_min, r.u_max, r.phi_min, r.phi_max) == tuple(DEFAULT_LIMITS.values())
    assert r.miss_tolerance == DEFAULT_LIMITS["dt"] / 2 and r.saturation_u == DEFAULT_LIMITS["u_max"]
    assert r.angle_limits == (DEFAULT_LIMITS["phi_min"] - 0.15, DEFAULT_LIMITS["phi_max"] + 0.15)
    assert r.max_echo_age == 0.030 + 5 * DEFAULT_LIMITS["dt"]
    # a given attribute beats limits=, which beats DEFAULT_LIMITS; defaults derived from them follow
    r = UdpRigOptions(dt=0.02, limits={"dt": 0.005, "u_max": 4.0}, stale_timeout=0.05).resolved()
    assert (r.dt, r.u_max, r.u_min, r.saturation_u, r.miss_tolerance) == (0.02, 4.0, -6.0, 4.0, 0.01)
    assert r.max_echo_age == 0.05 + 5 * 0.02
    assert UdpRigOptions(max_echo_age=False).resolved().max_echo_age is None
    assert UdpRigOptions(angle_limits=[-1, 2]).resolved().angle_limits == (-1.0, 2.0)


def test_the_value_is_frozen_and_keeps_no_reference_to_what_it_was_given():
    limits, meta = {"u_max": 4.0}, {"lab": "B"}
    opts = UdpRigOptions(limits=limits, meta=meta, angle_limits=[-1.0, 1.0])
    limits["u_max"], meta["lab"] = 100.0, "C"
    assert opts.limits == {"u_max": 4.0} and opts.meta == {"lab": "B"} and opts.angle_limits == (-1.0, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.stale_timeout = 1.0  # pyright: ignore[reportAttributeAccessIssue]
    with pytest.raises(TypeError):
        opts.limits["u_max"] = 5.0  # pyright: ignore[reportIndexIssue]
    assert dataclasses.replace(opts, dt=0.02).resolved().miss_tolerance == 0.01  # derived again from the new dt
    assert UdpRigOptions(limits={"u_max": 4.0}, meta={"lab": "B"}) == UdpRigOptions(limits={"u_max": 4.0}, meta={"lab": "B"})


def test_the_key_is_not_in_the_repr():
    assert KEY.hex() not in repr(UdpRigOptions(key=KEY.hex())) and repr(KEY) not in repr(UdpRigOptions(key=KEY))


def test_the_keywords_type_lists_every_option_with_its_type():
    """``UdpRig(**keywords)`` is typed by ``UdpRigKeywords``: the same names and types as the dataclass."""
    assert typing.get_type_hints(_udp_options.UdpRigKeywords) == typing.get_type_hints(UdpRigOptions)


def test_udp_rig_takes_options_or_keywords_not_both():
    opts = UdpRigOptions(stale_timeout=0.05, key=KEY)
    with pytest.raises(TypeError, match=r"not both: got options= and stale_timeout=, connect_timeout=; pass "
                                        r"options=dataclasses\.replace\(options, stale_timeout=, connect_timeout=\.\.\.\)"):
        UdpRig("127.0.0.1", 9, options=opts, stale_timeout=0.05, connect_timeout=0.1)
    with pytest.raises(TypeError, match=r"unexpected keyword arguments \['stale_timout'\]; its options are the "
                                        r"fields of UdpRigOptions: setup, dt, "):
        UdpRig("127.0.0.1", 9, stale_timout=0.05)  # pyright: ignore[reportCallIssue]
    with pytest.raises(TypeError, match="must be a UdpRigOptions, got dict"):
        UdpRig("127.0.0.1", 9, options={"stale_timeout": 0.05})  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match="stale_timeout"):  # keywords are checked as the value is
        UdpRig("127.0.0.1", 9, stale_timeout=-1.0, key=KEY)
    # the lab key is the driver's to check, against its host: the insecure key only on loopback
    with pytest.raises(P.RigKeyError):
        UdpRig("192.0.2.1", 9, options=UdpRigOptions(insecure=True))

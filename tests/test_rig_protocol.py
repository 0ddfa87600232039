"""Wire protocol: round trips, fixed layouts, versions, malformed datagrams (no network)."""

from __future__ import annotations

import math
import re
import struct
import zlib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anodec.rig import protocol as P

EXAMPLES = [
    P.Command(1, 10, mode=P.CommandMode.DIFFERENCE, u=-2.5),
    P.Command(2, 11, mode=P.CommandMode.PRESSURES, u=1.0, p_d1=3.5, p_d2=2.5),
    P.Measurement(3, 12, phi=0.5, p1=4.0, p2=2.0, status=int(P.StatusFlag.ARMED | P.StatusFlag.SIMULATED),
                  state=P.State.ARMED, error=0, cmd_seq=2, u_applied=1.0),
    P.Heartbeat(4, 13, state=P.State.DISARMED, error=P.ErrorCode.OK),
    P.ArmCommand(5, 14, u_min=-6.0, u_max=6.0, p_mean=3.0, watchdog_ms=100),
    P.DisarmCommand(6, 15),
    P.SafeStopCommand(7, 16, reason=P.StopReason.STALE),
    P.VentCommand(8, 17, reason=P.StopReason.KEYBOARD_INTERRUPT),
    P.Ack(9, 18, acked_type=P.MsgType.ARM, result=P.ErrorCode.OK, acked_seq=5),
    P.StatusRequest(10, 19),
    P.Status(11, 20, state=P.State.SAFE_STOP, last_error=0, last_stop_reason=P.StopReason.EXIT, status=2,
             rx_total=100, rx_bad=1, commands=90, safe_stops=1, vents=0, last_cmd_seq=88, last_u=0.0),
    P.ErrorReport(12, 21, code=P.ErrorCode.BAD_CRC, offending_type=1, offending_seq=0),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    data = P.encode(msg)
    assert data[:4] == P.MAGIC and data[4] == P.VERSION and data[5] == msg.TYPE
    assert P.decode(data) == msg
    assert len(data) == P.HEADER.size + msg.PAYLOAD.size + P.CRC.size


def test_every_type_has_an_example_and_sizes_match_docs():
    assert {type(m) for m in EXAMPLES} == set(P.MESSAGE_TYPES.values())
    doc = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    for cls in P.MESSAGE_TYPES.values():
        total = P.HEADER.size + cls.PAYLOAD.size + P.CRC.size
        row = re.search(rf"\|\s*0x{int(cls.TYPE):02X}\s*\|\s*{cls.TYPE.name}\s*\|[^\n]*\|\s*{total}\s*\|", doc)
        assert row, f"docs/protocol.md has no table row for 0x{int(cls.TYPE):02X} {cls.TYPE.name} with {total} B"


def test_little_endian_layout_by_hand():
    data = P.encode(P.Command(0x01020304, 5, mode=0, u=1.5))
    magic, ver, mtype, flags, seq, t_ns = struct.unpack_from("<4sBBHIQ", data)
    assert (magic, ver, mtype, flags, seq, t_ns) == (b"ANDC", 1, 1, 0, 0x01020304, 5)
    assert data[8:12] == bytes([4, 3, 2, 1])
    mode, u, p1, p2 = struct.unpack_from("<B3xfff", data, 20)
    assert (mode, u) == (0, 1.5)
    assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])


def _corrupt(data: bytes, offset: int, value: int) -> bytes:
    body = bytearray(data[:-4])
    body[offset] = value
    return bytes(body) + struct.pack("<I", zlib.crc32(bytes(body)))


@pytest.mark.parametrize(
    "make, code",
    [
        (lambda d: d[:10], P.ErrorCode.BAD_LENGTH),
        (lambda d: d + b"\x00", P.ErrorCode.BAD_LENGTH),
        (lambda d: d[:-5] + d[-4:], P.ErrorCode.BAD_LENGTH),
        (lambda d: b"XNDC" + d[4:], P.ErrorCode.BAD_MAGIC),
        (lambda d: _corrupt(d, 4, 2), P.ErrorCode.BAD_VERSION),
        (lambda d: _corrupt(d, 4, 0), P.ErrorCode.BAD_VERSION),
        (lambda d: _corrupt(d, 5, 0x7F), P.ErrorCode.UNKNOWN_TYPE),
        (lambda d: d[:-1] + bytes([d[-1] ^ 0x80]), P.ErrorCode.BAD_CRC),
        (lambda d: d[:25] + bytes([d[25] ^ 1]) + d[26:], P.ErrorCode.BAD_CRC),
        (lambda d: b"", P.ErrorCode.BAD_LENGTH),
    ],
    ids=["truncated", "extended", "short-payload", "magic", "version-2", "version-0", "type", "crc", "bitflip",
         "empty"],
)
def test_malformed_raise_protocol_error(make, code):
    good = P.encode(EXAMPLES[2])
    with pytest.raises(P.ProtocolError) as info:
        P.decode(make(good))
    assert info.value.code == code
    assert str(info.value)


def test_version_error_names_both_versions():
    with pytest.raises(P.ProtocolError, match=r"version 2.*version 1"):
        P.decode(_corrupt(P.encode(EXAMPLES[0]), 4, 2))


def test_nonfinite_command_rejected_but_nan_measurement_decodes():
    bad = P.encode(P.Command(1, 1, u=math.nan))
    with pytest.raises(P.ProtocolError, match="finite") as info:
        P.decode(bad)
    assert info.value.code == P.ErrorCode.BAD_VALUE
    m = P.decode(P.encode(P.Measurement(1, 1, phi=math.nan)))  # the driver decides what to do with it
    assert math.isnan(m.phi)


def test_encode_out_of_range_raises_protocol_error():
    with pytest.raises(P.ProtocolError):
        P.encode(P.Command(1, -5))
    with pytest.raises(P.ProtocolError):
        P.encode(P.Command(1, 1, u=1e300))
    with pytest.raises(P.ProtocolError):
        P.encode(P.Ack(1, 1, acked_seq=-1))
    with pytest.raises(P.ProtocolError):
        P.decode("not bytes")  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_garbage_never_crashes(data):
    try:
        msg = P.decode(data)
    except P.ProtocolError:
        return
    assert isinstance(msg, P.Message)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1),
       st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_measurement_round_trip_property(seq, t_ns, phi):
    m = P.Measurement(seq, t_ns, phi=phi, cmd_seq=seq)
    assert P.decode(P.encode(m)) == m


def test_seq_newer_wraps():
    assert P.seq_newer(1, 0) and not P.seq_newer(0, 1) and not P.seq_newer(5, 5)
    assert P.seq_newer(0, 0xFFFFFFFF) and P.seq_newer(3, 0xFFFFFFF0)
    assert not P.seq_newer(0xFFFFFFF0, 3)
    assert P.decode(P.encode(P.Heartbeat(2**32 + 7, 0))).seq == 7


def test_ros2_adapter_optional():
    pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is not installed; the ROS 2 adapter is optional")
    from anodec.rig.ros2 import Ros2Rig

    assert callable(Ros2Rig)

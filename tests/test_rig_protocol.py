"""Wire protocol: round trips, fixed layouts, versions, malformed datagrams (no network)."""

from __future__ import annotations

import hashlib
import hmac
import math
import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anodec.rig import protocol as P

KEY = bytes(range(32))
DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
OTHER_KEY = bytes(range(1, 33))

EXAMPLES = [
    P.Command(1, 10, mode=P.CommandMode.DIFFERENCE, u=-2.5),
    P.Command(2, 11, mode=P.CommandMode.PRESSURES, u=1.0, p_d1=3.5, p_d2=2.5),
    P.Measurement(3, 12, phi=0.5, p1=4.0, p2=2.0, status=int(P.StatusFlag.ARMED | P.StatusFlag.SIMULATED),
                  state=P.State.ARMED, error=0, cmd_seq=2, u_applied=1.0),
    P.Heartbeat(4, 13, 42, state=P.State.DISARMED, error=P.ErrorCode.OK, challenge=2**64 - 2),
    P.ArmCommand(5, 14, 99, u_min=-6.0, u_max=6.0, p_mean=3.0, watchdog_ms=100, device_nonce=12345),
    P.DisarmCommand(6, 15),
    P.SafeStopCommand(7, 16, reason=P.StopReason.STALE),
    P.VentCommand(8, 17, reason=P.StopReason.KEYBOARD_INTERRUPT),
    P.Ack(9, 18, 77, acked_type=P.MsgType.ARM, result=P.ErrorCode.OK, acked_seq=5, nonce=2**63 + 5),
    P.StatusRequest(10, 19),
    P.Status(11, 20, state=P.State.SAFE_STOP, last_error=0, last_stop_reason=P.StopReason.EXIT, status=2,
             rx_total=100, rx_bad=1, commands=90, safe_stops=1, vents=0, last_cmd_seq=88, last_u=0.0),
    P.ErrorReport(12, 21, code=P.ErrorCode.BAD_MAC, offending_type=1, offending_seq=0),
    P.Hello(13, 22, 2**64 - 1),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    data = P.encode(msg, KEY)
    assert data[:4] == P.MAGIC and data[4] == P.VERSION and data[5] == msg.TYPE
    assert P.decode(data, KEY) == msg
    assert len(data) == P.HEADER.size + msg.PAYLOAD.size + P.MAC_SIZE


def test_every_type_has_an_example_and_sizes_match_docs():
    assert {type(m) for m in EXAMPLES} == set(P.MESSAGE_TYPES.values())
    doc = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    for cls in P.MESSAGE_TYPES.values():
        total = P.HEADER.size + cls.PAYLOAD.size + P.MAC_SIZE
        row = re.search(rf"\|\s*0x{int(cls.TYPE):02X}\s*\|\s*{cls.TYPE.name}\s*\|[^\n]*\|\s*{total}\s*\|", doc)
        assert row, f"docs/protocol.md has no table row for 0x{int(cls.TYPE):02X} {cls.TYPE.name} with {total} B"


def test_little_endian_layout_by_hand():
    data = P.encode(P.Command(0x01020304, 5, 0x1122334455667788, mode=0, u=1.5), KEY)
    magic, ver, mtype, flags, session, seq, t_ns = struct.unpack_from("<4sBBHQIQ", data)
    assert (magic, ver, mtype, flags, session, seq, t_ns) == (b"ANDC", 3, 1, 0, 0x1122334455667788, 0x01020304, 5)
    assert data[16:20] == bytes([4, 3, 2, 1])
    mode, u, p1, p2 = struct.unpack_from("<B3xfff", data, 28)
    assert (mode, u) == (0, 1.5)
    assert data[-32:] == hmac.new(KEY, data[:-32], hashlib.sha256).digest()
    assert data == P.encode(P.Command(0x01020304, 5, 0x1122334455667788, mode=0, u=1.5), bytes(range(32)))
    vector = re.search(r"the 76 bytes\n\n```\n(.*?)```", DOC.read_text(), re.S).group(1).replace("\n", "")
    assert data.hex() == vector  # the test vector printed in docs/protocol.md


def _corrupt(data: bytes, offset: int, value: int) -> bytes:
    """Change one byte and re-authenticate (so only the targeted check fires)."""
    body = bytearray(data[:-32])
    body[offset] = value
    return bytes(body) + hmac.new(KEY, bytes(body), hashlib.sha256).digest()


@pytest.mark.parametrize(
    "make, code",
    [
        (lambda d: d[:10], P.ErrorCode.BAD_LENGTH),
        (lambda d: d + b"\x00", P.ErrorCode.BAD_LENGTH),
        (lambda d: d[:-33] + d[-32:], P.ErrorCode.BAD_LENGTH),
        (lambda d: b"XNDC" + d[4:], P.ErrorCode.BAD_MAGIC),
        (lambda d: _corrupt(d, 4, 4), P.ErrorCode.BAD_VERSION),
        (lambda d: _corrupt(d, 4, 2), P.ErrorCode.BAD_VERSION),
        (lambda d: _corrupt(d, 4, 1), P.ErrorCode.BAD_VERSION),
        (lambda d: _corrupt(d, 5, 0x7F), P.ErrorCode.UNKNOWN_TYPE),
        (lambda d: d[:-1] + bytes([d[-1] ^ 0x80]), P.ErrorCode.BAD_MAC),
        (lambda d: d[:33] + bytes([d[33] ^ 1]) + d[34:], P.ErrorCode.BAD_MAC),
        (lambda d: b"", P.ErrorCode.BAD_LENGTH),
    ],
    ids=["truncated", "extended", "short-payload", "magic", "version-4", "version-2", "version-1", "type", "mac", "bitflip",
         "empty"],
)
def test_malformed_raise_protocol_error(make, code):
    good = P.encode(EXAMPLES[2], KEY)
    with pytest.raises(P.ProtocolError) as info:
        P.decode(make(good), KEY)
    assert info.value.code == code
    assert str(info.value)


def test_version_error_names_both_versions():
    with pytest.raises(P.ProtocolError, match=r"version 1.*version 3"):
        P.decode(_corrupt(P.encode(EXAMPLES[0], KEY), 4, 1), KEY)


def test_nonfinite_command_rejected_but_nan_measurement_decodes():
    bad = P.encode(P.Command(1, 1, u=math.nan), KEY)
    with pytest.raises(P.ProtocolError, match="finite") as info:
        P.decode(bad, KEY)
    assert info.value.code == P.ErrorCode.BAD_VALUE
    m = P.decode(P.encode(P.Measurement(1, 1, phi=math.nan), KEY), KEY)  # the driver decides what to do with it
    assert math.isnan(m.phi)


def test_encode_out_of_range_raises_protocol_error():
    with pytest.raises(P.ProtocolError):
        P.encode(P.Command(1, -5), KEY)
    with pytest.raises(P.ProtocolError):
        P.encode(P.Command(1, 1, u=1e300), KEY)
    with pytest.raises(P.ProtocolError):
        P.encode(P.Ack(1, 1, acked_seq=-1), KEY)
    with pytest.raises(P.ProtocolError):
        P.encode(P.Hello(1, 1, -1), KEY)
    with pytest.raises(P.ProtocolError):
        P.decode("not bytes", KEY)  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_garbage_never_crashes(data):
    try:
        msg = P.decode(data, KEY)
    except P.ProtocolError:
        return
    assert isinstance(msg, P.Message)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1),
       st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_measurement_round_trip_property(seq, t_ns, phi):
    m = P.Measurement(seq, t_ns, phi=phi, cmd_seq=seq)
    assert P.decode(P.encode(m, KEY), KEY) == m


def test_seq_newer_wraps():
    assert P.seq_newer(1, 0) and not P.seq_newer(0, 1) and not P.seq_newer(5, 5)
    assert P.seq_newer(0, 0xFFFFFFFF) and P.seq_newer(3, 0xFFFFFFF0)
    assert not P.seq_newer(0xFFFFFFF0, 3)
    assert P.decode(P.encode(P.Heartbeat(2**32 + 7, 0), KEY), KEY).seq == 7


def test_ros2_adapter_optional():
    pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is not installed; the ROS 2 adapter is optional")
    from anodec.rig.ros2 import Ros2Rig

    assert callable(Ros2Rig)


# -- authentication ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_wrong_key_or_any_flipped_bit_fails_authentication(msg):
    data = P.encode(msg, KEY)
    with pytest.raises(P.ProtocolError) as info:
        P.decode(data, OTHER_KEY)
    assert info.value.code == P.ErrorCode.BAD_MAC
    for i in range(8, len(data)):  # every bit of session, seq, t_ns, payload and mac is covered
        for bit in (0, 7):
            bad = data[:i] + bytes([data[i] ^ (1 << bit)]) + data[i + 1:]
            with pytest.raises(P.ProtocolError) as info:
                P.decode(bad, KEY)
            assert info.value.code in (P.ErrorCode.BAD_MAC, P.ErrorCode.BAD_VALUE)


def test_forged_measurement_with_huge_seq_is_rejected_without_the_key():
    """The issue's lock-out attack: a MEASUREMENT with seq + 2**31 - 1 built by someone without the key."""
    forged = P.encode(P.Measurement(2**31 - 1 + 5, 0, 7, phi=0.0), b"guessed key, not the lab key!!")
    with pytest.raises(P.ProtocolError) as info:
        P.decode(forged, KEY)
    assert info.value.code == P.ErrorCode.BAD_MAC
    # and the same bytes under the old (v1) CRC framing do not parse at all
    with pytest.raises(P.ProtocolError):
        P.decode(forged[:-32], KEY)


def test_key_required_except_insecure_on_loopback(tmp_path, monkeypatch):
    monkeypatch.delenv(P.KEY_ENV, raising=False)
    monkeypatch.delenv(P.KEY_FILE_ENV, raising=False)
    with pytest.raises(P.RigKeyError, match="no lab key"):
        P.load_key(host="127.0.0.1")
    with pytest.raises(P.RigKeyError, match="loopback"):
        P.load_key(host="192.0.2.10", insecure=True)
    assert P.load_key(host="127.0.0.1", insecure=True) == P.INSECURE_KEY
    assert P.load_key(host="localhost", insecure=True) == P.INSECURE_KEY
    path = tmp_path / "lab.key"
    key = P.write_key_file(path)
    assert (path.stat().st_mode & 0o777) == 0o600 and len(key) == 32
    with pytest.raises(FileExistsError):
        P.write_key_file(path)
    assert P.load_key(key_file=path, host="192.0.2.10") == key
    monkeypatch.setenv(P.KEY_FILE_ENV, str(path))
    assert P.load_key(host="192.0.2.10") == key
    monkeypatch.delenv(P.KEY_FILE_ENV)
    monkeypatch.setenv(P.KEY_ENV, bytes(range(7, 23)).hex())
    assert P.load_key(host="192.0.2.10") == bytes(range(7, 23))
    monkeypatch.setenv(P.KEY_ENV, "ab" * 4)
    with pytest.raises(P.RigKeyError, match="at least 16 bytes"):
        P.load_key(host="192.0.2.10")
    monkeypatch.setenv(P.KEY_ENV, "not hex at all!")
    with pytest.raises(P.RigKeyError, match="hex"):
        P.load_key(host="192.0.2.10")
    with pytest.raises(P.RigKeyError):
        P.encode(EXAMPLES[0], b"short")


@pytest.mark.parametrize("args, why", [
    ((-6.0, 6.0, 3.0, 0xFFFFFFFF), "watchdog_ms"),
    ((-6.0, 6.0, 3.0, 0), "watchdog_ms"),
    ((-6.0, 6.0, 3.0, 5), "watchdog_ms"),
    ((-1e6, 1e6, 3.0, 100), "hardware limits"),
    ((-6.0, 500.0, 3.0, 100), "hardware limits"),
    ((-6.0, 6.0, math.nan, 100), "finite"),
    ((-6.0, 6.0, 0.0, 100), "p_mean"),
    ((6.0, -6.0, 3.0, 100), "u_min"),
])
def test_arm_limits_bounded(args, why):
    assert why in P.check_arm_limits(*args, hardware_u=(-6.0, 6.0))
    assert P.check_arm_limits(-6.0, 6.0, 3.0, 100, hardware_u=(-6.0, 6.0)) is None


def test_insecure_key_only_on_loopback_however_given(tmp_path, monkeypatch):
    monkeypatch.delenv(P.KEY_ENV, raising=False)
    monkeypatch.delenv(P.KEY_FILE_ENV, raising=False)
    path = tmp_path / "insecure.key"
    path.write_text(P.INSECURE_KEY.hex() + "\n")
    path.chmod(0o600)
    given = [dict(insecure=True), dict(key=P.INSECURE_KEY), dict(key=P.INSECURE_KEY.hex()), dict(key_file=path)]
    for host in ("192.0.2.10", "0.0.0.0", "::", "", "lab-pc.invalid"):
        for kw in given:
            with pytest.raises(P.RigKeyError, match="loopback only"):
                P.load_key(host=host, **kw)
        monkeypatch.setenv(P.KEY_ENV, P.INSECURE_KEY.hex())
        with pytest.raises(P.RigKeyError, match=r"\$ANODEC_RIG_KEY: .*loopback only"):
            P.load_key(host=host)
        monkeypatch.delenv(P.KEY_ENV)
        monkeypatch.setenv(P.KEY_FILE_ENV, str(path))
        with pytest.raises(P.RigKeyError, match="insecure.key.*loopback only"):
            P.load_key(host=host)
        monkeypatch.delenv(P.KEY_FILE_ENV)
    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        assert all(P.load_key(host=host, **kw) == P.INSECURE_KEY for kw in given)


@pytest.mark.parametrize("key, why", [
    (bytes(32), "all zero"),
    (b"\xab" * 32, "1-byte pattern"),
    (b"abcd" * 8, "4-byte pattern"),
    (bytes(range(16)) * 2, "16-byte pattern"),
    (bytes([1, 2, 3, 4, 5, 6, 7] * 4 + [1, 2, 3, 4]), "7 distinct"),
    (bytes(range(15)), "at least 16 bytes"),
])
def test_weak_keys_are_refused(key, why, tmp_path, monkeypatch):
    with pytest.raises(P.RigKeyError, match=why):
        P.load_key(key=key)
    monkeypatch.setenv(P.KEY_ENV, key.hex())
    with pytest.raises(P.RigKeyError, match=rf"\$ANODEC_RIG_KEY: .*{why}"):
        P.load_key()
    path = tmp_path / "weak.key"
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    with pytest.raises(P.RigKeyError, match=rf"weak.key.*{why}"):
        P.load_key(key_file=path)


def test_key_files_must_be_private_and_one_line(tmp_path):
    key = bytes(range(40, 72))
    path = tmp_path / "lab.key"
    for text in (key.hex(), key.hex() + "\n", key.hex() + "\r\n", "  " + key.hex() + "\n"):
        path.write_text(text)
        path.chmod(0o600)
        assert P.load_key(key_file=path, host="192.0.2.10") == key
    for mode in (0o644, 0o640, 0o604, 0o660):
        path.chmod(mode)
        with pytest.raises(P.RigKeyError, match=rf"lab.key: mode 0o{mode:03o} .*expected mode 0600.*chmod 600"):
            P.load_key(key_file=path, host="192.0.2.10")
    for text, why in ((key.hex()[:32] + "\n" + key.hex()[32:] + "\n", "2 lines"),
                      (key.hex() + "\n" + key.hex() + "\n", "2 lines"),
                      (key.hex()[:32] + " " + key.hex()[32:], "hex digits"),
                      ("", "hex digits")):
        path.write_text(text)
        path.chmod(0o600)
        with pytest.raises(P.RigKeyError, match=rf"lab.key: {why}|lab.key: .*{why}"):
            P.load_key(key_file=path)

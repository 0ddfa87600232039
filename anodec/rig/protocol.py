"""Binary wire protocol between the lab PC (host) and the embedded pressure controller.

(About 820 lines, one job: the wire format: message types, encoding and decoding, authentication, keys and their
checks, sessions and challenges, all documented against ``docs/protocol.md``.)

Every datagram is one message::

    header (28 B) | payload (fixed length per type) | mac (32 B)

all little-endian, packed with :mod:`struct`. ``mac`` is HMAC-SHA256 over header +
payload with the pre-shared lab key (:func:`load_key`). The full specification,
written so the embedded side can be implemented from it alone, with its threat
model, is ``docs/protocol.md``; the constants and layouts below are the normative
copy of that document.

Decoding never trusts the input: any malformed datagram (too short, wrong
length for its type, bad magic, unsupported version, unknown type, bad MAC,
non-finite fields where they are forbidden) raises :class:`ProtocolError`
with an :class:`ErrorCode`, and nothing else.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import ipaddress
import math
import os
import secrets
import socket
import struct
from dataclasses import astuple, dataclass, fields
from typing import ClassVar, Union

__all__ = [
    "MAGIC",
    "VERSION",
    "HEADER",
    "MAC_SIZE",
    "MAX_DATAGRAM",
    "KEY_ENV",
    "KEY_FILE_ENV",
    "MIN_KEY_BYTES",
    "INSECURE_KEY",
    "WATCHDOG_MS_MIN",
    "WATCHDOG_MS_MAX",
    "U_ABS_MAX",
    "P_MEAN_MAX",
    "MsgType",
    "State",
    "StatusFlag",
    "ErrorCode",
    "StopReason",
    "CommandMode",
    "ProtocolError",
    "RigKeyError",
    "Message",
    "Command",
    "Measurement",
    "Heartbeat",
    "ArmCommand",
    "DisarmCommand",
    "SafeStopCommand",
    "VentCommand",
    "Ack",
    "StatusRequest",
    "Status",
    "ErrorReport",
    "Hello",
    "MESSAGE_TYPES",
    "encode",
    "decode",
    "seq_newer",
    "new_nonce",
    "load_key",
    "write_key_file",
    "is_loopback",
    "check_key",
    "check_arm_limits",
]

MAGIC = b"ANDC"
"""Four magic bytes opening every datagram (0x41 0x4E 0x44 0x43)."""
VERSION = 3
"""Protocol version carried in byte 4; a receiver rejects any other value (1: unauthenticated, 2: HEARTBEAT
without a challenge, both retired)."""
HEADER = struct.Struct("<4sBBHQIQ")
"""magic[4], version u8, type u8, flags u16 (reserved, 0), session u64, seq u32, t_ns u64."""
MAC_SIZE = 32
"""HMAC-SHA256 (RFC 2104, ``hmac.new(key, header + payload, "sha256").digest()``), untruncated."""
MAX_DATAGRAM = 512
"""Receive buffer size; every valid message is far smaller."""
KEY_ENV = "ANODEC_RIG_KEY"
"""Environment variable holding the lab key as hex (at least :data:`MIN_KEY_BYTES` bytes)."""
KEY_FILE_ENV = "ANODEC_RIG_KEY_FILE"
"""Environment variable naming a key file (one line of hex, see :func:`write_key_file`)."""
MIN_KEY_BYTES = 16
"""Shortest accepted key (128 bit)."""
INSECURE_KEY = b"anodec-insecure-loopback-only-key"
"""Public key used with ``insecure=True`` on loopback: integrity against bit errors, no authenticity."""
WATCHDOG_MS_MIN = 10
"""Smallest watchdog an ARM may ask for (ms); both sides refuse anything outside [min, max]."""
WATCHDOG_MS_MAX = 1000
"""Largest watchdog an ARM may ask for (ms): the arm is never left on its last command longer."""
U_ABS_MAX = 10.0
"""|u_min|, |u_max| above this (bar) are refused by both sides whatever the hardware."""
P_MEAN_MAX = 10.0
"""p_mean must lie in (0, P_MEAN_MAX] bar (the embedded side may bound it further)."""


class MsgType(enum.IntEnum):
    """Message type byte (header offset 5)."""

    COMMAND = 0x01
    MEASUREMENT = 0x02
    HEARTBEAT = 0x03
    ARM = 0x04
    DISARM = 0x05
    SAFE_STOP = 0x06
    VENT = 0x07
    ACK = 0x08
    STATUS_REQUEST = 0x09
    STATUS = 0x0A
    ERROR = 0x0B
    HELLO = 0x0C


class State(enum.IntEnum):
    """State of the embedded side's output stage."""

    DISARMED = 0
    """Valves at u = 0 (both bellows at p_m); commands are refused."""
    ARMED = 1
    """Commands are applied."""
    SAFE_STOP = 2
    """Latched u = 0 after SAFE_STOP or a watchdog trip; only ARM leaves it."""
    VENTED = 3
    """Both bellows exhausted to 0 bar (p_d1 = p_d2 = 0); only ARM leaves it."""
    FAULT = 4
    """Internal fault (sensor, pressure); outputs as VENTED; only ARM leaves it."""


class StatusFlag(enum.IntFlag):
    """Bits of the 16-bit status word in :class:`Measurement` and :class:`Status`."""

    NONE = 0
    ARMED = 1 << 0
    SAFE_STOPPED = 1 << 1
    VENTED = 1 << 2
    SENSOR_FAULT = 1 << 3
    PRESSURE_FAULT = 1 << 4
    WATCHDOG = 1 << 5
    """The embedded command watchdog tripped (no command within the ARM timeout)."""
    CLIPPED = 1 << 6
    """The last command was outside the armed limits and was clipped."""
    SIMULATED = 1 << 7
    """The sender is an emulator, not hardware."""


class ErrorCode(enum.IntEnum):
    """Result / error codes (ACK result, ERROR code, :class:`ProtocolError`)."""

    OK = 0
    BAD_MAGIC = 1
    BAD_VERSION = 2
    BAD_LENGTH = 3
    BAD_MAC = 4
    """Authentication failed (wrong key, tampered or corrupted datagram); version 1 called it BAD_CRC."""
    BAD_CRC = 4
    UNKNOWN_TYPE = 5
    NOT_ARMED = 6
    OUT_OF_RANGE = 7
    BAD_MODE = 8
    SENSOR_FAULT = 9
    WATCHDOG = 10
    BAD_VALUE = 11
    INTERNAL = 12
    BAD_SESSION = 13
    """The datagram belongs to no session the receiver knows (earlier session, a spent or unknown challenge)."""
    REPLAY = 14
    """Sequence number not newer than the last one accepted in this session (replay or reordering)."""
    NOT_HOST = 15
    """The embedded side is armed by another host (session); only SAFE_STOP / VENT are accepted."""


class StopReason(enum.IntEnum):
    """Why a safe stop or vent happened (payload of SAFE_STOP / VENT, :class:`~anodec.rig.udp.SafeStop`)."""

    USER = 0
    STALE = 1
    NONFINITE = 2
    ANGLE_LIMIT = 3
    DEADLINES = 4
    KEYBOARD_INTERRUPT = 5
    EXCEPTION = 6
    EXIT = 7
    WATCHDOG = 8
    REMOTE = 9
    FROZEN = 10
    SENSOR_FAULT = 11
    NO_RESPONSE = 12
    LATENCY = 13
    """The newest measurement echoes a command sent longer ago than ``max_echo_age`` (a delayed stream)."""


class CommandMode(enum.IntEnum):
    """How a :class:`Command` is to be interpreted."""

    DIFFERENCE = 0
    """``u`` in bar: p_d1 = p_m + u/2, p_d2 = p_m - u/2 (p_m from ARM)."""
    PRESSURES = 1
    """``p_d1``, ``p_d2`` in bar are the desired pressures directly."""


class RigKeyError(ValueError):
    """No usable lab key: missing, too short, unreadable, or ``insecure`` asked for off loopback."""


class ProtocolError(ValueError):
    """A datagram that is not a valid message.

    Parameters
    ----------
    message : str
        What was wrong, naming the field, the value and what was expected.
    code : ErrorCode
        The matching error code (sent back in an ERROR report by the embedded side).
    """

    def __init__(self, message: str, code: ErrorCode = ErrorCode.BAD_VALUE) -> None:
        super().__init__(message)
        self.code = ErrorCode(code)


@dataclass(frozen=True)
class Message:
    """Base of all messages: the header fields every message carries.

    Attributes
    ----------
    seq : int
        Sender's sequence number (u32, +1 per message sent by that sender, wraps).
    t_ns : int
        Sender's monotonic clock in ns at sending (u64; clocks of the two sides are
        not synchronised, only differences on one side are meaningful).
    session : int
        Session nonce (u64; 0 = none): the host's random nonce of the session agreed
        at ARM (see ``docs/protocol.md``, "Sessions").
    """

    TYPE: ClassVar[MsgType]
    PAYLOAD: ClassVar[struct.Struct]
    FINITE: ClassVar[tuple[str, ...]] = ()

    seq: int
    t_ns: int
    session: int = 0

    def payload(self) -> tuple:
        """Payload field values in wire order."""
        return astuple(self)[3:]


@dataclass(frozen=True)
class Command(Message):
    """Host -> embedded: the input for the next period (type 0x01, 16 B payload).

    Layout ``<B3xfff``: mode u8, 3 pad bytes, u f32 [bar], p_d1 f32 [bar], p_d2 f32 [bar].
    """

    TYPE = MsgType.COMMAND
    PAYLOAD = struct.Struct("<B3xfff")
    FINITE = ("u", "p_d1", "p_d2")
    mode: int = CommandMode.DIFFERENCE
    u: float = 0.0
    p_d1: float = 0.0
    p_d2: float = 0.0


@dataclass(frozen=True)
class Measurement(Message):
    """Embedded -> host, streamed at 100 Hz (type 0x02, 24 B payload).

    Layout ``<fffHBBIf``: phi f32 [rad], p1 f32 [bar], p2 f32 [bar], status u16
    (:class:`StatusFlag`), state u8 (:class:`State`), error u8 (:class:`ErrorCode`),
    cmd_seq u32 (seq of the last command applied), u_applied f32 [bar].
    """

    TYPE = MsgType.MEASUREMENT
    PAYLOAD = struct.Struct("<fffHBBIf")
    phi: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    status: int = 0
    state: int = State.DISARMED
    error: int = ErrorCode.OK
    cmd_seq: int = 0
    u_applied: float = 0.0


@dataclass(frozen=True)
class Heartbeat(Message):
    """Host -> embedded: subscribe to the measurement stream (type 0x03, 16 B payload).

    Layout ``<BB6xQ``: state u8 (:class:`State`, the host's own view), error u8, 6 pad
    bytes, challenge u64: the challenge (``nonce``) of the ACK to this host's :class:`Hello` of the
    same session (header ``session``). The embedded side redirects its stream to the sender
    only for a challenge it issued and has not spent yet, so a replayed heartbeat is inert.
    """

    TYPE = MsgType.HEARTBEAT
    PAYLOAD = struct.Struct("<BB6xQ")
    state: int = State.DISARMED
    error: int = ErrorCode.OK
    challenge: int = 0


@dataclass(frozen=True)
class ArmCommand(Message):
    """Host -> embedded: enable outputs, start or refresh a session (type 0x04, 24 B payload).

    Layout ``<fffIQ``: u_min f32, u_max f32 [bar] (embedded clips to them),
    p_mean f32 [bar] (p_m of the mean-pressure approach), watchdog_ms u32
    (no command for this long while armed -> latched SAFE_STOP, u = 0),
    device_nonce u64 (the challenge from the ACK to this host's :class:`Hello` of the same
    session, from the same address: single use).
    """

    TYPE = MsgType.ARM
    PAYLOAD = struct.Struct("<fffIQ")
    FINITE = ("u_min", "u_max", "p_mean")
    u_min: float = -6.0
    u_max: float = 6.0
    p_mean: float = 3.0
    watchdog_ms: int = 100
    device_nonce: int = 0


@dataclass(frozen=True)
class DisarmCommand(Message):
    """Host -> embedded: u = 0, then DISARMED (type 0x05, empty payload)."""

    TYPE = MsgType.DISARM
    PAYLOAD = struct.Struct("<")


@dataclass(frozen=True)
class SafeStopCommand(Message):
    """Host -> embedded: u = 0 at once, latched until ARM (type 0x06, 4 B payload).

    Layout ``<B3x``: reason u8 (:class:`StopReason`).
    """

    TYPE = MsgType.SAFE_STOP
    PAYLOAD = struct.Struct("<B3x")
    reason: int = StopReason.USER


@dataclass(frozen=True)
class VentCommand(Message):
    """Host -> embedded: exhaust both bellows (p_d1 = p_d2 = 0), latched (type 0x07, 4 B).

    Layout ``<B3x``: reason u8 (:class:`StopReason`).
    """

    TYPE = MsgType.VENT
    PAYLOAD = struct.Struct("<B3x")
    reason: int = StopReason.USER


@dataclass(frozen=True)
class Ack(Message):
    """Embedded -> host: reply to HELLO, ARM, DISARM, SAFE_STOP, VENT (type 0x08, 16 B payload).

    Layout ``<BBxxIQ``: acked_type u8 (:class:`MsgType`), result u8
    (:class:`ErrorCode`, 0 = done), 2 pad bytes, acked_seq u32, nonce u64 (the
    single-use challenge in the reply to HELLO, else 0). Its header
    ``session`` is the session of the acknowledged message.
    """

    TYPE = MsgType.ACK
    PAYLOAD = struct.Struct("<BBxxIQ")
    acked_type: int = 0
    result: int = ErrorCode.OK
    acked_seq: int = 0
    nonce: int = 0


@dataclass(frozen=True)
class StatusRequest(Message):
    """Host -> embedded: ask for a :class:`Status` (type 0x09, empty payload)."""

    TYPE = MsgType.STATUS_REQUEST
    PAYLOAD = struct.Struct("<")


@dataclass(frozen=True)
class Status(Message):
    """Embedded -> host: counters and state (type 0x0A, 36 B payload).

    Layout ``<BBBxHxxIIIIIIf``: state u8, last_error u8, last_stop_reason u8, 1 pad,
    status u16, 2 pad, rx_total u32, rx_bad u32, commands u32, safe_stops u32,
    vents u32, last_cmd_seq u32, last_u f32 [bar].
    """

    TYPE = MsgType.STATUS
    PAYLOAD = struct.Struct("<BBBxHxxIIIIIIf")
    state: int = State.DISARMED
    last_error: int = ErrorCode.OK
    last_stop_reason: int = StopReason.USER
    status: int = 0
    rx_total: int = 0
    rx_bad: int = 0
    commands: int = 0
    safe_stops: int = 0
    vents: int = 0
    last_cmd_seq: int = 0
    last_u: float = 0.0


@dataclass(frozen=True)
class ErrorReport(Message):
    """Embedded -> host: a datagram was rejected or a fault occurred (type 0x0B, 8 B).

    Layout ``<BBxxI``: code u8 (:class:`ErrorCode`), offending_type u8 (0 if
    unknown), 2 pad bytes, offending_seq u32 (0 if unknown).
    """

    TYPE = MsgType.ERROR
    PAYLOAD = struct.Struct("<BBxxI")
    code: int = ErrorCode.OK
    offending_type: int = 0
    offending_seq: int = 0


@dataclass(frozen=True)
class Hello(Message):
    """Host -> embedded: ask for a challenge before ARM or HEARTBEAT (type 0x0C, empty payload).

    Its header ``session`` is the session nonce the host proposes (fresh, random); the
    ACK carries the same session and, in ``nonce``, a fresh challenge bound to that session and
    the sender's address, to put in the ARM (``device_nonce``) or HEARTBEAT (``challenge``); it changes
    nothing else (not the stream's address), so a replayed HELLO is inert.
    """

    TYPE = MsgType.HELLO
    PAYLOAD = struct.Struct("<")


AnyMessage = Union[
    Command, Measurement, Heartbeat, ArmCommand, DisarmCommand, SafeStopCommand,
    VentCommand, Ack, StatusRequest, Status, ErrorReport, Hello,
]

MESSAGE_TYPES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (Command, Measurement, Heartbeat, ArmCommand, DisarmCommand, SafeStopCommand,
                VentCommand, Ack, StatusRequest, Status, ErrorReport, Hello)
}
"""Message class for each type byte."""

_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF


def _key_bytes(key) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) < MIN_KEY_BYTES:
        raise RigKeyError(f"key must be bytes of at least {MIN_KEY_BYTES} bytes, got "
                          f"{type(key).__name__}{'' if not isinstance(key, (bytes, bytearray)) else f' of {len(key)} bytes'}")
    return bytes(key)


def _mac(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()


def encode(msg: Message, key: bytes) -> bytes:
    """Serialise and authenticate one message.

    Parameters
    ----------
    msg : Message
        Any of the message dataclasses; ``seq`` is taken modulo 2**32.
    key : bytes
        The lab key (:func:`load_key`).

    Returns
    -------
    bytes
        header + payload + HMAC-SHA256.

    Raises
    ------
    ProtocolError
        If a field does not fit its wire type (e.g. a negative ``t_ns``).
    RigKeyError
        If ``key`` is not a key.
    """
    key = _key_bytes(key)
    if type(msg) not in MESSAGE_TYPES.values():
        raise ProtocolError(f"cannot encode {type(msg).__name__}; expected one of "
                            f"{sorted(c.__name__ for c in MESSAGE_TYPES.values())}", ErrorCode.UNKNOWN_TYPE)
    if not 0 <= int(msg.t_ns) <= _U64:
        raise ProtocolError(f"{type(msg).__name__}.t_ns={msg.t_ns!r} does not fit u64", ErrorCode.OUT_OF_RANGE)
    if not 0 <= int(msg.session) <= _U64:
        raise ProtocolError(f"{type(msg).__name__}.session={msg.session!r} does not fit u64", ErrorCode.OUT_OF_RANGE)
    try:
        head = HEADER.pack(MAGIC, VERSION, int(msg.TYPE), 0, int(msg.session), int(msg.seq) & _U32, int(msg.t_ns))
        body = msg.PAYLOAD.pack(*(int(v) if isinstance(v, enum.Enum) else v for v in msg.payload()))  # pyright: ignore[reportArgumentType]
    except (struct.error, OverflowError, TypeError, ValueError) as exc:
        raise ProtocolError(f"cannot encode {type(msg).__name__}: {exc}", ErrorCode.OUT_OF_RANGE) from None
    data = head + body
    return data + _mac(key, data)


def decode(data: bytes, key: bytes) -> AnyMessage:
    """Parse, authenticate and validate one datagram.

    Parameters
    ----------
    data : bytes
        The received datagram.
    key : bytes
        The lab key (:func:`load_key`).

    Returns
    -------
    Message
        An instance of the class registered for its type byte.

    Raises
    ------
    ProtocolError
        With ``code`` BAD_LENGTH (shorter than header + MAC, or wrong length for the
        type), BAD_MAGIC, BAD_VERSION, UNKNOWN_TYPE, BAD_MAC (wrong key, tampered or
        corrupted), or BAD_VALUE (a non-finite value in a field that must be finite).
        Session and sequence checks are the receiver's (they need its state).
    """
    key = _key_bytes(key)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"datagram must be bytes, got {type(data).__name__}", ErrorCode.BAD_VALUE)
    data = bytes(data)
    n = len(data)
    if n < HEADER.size + MAC_SIZE:
        raise ProtocolError(f"datagram length {n} B is shorter than header + mac = "
                            f"{HEADER.size + MAC_SIZE} B", ErrorCode.BAD_LENGTH)
    if data[:4] != MAGIC:
        raise ProtocolError(f"bad magic {data[:4]!r}; expected {MAGIC!r}", ErrorCode.BAD_MAGIC)
    if data[4] != VERSION:
        raise ProtocolError(f"unsupported protocol version {data[4]}; this side speaks version {VERSION}",
                            ErrorCode.BAD_VERSION)
    magic, version, mtype, _flags, session, seq, t_ns = HEADER.unpack_from(data, 0)
    cls = MESSAGE_TYPES.get(mtype)
    if cls is None:
        raise ProtocolError(f"unknown message type 0x{mtype:02X}; expected one of "
                            f"{', '.join(f'0x{int(t):02X}' for t in MESSAGE_TYPES)}", ErrorCode.UNKNOWN_TYPE)
    expected = HEADER.size + cls.PAYLOAD.size + MAC_SIZE
    if n != expected:
        raise ProtocolError(f"{cls.TYPE.name} datagram length {n} B; expected {expected} B", ErrorCode.BAD_LENGTH)
    if not hmac.compare_digest(data[n - MAC_SIZE:], _mac(key, data[: n - MAC_SIZE])):
        raise ProtocolError(f"{cls.TYPE.name} datagram fails authentication (HMAC-SHA256): wrong key, "
                            "tampered or corrupted", ErrorCode.BAD_MAC)
    values = cls.PAYLOAD.unpack_from(data, HEADER.size)
    msg = cls(seq, t_ns, session, *values)
    for name in cls.FINITE:
        if not math.isfinite(getattr(msg, name)):
            raise ProtocolError(f"{cls.TYPE.name}.{name}={getattr(msg, name)!r}; expected a finite number",
                                ErrorCode.BAD_VALUE)
    return msg  # pyright: ignore[reportReturnType]


def seq_newer(a: int, b: int) -> bool:
    """Whether u32 sequence number ``a`` is newer than ``b`` (serial-number arithmetic, RFC 1982).

    Parameters
    ----------
    a, b : int
        Sequence numbers modulo 2**32.

    Returns
    -------
    bool
        True if ``0 < (a - b) mod 2**32 < 2**31``.
    """
    d = (int(a) - int(b)) & _U32
    return 0 < d < 0x80000000


def new_nonce() -> int:
    """A fresh non-zero u64 nonce from the operating system's CSPRNG (never seeded: it must be unpredictable)."""
    while True:
        n = secrets.randbits(64)
        if n:
            return n


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an IPv4/IPv6 address) is, or resolves only to, loopback addresses."""
    try:
        return ipaddress.ip_address(str(host)).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_UNSPEC, socket.SOCK_DGRAM)
    except (OSError, UnicodeError, TypeError):
        return False
    return bool(infos) and all(ipaddress.ip_address(str(i[4][0]).split("%")[0]).is_loopback for i in infos)


_NEW_KEY_HINT = "create one with `python -m anodec.rig.protocol --new-key FILE`"


def _weakness(key: bytes) -> str | None:
    """Why ``key`` is too weak to be a lab key (None if it looks random enough)."""
    if len(key) < MIN_KEY_BYTES:
        return f"{len(key)} bytes; expected at least {MIN_KEY_BYTES} bytes ({2 * MIN_KEY_BYTES} hex digits)"
    if not any(key):
        return "all zero bytes"
    for period in range(1, len(key) // 2 + 1):
        if len(key) % period == 0 and key == key[:period] * (len(key) // period):
            return f"a {period}-byte pattern repeated {len(key) // period} times"
    if len(set(key)) < 8:
        return f"only {len(set(key))} distinct byte values in {len(key)} bytes"
    return None


def check_key(key: bytes, where: str = "key", host: str = "127.0.0.1") -> bytes:
    """Refuse a lab key that is weak, or the public :data:`INSECURE_KEY` off loopback.

    Parameters
    ----------
    key : bytes
    where : str
        Where the key came from (named in the error: a file, a variable, an argument).
    host : str
        The address this side talks to (host driver) or binds (embedded side).

    Returns
    -------
    bytes
        ``key``.

    Raises
    ------
    RigKeyError
        :data:`INSECURE_KEY` for a ``host`` that is not loopback (however it was given), or a
        weak key: shorter than :data:`MIN_KEY_BYTES`, all zero, a short pattern repeated, or
        fewer than 8 distinct byte values.
    """
    if not isinstance(key, (bytes, bytearray)):
        raise RigKeyError(f"{where}: the key must be bytes (or hex in a file or variable), got {type(key).__name__}")
    key = bytes(key)
    if key == INSECURE_KEY:
        if not is_loopback(host):
            raise RigKeyError(f"{where}: the public insecure key (protocol.INSECURE_KEY) is allowed on loopback only, "
                              f"not for {host!r}; give the lab key (key_file=, --key-file, ${KEY_FILE_ENV} or "
                              f"${KEY_ENV}); {_NEW_KEY_HINT}")
        return key
    why = _weakness(key)
    if why is not None:
        raise RigKeyError(f"{where}: weak key ({why}); expected at least {MIN_KEY_BYTES} random bytes, {_NEW_KEY_HINT}")
    return key


def _key_from_hex(text: str, where: str) -> bytes:
    body = text[:-1] if text.endswith("\n") else text
    body = (body[:-1] if body.endswith("\r") else body).strip(" \t")
    if "\n" in body or "\r" in body:
        lines = len([x for x in body.splitlines() if x.strip()])
        raise RigKeyError(f"{where}: {lines} lines; expected the key as one line of hex digits ({_NEW_KEY_HINT})")
    if not body or any(c not in "0123456789abcdefABCDEF" for c in body) or len(body) % 2:
        raise RigKeyError(f"{where}: the key must be an even number of hex digits on one line ({_NEW_KEY_HINT}), "
                          f"got {len(body)} characters that are not")
    return bytes.fromhex(body)


def _read_key_file(path: str | os.PathLike, where: str) -> bytes:
    try:
        with open(path, encoding="ascii") as fh:
            mode = os.fstat(fh.fileno()).st_mode
            text = fh.read(4097)
    except (OSError, UnicodeDecodeError) as exc:
        raise RigKeyError(f"{where}: cannot read it ({exc})") from None
    if os.name == "posix" and mode & 0o077:
        raise RigKeyError(f"{where}: mode 0o{mode & 0o777:03o} lets other users read or change the key; expected "
                          f"mode 0600 (owner only): chmod 600 {os.fspath(path)}")
    if len(text) > 4096:
        raise RigKeyError(f"{where}: more than 4096 characters; expected one line of hex digits")
    return _key_from_hex(text, where)


def load_key(key: bytes | str | None = None, key_file: str | os.PathLike | None = None, *,
             host: str = "127.0.0.1", insecure: bool = False) -> bytes:
    """Find the pre-shared lab key, or refuse.

    In this order: ``key`` (bytes, or a hex string), ``key_file`` (one line of hex, mode
    0600), the file named by ``$ANODEC_RIG_KEY_FILE``, the hex in ``$ANODEC_RIG_KEY``.
    Without any, :data:`INSECURE_KEY` is used only if ``insecure`` is true. The insecure
    key, however it is given (``insecure=True``, ``key=INSECURE_KEY``, its hex in a file or
    a variable), is accepted only when ``host`` is a loopback address.

    Parameters
    ----------
    key : bytes or str, optional
    key_file : path-like, optional
    host : str
        The address this side talks to (host driver) or binds (embedded side).
    insecure : bool
        Allow running without a key on loopback (tests, a local emulator).

    Returns
    -------
    bytes

    Raises
    ------
    RigKeyError
        No key; a short, weak (:func:`check_key`), unreadable, multi-line or non-hex one; a
        key file readable or writable by others; or the insecure key off loopback. The
        message names the argument, file or variable.

    Examples
    --------
    >>> load_key(insecure=True, host="127.0.0.1") == INSECURE_KEY
    True
    """
    env_file = os.environ.get(KEY_FILE_ENV)
    path = key_file if key_file is not None else (env_file or None)
    if key is not None:
        where = "key argument"
        value = _key_from_hex(key, where) if isinstance(key, str) else key
    elif path is not None:
        where = f"key file {os.fspath(path)}" + ("" if key_file is not None else f" (from ${KEY_FILE_ENV})")
        value = _read_key_file(path, where)
    elif os.environ.get(KEY_ENV):
        where = f"${KEY_ENV}"
        value = _key_from_hex(os.environ[KEY_ENV], where)
    elif insecure:
        where, value = "insecure mode (no key)", INSECURE_KEY
    else:
        raise RigKeyError(f"no lab key: give key_file= (--key-file), ${KEY_FILE_ENV} or ${KEY_ENV} (hex); "
                          f"create one with `python -m anodec.rig.protocol --new-key FILE` and copy it to the "
                          f"embedded side. Only on loopback, insecure=True (--insecure) runs without one.")
    return check_key(value, where, host)


def write_key_file(path: str | os.PathLike, nbytes: int = 32) -> bytes:
    """Create a new random key file (hex, mode 0600); refuses to replace an existing file.

    Returns
    -------
    bytes
        The key.
    """
    if nbytes < MIN_KEY_BYTES:
        raise RigKeyError(f"nbytes must be >= {MIN_KEY_BYTES}, got {nbytes}")
    key = secrets.token_bytes(nbytes)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(key.hex() + "\n")
    return key


def check_arm_limits(u_min: float, u_max: float, p_mean: float, watchdog_ms: int,
                     hardware_u: tuple[float, float] = (-U_ABS_MAX, U_ABS_MAX)) -> str | None:
    """Why an ARM's safety parameters are refused, or None if they are acceptable (both sides use it).

    Parameters
    ----------
    u_min, u_max : float
        Clip limits (bar): finite, ``u_min < u_max``, within ``hardware_u`` and +-:data:`U_ABS_MAX`.
    p_mean : float
        In (0, :data:`P_MEAN_MAX`] bar.
    watchdog_ms : int
        In [:data:`WATCHDOG_MS_MIN`, :data:`WATCHDOG_MS_MAX`].
    hardware_u : (float, float)
        The embedded side's physical limits of u.
    """
    vals = (u_min, u_max, p_mean)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals):
        return f"u_min, u_max, p_mean must be finite numbers, got {vals!r}"
    if not u_min < u_max:
        return f"u_min={u_min} must be < u_max={u_max}"
    lo, hi = max(-U_ABS_MAX, hardware_u[0]), min(U_ABS_MAX, hardware_u[1])
    if u_min < lo - 1e-6 or u_max > hi + 1e-6:
        return f"[u_min, u_max]=[{u_min}, {u_max}] bar outside the hardware limits [{lo}, {hi}] bar"
    if not 0 < p_mean <= P_MEAN_MAX:
        return f"p_mean={p_mean} bar outside (0, {P_MEAN_MAX}] bar"
    if isinstance(watchdog_ms, bool) or int(watchdog_ms) != watchdog_ms or \
            not WATCHDOG_MS_MIN <= watchdog_ms <= WATCHDOG_MS_MAX:
        return f"watchdog_ms={watchdog_ms} outside [{WATCHDOG_MS_MIN}, {WATCHDOG_MS_MAX}] ms"
    return None


# sanity: payload layout sizes documented in docs/protocol.md
assert {c.__name__: HEADER.size + c.PAYLOAD.size + MAC_SIZE for c in MESSAGE_TYPES.values()} == {
    "Command": 76, "Measurement": 84, "Heartbeat": 76, "ArmCommand": 84, "DisarmCommand": 60,
    "SafeStopCommand": 64, "VentCommand": 64, "Ack": 76, "StatusRequest": 60, "Status": 96,
    "ErrorReport": 68, "Hello": 60,
}
assert all(len(fields(c)) - 3 == len(c.PAYLOAD.unpack(bytes(c.PAYLOAD.size))) for c in MESSAGE_TYPES.values())


def main(argv=None) -> int:
    """``python -m anodec.rig.protocol --new-key FILE``: write a new lab key file."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m anodec.rig.protocol", description="Create a lab key file.")
    ap.add_argument("--new-key", required=True, metavar="FILE", help="path of the new key file (must not exist)")
    args = ap.parse_args(argv)
    try:
        write_key_file(args.new_key)
    except FileExistsError:
        ap.error(f"{args.new_key} exists; refusing to replace a key")
    print(f"wrote a 256-bit key to {args.new_key} (mode 0600); copy it to the embedded side over a trusted channel")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

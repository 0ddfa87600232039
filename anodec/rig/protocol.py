"""Binary wire protocol between the lab PC (host) and the embedded pressure controller.

Every datagram is one message::

    header (20 B) | payload (fixed length per type) | crc32 (4 B)

all little-endian, packed with :mod:`struct`. The full specification, written so
the embedded side can be implemented from it alone, is ``docs/protocol.md``; the
constants and layouts below are the normative copy of that document.

Decoding never trusts the input: any malformed datagram (too short, wrong
length for its type, bad magic, unsupported version, unknown type, bad CRC,
non-finite fields where they are forbidden) raises :class:`ProtocolError`
with an :class:`ErrorCode`, and nothing else.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import astuple, dataclass, fields
from typing import ClassVar, Union

__all__ = [
    "MAGIC",
    "VERSION",
    "HEADER",
    "CRC",
    "MAX_DATAGRAM",
    "MsgType",
    "State",
    "StatusFlag",
    "ErrorCode",
    "StopReason",
    "CommandMode",
    "ProtocolError",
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
    "MESSAGE_TYPES",
    "encode",
    "decode",
    "seq_newer",
]

MAGIC = b"ANDC"
"""Four magic bytes opening every datagram (0x41 0x4E 0x44 0x43)."""
VERSION = 1
"""Protocol version carried in byte 4; a receiver rejects any other value."""
HEADER = struct.Struct("<4sBBHIQ")
"""magic[4], version u8, type u8, flags u16 (reserved, 0), seq u32, t_ns u64."""
CRC = struct.Struct("<I")
"""CRC-32 (zlib / IEEE 802.3, as ``zlib.crc32``) over header + payload."""
MAX_DATAGRAM = 512
"""Receive buffer size; every valid message is far smaller."""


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
    BAD_CRC = 4
    UNKNOWN_TYPE = 5
    NOT_ARMED = 6
    OUT_OF_RANGE = 7
    BAD_MODE = 8
    SENSOR_FAULT = 9
    WATCHDOG = 10
    BAD_VALUE = 11
    INTERNAL = 12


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


class CommandMode(enum.IntEnum):
    """How a :class:`Command` is to be interpreted."""

    DIFFERENCE = 0
    """``u`` in bar: p_d1 = p_m + u/2, p_d2 = p_m - u/2 (p_m from ARM)."""
    PRESSURES = 1
    """``p_d1``, ``p_d2`` in bar are the desired pressures directly."""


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
    """

    TYPE: ClassVar[MsgType]
    PAYLOAD: ClassVar[struct.Struct]
    FINITE: ClassVar[tuple[str, ...]] = ()

    seq: int
    t_ns: int

    def payload(self) -> tuple:
        """Payload field values in wire order."""
        return astuple(self)[2:]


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
    """Either direction, at >= 10 Hz while idle (type 0x03, 4 B payload).

    Layout ``<BB2x``: state u8 (:class:`State`, host sends its own view), error u8.
    """

    TYPE = MsgType.HEARTBEAT
    PAYLOAD = struct.Struct("<BB2x")
    state: int = State.DISARMED
    error: int = ErrorCode.OK


@dataclass(frozen=True)
class ArmCommand(Message):
    """Host -> embedded: enable outputs (type 0x04, 16 B payload).

    Layout ``<fffI``: u_min f32, u_max f32 [bar] (embedded clips to them),
    p_mean f32 [bar] (p_m of the mean-pressure approach), watchdog_ms u32
    (no command for this long while armed -> latched SAFE_STOP, u = 0).
    """

    TYPE = MsgType.ARM
    PAYLOAD = struct.Struct("<fffI")
    FINITE = ("u_min", "u_max", "p_mean")
    u_min: float = -6.0
    u_max: float = 6.0
    p_mean: float = 3.0
    watchdog_ms: int = 100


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
    """Embedded -> host: reply to ARM, DISARM, SAFE_STOP, VENT (type 0x08, 8 B payload).

    Layout ``<BBxxI``: acked_type u8 (:class:`MsgType`), result u8
    (:class:`ErrorCode`, 0 = done), 2 pad bytes, acked_seq u32.
    """

    TYPE = MsgType.ACK
    PAYLOAD = struct.Struct("<BBxxI")
    acked_type: int = 0
    result: int = ErrorCode.OK
    acked_seq: int = 0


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


AnyMessage = Union[
    Command, Measurement, Heartbeat, ArmCommand, DisarmCommand, SafeStopCommand,
    VentCommand, Ack, StatusRequest, Status, ErrorReport,
]

MESSAGE_TYPES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (Command, Measurement, Heartbeat, ArmCommand, DisarmCommand, SafeStopCommand,
                VentCommand, Ack, StatusRequest, Status, ErrorReport)
}
"""Message class for each type byte."""

_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF


def encode(msg: Message) -> bytes:
    """Serialise one message to a datagram.

    Parameters
    ----------
    msg : Message
        Any of the message dataclasses; ``seq`` is taken modulo 2**32.

    Returns
    -------
    bytes
        header + payload + CRC-32.

    Raises
    ------
    ProtocolError
        If a field does not fit its wire type (e.g. a negative ``t_ns``).
    """
    if type(msg) not in MESSAGE_TYPES.values():
        raise ProtocolError(f"cannot encode {type(msg).__name__}; expected one of "
                            f"{sorted(c.__name__ for c in MESSAGE_TYPES.values())}", ErrorCode.UNKNOWN_TYPE)
    if not 0 <= int(msg.t_ns) <= _U64:
        raise ProtocolError(f"{type(msg).__name__}.t_ns={msg.t_ns!r} does not fit u64", ErrorCode.OUT_OF_RANGE)
    try:
        head = HEADER.pack(MAGIC, VERSION, int(msg.TYPE), 0, int(msg.seq) & _U32, int(msg.t_ns))
        body = msg.PAYLOAD.pack(*(int(v) if isinstance(v, enum.Enum) else v for v in msg.payload()))  # pyright: ignore[reportArgumentType]
    except (struct.error, OverflowError, TypeError, ValueError) as exc:
        raise ProtocolError(f"cannot encode {type(msg).__name__}: {exc}", ErrorCode.OUT_OF_RANGE) from None
    data = head + body
    return data + CRC.pack(zlib.crc32(data) & _U32)


def decode(data: bytes) -> AnyMessage:
    """Parse and validate one datagram.

    Parameters
    ----------
    data : bytes
        The received datagram.

    Returns
    -------
    Message
        An instance of the class registered for its type byte.

    Raises
    ------
    ProtocolError
        With ``code`` BAD_LENGTH (shorter than header + CRC, or wrong length for the
        type), BAD_MAGIC, BAD_VERSION, UNKNOWN_TYPE, BAD_CRC, or BAD_VALUE (a
        non-finite value in a field that must be finite).
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"datagram must be bytes, got {type(data).__name__}", ErrorCode.BAD_VALUE)
    data = bytes(data)
    n = len(data)
    if n < HEADER.size + CRC.size:
        raise ProtocolError(f"datagram length {n} B is shorter than header + crc = "
                            f"{HEADER.size + CRC.size} B", ErrorCode.BAD_LENGTH)
    magic, version, mtype, _flags, seq, t_ns = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}; expected {MAGIC!r}", ErrorCode.BAD_MAGIC)
    if version != VERSION:
        raise ProtocolError(f"unsupported protocol version {version}; this side speaks version {VERSION}",
                            ErrorCode.BAD_VERSION)
    cls = MESSAGE_TYPES.get(mtype)
    if cls is None:
        raise ProtocolError(f"unknown message type 0x{mtype:02X}; expected one of "
                            f"{', '.join(f'0x{int(t):02X}' for t in MESSAGE_TYPES)}", ErrorCode.UNKNOWN_TYPE)
    expected = HEADER.size + cls.PAYLOAD.size + CRC.size
    if n != expected:
        raise ProtocolError(f"{cls.TYPE.name} datagram length {n} B; expected {expected} B", ErrorCode.BAD_LENGTH)
    (crc,) = CRC.unpack_from(data, n - CRC.size)
    actual = zlib.crc32(data[: n - CRC.size]) & _U32
    if crc != actual:
        raise ProtocolError(f"{cls.TYPE.name} crc32 0x{crc:08X} does not match computed 0x{actual:08X}",
                            ErrorCode.BAD_CRC)
    values = cls.PAYLOAD.unpack_from(data, HEADER.size)
    msg = cls(seq, t_ns, *values)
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


# sanity: payload layout sizes documented in docs/protocol.md
assert {c.__name__: HEADER.size + c.PAYLOAD.size + CRC.size for c in MESSAGE_TYPES.values()} == {
    "Command": 40, "Measurement": 48, "Heartbeat": 28, "ArmCommand": 40, "DisarmCommand": 24,
    "SafeStopCommand": 28, "VentCommand": 28, "Ack": 32, "StatusRequest": 24, "Status": 60,
    "ErrorReport": 32,
}
assert all(len(fields(c)) - 2 == len(c.PAYLOAD.unpack(bytes(c.PAYLOAD.size))) for c in MESSAGE_TYPES.values())

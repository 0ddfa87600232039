"""The UDP driver's options as one value: :class:`UdpRigOptions` (re-exported by :mod:`anodec.rig`).

Each option is checked when the value is made (the error names it and what was expected); :class:`~anodec.rig.UdpRig`
takes the value as ``options=`` or builds it from its keywords, and reads the defaults that depend on other options
(``miss_tolerance``, ``angle_limits``, ``saturation_u``, ``max_echo_age``) from :meth:`UdpRigOptions.resolved`.
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple, TypedDict

from . import protocol as P
from .realtime import TrialRecorder

__all__ = ["DEFAULT_LIMITS", "UdpRigOptions", "UdpRigKeywords", "Resolved", "options_of"]

DEFAULT_LIMITS: dict[str, float] = dict(dt=0.01, u_min=-6.0, u_max=6.0, phi_min=-1.0, phi_max=1.0)
"""Rig attributes used where none are given: 100 Hz, u in [-6, 6] bar, phi in [-1, 1] rad (the paper's arm;
per-setup values live in :data:`anodec.paper.setups.RIG_LIMITS`)."""


def _real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _require(ok: bool, name: str, expected: str, value: object) -> None:
    if not ok:
        raise ValueError(f"{name} must be {expected}, got {value!r}")


def _pair(value: Any) -> bool:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        return False
    return _real(lo) and _real(hi) and lo < hi


class Resolved(NamedTuple):
    """The options that default to a value derived from others, with those defaults filled in."""

    dt: float
    u_min: float
    u_max: float
    phi_min: float
    phi_max: float
    miss_tolerance: float
    angle_limits: tuple[float, float]
    saturation_u: float
    max_echo_age: float | None  # None: the check is off


@dataclass(frozen=True)
class UdpRigOptions:
    """The options of :class:`~anodec.rig.UdpRig`: everything but the address (``host``, ``port``).

    Give it as ``UdpRig(host, port, options=UdpRigOptions(...))``, or give the same fields as keywords
    (``UdpRig(host, port, stale_timeout=0.06)``); change one with ``dataclasses.replace(options, ...)``.

    Attributes
    ----------
    setup : int, optional
        A label of the hardware setup, written into every recording's metadata (the
        paper's 1 or 2); it does not change the limits.
    dt, u_min, u_max, phi_min, phi_max : float, optional
        Rig attributes (s, bar, rad); each one not given comes from ``limits``.
    limits : mapping, optional
        Defaults for ``dt, u_min, u_max, phi_min, phi_max`` (default :data:`DEFAULT_LIMITS`),
        e.g. ``anodec.paper.setups.RIG_LIMITS[2]``.
    stale_timeout : float
        A sample is stale if no new measurement arrived within this many seconds (0.030).
    max_missed_deadlines : int
        Safe stop when more samples than this in one trial are later than their
        deadline by more than ``miss_tolerance`` (10).
    miss_tolerance : float, optional
        Lateness counted as a missed deadline (default ``dt / 2``).
    rate_limit : float, optional
        Maximum command slew in bar/s (None: no limit).
    angle_limits : (float, float), optional
        Allowed measured angle range (rad); outside it -> safe stop. Default
        ``(phi_min - 0.15, phi_max + 0.15)`` (end-stop compliance plus sensor offset).
    frozen_timeout : float or None
        Safe stop if the angle value has not changed at all (bit for bit) for this
        many seconds during a trial (0.5; a live sensor has noise). None disables.
    saturation_time : float
        Seconds of ``u = saturation_u`` in ``reset()`` (3.0, as the paper).
    saturation_u : float, optional
        Saturation command (default ``u_max``).
    stop_action : {"zero", "vent"}
        Safe stop sends SAFE_STOP (u = 0, bellows at p_m) or VENT (both to 0 bar).
    command_mode : {"difference", "pressures"}
        Send ``u`` (embedded side splits it) or the desired pressures
        ``p_m +- u/2`` computed here.
    p_mean : float
        Mean pressure p_m in bar (3.0), sent with ARM.
    watchdog : float
        Embedded-side command watchdog in s, sent with ARM (0.1): armed and no
        command for this long -> the embedded side latches u = 0 by itself.
    recorder : str, Path, TrialRecorder or None
        Where trials are recorded (a directory becomes a :class:`~anodec.rig.TrialRecorder` of each driver).
    spin : float
        Busy-wait this long before each deadline (s, 0.001).
    connect_timeout : float
        Seconds to wait for the first measurement on construction (2.0).
    ack_timeout : float
        Seconds to wait for each ACK before resending (0.1; 5 tries).
    meta : mapping, optional
        Extra metadata written into every recording.
    max_echo_age : float, False or None
        Safe stop (LATENCY) when the newest measurement echoes (``cmd_seq``) a command
        sent more than this many seconds ago: an upper bound on the measurement's age
        that a constant delay of the stream cannot hide (arrival time does not show it).
        None (default): ``stale_timeout + 5 dt`` (0.08 s; nominal echo ages are 10-20 ms);
        ``False`` disables.
    key, key_file : bytes or str, path-like, optional
        The pre-shared lab key (see :func:`anodec.rig.protocol.load_key`: otherwise
        ``$ANODEC_RIG_KEY_FILE`` or ``$ANODEC_RIG_KEY``). The driver checks it, with its host.
        ``key`` is left out of the repr.
    insecure : bool
        Allow running without a key, on a loopback ``host`` only (a local emulator).
    handle_sigterm : bool
        While a driver is open (constructed in the main thread, SIGTERM at its default
        action), SIGTERM raises ``KeyboardInterrupt("SIGTERM")``, so ``kill`` or a batch
        system ending the job stops the plant and saves the trial as on Ctrl-C (True).
        If that interrupt ends the process uncaught, it exits as killed by SIGTERM
        (status 143 in a shell), not with Ctrl-C's status.

    Raises
    ------
    ValueError
        An option of the wrong kind or out of its range, or options that contradict each other
        (``u_min >= u_max``, ``saturation_u`` outside ``[u_min, u_max]``, unsafe ARM parameters); the
        message names the option and what was expected.

    Examples
    --------
    >>> from anodec.rig import UdpRigOptions
    >>> slow = UdpRigOptions(stale_timeout=0.06, max_missed_deadlines=50, dt=0.02)
    >>> slow.resolved().miss_tolerance
    0.01
    >>> UdpRigOptions(stale_timeout=0)
    Traceback (most recent call last):
    ...
    ValueError: stale_timeout must be a number > 0 (s), got 0
    """

    setup: int | None = None
    dt: float | None = None
    u_min: float | None = None
    u_max: float | None = None
    phi_min: float | None = None
    phi_max: float | None = None
    limits: Mapping[str, float] | None = None
    stale_timeout: float = 0.030
    max_missed_deadlines: int = 10
    miss_tolerance: float | None = None
    rate_limit: float | None = None
    angle_limits: tuple[float, float] | None = None
    frozen_timeout: float | None = 0.5
    saturation_time: float = 3.0
    saturation_u: float | None = None
    stop_action: str = "zero"
    command_mode: str = "difference"
    p_mean: float = 3.0
    watchdog: float = 0.1
    recorder: str | os.PathLike | TrialRecorder | None = None
    spin: float = 0.001
    connect_timeout: float = 2.0
    ack_timeout: float = 0.1
    meta: Mapping[str, Any] | None = None
    max_echo_age: float | bool | None = None
    key: bytes | str | None = field(default=None, repr=False)
    key_file: str | os.PathLike | None = None
    insecure: bool = False
    handle_sigterm: bool = True

    def __post_init__(self) -> None:
        _require(self.setup is None or (_real(self.setup) and float(self.setup).is_integer()), "setup",
                 "an integer label or None", self.setup)
        for name in DEFAULT_LIMITS:
            value = getattr(self, name)
            _require(value is None or (_real(value) and math.isfinite(value)), name, "a finite number or None", value)
        if self.limits is not None:
            _require(isinstance(self.limits, Mapping), "limits", f"a mapping with some of the keys {sorted(DEFAULT_LIMITS)}",
                     self.limits)
            unknown = sorted(set(self.limits) - set(DEFAULT_LIMITS))
            if unknown:
                raise ValueError(f"limits has unknown keys {unknown}; expected some of {sorted(DEFAULT_LIMITS)}")
            for name, value in self.limits.items():
                _require(_real(value) and math.isfinite(value), f"limits[{name!r}]", "a finite number", value)
            object.__setattr__(self, "limits", MappingProxyType(dict(self.limits)))
        _require(_real(self.stale_timeout) and self.stale_timeout > 0, "stale_timeout", "a number > 0 (s)", self.stale_timeout)
        _require(_real(self.max_missed_deadlines) and float(self.max_missed_deadlines).is_integer()
                 and self.max_missed_deadlines >= 0, "max_missed_deadlines", "an integer >= 0", self.max_missed_deadlines)
        _require(self.miss_tolerance is None or (_real(self.miss_tolerance) and self.miss_tolerance >= 0),
                 "miss_tolerance", "a number >= 0 (s) or None", self.miss_tolerance)
        _require(self.rate_limit is None or (_real(self.rate_limit) and self.rate_limit > 0), "rate_limit",
                 "a number > 0 (bar/s) or None", self.rate_limit)
        if self.angle_limits is not None:
            _require(_pair(self.angle_limits), "angle_limits", "(low, high) with low < high (rad), or None",
                     self.angle_limits)
            object.__setattr__(self, "angle_limits", tuple(float(a) for a in self.angle_limits))
        _require(self.frozen_timeout is None or (_real(self.frozen_timeout) and self.frozen_timeout > 0),
                 "frozen_timeout", "a number > 0 (s) or None", self.frozen_timeout)
        _require(_real(self.saturation_time) and self.saturation_time >= 0, "saturation_time", "a number >= 0 (s)",
                 self.saturation_time)
        _require(self.saturation_u is None or (_real(self.saturation_u) and math.isfinite(self.saturation_u)),
                 "saturation_u", "a finite number (bar) or None", self.saturation_u)
        _require(self.stop_action in ("zero", "vent"), "stop_action", "'zero' or 'vent'", self.stop_action)
        _require(self.command_mode in ("difference", "pressures"), "command_mode", "'difference' or 'pressures'",
                 self.command_mode)
        _require(_real(self.p_mean) and math.isfinite(self.p_mean), "p_mean", "a finite number (bar)", self.p_mean)
        _require(_real(self.watchdog) and P.WATCHDOG_MS_MIN <= round(self.watchdog * 1000) <= P.WATCHDOG_MS_MAX,
                 "watchdog", f"in [{P.WATCHDOG_MS_MIN / 1000}, {P.WATCHDOG_MS_MAX / 1000}] s", self.watchdog)
        _require(self.recorder is None or isinstance(self.recorder, (str, os.PathLike, TrialRecorder)), "recorder",
                 "a directory (str or path), a TrialRecorder or None", self.recorder)
        _require(_real(self.spin) and self.spin >= 0, "spin", "a number >= 0 (s)", self.spin)
        _require(_real(self.connect_timeout) and self.connect_timeout > 0, "connect_timeout", "a number > 0 (s)",
                 self.connect_timeout)
        _require(_real(self.ack_timeout) and self.ack_timeout > 0, "ack_timeout", "a number > 0 (s)", self.ack_timeout)
        if self.meta is not None:
            _require(isinstance(self.meta, Mapping), "meta", "a mapping or None", self.meta)
            object.__setattr__(self, "meta", MappingProxyType(dict(self.meta)))
        _require(self.max_echo_age is None or self.max_echo_age is False or
                 (_real(self.max_echo_age) and self.max_echo_age > 0), "max_echo_age", "a number > 0 (s), False or None",
                 self.max_echo_age)
        if not (self.key is None or isinstance(self.key, (bytes, str))):
            raise ValueError(f"key must be bytes, a hex string or None, got a {type(self.key).__name__}")
        _require(self.key_file is None or isinstance(self.key_file, (str, os.PathLike)), "key_file",
                 "a path or None", self.key_file)
        _require(isinstance(self.insecure, bool), "insecure", "True or False", self.insecure)
        _require(isinstance(self.handle_sigterm, bool), "handle_sigterm", "True or False", self.handle_sigterm)
        self.resolved()  # the checks that need several options

    def resolved(self) -> Resolved:
        """The rig attributes and the options whose defaults derive from others, filled in and checked together.

        Returns
        -------
        Resolved
            ``dt, u_min, u_max, phi_min, phi_max`` (given, else ``limits``, else :data:`DEFAULT_LIMITS`),
            ``miss_tolerance``, ``angle_limits``, ``saturation_u`` and ``max_echo_age`` (None when off).

        Raises
        ------
        ValueError
            ``dt <= 0``, ``u_min >= u_max``, ``phi_min >= phi_max``, unsafe ARM parameters, or
            ``saturation_u`` outside ``[u_min, u_max]``.
        """
        base = {**DEFAULT_LIMITS, **(self.limits or {})}
        dt, u_min, u_max, phi_min, phi_max = (float(base[name] if getattr(self, name) is None else getattr(self, name))
                                              for name in DEFAULT_LIMITS)
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if not u_min < u_max:
            raise ValueError(f"u_min must be < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        if not phi_min < phi_max:
            raise ValueError(f"phi_min must be < phi_max, got phi_min={phi_min!r}, phi_max={phi_max!r}")
        why = P.check_arm_limits(u_min, u_max, float(self.p_mean), int(round(self.watchdog * 1000)))
        if why is not None:
            raise ValueError(f"unsafe ARM parameters: {why}")
        saturation_u = float(u_max if self.saturation_u is None else self.saturation_u)
        if not u_min <= saturation_u <= u_max:
            raise ValueError(f"saturation_u={saturation_u} must lie in [u_min, u_max]=[{u_min}, {u_max}]")
        lo, hi = self.angle_limits if self.angle_limits is not None else (phi_min - 0.15, phi_max + 0.15)
        echo = self.max_echo_age
        return Resolved(dt, u_min, u_max, phi_min, phi_max,
                        miss_tolerance=float(dt / 2 if self.miss_tolerance is None else self.miss_tolerance),
                        angle_limits=(float(lo), float(hi)), saturation_u=saturation_u,
                        max_echo_age=None if echo is False else float(self.stale_timeout + 5 * dt if echo is None else echo))


class UdpRigKeywords(TypedDict, total=False):
    """The fields of :class:`UdpRigOptions` as keywords of :class:`~anodec.rig.UdpRig` (for type checkers)."""

    setup: int | None
    dt: float | None
    u_min: float | None
    u_max: float | None
    phi_min: float | None
    phi_max: float | None
    limits: Mapping[str, float] | None
    stale_timeout: float
    max_missed_deadlines: int
    miss_tolerance: float | None
    rate_limit: float | None
    angle_limits: tuple[float, float] | None
    frozen_timeout: float | None
    saturation_time: float
    saturation_u: float | None
    stop_action: str
    command_mode: str
    p_mean: float
    watchdog: float
    recorder: str | os.PathLike | TrialRecorder | None
    spin: float
    connect_timeout: float
    ack_timeout: float
    meta: Mapping[str, Any] | None
    max_echo_age: float | bool | None
    key: bytes | str | None
    key_file: str | os.PathLike | None
    insecure: bool
    handle_sigterm: bool


_FIELDS = tuple(f.name for f in fields(UdpRigOptions))


def options_of(options: UdpRigOptions | None, keywords: Mapping[str, Any]) -> UdpRigOptions:
    """``options``, or the options that ``keywords`` give; both at once is refused.

    Raises
    ------
    TypeError
        An unknown keyword, ``options`` not a :class:`UdpRigOptions`, or ``options`` together with keywords.
    ValueError
        A bad option (see :class:`UdpRigOptions`).
    """
    unknown = [name for name in keywords if name not in _FIELDS]
    if unknown:
        raise TypeError(f"UdpRig() got unexpected keyword arguments {unknown}; its options are the fields of "
                        f"UdpRigOptions: {', '.join(_FIELDS)}")
    if options is None:
        return UdpRigOptions(**keywords)
    if not isinstance(options, UdpRigOptions):
        raise TypeError(f"UdpRig(options=...) must be a UdpRigOptions, got {type(options).__name__}")
    if keywords:
        given = ", ".join(f"{name}=" for name in keywords)
        raise TypeError(f"UdpRig() takes its options either as options= or as keywords, not both: got options= and "
                        f"{given}; pass options=dataclasses.replace(options, {given}...) instead")
    return options

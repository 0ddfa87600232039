"""UDP driver for the real pneumatic-arm rig (or its emulator): :class:`UdpRig`.

(About 900 lines, one job: the host driver with its safety layer. Its options are one value,
:class:`~anodec.rig.UdpRigOptions`, defined and checked in ``_udp_options.py``.)

The lab PC closes the angle loop at 100 Hz; the embedded computer runs the two
pressure controllers and streams measurements (``docs/protocol.md``). This
module is the host side: it implements the :class:`~anodec.rig.Rig` protocol
on absolute monotonic deadlines, with the safety layer of ``docs/rig.md``.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import select
import signal
import socket
import sys
import threading
import time
import warnings
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, TypeVar

from . import protocol as P
from ._udp_options import DEFAULT_LIMITS, UdpRigKeywords, UdpRigOptions, options_of
from .realtime import JitterStats, TrialRecorder, jitter_stats, wait_until

if TYPE_CHECKING:
    from typing_extensions import Unpack  # typing.Unpack from Python 3.11 on

_M = TypeVar("_M", bound=P.Message)

__all__ = ["DEFAULT_LIMITS", "SafeStop", "StopNotAcknowledged", "RigNotArmed", "UdpRig", "UdpRigOptions", "query_status"]


class SafeStop(RuntimeError):
    """The driver stopped the plant (u = 0 or vent) and ended the trial.

    Parameters
    ----------
    reason : StopReason
        Why (stale measurement, NaN, angle limit, missed deadlines, ...).
    detail : str
        Human-readable detail naming the value and the limit.

    Attributes
    ----------
    reason : StopReason
    detail : str
    recording : Path or None
        The (partial, ``interrupted``) recording of the trial, if recorded.
    acknowledged : bool or None
        Whether the embedded side acknowledged the SAFE_STOP / VENT (None: not sent yet).
        False means the arm may still be pressurised: the message says so.
    t_detected : float
        ``time.monotonic()`` when the stop was decided (the SAFE_STOP is sent at once).
    """

    def __init__(self, reason: P.StopReason, detail: str) -> None:
        self.reason = P.StopReason(reason)
        self.detail = detail
        self.recording: Path | None = None
        self.acknowledged: bool | None = None
        self.t_detected = time.monotonic()  # when the driver decided to stop (the SAFE_STOP goes out right after)
        super().__init__(f"safe stop ({self.reason.name.lower()}): {detail}")

    def _set_acknowledged(self, acked: bool, tries: int, what: str = "SAFE_STOP") -> None:
        self.acknowledged = bool(acked)
        if not acked:
            self.detail += (f"; the {what} was NOT acknowledged by the embedded side after {tries} tries: "
                            "the arm may still hold its last command until the embedded watchdog trips; check the rig")
            self.args = (f"safe stop ({self.reason.name.lower()}): {self.detail}",)


class StopNotAcknowledged(RuntimeWarning):
    """A SAFE_STOP / VENT the embedded side did not acknowledge: the arm may still hold its last command.

    Warned by :class:`UdpRig` for every such stop (a safe stop in ``reset()``/``step()``,
    :meth:`UdpRig.safe_stop`, and the stop sent by ``close()`` or at exit), in addition
    to the error or :class:`SafeStop` raised; go and look at the rig.
    """


class RigNotArmed(RuntimeError):
    """``reset()`` or ``step()`` was called while the driver is not armed."""


_OPEN_RIGS: "weakref.WeakSet[UdpRig]" = weakref.WeakSet()


def _by_sigterm(exc: BaseException | None) -> bool:
    """Whether ``exc`` is (or was raised from) the KeyboardInterrupt that a SIGTERM became."""
    while isinstance(exc, BaseException):
        if isinstance(exc, KeyboardInterrupt) and (exc.args[:1] == ("SIGTERM",) or
                                                    getattr(exc, "signal_name", None) == "SIGTERM"):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _close_all_at_exit() -> None:
    exc = getattr(sys, "last_value", None)
    if isinstance(exc, KeyboardInterrupt):
        reason = P.StopReason.KEYBOARD_INTERRUPT
    elif exc is not None:
        reason = P.StopReason.EXCEPTION
    else:
        reason = P.StopReason.EXIT
    for rig in list(_OPEN_RIGS):
        try:
            rig._shutdown(reason, "process exit" if exc is None else f"process exit after {exc!r}",
                          interrupted=exc is not None)
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
    if _by_sigterm(exc) and threading.current_thread() is threading.main_thread():
        # Ended by an uncaught SIGTERM: exit as SIGTERM at its default action would (status -15 / 143), not with
        # the SIGINT status Python gives an uncaught KeyboardInterrupt. Exit handlers registered before this
        # module was imported do not run, as none would after SIGTERM at its default action.
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)


atexit.register(_close_all_at_exit)

_SIGTERM = {"users": 0, "previous": None}


def _sigterm_as_interrupt(signum, frame) -> None:  # noqa: ARG001
    """SIGTERM raises KeyboardInterrupt("SIGTERM"): the driver then stops the plant as on Ctrl-C."""
    raise KeyboardInterrupt("SIGTERM")


def _interrupt_name(exc: BaseException) -> str:
    return "SIGTERM" if exc.args[:1] == ("SIGTERM",) else "Ctrl-C"


class UdpRig:
    """The real rig behind the UDP protocol, as a :class:`~anodec.rig.Rig`.

    Parameters
    ----------
    host, port : str, int
        Address of the embedded side (or the emulator).
    options : UdpRigOptions, optional
        The driver's options: limits, timeouts and deadlines, safety checks, recording, lab key
        (each one, its default and its check: :class:`~anodec.rig.UdpRigOptions`).
    **keywords
        The same options one by one, e.g. ``UdpRig(host, port, stale_timeout=0.06)``; not together with
        ``options``.

    Raises
    ------
    ValueError
        A bad option, naming it (see :class:`~anodec.rig.UdpRigOptions`).
    TypeError
        An unknown keyword, or ``options`` together with keywords.
    RigKeyError
        No usable lab key (:func:`anodec.rig.protocol.load_key`).
    ConnectionError
        No measurement within ``connect_timeout``.

    Attributes
    ----------
    options : UdpRigOptions
        The options as given.
    dt, u_min, u_max, phi_min, phi_max : float
        The rig attributes (from ``options``, else its ``limits``, else :data:`DEFAULT_LIMITS`).
    stale_timeout, miss_tolerance, angle_limits, saturation_u, max_echo_age, ... : float, ...
        The options the driver works with (each field of ``options`` but ``limits``, ``spin``, ``connect_timeout``,
        ``key``, ``key_file``, ``insecure`` and ``handle_sigterm``), their derived defaults filled in
        (:meth:`UdpRigOptions.resolved`; ``max_echo_age`` None when off).
    recorder : TrialRecorder or None
        Where trials are recorded.
    counters : dict
        Datagrams received and dropped: ``measurements``, ``bad`` (malformed),
        ``duplicates``, ``reordered``, ``unreachable``, ``errors``, ``acks``,
        ``commands``, ``safe_stops``.
    last_sample : dict or None
        The newest sample: ``t``, ``phi``, ``t_host`` (timestamp relative to t_0),
        ``overrun``, ``meas_age``, ``p1``, ``p2``, ``status``, ``state``, ...
    last_stop : SafeStop or None
        The last safe stop (cleared by :meth:`arm`).
    last_trial_stats : JitterStats or None
        Timing of the last finished trial.

    Notes
    -----
    Lifecycle: construct (subscribes to the stream, waits for a measurement),
    :meth:`arm`, then per trial :meth:`reset` and :meth:`step`; :meth:`close` or
    the context manager ends it with a safe stop. A trial runs from ``reset()`` to
    the next ``reset()``, :meth:`end_trial`, :meth:`close` or a safe stop.
    Any :class:`SafeStop` disarms the driver: call :meth:`arm` again to go on.
    On Ctrl-C inside ``reset()``/``step()`` the plant is stopped, the trial saved
    as interrupted, and the ``KeyboardInterrupt`` propagates unchanged.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 9870, *, options: UdpRigOptions | None = None,
                 **keywords: Unpack[UdpRigKeywords]) -> None:
        self.options = opts = options_of(options, keywords)
        derived = opts.resolved()
        self.host, self.port = host, int(port)
        self.setup = opts.setup
        self.dt, self.u_min, self.u_max = derived.dt, derived.u_min, derived.u_max
        self.phi_min, self.phi_max = derived.phi_min, derived.phi_max
        self.stale_timeout = float(opts.stale_timeout)
        self.max_missed_deadlines = int(opts.max_missed_deadlines)
        self.miss_tolerance = derived.miss_tolerance
        self.rate_limit = None if opts.rate_limit is None else float(opts.rate_limit)
        self.angle_limits = derived.angle_limits
        self.frozen_timeout = opts.frozen_timeout
        self.saturation_time = float(opts.saturation_time)
        self.saturation_u = derived.saturation_u
        self.stop_action = opts.stop_action
        self.command_mode = opts.command_mode
        self.p_mean = float(opts.p_mean)
        self.watchdog = float(opts.watchdog)
        self.max_echo_age = derived.max_echo_age
        self._key = P.load_key(opts.key, opts.key_file, host=host, insecure=opts.insecure)
        self.spin_ns = int(opts.spin * 1e9)
        self.ack_timeout = float(opts.ack_timeout)
        self.period_ns = int(round(self.dt * 1e9))
        recorder = opts.recorder
        self.recorder: TrialRecorder | None = TrialRecorder(recorder) if isinstance(recorder, (str, os.PathLike)) \
            else recorder
        self.meta = dict(opts.meta or {})

        self.counters = dict(measurements=0, bad=0, duplicates=0, reordered=0, unreachable=0, errors=0,
                             acks=0, commands=0, safe_stops=0, foreign=0)
        self.last_error: P.ErrorReport | None = None
        self.last_stop: SafeStop | None = None
        self.last_trial_stats: JitterStats | None = None
        self.last_status: P.Status | None = None
        self._seq = 0
        self._armed = False
        self._ever_armed = False
        self._stop_acked = False
        self._unacked_warned = False
        self.last_stop_acknowledged: bool | None = None
        self._closed = False
        self._stopping = False
        self._meas: P.Measurement | None = None
        self._meas_rx_ns = 0
        self._phi_changed_ns = 0
        self._session = 0  # this host's nonce of the current session (0: none yet)
        self._cmd_sent: dict[int, int] = {}  # seq -> send time (ns) of this session's recent commands
        self._first_cmd_ns: int | None = None
        self._acks: dict[tuple[int, int], P.Ack] = {}
        self._trial = False
        self._k = 0
        self._t0 = 0
        self._u_last = 0.0
        self._pending: dict | None = None
        self.last_sample: dict | None = None
        self._t_hist: list[int] = []
        self._d_hist: list[int] = []
        self._missed = 0

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            self.sock.connect((host, self.port))
            self._subscribe(time.monotonic_ns() + int(opts.connect_timeout * 1e9))
            if self._meas is None:
                raise ConnectionError(f"no measurement from {host}:{self.port} within connect_timeout="
                                      f"{opts.connect_timeout} s; is the embedded side (or emulator) running, with "
                                      "the same lab key?")
        except BaseException:
            self.sock.close()
            self._closed = True
            raise
        _OPEN_RIGS.add(self)
        self._sigterm = False
        if opts.handle_sigterm and threading.current_thread() is threading.main_thread():
            current = signal.getsignal(signal.SIGTERM)
            if current is _sigterm_as_interrupt or current in (signal.SIG_DFL, None):
                if _SIGTERM["users"] == 0:
                    _SIGTERM["previous"] = current
                    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
                _SIGTERM["users"] += 1
                self._sigterm = True

    # -- context manager / lifecycle -----------------------------------------------------------
    def __enter__(self) -> "UdpRig":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self._shutdown(P.StopReason.KEYBOARD_INTERRUPT, f"{_interrupt_name(exc)} (KeyboardInterrupt) in user code",
                           interrupted=True)
        elif isinstance(exc, SafeStop):
            self._shutdown(exc.reason, exc.detail, interrupted=True)
        else:
            self._shutdown(P.StopReason.EXCEPTION, f"exception in user code: {exc!r}", interrupted=True)

    def __del__(self) -> None:
        # garbage-collected without close(): one best-effort SAFE_STOP (no waiting), then close the socket
        if not getattr(self, "_closed", True):
            try:
                if self._ever_armed and not self._stop_acked:
                    self.sock.send(P.encode(P.SafeStopCommand(self._next_seq(), time.monotonic_ns(), self._session,
                                                              reason=int(P.StopReason.EXIT)), self._key))
            except Exception:  # noqa: BLE001
                pass
            try:
                self.sock.close()
            except Exception:  # noqa: BLE001
                pass
            try:
                self._release_sigterm()
            except Exception:  # noqa: BLE001
                pass

    def close(self) -> None:
        """Finish the open trial, send a safe stop if ever armed, and close the socket (idempotent)."""
        self._shutdown(P.StopReason.USER, "close()", interrupted=False)

    def _shutdown(self, reason: P.StopReason, detail: str, *, interrupted: bool) -> None:
        if self._closed:
            return
        acked, u_last = True, self._u_last
        try:
            try:  # the stop first (the embedded watchdog is counting), then the recording is saved
                if self._ever_armed and not self._stop_acked:
                    acked = self._send_stop(reason)
            finally:
                if self._trial:
                    self._u_last = u_last  # a complete trial's last row holds its last command, not the stop's 0
                    self._finish_trial(interrupted, f"{P.StopReason(reason).name.lower()}: {detail}" if interrupted
                                       else None)
            self._armed = False
        finally:
            self._closed = True
            self.sock.close()
            _OPEN_RIGS.discard(self)
            self._release_sigterm()
        if not acked and not self._unacked_warned:  # once per session: a stop not ACKed earlier has warned already
            self._warn_unacked(f"the {self._stop_name} sent at {detail} ({P.StopReason(reason).name}) was NOT "
                               f"acknowledged by the embedded side after {self._STOP_TRIES} tries: the arm may still "
                               "hold its last command until the embedded watchdog trips; check the rig")

    @property
    def _stop_name(self) -> str:
        return "VENT" if self.stop_action == "vent" else "SAFE_STOP"

    def _warn_unacked(self, message: str, stacklevel: int = 4) -> None:
        self._unacked_warned = True
        warnings.warn(StopNotAcknowledged(f"{self.host}:{self.port}: {message}"), stacklevel=stacklevel)

    def _release_sigterm(self) -> None:
        if not getattr(self, "_sigterm", False):
            return
        self._sigterm = False
        _SIGTERM["users"] -= 1
        if _SIGTERM["users"] == 0 and threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGTERM) is _sigterm_as_interrupt:
            signal.signal(signal.SIGTERM, _SIGTERM["previous"] or signal.SIG_DFL)

    # -- low level -------------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        return self._seq

    def _send(self, msg: _M, session: int | None = None) -> _M:
        msg = type(msg)(self._next_seq(), time.monotonic_ns(), self._session if session is None else session,
                        *msg.payload())
        try:
            self.sock.send(P.encode(msg, self._key))
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            self.counters["unreachable"] += 1
        return msg

    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for datagrams, then handle every queued one."""
        if timeout > 0:
            select.select([self.sock], [], [], timeout)
        for _ in range(10_000):
            try:
                data = self.sock.recv(P.MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP port unreachable: the peer is gone
                self.counters["unreachable"] += 1
                continue
            try:
                msg = P.decode(data, self._key)
            except P.ProtocolError:
                self.counters["bad"] += 1
                continue
            self._handle(msg)

    def _handle(self, msg: P.Message) -> None:
        if isinstance(msg, P.Measurement):
            last = self._meas
            if self._session and msg.session != self._session:
                # not of this host's session: an earlier session (replayed), another host's, or a restarted
                # embedded side that has not been armed yet (its stream then ends this trial as stale)
                self.counters["foreign"] += 1
            elif last is not None and last.session == msg.session and msg.seq == last.seq:
                self.counters["duplicates"] += 1
            elif last is not None and last.session == msg.session and not P.seq_newer(msg.seq, last.seq):
                self.counters["reordered"] += 1
            else:
                now = time.monotonic_ns()
                if last is None or not (msg.phi == last.phi or (msg.phi != msg.phi and last.phi != last.phi)):
                    self._phi_changed_ns = now
                self._meas, self._meas_rx_ns = msg, now
                self.counters["measurements"] += 1
        elif isinstance(msg, P.Ack):
            self.counters["acks"] += 1
            self._acks[(msg.session, msg.acked_seq)] = msg
            if len(self._acks) > 64:
                self._acks.pop(next(iter(self._acks)))
        elif isinstance(msg, P.ErrorReport):
            self.counters["errors"] += 1
            self.last_error = msg
        elif isinstance(msg, P.Status):
            self.last_status = msg

    def _subscribe(self, deadline: int) -> None:
        """HELLO (fresh nonce) -> challenge -> HEARTBEAT with it, until a measurement arrives or ``deadline`` (ns)."""
        session = P.new_nonce()
        while self._meas is None and time.monotonic_ns() < deadline:
            hello = self._send(P.Hello(0, 0), session)
            wait = min(deadline, time.monotonic_ns() + int(self.ack_timeout * 1e9))
            ack = None
            while ack is None and time.monotonic_ns() < wait:
                self._poll(max(0.0, min(0.01, (wait - time.monotonic_ns()) / 1e9)))
                ack = self._acks.pop((session, hello.seq), None)
            if ack is None:
                continue
            self._send(P.Heartbeat(0, 0, state=P.State.DISARMED, challenge=ack.nonce), session)
            wait = min(deadline, time.monotonic_ns() + int(max(0.1, 2 * self.ack_timeout) * 1e9))
            while self._meas is None and time.monotonic_ns() < wait:
                self._poll(max(0.0, min(0.01, (wait - time.monotonic_ns()) / 1e9)))

    def _request(self, msg: P.Message, tries: int = 5, session: int | None = None) -> P.Ack | None:
        """Send ``msg`` until ACKed (``tries`` times, ``ack_timeout`` each); the ACK must carry its session."""
        keys: list[tuple[int, int]] = []
        for _ in range(tries):
            sent = self._send(msg, session)
            keys.append((sent.session, sent.seq))
            deadline = time.monotonic_ns() + int(self.ack_timeout * 1e9)
            while time.monotonic_ns() < deadline:
                self._poll(max(0.0, (deadline - time.monotonic_ns()) / 1e9))
                for key in keys:  # a late ACK to an earlier try counts too (a slow link)
                    ack = self._acks.pop(key, None)
                    if ack is not None:
                        return ack
        return None

    _STOP_TRIES = 3

    def _send_stop(self, reason: P.StopReason) -> bool:
        """Send SAFE_STOP or VENT; a few quick tries, never blocking for long."""
        cls = P.VentCommand if self.stop_action == "vent" else P.SafeStopCommand
        self.counters["safe_stops"] += 1
        self._u_last = 0.0
        saved, self.ack_timeout = self.ack_timeout, min(self.ack_timeout, 0.05)
        try:
            ack = self._request(cls(0, 0, reason=int(reason)), tries=self._STOP_TRIES)
            self._stop_acked = ack is not None and ack.result == P.ErrorCode.OK
            self.last_stop_acknowledged = self._stop_acked
            return self._stop_acked
        finally:
            self.ack_timeout = saved

    def _stop(self, reason: P.StopReason, detail: str, *, extra_frames: int = 0) -> SafeStop:
        """Stop the plant, end the trial as interrupted, disarm; returns the exception to raise.

        A warning that the stop was not acknowledged points at the caller of the public method that called this,
        ``extra_frames`` frames further out (the frames of :meth:`_safety_ladder`).
        """
        err = SafeStop(reason, detail)
        if self._stopping:
            return err
        self._stopping = True
        try:
            self._armed = False
            try:
                err._set_acknowledged(self._send_stop(reason), self._STOP_TRIES, self._stop_name)
            finally:
                if self._trial:
                    err.recording = self._finish_trial(True, f"{err.reason.name.lower()}: {err.detail}")
                elif self.recorder is not None and self.recorder.active:  # stopped during saturation
                    self.recorder.finish(True, f"{err.reason.name.lower()}: {err.detail}")
        finally:
            self._stopping = False
        self.last_stop = err
        if err.acknowledged is False:
            self._warn_unacked(str(err), 4 + extra_frames)
        return err

    # -- public control ---------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        """Whether the driver is armed (reset/step allowed)."""
        return self._armed

    def arm(self) -> None:
        """Arm the embedded side in a new session (limits, p_m and watchdog sent with ARM); needed before reset/step.

        Returns only when the embedded side's stream shows it ARMED in this session.

        Raises
        ------
        ConnectionError
            No ACK after 5 tries, or no measurement of the new session showing ARMED.
        RuntimeError
            The embedded side refused (ACK result names the error code, e.g. NOT_HOST
            when another host holds it armed).
        """
        self._check_open()
        self._arm_remote()
        self._armed = True
        self.last_stop = None

    def _arm_remote(self) -> None:
        """HELLO (fresh session nonce) -> device nonce -> ARM -> ACK -> an ARMED measurement of the session."""
        proposed = P.new_nonce()
        hello = self._request(P.Hello(0, 0), session=proposed)
        if hello is None:
            raise ConnectionError(f"no ACK to HELLO from {self.host}:{self.port} after 5 tries of "
                                  f"{self.ack_timeout} s (embedded side down, or a different lab key?)")
        msg = P.ArmCommand(0, 0, u_min=self.u_min, u_max=self.u_max, p_mean=self.p_mean,
                           watchdog_ms=int(round(self.watchdog * 1000)), device_nonce=hello.nonce)
        ack = self._request(msg, session=proposed)
        if ack is None:
            raise ConnectionError(f"no ACK to ARM from {self.host}:{self.port} after 5 tries of {self.ack_timeout} s")
        if ack.result != P.ErrorCode.OK:
            name = P.ErrorCode(ack.result).name if ack.result in P.ErrorCode._value2member_map_ else str(ack.result)
            raise RuntimeError(f"embedded side refused ARM: {name} (code {ack.result})")
        self._session = proposed
        self._cmd_sent, self._first_cmd_ns = {}, None
        self._ever_armed = True
        self._stop_acked = False
        self._unacked_warned = False
        self._u_last = 0.0
        # arm() reflects reality: wait until the stream of this session shows the embedded side armed
        deadline = time.monotonic_ns() + int(max(0.2, 5 * self.ack_timeout) * 1e9)
        while time.monotonic_ns() < deadline:
            m = self._meas
            if m is not None and m.session == proposed and m.state == P.State.ARMED:
                return
            self._poll(0.005)
        m = self._meas
        seen = "no measurement of the new session" if m is None or m.session != proposed else \
            f"its stream shows state {m.state}"
        raise ConnectionError(f"embedded side ACKed ARM but {seen} within {max(0.2, 5 * self.ack_timeout)} s")

    def disarm(self) -> None:
        """End the open trial (complete), send DISARM (u = 0, ends the session); :meth:`arm` is needed again."""
        self._check_open()
        if self._trial:
            self._finish_trial(False, None)
        self._armed = False
        self._request(P.DisarmCommand(0, 0))

    def safe_stop(self, reason: P.StopReason | str = P.StopReason.USER, detail: str = "safe_stop() called") -> SafeStop:
        """Stop the plant now (SAFE_STOP or VENT), end the trial as interrupted, disarm.

        ``reason`` is a :class:`~anodec.rig.protocol.StopReason` or its name (``"NONFINITE"``),
        so callers outside the rig layer (:func:`anodec.run_trial`) need not import it.

        Returns
        -------
        SafeStop
            The stop (not raised; ``acknowledged`` says whether the embedded side confirmed it).
        """
        self._check_open()
        if isinstance(reason, str):
            try:
                reason = P.StopReason[reason]
            except KeyError:
                raise ValueError(f"unknown stop reason {reason!r}; expected one of {[r.name for r in P.StopReason]}") from None
        return self._stop(reason, detail)

    def end_trial(self) -> Path | None:
        """Mark the running trial complete and save it; returns its recording path (or None)."""
        return self._finish_trial(False, None) if self._trial else None

    def query_status(self, timeout: float = 0.2) -> P.Status | None:
        """Ask the embedded side for its :class:`~anodec.rig.protocol.Status` (None on timeout)."""
        self._check_open()
        self.last_status = None
        self._send(P.StatusRequest(0, 0))
        deadline = time.monotonic_ns() + int(timeout * 1e9)
        while self.last_status is None and time.monotonic_ns() < deadline:
            self._poll(max(0.0, (deadline - time.monotonic_ns()) / 1e9))
        return self.last_status

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("UdpRig is closed")

    def _require_armed(self, what: str) -> None:
        self._check_open()
        if not self._armed:
            why = f" (last safe stop: {self.last_stop})" if self.last_stop is not None else ""
            raise RigNotArmed(f"UdpRig.{what}() before arm(){why}; call rig.arm() once the rig is safe to move")

    # -- checks -------------------------------------------------------------------------------------
    def _echo_age(self, m: P.Measurement, now: int) -> float | None:
        """Upper bound (s) on the age of ``m``: it was made after the command it echoes was sent."""
        if m.session != self._session or self._first_cmd_ns is None:
            return None
        sent = self._cmd_sent.get(m.cmd_seq)
        if sent is None:  # no command of this session echoed yet (or older than the log): the first one bounds it
            sent = self._first_cmd_ns
        return (now - sent) / 1e9

    def _check_sample(self, now: int, in_trial: bool) -> P.Measurement:
        m = self._meas
        age = (now - self._meas_rx_ns) / 1e9
        if m is None or age > self.stale_timeout or m.session != self._session:
            raise self._stop(P.StopReason.STALE, f"no new measurement for {age * 1e3:.1f} ms "
                                                 f"(stale_timeout={self.stale_timeout * 1e3:.1f} ms)"
                                                 + ("" if m is None or m.session == self._session else
                                                    "; the newest one is not of this session"))
        if m.session == self._session:
            if m.status & P.StatusFlag.SENSOR_FAULT or m.state == P.State.FAULT:
                raise self._stop(P.StopReason.SENSOR_FAULT, f"embedded side reports a fault (status 0x{m.status:04X}, "
                                                            f"error {m.error})")
            if m.state != P.State.ARMED:
                why = "its command watchdog tripped" if m.status & P.StatusFlag.WATCHDOG else "it is not armed"
                raise self._stop(P.StopReason.WATCHDOG if m.status & P.StatusFlag.WATCHDOG else P.StopReason.REMOTE,
                                 f"embedded side in state {P.State(m.state).name if m.state in P.State._value2member_map_ else m.state}: {why}")
        if not math.isfinite(m.phi):
            raise self._stop(P.StopReason.NONFINITE, f"measured angle phi={m.phi!r}; expected a finite number")
        lo, hi = self.angle_limits
        if not lo <= m.phi <= hi:
            raise self._stop(P.StopReason.ANGLE_LIMIT, f"measured angle phi={m.phi:.4f} rad outside "
                                                       f"angle_limits=[{lo}, {hi}] rad")
        max_echo = self.max_echo_age
        echo = self._echo_age(m, now) if max_echo is not None else None
        if echo is not None and max_echo is not None and echo > max_echo:
            raise self._stop(P.StopReason.LATENCY, f"the newest measurement echoes a command sent {echo * 1e3:.1f} ms "
                                                   f"ago (max_echo_age={max_echo * 1e3:.1f} ms): the stream "
                                                   "is delayed")
        if in_trial and self.frozen_timeout is not None:
            frozen = (now - max(self._phi_changed_ns, self._t0)) / 1e9
            if frozen > self.frozen_timeout:
                raise self._stop(P.StopReason.FROZEN, f"angle unchanged (phi={m.phi!r}) for {frozen:.3f} s "
                                                      f"(frozen_timeout={self.frozen_timeout} s)")
        return m

    def _command(self, u: float) -> P.Command:
        if self.command_mode == "pressures":
            msg = P.Command(0, 0, mode=P.CommandMode.PRESSURES, u=u, p_d1=self.p_mean + u / 2, p_d2=self.p_mean - u / 2)
        else:
            msg = P.Command(0, 0, mode=P.CommandMode.DIFFERENCE, u=u)
        self.counters["commands"] += 1
        sent = self._send(msg)
        self._cmd_sent[sent.seq] = sent.t_ns
        if self._first_cmd_ns is None:
            self._first_cmd_ns = sent.t_ns
        if len(self._cmd_sent) > 512:
            self._cmd_sent.pop(next(iter(self._cmd_sent)))
        return sent

    @contextlib.contextmanager
    def _safety_ladder(self, what: str, *, only_if_armed: bool = False) -> Iterator[None]:
        """What ``reset()`` / ``step()`` (``what``) do when they end by an exception; it always propagates.

        A :class:`SafeStop` (or its :class:`StopNotAcknowledged`, where warnings are errors) has stopped the plant
        already. Ctrl-C or SIGTERM stops it (KEYBOARD_INTERRUPT); any other exception stops it (EXCEPTION), in
        ``reset()`` only while still armed (``only_if_armed``: not again after a stop that failed half way).
        """
        try:
            yield
        except (SafeStop, StopNotAcknowledged):
            raise
        except KeyboardInterrupt as exc:
            self._stop(P.StopReason.KEYBOARD_INTERRUPT, f"{_interrupt_name(exc)} during {what}()", extra_frames=2)
            raise
        except BaseException as exc:
            if self._armed or not only_if_armed:
                self._stop(P.StopReason.EXCEPTION, f"exception during {what}(): {exc!r}", extra_frames=2)
            raise

    # -- Rig protocol --------------------------------------------------------------------------------
    def reset(self) -> float:
        """Drive the arm to saturation (``saturation_u`` for ``saturation_time`` s); return phi_0.

        Ends the previous trial (complete), re-arms the embedded side (idempotent;
        it may have latched u = 0 by its watchdog while the host was idle), holds
        the saturation command on the 100 Hz grid, then starts a new trial at
        ``t_0`` = the last saturation deadline.

        Returns
        -------
        float
            The first angle phi_0 (rad).

        Raises
        ------
        RigNotArmed
            Before :meth:`arm`.
        SafeStop
            On a stale, non-finite or out-of-range measurement during saturation.
        """
        self._require_armed("reset")
        with self._safety_ladder("reset", only_if_armed=True):
            if self._trial:
                self._finish_trial(False, None)
            self._arm_remote()
            if self.recorder is not None:  # open the files now, not inside the first period
                self.recorder.begin({**self._config_meta(), "started_unix": time.time()})
            n = int(round(self.saturation_time / self.dt))
            start = time.monotonic_ns()
            deadline = start
            self._poll(0.0)
            for j in range(1, n + 1):
                self._command(self.saturation_u)
                deadline = start + j * self.period_ns
                now = wait_until(deadline, self._poll, self.spin_ns)
                if j * self.period_ns > self.stale_timeout * 1e9:  # allow the first fresh sample to arrive
                    self._check_sample(now, in_trial=False)
            if n == 0:
                deadline = time.monotonic_ns()
                self._poll(0.0)
            self._u_last = self.saturation_u if n else self._u_last
            self._t0 = deadline
            now = time.monotonic_ns()
            m = self._check_sample(now, in_trial=False)
            self._begin_trial()
            self._take_sample(m, now, deadline)
            return float(m.phi)

    def step(self, u: float) -> float:
        """Send ``u`` for ``[t_k, t_{k+1})``, wait for the deadline ``t_0 + (k+1) dt``, return phi_{k+1}.

        Parameters
        ----------
        u : float
            Difference pressure (bar); clipped to ``[u_min, u_max]`` and, if
            ``rate_limit`` is set, to ``u_prev +- rate_limit * dt``.

        Returns
        -------
        float
            The newest measured angle at the deadline (rad).

        Raises
        ------
        RigNotArmed
            Before :meth:`arm` / :meth:`reset`, or after a safe stop.
        SafeStop
            On a non-finite ``u``, a stale / non-finite / out-of-range / frozen
            measurement, too many missed deadlines, or the embedded side leaving
            ARMED (watchdog, fault); the plant is stopped first.
        """
        self._require_armed("step")
        if not self._trial:
            raise RigNotArmed("UdpRig.step() before reset(); every trial starts with reset()")
        with self._safety_ladder("step"):
            k = self._k
            try:
                u_req = float(u)
            except (TypeError, ValueError):
                u_req = math.nan
            if not math.isfinite(u_req):
                self._flush_pending(0.0, True, -1)
                raise self._stop(P.StopReason.NONFINITE, f"command u={u!r} at sample {k}; expected a finite number (bar)")
            u_cmd = min(max(u_req, self.u_min), self.u_max)
            if self.rate_limit is not None:
                du = self.rate_limit * self.dt
                u_cmd = min(max(u_cmd, self._u_last - du), self._u_last + du)
            sent = self._command(u_cmd)
            self._u_last = u_cmd
            self._flush_pending(u_cmd, u_cmd != u_req, sent.seq)
            deadline = self._t0 + (k + 1) * self.period_ns
            now = wait_until(deadline, self._poll, self.spin_ns)
            self._k = k + 1
            self._take_sample(self._meas, now, deadline)  # recorded even if it fails the checks below  # pyright: ignore[reportArgumentType]
            if now - deadline > self.miss_tolerance * 1e9:
                self._missed += 1
                if self._missed > self.max_missed_deadlines:
                    raise self._stop(P.StopReason.DEADLINES,
                                     f"{self._missed} missed deadlines in this trial (max_missed_deadlines="
                                     f"{self.max_missed_deadlines}, miss_tolerance={self.miss_tolerance * 1e3:.1f} ms); "
                                     f"last one {(now - deadline) / 1e6:.1f} ms late at sample {k + 1}")
            m = self._check_sample(now, in_trial=True)
            return float(m.phi)

    # -- trial bookkeeping -----------------------------------------------------------------------------
    def _config_meta(self) -> dict:
        m = self._meas
        return {
            "kind": "trial", "source": "rig", "setup": self.setup, "seed": None, "param_hash": None,
            "sample_rate_hz": 1.0 / self.dt,
            "phi_margin": max(0.1, self.phi_min - self.angle_limits[0], self.angle_limits[1] - self.phi_max),
            "simulated": bool(m is not None and m.status & P.StatusFlag.SIMULATED),
            "driver": "anodec.rig.udp.UdpRig", "host": self.host, "port": self.port, "dt": self.dt,
            "u_min": self.u_min, "u_max": self.u_max, "phi_min": self.phi_min, "phi_max": self.phi_max,
            "stale_timeout": self.stale_timeout, "max_missed_deadlines": self.max_missed_deadlines,
            "miss_tolerance": self.miss_tolerance, "rate_limit": self.rate_limit,
            "angle_limits": list(self.angle_limits), "frozen_timeout": self.frozen_timeout,
            "saturation_time": self.saturation_time, "saturation_u": self.saturation_u,
            "stop_action": self.stop_action, "command_mode": self.command_mode, "p_mean": self.p_mean,
            "watchdog": self.watchdog, "max_echo_age": self.max_echo_age, "protocol_version": P.VERSION,
            "authenticated": self._key != P.INSECURE_KEY, **self.meta,
        }

    def _begin_trial(self) -> None:
        self._trial, self._k, self._missed = True, 0, 0
        self._t_hist, self._d_hist = [], []
        self._pending = None
        self._counters_at_start = dict(self.counters)
        self._seq0_meas = self._meas.seq if self._meas is not None else 0
        self._seq0_cmd = (self._seq + 1) & 0xFFFFFFFF

    def _take_sample(self, m: P.Measurement, now: int, deadline: int) -> None:
        self._t_hist.append(now)
        self._d_hist.append(deadline)
        lag = (self._seq - m.cmd_seq) & 0xFFFFFFFF
        echo = self._echo_age(m, now)
        self.last_sample = self._pending = dict(t=self._k * self.dt, k=self._k, echo_age=-1.0 if echo is None else echo,
                             phi=float(m.phi), t_host=(now - self._t0) / 1e9,
                             overrun=max(0, now - deadline) / 1e9, meas_age=(now - self._meas_rx_ns) / 1e9,
                             p1=float(m.p1), p2=float(m.p2), status=int(m.status), state=int(m.state),
                             meas_seq=(m.seq - self._seq0_meas) & 0xFFFFFFFF,
                             echo_lag=lag - (1 << 32) if lag >= 1 << 31 else lag)

    def _flush_pending(self, u: float, limited: bool, cmd_seq: int) -> None:
        row, self._pending = self._pending, None
        if row is not None and self.recorder is not None:
            row.update(u=u, limited=int(bool(limited)),
                       cmd_seq=-1 if cmd_seq < 0 else (cmd_seq - self._seq0_cmd) & 0xFFFFFFFF)
            self.recorder.append(row)

    def trial_stats(self) -> JitterStats:
        """Timing of the current (or last) trial: period error, overrun, missed deadlines."""
        return jitter_stats(self._t_hist, self._d_hist, self.dt, self.miss_tolerance)

    def _finish_trial(self, interrupted: bool, reason: str | None) -> Path | None:
        self._trial = False
        self._flush_pending(0.0 if interrupted else self._u_last, False, -1)
        stats = self.trial_stats()
        self.last_trial_stats = stats
        if self.recorder is None:
            return None
        start = getattr(self, "_counters_at_start", {})
        meta = {"n_samples": len(self._t_hist), "jitter": stats.as_dict(),
                "counters": {k: v - start.get(k, 0) for k, v in self.counters.items()}}
        return self.recorder.finish(interrupted=interrupted, reason=reason, meta=meta)


def query_status(host: str, port: int, timeout: float = 0.5, *, key: bytes | str | None = None,
                 key_file: str | os.PathLike | None = None, insecure: bool = False) -> P.Status | None:
    """Ask an embedded side (or emulator) for its status without subscribing to its stream.

    Parameters
    ----------
    host, port : str, int
        Its address.
    timeout : float
        Seconds to wait for the reply.
    key, key_file, insecure
        The lab key, as for :class:`UdpRig`.

    Returns
    -------
    Status or None
        None if no valid STATUS arrived in time.
    """
    key = P.load_key(key, key_file, host=host, insecure=insecure)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout)
        s.connect((host, int(port)))
        s.send(P.encode(P.StatusRequest(1, time.monotonic_ns()), key))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                s.settimeout(max(1e-3, deadline - time.monotonic()))
                msg = P.decode(s.recv(P.MAX_DATAGRAM), key)
            except (TimeoutError, ConnectionRefusedError):
                return None
            except P.ProtocolError:
                continue
            if isinstance(msg, P.Status):
                return msg
    return None

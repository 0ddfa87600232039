"""Emulator of the embedded side: a plant behind the wire protocol, in real time.

Run it in its own process::

    python -m anodec.rig.emulator --port 9870 --setup 1 --key-file lab.key   # digital twin
    python -m anodec.rig.emulator --port 0 --plant toy --loss 5 --insecure    # toy plant, 5 % loss, no key

Like the embedded side it authenticates every datagram with the lab key
(``--key-file``, ``$ANODEC_RIG_KEY_FILE`` or ``$ANODEC_RIG_KEY``; ``--insecure`` runs
without one on a loopback address only) and implements the sessions, the
armed-host lock and the ARM bounds of ``docs/protocol.md``. ``Emulator(...)`` needs an explicit
``key`` (or ``insecure=True`` on a loopback socket); weak keys are refused.

Timing model
------------
Like the real embedded computer, the emulator runs the plant **on its own
clock at 100 Hz** (absolute deadlines ``t0 + k*dt``), independent of the host:
at each tick it applies the latest accepted command (zero-order hold over the
tick), advances the plant by one period and streams one ``MEASUREMENT`` to the
host. The host is the source address of the latest datagram that was authenticated
*fresh*: a HEARTBEAT or a new session's ARM carrying a challenge this process issued
in its ACK to that address's HELLO (single use, :data:`CHALLENGE_TTL` s), or an ARM /
COMMAND of the current session with a newer seq (while a session holds the arm ARMED,
only that session's address). A replayed HELLO or HEARTBEAT, also one recorded before a
restart, changes nothing. ``STATUS_REQUEST`` only gets a reply, so a monitor can query
without stealing the stream. Before the first such datagram nothing is streamed.

ERROR replies are rate-limited (a token bucket, :data:`ERROR_BURST` at once,
:data:`ERROR_RATE` per second), and a datagram that fails validation is answered only
when it comes from the current host's address: a spoofed source gets nothing back.

While DISARMED, SAFE_STOP, VENTED or FAULT the plant keeps running with u = 0
(vent is emulated as u = 0, since the plant model exposes only u). While ARMED,
no COMMAND for ``watchdog_ms`` (from ARM) latches SAFE_STOP with the
WATCHDOG flag.

Fault injection
---------------
``--loss`` (percent of outgoing MEASUREMENT datagrams dropped; ACK and STATUS
replies are not dropped, so arming stays deterministic in tests),
``--duplicate``, ``--reorder`` (percent of outgoing datagrams),
``--delay`` and ``--jitter`` (ms, added to every outgoing datagram; jitter is
uniform in ``[0, jitter]``), ``--freeze-after S`` (angle value frozen from S s
after the first ARM, datagrams keep coming with new seq), ``--stale-after S``
(from S s after the first ARM the same measurement datagram, same seq, is
resent: a hung loop behind a live network stack), ``--nan-after S`` (angle
NaN), ``--garbage`` (percent of ticks that also send a malformed datagram:
random bytes, a flipped CRC bit, a wrong version or a truncated message),
``--die-after S`` (process exits with status 3 S s after the first ARM,
sending nothing more).

Every received message and state change can be logged as JSON lines
(``--log PATH``); on SIGTERM / SIGINT the emulator stops (exit status 143 / 130), and it always exits
by itself after ``--max-runtime`` s or ``--idle-exit`` s without any datagram.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import random
import select
import signal
import socket
import sys
import time
from typing import Sequence

import numpy as np

from . import protocol as P

__all__ = ["ToyPlant", "Emulator", "make_plant", "main", "CHALLENGE_TTL", "MAX_CHALLENGES", "ERROR_RATE",
           "ERROR_BURST"]

CHALLENGE_TTL = 5.0
"""Seconds a challenge (the nonce of an ACK to HELLO) stays usable; it is spent by its first use."""
MAX_CHALLENGES = 16
"""Pending challenges kept at most (the oldest is dropped first)."""
ERROR_RATE = 20.0
"""ERROR replies per second (token bucket refill)."""
ERROR_BURST = 20
"""ERROR replies at once (token bucket size)."""


class ToyPlant:
    """Small first-order plant with dead time and a quantised, noisy sensor (a :class:`~anodec.rig.Rig`).

    ``tau dphi/dt = K u - phi + g`` with K = 0.16 rad/bar (phi(6 bar) = 0.96 rad),
    tau = 0.15 s, 10 ms input delay, end stops at +-1 rad, sensor noise 0.05 deg
    and 12-bit quantisation. Setup 2 adds a constant offset g = -0.1 rad (load).

    Parameters
    ----------
    setup : {1, 2}
        Plant variant.
    seed : int
        Sensor noise seed.
    """

    dt = 0.01
    u_min = -6.0
    u_max = 6.0
    phi_min = -1.0
    phi_max = 1.0

    def __init__(self, setup: int = 1, seed: int = 0) -> None:
        if setup not in (1, 2):
            raise ValueError(f"setup must be 1 or 2, got {setup!r}")
        self.setup = setup
        self.gain, self.tau, self.offset = 0.16, 0.15, (0.0 if setup == 1 else -0.1)
        self._rng = np.random.default_rng(seed)
        self._a = math.exp(-self.dt / self.tau)
        self._quant = 2 * math.pi / 4096
        self.last_pressures = (3.0, 3.0)
        self._phi = 0.0
        self._u_prev = 0.0

    def _measure(self) -> float:
        y = self._phi + math.radians(0.05) * float(self._rng.standard_normal())
        return round(y / self._quant) * self._quant

    def reset(self, precondition: bool = False) -> float:
        """Start at rest at phi = 0 (``precondition=True``: hold u_max for 3 s first)."""
        self._phi, self._u_prev = 0.0, 0.0
        if precondition:
            for _ in range(300):
                self.step(self.u_max)
        return self._measure()

    def step(self, u: float) -> float:
        """Apply ``u`` (clipped) for one period; return the measured angle (a non-finite ``u`` is a ValueError)."""
        u = float(u)
        if not math.isfinite(u):
            raise ValueError(f"ToyPlant.step(u): u={u!r} is not finite (NaN or inf); expected a finite command (bar)")
        u = min(max(u, self.u_min), self.u_max)
        target = self.gain * self._u_prev + self.offset
        self._u_prev = u  # one-period (10 ms) dead time
        self._phi = min(max(target + (self._phi - target) * self._a, -1.0), 1.0)
        self.last_pressures = (3.0 + 0.5 * u, 3.0 - 0.5 * u)
        return self._measure()


def make_plant(kind: str, setup: int, seed: int):
    """Build the emulated plant.

    Parameters
    ----------
    kind : {"twin", "toy"}
        ``twin``: :class:`anodec.plants.PneumaticArmTwin`; ``toy``: :class:`ToyPlant`.
    setup : {1, 2}
    seed : int

    Returns
    -------
    Rig
        Reset to rest (no preconditioning: the host does that through the protocol).
    """
    if kind == "twin":
        from ..plants.twin import PneumaticArmTwin

        plant = PneumaticArmTwin(setup=setup, seed=seed)
    elif kind == "toy":
        plant = ToyPlant(setup=setup, seed=seed)
    else:
        raise ValueError(f"plant must be 'twin' or 'toy', got {kind!r}")
    plant.reset(precondition=False)
    plant.step(0.0)  # warm up (numba loads its compiled loop on the first call) before serving
    plant.reset(precondition=False)
    return plant


class Emulator:
    """The embedded side: state machine, watchdog, 100 Hz plant loop, fault injection.

    Parameters
    ----------
    sock : socket.socket
        Bound UDP socket.
    plant : Rig
        Plant stepped once per tick.
    rate : float
        Tick rate in Hz (100).
    loss, duplicate, reorder : float
        Percent of outgoing measurements dropped; of outgoing datagrams sent twice, held
        back behind the next one.
    garbage : float
        Percent of ticks that also send one malformed datagram.
    delay, jitter : float
        Seconds added to every outgoing datagram (jitter uniform in ``[0, jitter]``).
    freeze_after, stale_after, nan_after, die_after : float or None
        Faults, in seconds after the first ARM (see the module docstring).
    log : file or None
        JSON-lines event log.
    seed : int
        Seed of the fault-injection random stream.
    key : bytes
        The lab key (required unless ``insecure``); weak keys are refused
        (:func:`~anodec.rig.protocol.check_key`).
    insecure : bool
        Use the public :data:`~anodec.rig.protocol.INSECURE_KEY` (no ``key``); only on a
        socket bound to a loopback address, as is the insecure key given as ``key``.
    hardware_u : (float, float), optional
        Physical limits of u (default the plant's ``u_min, u_max``).

    Raises
    ------
    RigKeyError
        No key, a weak one, or the insecure key on a socket not bound to loopback.
    """

    def __init__(self, sock: socket.socket, plant, *, rate: float = 100.0, loss: float = 0.0,
                 duplicate: float = 0.0, reorder: float = 0.0, delay: float = 0.0, jitter: float = 0.0,
                 freeze_after: float | None = None, stale_after: float | None = None,
                 nan_after: float | None = None, die_after: float | None = None, garbage: float = 0.0,
                 log=None, seed: int = 0, key: bytes | None = None, insecure: bool = False,
                 hardware_u: tuple[float, float] | None = None) -> None:
        self.sock, self.plant = sock, plant
        bound = str(sock.getsockname()[0])
        if key is None:
            if not insecure:
                raise P.RigKeyError("Emulator: no key; give key= (the lab key, e.g. protocol.load_key(...)) or, "
                                    "on a loopback socket only, insecure=True")
            key = P.INSECURE_KEY
        self.key = P.check_key(key, "Emulator key", bound)
        self.hardware_u = (float(plant.u_min), float(plant.u_max)) if hardware_u is None else hardware_u
        # challenges issued in ACKs to HELLO, by (session proposed, address): (nonce, issued at ns); single use
        self.challenges: dict[tuple[int, tuple], tuple[int, int]] = {}
        self._error_tokens, self._error_refill_ns = float(ERROR_BURST), time.monotonic_ns()
        self.session = 0  # session nonce of the current (or last) session; 0 before the first ARM
        self.session_host: tuple | None = None
        self.session_device_nonce = 0
        self.session_rx_seq = 0
        self.period_ns = int(round(1e9 / rate))
        self.loss, self.duplicate, self.reorder = loss / 100, duplicate / 100, reorder / 100
        self.delay_ns, self.jitter_ns = int(delay * 1e9), int(jitter * 1e9)
        self.freeze_after, self.stale_after, self.nan_after, self.die_after = freeze_after, stale_after, nan_after, die_after
        self.garbage = garbage / 100
        self.log = log
        self.rng = random.Random(seed)
        self.seq = 0
        self.host: tuple | None = None
        self.state = P.State.DISARMED
        self.flags = P.StatusFlag.SIMULATED
        self.error = P.ErrorCode.OK
        self.stop_reason = P.StopReason.USER
        self.u_min, self.u_max, self.p_mean, self.watchdog_ns = -6.0, 6.0, 3.0, 100_000_000
        self.u_cmd = 0.0
        self.last_cmd_seq = 0
        self.last_cmd_ns = 0
        self.first_arm_ns: int | None = None
        self.counters = dict(rx_total=0, rx_bad=0, commands=0, safe_stops=0, vents=0, errors_sent=0,
                             errors_suppressed=0)
        self.queue: list = []
        self._held: bytes | None = None
        self._qn = 0
        self.phi = float("nan")
        self._frozen_phi: float | None = None
        self._stale_dgram: bytes | None = None
        self.running = True

    # -- helpers ---------------------------------------------------------------
    def _log(self, event: str, **kw) -> None:
        if self.log is not None:
            kw.update(event=event, t_ns=time.monotonic_ns())
            self.log.write(json.dumps(kw, default=int) + "\n")
            self.log.flush()

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return self.seq

    def _send(self, msg: P.Message, addr: tuple | None = None, *, faults: bool = True) -> None:
        addr = addr or self.host
        if addr is None:
            return
        self._enqueue(P.encode(msg, self.key), addr, faults)

    def _enqueue(self, data: bytes, addr: tuple, faults: bool = True, loss: bool = False) -> None:
        now = time.monotonic_ns()
        if faults and loss and self.loss and self.rng.random() < self.loss:
            return
        copies = 2 if faults and self.duplicate and self.rng.random() < self.duplicate else 1
        if faults and self.reorder and self._held is None and self.rng.random() < self.reorder:
            self._held = (data, addr)  # pyright: ignore[reportAttributeAccessIssue]
            return
        t = now
        for _ in range(copies):
            t = now + (self.delay_ns + (self.rng.randrange(self.jitter_ns + 1) if self.jitter_ns else 0) if faults else 0)
            self._qn += 1
            heapq.heappush(self.queue, (t, self._qn, data, addr))
        if self._held is not None and faults:  # the held-back datagram goes out just after this one
            held, self._held = self._held, None
            self._qn += 1
            heapq.heappush(self.queue, (t + 1, self._qn, held[0], held[1]))

    def _flush(self) -> None:
        now = time.monotonic_ns()
        while self.queue and self.queue[0][0] <= now:
            _, _, data, addr = heapq.heappop(self.queue)
            try:
                self.sock.sendto(data, addr)
            except OSError:
                pass

    def _since_arm(self, now: int) -> float:
        return -1.0 if self.first_arm_ns is None else (now - self.first_arm_ns) / 1e9

    def _stop(self, state: P.State, reason: int, flag: P.StatusFlag = P.StatusFlag.NONE) -> None:
        if state == P.State.VENTED:
            self.counters["vents"] += 1
            self.flags = (self.flags & ~P.StatusFlag.ARMED) | P.StatusFlag.VENTED | flag
        else:
            self.counters["safe_stops"] += 1
            self.flags = (self.flags & ~P.StatusFlag.ARMED) | P.StatusFlag.SAFE_STOPPED | flag
        self.state, self.stop_reason, self.u_cmd = state, reason, 0.0
        self._log("stop", state=state.name, reason=P.StopReason(reason).name if reason in P.StopReason._value2member_map_ else reason)

    # -- receive -----------------------------------------------------------------
    def _locked_by_other(self, addr: tuple, session: int) -> bool:
        """Armed for a session that this datagram is not part of."""
        return self.state == P.State.ARMED and not (session == self.session and addr == self.session_host)

    def _outsider_code(self, session: int) -> P.ErrorCode:
        """NOT_HOST for the session's nonce from another address, BAD_SESSION for any other session."""
        return P.ErrorCode.NOT_HOST if self.session and session == self.session else P.ErrorCode.BAD_SESSION

    def _reject(self, code: P.ErrorCode, msg: P.Message, addr: tuple, detail: str) -> None:
        self.counters["rx_bad"] += 1
        self.counters["rejected"] = self.counters.get("rejected", 0) + 1
        self.error = code
        self._log("rejected", code=code.name, type=msg.TYPE.name, seq=msg.seq, session=msg.session, detail=detail,
                  addr=list(addr))
        self._send_error(code, addr, msg.session, msg.TYPE, msg.seq)

    def _send_error(self, code: P.ErrorCode, addr: tuple, session: int = 0, offending_type: int = 0,
                    offending_seq: int = 0) -> None:
        """An ERROR to ``addr``, if the token bucket allows (at most ERROR_BURST at once, ERROR_RATE per s)."""
        now = time.monotonic_ns()
        self._error_tokens = min(float(ERROR_BURST), self._error_tokens + (now - self._error_refill_ns) * ERROR_RATE / 1e9)
        self._error_refill_ns = now
        if self._error_tokens < 1.0:
            self.counters["errors_suppressed"] += 1
            return
        self._error_tokens -= 1.0
        self.counters["errors_sent"] += 1
        self._send(P.ErrorReport(self._next_seq(), now, session, code=code, offending_type=offending_type,
                                 offending_seq=offending_seq), addr)

    def _challenge(self, session: int, addr: tuple, now: int) -> int:
        """The challenge for a HELLO proposing ``session`` from ``addr`` (the same one while it is pending)."""
        for k in [k for k, (_, t) in self.challenges.items() if now - t > CHALLENGE_TTL * 1e9]:
            del self.challenges[k]
        pending = self.challenges.get((session, addr))
        if pending is not None:
            return pending[0]
        while len(self.challenges) >= MAX_CHALLENGES:
            del self.challenges[next(iter(self.challenges))]
        nonce = P.new_nonce()
        self.challenges[(session, addr)] = (nonce, now)
        return nonce

    def _spend(self, session: int, addr: tuple, nonce: int, now: int) -> bool:
        """Whether ``nonce`` is the pending, unexpired challenge of (``session``, ``addr``); spends it if so."""
        pending = self.challenges.get((session, addr))
        if session == 0 or pending is None or pending[0] != nonce or now - pending[1] > CHALLENGE_TTL * 1e9:
            return False
        del self.challenges[(session, addr)]
        return True

    def handle(self, data: bytes, addr: tuple) -> None:
        """Process one received datagram."""
        self.counters["rx_total"] += 1
        try:
            msg = P.decode(data, self.key)
        except P.ProtocolError as exc:
            self.counters["rx_bad"] += 1
            self.error = exc.code
            known = addr == self.host or addr == self.session_host
            self._log("bad", code=exc.code.name, detail=str(exc), answered=known)
            if known:  # never answer an unauthenticated datagram from an address that is not the host's
                self._send_error(exc.code, addr, offending_type=data[5] if len(data) > 5 else 0)
            return
        now = time.monotonic_ns()
        if isinstance(msg, P.StatusRequest):
            self._send(self._status(msg.session), addr, faults=False)
            return
        if isinstance(msg, (P.Measurement, P.Ack, P.Status, P.ErrorReport)):  # a message only the embedded side sends
            self._reject(P.ErrorCode.UNKNOWN_TYPE, msg, addr, "message type only the embedded side sends")
            return
        in_session = self.session != 0 and msg.session == self.session and addr == self.session_host
        if in_session:  # strictly increasing seq within a session: replays and reordered datagrams are dropped
            if not P.seq_newer(msg.seq, self.session_rx_seq):
                self._reject(P.ErrorCode.REPLAY, msg, addr, f"seq {msg.seq} not newer than {self.session_rx_seq}")
                return
            self.session_rx_seq = msg.seq
        if isinstance(msg, P.Hello):  # a fresh challenge for this (session, address); changes nothing else
            self._log("hello", seq=msg.seq, session=msg.session, addr=list(addr))
            if msg.session == 0:
                self._reject(P.ErrorCode.BAD_SESSION, msg, addr, "HELLO must propose a nonzero session")
                return
            self._send(P.Ack(self._next_seq(), now, msg.session, acked_type=msg.TYPE, result=P.ErrorCode.OK,
                             acked_seq=msg.seq, nonce=self._challenge(msg.session, addr, now)), addr, faults=False)
            return
        if isinstance(msg, P.Heartbeat):  # subscribes only with a fresh challenge (or in session): replays are inert
            if not (in_session or self._spend(msg.session, addr, msg.challenge, now)):
                self._reject(P.ErrorCode.BAD_SESSION, msg, addr, "HEARTBEAT without a pending challenge of this "
                                                                 "address (replayed or stale)")
                return
            if not self._locked_by_other(addr, msg.session):
                self.host = addr
                self._log("subscribe", session=msg.session, addr=list(addr))
            return
        if isinstance(msg, P.Command):
            self.counters["commands"] += 1
            self._log("command", seq=msg.seq, mode=msg.mode, u=msg.u, p_d1=msg.p_d1, p_d2=msg.p_d2,
                      session=msg.session)
            if not in_session:
                self._reject(self._outsider_code(msg.session), msg, addr, "COMMAND outside the armed session")
                return
            self.host = addr
            if self.state != P.State.ARMED:
                self.error = P.ErrorCode.NOT_ARMED
                return
            if msg.mode == P.CommandMode.DIFFERENCE:
                u = msg.u
            elif msg.mode == P.CommandMode.PRESSURES:
                u = msg.p_d1 - msg.p_d2
            else:
                self.error = P.ErrorCode.BAD_MODE
                self._send_error(P.ErrorCode.BAD_MODE, addr, self.session, P.MsgType.COMMAND, msg.seq)
                return
            clipped = min(max(u, self.u_min), self.u_max)
            self.flags = (self.flags | P.StatusFlag.CLIPPED) if clipped != u else (self.flags & ~P.StatusFlag.CLIPPED)
            self.u_cmd, self.last_cmd_seq, self.last_cmd_ns = clipped, msg.seq, now
            return
        result = P.ErrorCode.OK
        if isinstance(msg, P.ArmCommand):
            self._log("arm", seq=msg.seq, u_min=msg.u_min, u_max=msg.u_max, p_mean=msg.p_mean,
                      watchdog_ms=msg.watchdog_ms, session=msg.session)
            refresh = in_session and msg.device_nonce == self.session_device_nonce
            pending = self.challenges.get((msg.session, addr))
            new = not refresh and msg.session != 0 and pending is not None and pending[0] == msg.device_nonce \
                and now - pending[1] <= CHALLENGE_TTL * 1e9
            why = P.check_arm_limits(msg.u_min, msg.u_max, msg.p_mean, msg.watchdog_ms, self.hardware_u)
            if not (new or refresh):
                result = P.ErrorCode.BAD_SESSION
                self._log("rejected", code="BAD_SESSION", type="ARM", seq=msg.seq, session=msg.session,
                          detail="device nonce is not a pending challenge of this address (replayed or stale ARM)",
                          addr=list(addr))
            elif self._locked_by_other(addr, msg.session) and not (new and addr == self.session_host):
                result = P.ErrorCode.NOT_HOST
                self._log("rejected", code="NOT_HOST", type="ARM", seq=msg.seq, session=msg.session,
                          detail="armed by another host", addr=list(addr))
            elif why is not None:
                result = P.ErrorCode.OUT_OF_RANGE
                self._log("rejected", code="OUT_OF_RANGE", type="ARM", seq=msg.seq, session=msg.session,
                          detail=why, addr=list(addr))
            elif self.flags & P.StatusFlag.SENSOR_FAULT:
                result = P.ErrorCode.SENSOR_FAULT
            else:
                if new:
                    self._spend(msg.session, addr, msg.device_nonce, now)
                    self.session, self.session_host = msg.session, addr
                    self.session_device_nonce, self.session_rx_seq = msg.device_nonce, msg.seq
                    self.last_cmd_seq = 0
                    self._log("session", session=msg.session, addr=list(addr))
                self.host = addr
                self.u_min, self.u_max, self.p_mean = msg.u_min, msg.u_max, msg.p_mean
                self.watchdog_ns = msg.watchdog_ms * 1_000_000
                self.state, self.u_cmd, self.last_cmd_ns = P.State.ARMED, 0.0, now
                self.flags = (self.flags | P.StatusFlag.ARMED) & ~(
                    P.StatusFlag.SAFE_STOPPED | P.StatusFlag.VENTED | P.StatusFlag.WATCHDOG | P.StatusFlag.CLIPPED)
                self.error = P.ErrorCode.OK
                if self.first_arm_ns is None:
                    self.first_arm_ns = now
        elif isinstance(msg, P.DisarmCommand):
            self._log("disarm", seq=msg.seq, session=msg.session)
            if not in_session:
                result = self._outsider_code(msg.session)
            else:
                self.state, self.u_cmd = P.State.DISARMED, 0.0
                self.flags &= ~P.StatusFlag.ARMED
        elif isinstance(msg, P.SafeStopCommand):  # an authenticated stop is obeyed from anyone (fail safe)
            self._log("safe_stop", seq=msg.seq, reason=msg.reason, session=msg.session, in_session=in_session)
            self._stop(P.State.SAFE_STOP, msg.reason)
        elif isinstance(msg, P.VentCommand):
            self._log("vent", seq=msg.seq, reason=msg.reason, session=msg.session, in_session=in_session)
            self._stop(P.State.VENTED, msg.reason)
        self._send(P.Ack(self._next_seq(), now, msg.session, acked_type=msg.TYPE, result=result, acked_seq=msg.seq),
                   addr)

    def _status(self, session: int = 0) -> P.Status:
        c = self.counters
        return P.Status(self._next_seq(), time.monotonic_ns(), session, state=self.state, last_error=self.error,
                        last_stop_reason=self.stop_reason, status=int(self.flags), rx_total=c["rx_total"],
                        rx_bad=c["rx_bad"], commands=c["commands"], safe_stops=c["safe_stops"], vents=c["vents"],
                        last_cmd_seq=self.last_cmd_seq, last_u=self.u_cmd)

    # -- tick ----------------------------------------------------------------------
    def tick(self, now: int) -> None:
        """Advance the plant by one period and stream a measurement."""
        since = self._since_arm(now)
        if self.die_after is not None and since >= self.die_after:
            self._log("die", after_s=since)
            self.running = False
            return
        if self.state == P.State.ARMED and now - self.last_cmd_ns > self.watchdog_ns:
            self._stop(P.State.SAFE_STOP, P.StopReason.WATCHDOG, P.StatusFlag.WATCHDOG)
        u = self.u_cmd if self.state == P.State.ARMED else 0.0
        phi = float(self.plant.step(u))
        p1, p2 = getattr(self.plant, "last_pressures", (self.p_mean + u / 2, self.p_mean - u / 2))
        if self.freeze_after is not None and since >= self.freeze_after:
            if self._frozen_phi is None:
                self._frozen_phi = phi
                self._log("freeze", phi=phi)
            phi = self._frozen_phi
        if self.nan_after is not None and since >= self.nan_after:
            phi = float("nan")
        self.phi = phi
        if self.host is None:
            return
        if self.stale_after is not None and since >= self.stale_after and self._stale_dgram is not None:
            self._enqueue(self._stale_dgram, self.host, loss=True)
            return
        msg = P.Measurement(self._next_seq(), now, self.session, phi=phi, p1=p1, p2=p2, status=int(self.flags), state=self.state,
                            error=self.error, cmd_seq=self.last_cmd_seq, u_applied=u)
        data = P.encode(msg, self.key)
        self._stale_dgram = data
        self._enqueue(data, self.host, loss=True)
        if self.garbage and self.rng.random() < self.garbage:
            kind = self.rng.randrange(4)
            if kind == 0:
                bad = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 80)))
            elif kind == 1:
                bad = data[:-1] + bytes([data[-1] ^ 0x01])
            elif kind == 2:
                bad = data[:4] + bytes([P.VERSION + 1]) + data[5:]
            else:
                bad = data[: self.rng.randrange(len(data))]
            self._enqueue(bad, self.host, faults=False)

    def serve(self, max_runtime: float, idle_exit: float) -> int:
        """Run until stopped, died, ``max_runtime`` s passed, or ``idle_exit`` s without a datagram.

        Returns
        -------
        int
            Exit status: 0 normally, 3 after ``--die-after``.
        """
        start = time.monotonic_ns()
        last_rx = start
        next_tick = start + self.period_ns
        while self.running:
            now = time.monotonic_ns()
            if now - start > max_runtime * 1e9 or now - last_rx > idle_exit * 1e9:
                self._log("exit", reason="max_runtime" if now - start > max_runtime * 1e9 else "idle")
                return 0
            wake = next_tick if not self.queue else min(next_tick, self.queue[0][0])
            timeout = max(0.0, (wake - now) / 1e9)
            readable, _, _ = select.select([self.sock], [], [], timeout)
            if readable:
                for _ in range(64):
                    try:
                        data, addr = self.sock.recvfrom(P.MAX_DATAGRAM)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # e.g. ICMP port unreachable reported on Linux
                        continue
                    last_rx = time.monotonic_ns()
                    self.handle(data, addr)
            now = time.monotonic_ns()
            if now >= next_tick:
                self.tick(now)
                next_tick += self.period_ns
                if now - next_tick > 10 * self.period_ns:  # fell far behind (suspended): resynchronise
                    next_tick = now + self.period_ns
            self._flush()
        return 3


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``python -m anodec.rig.emulator --help``)."""
    ap = argparse.ArgumentParser(prog="python -m anodec.rig.emulator", description=__doc__.split("\n\n")[0])  # pyright: ignore[reportOptionalMemberAccess]
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--port", type=int, required=True, help="UDP port to bind (0: any free port, printed)")
    ap.add_argument("--setup", type=int, default=1, choices=(1, 2))
    ap.add_argument("--plant", default="twin", choices=("twin", "toy"), help="plant model (default twin)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=100.0, help="plant and streaming rate in Hz (100)")
    ap.add_argument("--loss", type=float, default=0.0, help="percent of outgoing measurements dropped")
    ap.add_argument("--duplicate", type=float, default=0.0, help="percent of outgoing datagrams sent twice")
    ap.add_argument("--reorder", type=float, default=0.0, help="percent of outgoing datagrams held behind the next")
    ap.add_argument("--delay", type=float, default=0.0, help="ms added to every outgoing datagram")
    ap.add_argument("--jitter", type=float, default=0.0, help="extra ms, uniform in [0, jitter]")
    ap.add_argument("--freeze-after", type=float, default=None, help="s after first ARM: angle value frozen")
    ap.add_argument("--stale-after", type=float, default=None, help="s after first ARM: same datagram resent")
    ap.add_argument("--nan-after", type=float, default=None, help="s after first ARM: angle is NaN")
    ap.add_argument("--garbage", type=float, default=0.0, help="percent of ticks that also send a malformed datagram")
    ap.add_argument("--die-after", type=float, default=None, help="s after first ARM: exit (status 3)")
    ap.add_argument("--key-file", default=None,
                    help=f"lab key file (hex; default ${P.KEY_FILE_ENV}, else the hex in ${P.KEY_ENV})")
    ap.add_argument("--insecure", action="store_true",
                    help="run without a key (a public one): only allowed when --host is a loopback address")
    ap.add_argument("--log", default=None, help="JSON-lines event log path")
    ap.add_argument("--max-runtime", type=float, default=3600.0, help="exit after this many s (3600)")
    ap.add_argument("--idle-exit", type=float, default=600.0, help="exit after this many s without a datagram (600)")
    args = ap.parse_args(argv)
    for name in ("loss", "duplicate", "reorder", "garbage"):
        if not 0 <= getattr(args, name) <= 100:
            ap.error(f"--{name} must be a percentage in [0, 100], got {getattr(args, name)}")
    if args.delay < 0 or args.jitter < 0:
        ap.error("--delay and --jitter must be >= 0 ms")
    try:
        key = P.load_key(key_file=args.key_file, host=args.host, insecure=args.insecure)
    except P.RigKeyError as exc:
        ap.error(str(exc))
    plant = make_plant(args.plant, args.setup, args.seed)
    stop = {"flag": False}

    def _on_signal(signum, frame):  # noqa: ARG001
        stop["flag"] = True
        raise SystemExit(128 + signum)  # the shell's convention for "ended by signal N" (143 for SIGTERM)

    signal.signal(signal.SIGTERM, _on_signal)
    log = open(args.log, "a", encoding="utf-8") if args.log else None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((args.host, args.port))
        sock.setblocking(False)
        emu = Emulator(sock, plant, rate=args.rate, loss=args.loss, duplicate=args.duplicate, reorder=args.reorder,
                       delay=args.delay / 1000, jitter=args.jitter / 1000, freeze_after=args.freeze_after,
                       stale_after=args.stale_after, nan_after=args.nan_after, die_after=args.die_after,
                       garbage=args.garbage, log=log, seed=args.seed, key=key)
        print(f"READY port={sock.getsockname()[1]} plant={args.plant} setup={args.setup} "
              f"auth={'insecure' if key == P.INSECURE_KEY else 'key'}", flush=True)
        try:
            return emu.serve(args.max_runtime, args.idle_exit)
        except KeyboardInterrupt:
            return 128 + signal.SIGINT
    finally:
        sock.close()
        if log is not None:
            log.close()


if __name__ == "__main__":
    sys.exit(main())

"""Fault campaign: every emulator fault and every protocol attack against :class:`~anodec.rig.UdpRig`.

(About 1,100 lines, one job: the campaign. Each of its 34 scenarios is a short function with its fault, its
expectation and its check; the scenarios share the emulator, proxy and reporting helpers at the top.)

Run it with::

    python -m anodec.rig.campaign                # the full campaign, a Markdown table on stdout
    python -m anodec.rig.campaign --short        # a few scenarios (what the test runs)
    python -m anodec.rig.campaign --out docs/rig-faults.md

Each scenario starts the emulator (``python -m anodec.rig.emulator``, toy plant, loopback, a
fresh random lab key) in its own process, runs one closed-loop trial through ``UdpRig`` with a
PI controller and a recorder, injects its fault, and reports: the stop reason (``-`` if the
trial completed), the time to stop (from the fault's onset where it has one, else from the
start of ``reset()``), the rows kept in the trial's recording, its ``interrupted`` flag, and
whether that is the expected outcome. Attacks go through :class:`MitmProxy`, an on-path UDP
proxy that can replay, forge and inject datagrams (an attacker without the lab key), or
through :class:`RawHost`, a second host speaking the protocol directly (with or without the key).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence, TypeVar

from . import protocol as P
from .udp import StopNotAcknowledged

if TYPE_CHECKING:
    from .udp import SafeStop, UdpRig

__all__ = ["Outcome", "Scenario", "MitmProxy", "RawHost", "EmulatorProcess", "FreezeThenNaN", "SCENARIOS", "SHORT",
           "run_scenario", "run_campaign", "format_table", "main"]

_ROOT = Path(__file__).resolve().parents[2]
# the emulator process imports anodec.rig without anodec/__init__.py (torch): a stub parent package
_LEAN = (f"import sys, types; m = types.ModuleType('anodec'); m.__path__ = [{str(Path(__file__).resolve().parents[1])!r}]; sys.modules['anodec'] = m; "
         "from anodec.rig.emulator import main; sys.exit(main(sys.argv[1:]))")
_M = TypeVar("_M", bound=P.Message)
# a host process (lean, as the emulator's) for the crash cases: arms, runs a long trial, is killed from outside
_HOST = (f"import sys, types, signal; m = types.ModuleType('anodec'); m.__path__ = [{str(Path(__file__).resolve().parents[1])!r}]; "
         "sys.modules['anodec'] = m; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
         "from anodec.rig import UdpRig\n"
         "rig = UdpRig('127.0.0.1', int(sys.argv[1]), recorder=sys.argv[2], key_file=sys.argv[3], saturation_time=0.2, "
         "connect_timeout=5.0, stale_timeout=0.06, max_missed_deadlines=50)\n"
         "rig.arm(); rig.reset(); print('RUNNING', flush=True)\n"
         "for k in range(1000):\n    rig.step(1.0)\n")
# a flooder process: sends the datagrams of a file (hex, one a line) n times in all, paced, from its own address,
# counts what comes back; bounded in count and time, loopback only
_FLOOD = ("import socket, sys, time\n"
          "port, n, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]\n"
          "dgrams = [bytes.fromhex(x) for x in open(path).read().split()]\n"
          "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.connect(('127.0.0.1', port)); s.setblocking(False)\n"
          "sent = sent_b = got = got_b = 0\n"
          "def drain():\n"
          "    global got, got_b\n"
          "    while True:\n"
          "        try:\n            d = s.recv(2048)\n"
          "        except (BlockingIOError, ConnectionRefusedError):\n            return\n"
          "        got += 1; got_b += len(d)\n"
          "t0 = time.monotonic()\n"
          "for i in range(n):\n"
          "    d = dgrams[i % len(dgrams)]\n"
          "    try:\n        s.send(d); sent += 1; sent_b += len(d)\n"
          "    except OSError:\n        pass\n"
          "    if i % 10 == 9:\n        drain(); time.sleep(0.002)\n"
          "    if time.monotonic() - t0 > 5:\n        break\n"
          "t1 = time.monotonic() + 0.3\n"
          "while time.monotonic() < t1:\n    drain(); time.sleep(0.01)\n"
          "print(sent, sent_b, got, got_b, round(time.monotonic() - t0 - 0.3, 3))\n")


class EmulatorProcess:
    """The emulator in a subprocess on loopback; killed by :meth:`close`.

    Parameters
    ----------
    key_file : Path
        Lab key file passed as ``--key-file``.
    args : sequence of str
        Fault options (``--loss 10`` ...).
    port : int
        0: any free port.
    """

    def __init__(self, key_file: Path, args: Sequence[str] = (), port: int = 0, log: Path | None = None) -> None:
        cmd = [sys.executable, "-c", _LEAN, "--port", str(port), "--plant", "toy", "--max-runtime", "120",
               "--idle-exit", "30", "--key-file", str(key_file), *args]
        if log is not None:
            cmd += ["--log", str(log)]
        self.log = log
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None and self.proc.stderr is not None  # both are PIPEs
        ready, _, _ = select.select([self.proc.stdout], [], [], 30)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith("READY"):
            self.close()
            raise RuntimeError(f"emulator did not start: {line!r}")
        self.port = int(line.split("port=")[1].split()[0])

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        """Events of its ``--log`` (JSON lines)."""
        import json

        if self.log is None or not self.log.exists():
            return []
        ev = [json.loads(x) for x in self.log.read_text().splitlines() if x.strip()]
        return [e for e in ev if kind is None or e["event"] == kind]

    def close(self) -> int | None:
        """Kill it (if still running) and reap it; returns its exit status."""
        if self.proc.poll() is None:
            self.proc.kill()
        rc = self.proc.wait(timeout=10)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()
        return rc


class MitmProxy:
    """An on-path attacker between the host and the embedded side (UDP, loopback), in a thread.

    The host connects to :attr:`port`; every datagram is forwarded (host -> ``upstream_port``
    and back) and kept in :attr:`to_device` / :attr:`to_host`. :meth:`inject_host` and
    :meth:`inject_device` send arbitrary bytes, from the addresses the receivers expect,
    so only the protocol's own checks (MAC, session, seq) can reject them. ``on_to_host``,
    if set, is called with each datagram for the host and returns the datagrams to send
    instead (forward, drop, add forgeries).
    """

    def __init__(self, upstream_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.connect(("127.0.0.1", upstream_port))
        self.port = self.front.getsockname()[1]
        self.client: tuple | None = None
        self.to_device: list[bytes] = []
        self.to_host: list[bytes] = []
        self.on_to_host: Callable[[bytes], list[bytes]] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self.front, self.back], [], [], 0.02)
            for s in readable:
                try:
                    data, addr = s.recvfrom(P.MAX_DATAGRAM)
                except OSError:
                    continue
                if s is self.front:
                    self.client = addr
                    self.to_device.append(data)
                    with contextlib.suppress(OSError):
                        self.back.send(data)
                elif self.client is not None:
                    self.to_host.append(data)
                    out = [data] if self.on_to_host is None else self.on_to_host(data)
                    for d in out:
                        with contextlib.suppress(OSError):
                            self.front.sendto(d, self.client)

    def inject_host(self, data: bytes) -> None:
        """Send ``data`` to the host as if from the embedded side."""
        if self.client is not None:
            self.front.sendto(data, self.client)

    def inject_device(self, data: bytes) -> None:
        """Send ``data`` to the embedded side from the host's address (as seen by it)."""
        self.back.send(data)

    def close(self) -> None:
        """Stop the thread, close both sockets."""
        self._stop.set()
        self._thread.join(timeout=2)
        self.front.close()
        self.back.close()


class RawHost:
    """A second host speaking the protocol directly (its own socket, so its own address).

    Parameters
    ----------
    port : int
        The embedded side's port on 127.0.0.1.
    key : bytes
        The key it signs with (the lab key, or a wrong one).
    """

    def __init__(self, port: int, key: bytes) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.key, self.seq, self.session = key, 0, 0
        self.sent: list[bytes] = []

    def send(self, msg: _M) -> _M:
        """Send ``msg`` with this host's next seq and current session (unless ``msg.session`` is set)."""
        self.seq += 1
        msg = type(msg)(self.seq, time.monotonic_ns(), msg.session or self.session, *msg.payload())
        data = P.encode(msg, self.key)
        self.sent.append(data)
        self.sock.send(data)
        return msg

    def reply(self, sent: P.Message, timeout: float = 0.3) -> P.Ack | P.ErrorReport | None:
        """The ACK or ERROR that answers ``sent`` (None on timeout or if it cannot be authenticated)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                break
            try:
                msg = P.decode(self.sock.recv(P.MAX_DATAGRAM), self.key)
            except (P.ProtocolError, ConnectionRefusedError):
                continue
            if isinstance(msg, P.Ack) and msg.acked_seq == sent.seq:
                return msg
            if isinstance(msg, P.ErrorReport) and msg.offending_seq == sent.seq:
                return msg
        return None

    def subscribe(self) -> P.Ack | P.ErrorReport | None:
        """HELLO, then a HEARTBEAT with the challenge of its ACK (the stream comes here); returns the ACK."""
        self.session = P.new_nonce()
        hello = self.send(P.Hello(0, 0))
        ack = self.reply(hello)
        if isinstance(ack, P.Ack):
            self.send(P.Heartbeat(0, 0, challenge=ack.nonce))
        return ack

    def measurements(self, timeout: float = 0.3) -> int:
        """How many authentic MEASUREMENTs arrive here within ``timeout`` s."""
        n, deadline = 0, time.monotonic() + timeout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                break
            try:
                n += isinstance(P.decode(self.sock.recv(P.MAX_DATAGRAM), self.key), P.Measurement)
            except (P.ProtocolError, ConnectionRefusedError):
                continue
        return n

    def arm(self, **limits: float) -> P.Ack | P.ErrorReport | None:
        """HELLO then ARM in a new session of this host; returns the reply to the ARM."""
        self.session = P.new_nonce()
        hello = self.send(P.Hello(0, 0))
        ack = self.reply(hello)
        if not isinstance(ack, P.Ack):
            return ack
        arm = self.send(P.ArmCommand(0, 0, device_nonce=ack.nonce, **{"u_min": -6.0, "u_max": 6.0, "p_mean": 3.0,
                                                                        "watchdog_ms": 100, **limits}))
        return self.reply(arm)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


@dataclass
class Outcome:
    """One row of the campaign table."""

    fault: str
    stop_reason: str
    time_to_stop: float | None
    rows_kept: int | None
    interrupted: bool | None
    detail: str
    expected: str
    ok: bool


@dataclass
class Scenario:
    """One fault or attack.

    Attributes
    ----------
    name : str
    emulator_args : tuple of str
        Fault options of the emulator.
    expect : str
        Expected stop reason name, or ``"-"`` for a completed trial, or ``"refused:CODE"``
        for an attack the embedded side must refuse with that ACK/ERROR code.
    onset : float or None
        Seconds after ARM at which the fault starts (time to stop counts from it).
    rig : dict
        Extra :class:`~anodec.rig.UdpRig` arguments.
    run : callable, optional
        ``run(ctx) -> (detail, ok)`` for scenarios that need more than one plain trial.
    """

    name: str
    emulator_args: tuple[str, ...] = ()
    expect: str = "-"
    onset: float | None = None
    rig: dict[str, Any] = field(default_factory=dict)
    run: Callable[[_Ctx], tuple[str, bool]] | None = None


ONSET = 0.5
N_STEPS = 100


def _pi(kp=2.0, ki=30.0, dt=0.01):
    state = {"i": 0.0}

    def step(phi, ref):
        e = ref - phi
        state["i"] += ki * e * dt
        return float(min(max(kp * e + state["i"], -6.0), 6.0))

    return step


class _Ctx:
    def __init__(self, work: Path, key_file: Path, key: bytes, scenario: Scenario) -> None:
        self.work, self.key_file, self.key, self.scenario = work, key_file, key, scenario
        self._emu: EmulatorProcess | None = None
        self._proxy: MitmProxy | None = None
        self._rig: UdpRig | None = None
        self.t_reset = 0.0
        self.t_arm: float | None = None
        self.t_trial0: float | None = None
        self.onset_t: float | None = None
        self.stop: SafeStop | None = None
        self.stop_t: float | None = None
        self.phis: list[float] = []
        self.remote: dict[str, Any] | None = None  # a stop seen from outside the host (crash cases): reason, t, rows

    @property
    def emu(self) -> EmulatorProcess:
        """The latest emulator of :meth:`start_emulator`."""
        if self._emu is None:
            raise RuntimeError("no emulator: call start_emulator() first")
        return self._emu

    @property
    def proxy(self) -> MitmProxy:
        """The proxy of :meth:`start_proxy`."""
        if self._proxy is None:
            raise RuntimeError("no proxy: call start_proxy() first")
        return self._proxy

    @property
    def rig(self) -> UdpRig:
        """The latest rig of :meth:`make_rig`."""
        if self._rig is None:
            raise RuntimeError("no rig: call make_rig() first")
        return self._rig

    def start_emulator(self, port: int = 0) -> EmulatorProcess:
        self._emu = EmulatorProcess(self.key_file, self.scenario.emulator_args, port=port,
                                    log=self.work / f"emu_{time.monotonic_ns()}.jsonl")
        return self._emu

    def start_proxy(self) -> MitmProxy:
        """A :class:`MitmProxy` in front of the emulator."""
        self._proxy = MitmProxy(self.emu.port)
        return self._proxy

    def make_rig(self, port: int | None = None, **kw: Any) -> UdpRig:
        from .udp import UdpRig

        cfg: dict[str, Any] = dict(saturation_time=0.2, connect_timeout=5.0, key=self.key, recorder=self.work / "rec")
        cfg.update(self.scenario.rig)
        cfg.update(kw)
        self._rig = UdpRig("127.0.0.1", self.emu.port if port is None else port, **cfg)
        return self._rig

    def trial(self, n: int = N_STEPS, controller: Callable[[float, float], float] | None = None,
              before_step: Callable[[int], object] | None = None, ref: float = 0.3) -> None:
        """One trial from reset(); a SafeStop is kept in ``self.stop``."""
        from .udp import SafeStop

        controller = controller or _pi()
        self.t_reset, self.t_trial0 = time.monotonic(), None
        try:
            phi = self.rig.reset()
            self.t_trial0 = time.monotonic()
            self.phis = [phi]
            for k in range(n - 1):
                if before_step is not None:
                    before_step(k)
                phi = self.rig.step(controller(phi, ref))
                self.phis.append(phi)
        except SafeStop as exc:
            self.stop, self.stop_t = exc, exc.t_detected

    def close(self) -> None:
        for closer in (lambda: self._rig and self._rig.close(), lambda: self._proxy and self._proxy.close(),
                       lambda: self._emu and self._emu.close()):
            with contextlib.suppress(Exception):
                closer()


# -- scenario bodies that need more than one plain trial ---------------------------------------------------------
def _restart(ctx: _Ctx):
    emu = ctx.start_emulator()
    port = emu.port
    rig = ctx.make_rig()
    rig.arm()
    def _do_restart():
        emu.close()
        ctx.start_emulator(port)

    worker = threading.Thread(target=_do_restart)

    def restart(k):  # kill and restart in the background: the host loop goes on meanwhile
        if k == 30:
            ctx.onset_t = time.monotonic()
            worker.start()

    ctx.trial(n=N_STEPS, before_step=restart)
    worker.join(timeout=30)
    first, first_t = ctx.stop, ctx.stop_t
    rig.arm()  # the restarted side: a new session, not locked out
    ctx.stop = None
    ctx.trial(n=30)
    ok = first is not None and first.reason == P.StopReason.STALE and ctx.stop is None and len(ctx.phis) == 30
    ctx.stop, ctx.stop_t = first, first_t
    return f"restart at sample 30; then arm() + a 30-sample trial {'ran' if ok else 'FAILED'}", ok


def _watchdog(ctx: _Ctx):
    ctx.start_emulator()
    rig = ctx.make_rig(watchdog=0.05)
    rig.arm()
    def hang(k):
        if k == 20:
            ctx.onset_t = time.monotonic()
            time.sleep(0.2)

    ctx.trial(before_step=hang)
    return "host hangs 0.2 s at sample 20 (watchdog 50 ms)", True


def _sigint(ctx: _Ctx):
    ctx.start_emulator()
    rig = ctx.make_rig()
    rig.arm()

    def _raise(signum, frame):  # noqa: ARG001
        ctx.onset_t = time.monotonic()
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, 0.2 + ONSET)
    try:
        ctx.trial()
    except KeyboardInterrupt:
        ctx.stop = rig.last_stop
        ctx.stop_t = ctx.stop.t_detected if ctx.stop is not None else time.monotonic()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    return "SIGINT (Ctrl-C) 0.5 s into the trial", ctx.stop is not None


def _nan_command(ctx: _Ctx):
    ctx.start_emulator()
    rig = ctx.make_rig()
    rig.arm()
    ctrl = _pi()

    def controller(phi, ref):
        if len(ctx.phis) > 50:
            ctx.onset_t = ctx.onset_t or time.monotonic()
            return math.nan
        return ctrl(phi, ref)

    ctx.trial(controller=controller)
    sent = [c["u"] for c in ctx.emu.events("command")]
    ok = all(math.isfinite(u) for u in sent)
    return f"controller returns NaN at sample 51; {len(sent)} commands reached the plant, all finite: {ok}", ok


def _with_proxy(ctx: _Ctx) -> UdpRig:
    ctx.start_emulator()
    return ctx.make_rig(port=ctx.start_proxy().port)


def _forge(seq_offset: int):
    def body(ctx: _Ctx):
        rig = _with_proxy(ctx)
        rig.arm()
        wrong = b"attacker guesses the key........"

        def forge(data: bytes) -> list[bytes]:
            out = [data]
            with contextlib.suppress(P.ProtocolError):
                m = P.decode(data, ctx.key)  # the proxy reads the clear text (no confidentiality) ...
                if isinstance(m, P.Measurement):  # ... but cannot sign: a forged angle with a newer seq
                    fake = P.Measurement((m.seq + seq_offset) & 0xFFFFFFFF, m.t_ns, m.session, phi=0.777,
                                         p1=m.p1, p2=m.p2, status=m.status, state=m.state, cmd_seq=m.cmd_seq)
                    out.insert(0, P.encode(fake, wrong))
            return out

        ctx.proxy.on_to_host = forge
        ctx.trial()
        used = sum(abs(p - 0.777) < 1e-6 for p in ctx.phis)
        ok = used == 0 and rig.counters["bad"] > 0 and len(ctx.phis) == N_STEPS
        return f"{rig.counters['bad']} forged MEASUREMENTs (seq + {seq_offset}) dropped, {used} used", ok
    return body


def _replay_measurements_in_session(ctx: _Ctx):
    rig = _with_proxy(ctx)
    rig.arm()
    held: list[bytes] = []

    def replay(data: bytes) -> list[bytes]:
        held.append(data)
        return [data] + (held[-20:-10] if len(held) % 10 == 0 else [])  # resend older genuine datagrams

    ctx.proxy.on_to_host = replay
    ctx.trial()
    c = rig.counters
    ok = len(ctx.phis) == N_STEPS and c["duplicates"] + c["reordered"] > 0
    return f"older genuine MEASUREMENTs resent: {c['duplicates']} duplicates, {c['reordered']} older dropped", ok


def _replay_measurements_old_session(ctx: _Ctx):
    rig = _with_proxy(ctx)
    rig.arm()
    ctx.trial(n=30)
    old = list(ctx.proxy.to_host)
    it = iter(old)
    ctx.proxy.on_to_host = lambda data: [data] + [next(it, data)]
    ctx.trial()
    ok = len(ctx.phis) == N_STEPS and rig.counters["foreign"] > 0
    return f"first trial's MEASUREMENTs replayed into the second: {rig.counters['foreign']} dropped as foreign", ok


def _replay_commands(ctx: _Ctx):
    rig = _with_proxy(ctx)
    rig.arm()
    done = {"n": 0}

    def before(k):
        if k % 5 == 0 and len(ctx.proxy.to_device) > 3:  # resend the host's own datagrams, exactly as recorded
            for d in ctx.proxy.to_device[-4:-1]:
                ctx.proxy.inject_device(d)
                done["n"] += 1

    ctx.trial(before_step=before)
    rejected = [e for e in ctx.emu.events("rejected") if e["code"] == "REPLAY"]
    ok = len(ctx.phis) == N_STEPS and len(rejected) >= done["n"] * 0.9
    return f"{done['n']} recorded host datagrams resent in session, {len(rejected)} refused (REPLAY)", ok


def _replay_old_session(ctx: _Ctx):
    rig = _with_proxy(ctx)
    rig.arm()
    ctx.trial(n=30)
    recorded = list(ctx.proxy.to_device)  # the first trial's HELLO, ARM and COMMANDs
    ctx.proxy.to_device.clear()

    def before(k):
        if k == 10:
            for d in recorded:
                ctx.proxy.inject_device(d)

    ctx.trial(before_step=before)
    ev = ctx.emu.events("rejected")
    codes = sorted({e["code"] for e in ev})
    sessions = ctx.emu.events("session")  # arm() and two reset()s: three; none from the replay
    ok = len(ctx.phis) == N_STEPS and "BAD_SESSION" in codes and len(sessions) == 3
    return f"first trial's {len(recorded)} datagrams (ARM, COMMANDs) replayed in the second: refused {codes}", ok


def _raw_attack(make: Callable[[_Ctx, bool], tuple[str, bool]], with_host: bool = False):
    def body(ctx: _Ctx) -> tuple[str, bool]:
        ctx.start_emulator()
        if with_host:
            rig = ctx.make_rig()
            rig.arm()
            rig.reset()
        return make(ctx, with_host)
    return body


def _code_name(reply: P.Ack | P.ErrorReport | None) -> str | None:
    """The :class:`~anodec.rig.protocol.ErrorCode` name of a reply (an ACK's result, an ERROR's code)."""
    if reply is None:
        return None
    return P.ErrorCode(reply.result if isinstance(reply, P.Ack) else reply.code).name


def _attack_wrong_key(ctx: _Ctx, _: bool) -> tuple[str, bool]:
    raw = RawHost(ctx.emu.port, b"not the lab key, 32 bytes long!!")
    try:
        raw.arm()  # cannot even read the replies
        raw.send(P.Command(0, 0, u=6.0))
        time.sleep(0.05)
        st = _status(ctx)
        ok = st.state == P.State.DISARMED and st.commands == 0
        return f"ARM + COMMAND signed with a wrong key: emulator {P.State(st.state).name}, rx_bad {st.rx_bad}", ok
    finally:
        raw.close()


def _status(ctx: _Ctx) -> P.Status:
    from .udp import query_status

    st = query_status("127.0.0.1", ctx.emu.port, timeout=0.3, key=ctx.key)
    if st is None:
        raise RuntimeError(f"the emulator on port {ctx.emu.port} did not answer STATUS within 0.3 s")
    return st


def _attack_second_host(ctx: _Ctx, _: bool) -> tuple[str, bool]:
    raw = RawHost(ctx.emu.port, ctx.key)
    try:
        arm = raw.arm()
        raw.session = ctx.rig._session  # even knowing the session nonce: another address
        cmd = raw.send(P.Command(0, 0, u=-6.0))
        err = raw.reply(cmd)
        st = _status(ctx)
        ok = isinstance(arm, P.Ack) and arm.result == P.ErrorCode.NOT_HOST and isinstance(err, P.ErrorReport) \
            and err.code == P.ErrorCode.NOT_HOST and st.last_u != -6.0
        return f"second host with the key: ARM -> {_code_name(arm)}, COMMAND -> {_code_name(err)}", ok
    finally:
        raw.close()


def _attack_bounds(ctx: _Ctx, _: bool) -> tuple[str, bool]:
    raw = RawHost(ctx.emu.port, ctx.key)
    try:
        a = raw.arm(watchdog_ms=0xFFFFFFFF)
        b = raw.arm(u_min=-1e6, u_max=1e6)
        cmd = raw.send(P.Command(0, 0, u=500.0))
        raw.reply(cmd, timeout=0.05)
        st = _status(ctx)
        ok = all(isinstance(x, P.Ack) and x.result == P.ErrorCode.OUT_OF_RANGE for x in (a, b)) \
            and st.state == P.State.DISARMED and st.last_u == 0.0
        return (f"ARM watchdog_ms=0xFFFFFFFF -> {_code_name(a)}, ARM u in +-1e6 -> "
                f"{_code_name(b)}; then u=500: state {P.State(st.state).name}, last_u {st.last_u}"), ok
    finally:
        raw.close()


def _attack_replayed_arm(ctx: _Ctx, _: bool) -> tuple[str, bool]:
    raw = RawHost(ctx.emu.port, ctx.key)
    try:
        first = raw.arm()
        recorded_arm = raw.sent[-1]
        raw.send(P.DisarmCommand(0, 0))
        second = raw.arm()  # a later session of the same host
        raw.send(P.DisarmCommand(0, 0))
        raw.sock.send(recorded_arm)  # the first session's ARM, byte for byte: its device nonce is spent
        r = raw.reply(P.decode(recorded_arm, ctx.key))
        st = _status(ctx)
        ok = all(isinstance(x, P.Ack) and x.result == P.ErrorCode.OK for x in (first, second)) and \
            isinstance(r, P.Ack) and r.result == P.ErrorCode.BAD_SESSION and st.state == P.State.DISARMED
        return f"a recorded ARM replayed later -> {_code_name(r)}, state " \
               f"{P.State(st.state).name}", ok
    finally:
        raw.close()


def _session_messages(data: list[bytes]) -> list[bytes]:
    return [d for d in data if len(d) > 5 and d[5] in (P.MsgType.HELLO, P.MsgType.HEARTBEAT)]


def _replay_hello_heartbeat(ctx: _Ctx):
    rig = _with_proxy(ctx)  # the driver's own HELLO + HEARTBEAT (subscription) pass the proxy: recorded
    attacker = RawHost(ctx.emu.port, ctx.key)  # resends recorded bytes from its own address (no key needed)
    try:
        replayed = _session_messages(ctx.proxy.to_device)
        for d in replayed:  # while nobody is armed
            attacker.sock.send(d)
        stolen = attacker.measurements(0.2)
        rig.arm()
        ctx.trial(n=30)
        rig.disarm()  # not armed again: the arm is free
        again = _session_messages(ctx.proxy.to_device)  # now with the HELLOs of arm() and reset()
        for d in again:
            attacker.sock.send(d)
        stolen += attacker.measurements(0.2)
        rig.arm()
        ctx.trial()
        refused = [e for e in ctx.emu.events("rejected") if e["type"] == "HEARTBEAT"]
        subs = ctx.emu.events("subscribe")
        ok = stolen == 0 and len(ctx.phis) == N_STEPS and len(subs) == 1 and len(refused) >= 2
        return (f"{len(replayed) + len(again)} recorded HELLO/HEARTBEAT resent from another address while disarmed: "
                f"{stolen} measurements redirected, {len(refused)} HEARTBEATs refused (BAD_SESSION), "
                f"{len(subs)} subscription (the driver's)"), ok
    finally:
        attacker.close()


def _replay_after_restart(ctx: _Ctx):
    emu = ctx.start_emulator()
    port = emu.port
    rig = ctx.make_rig(port=ctx.start_proxy().port)
    rig.arm()
    ctx.trial(n=30)
    rig.close()
    recorded = list(ctx.proxy.to_device)  # HELLO, HEARTBEAT, HELLO + ARM (arm, reset), COMMANDs, SAFE_STOP
    emu.close()
    emu2 = ctx.start_emulator(port)  # the same key, the same port
    attacker = RawHost(port, ctx.key)
    try:
        ctx.onset_t = time.monotonic()
        for d in recorded:  # from a new address and from the old host's (the proxy)
            if d[5] != P.MsgType.SAFE_STOP:  # (an authenticated stop is obeyed from anyone, by design)
                attacker.sock.send(d)
                ctx.proxy.inject_device(d)
        time.sleep(0.1)
        stolen = attacker.measurements(0.2)
        st = _status(ctx)
        kinds = sorted({P.MsgType(d[5]).name for d in recorded})
        codes = sorted({e["code"] for e in emu2.events("rejected")})
        ok = stolen == 0 and st.state == P.State.DISARMED and st.last_u == 0.0 and not emu2.events("session") \
            and not emu2.events("subscribe")
        return (f"{len(recorded)} recorded host datagrams ({', '.join(kinds)}) replayed twice after an emulator "
                f"restart with the same key: {stolen} measurements redirected, state {P.State(st.state).name}, "
                f"last_u {st.last_u}, no session, refused {codes}"), ok
    finally:
        attacker.close()


def _flood(ctx: _Ctx):
    from .emulator import ERROR_BURST, ERROR_RATE

    ctx.start_emulator()
    raw = RawHost(ctx.emu.port, ctx.key)  # genuine session messages to replay in the flood
    raw.subscribe()
    recorded = list(raw.sent)
    raw.close()
    import random

    rng = random.Random(7)
    junk = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80))) for _ in range(30)]
    wrong = [P.encode(P.Command(i, i, 1, u=6.0), b"attacker guesses the key........") for i in range(10)]
    path = ctx.work / "flood.hex"
    path.write_text("\n".join(d.hex() for d in junk + wrong + recorded) + "\n")
    n = 4000
    rig = ctx.make_rig()
    rig.arm()
    procs: list[subprocess.Popen] = []

    def start(k):
        if k == 10:
            ctx.onset_t = time.monotonic()
            procs.append(subprocess.Popen([sys.executable, "-c", _FLOOD, str(ctx.emu.port), str(n), str(path)],
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))

    ctx.trial(before_step=start)
    out, err = procs[0].communicate(timeout=30)
    sent, sent_b, got, got_b, dur = (float(x) for x in out.split()) if out.strip() else (0, 1, -1, -1, 0)
    st = _status(ctx)  # still up, still answering
    bound = len(recorded) * n / (len(junk) + len(wrong) + len(recorded)) + ERROR_BURST + ERROR_RATE * (dur + 0.3)
    ok = sent >= n * 0.9 and 0 <= got <= bound and got_b <= sent_b and st is not None
    return (f"{int(sent)} datagrams ({int(sent_b)} B: garbage, wrong key, replayed HELLO/HEARTBEAT) from another "
            f"address in {dur:.2f} s; {int(got)} replies ({int(got_b)} B, {got_b / max(sent_b, 1):.3f} B per B "
            f"sent: ACKs to the replayed HELLOs, rate-limited ERRORs, none to the garbage); emulator up"), ok


def _host_process(ctx: _Ctx, sig: signal.Signals):
    ctx.start_emulator()
    rec = ctx.work / "rec"
    p = subprocess.Popen([sys.executable, "-c", _HOST, str(ctx.emu.port), str(rec), str(ctx.key_file)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None  # a PIPE
    try:
        ready, _, _ = select.select([p.stdout], [], [], 30)
        if not (ready and p.stdout.readline().startswith("RUNNING")):
            raise RuntimeError(f"host process did not start: {p.communicate(timeout=10)[1][-2000:]}")
        time.sleep(ONSET)
        t_kill = time.monotonic_ns()
        p.send_signal(sig)
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    time.sleep(0.2)
    st = _status(ctx)
    stops = [e for e in ctx.emu.events() if e["event"] == "stop" and e["t_ns"] >= t_kill]
    reason = P.StopReason(st.last_stop_reason).name
    rows = interrupted = None
    partial = sorted(rec.rglob("*.partial.csv"))
    if partial:  # nothing ran on the host: the leftover is completed by recover()
        from ..data import RecordingWriter, load_recording

        r = load_recording(RecordingWriter.recover(str(partial[0]).removesuffix(".partial.csv")))
        rows, interrupted = r.n_samples, bool(r.meta["interrupted"])
        kept = "partial file recovered with RecordingWriter.recover()"
    else:
        from ..data import load_recording

        recs = sorted(rec.rglob("trial_*.csv"))
        r = load_recording(recs[-1]) if recs else None
        rows, interrupted = (r.n_samples, bool(r.meta["interrupted"])) if r is not None else (None, None)
        kept = f"trial saved by the host ({(r.meta.get('interrupt_reason') or '')[:60] if r else 'none'})"
    ctx.remote = dict(reason=reason, t=(stops[0]["t_ns"] - t_kill) / 1e9 if stops else None, rows=rows,
                      interrupted=interrupted)
    rc = p.returncode
    want = -int(sig)
    ok = rc == want and st.state == P.State.SAFE_STOP and st.safe_stops == 1 and interrupted is True
    if sig == signal.SIGTERM:
        ok = ok and r is not None and "SIGTERM" in (r.meta.get("interrupt_reason") or "")
    return (f"host {signal.Signals(sig).name} {ONSET} s into the trial: exit status {rc} (expected {want}, "
            f"a shell shows {128 + int(sig)}), embedded {P.State(st.state).name}; {kept}"), ok


class FreezeThenNaN:
    """A controller runtime that freezes the embedded side (SIGSTOP to its process), then returns NaN.

    Parameters
    ----------
    proc : subprocess.Popen
        The emulator process (send it SIGCONT afterwards).
    at : int
        The sample whose command is NaN (29: the 30th ``step``).
    u : float
        The command before.
    """

    def __init__(self, proc: subprocess.Popen, at: int = 29, u: float = 0.5) -> None:
        self.proc, self.at, self.u = proc, int(at), float(u)
        self.k = 0
        self.t_frozen: float | None = None

    def reset(self) -> None:
        """Start a trial."""
        self.k = 0

    def step(self, phi: float, reference: float) -> float:  # noqa: ARG002
        """``u`` until sample ``at``; there, SIGSTOP the emulator and return NaN."""
        k, self.k = self.k, self.k + 1
        if k == self.at:
            self.t_frozen = time.monotonic()
            self.proc.send_signal(signal.SIGSTOP)
            return math.nan
        return self.u


def _frozen_then_nan(ctx: _Ctx):
    from ..pipeline import RigError, run_trial

    emu = ctx.start_emulator()
    rig = ctx.make_rig()
    rig.arm()
    ctx.t_trial0 = time.monotonic()
    msg = ""
    runtime = FreezeThenNaN(emu.proc)
    try:
        run_trial(rig, controller=runtime, reference=[0.3] * N_STEPS)
    except RigError as exc:
        msg = str(exc)
    finally:
        emu.proc.send_signal(signal.SIGCONT)
    ctx.onset_t = runtime.t_frozen
    ctx.stop = rig.last_stop
    ctx.stop_t = ctx.stop.t_detected if ctx.stop is not None else None
    ok = "NOT acknowledged" in msg and "check the rig" in msg
    said = msg[msg.find("the SAFE_STOP was"):][:62] + "..." if ok else msg[:120]
    return f"embedded side frozen (SIGSTOP) at sample 29, controller NaN: the RigError says {said!r}", ok


_PROXIED = dict(stale_timeout=0.06, max_missed_deadlines=50)
"""Driver settings behind the proxy: its thread shares the GIL with the host loop and adds delay."""

SCENARIOS: list[Scenario] = [
    Scenario("nominal"),
    Scenario("loss 10 %", ("--loss", "10", "--seed", "3"), rig=dict(stale_timeout=0.05)),
    Scenario("loss 80 %", ("--loss", "80", "--seed", "3"), expect="STALE|LATENCY"),
    Scenario("duplicates 30 %, reordering 20 %", ("--duplicate", "30", "--reorder", "20")),
    Scenario("delay 3 ms + jitter 4 ms", ("--delay", "3", "--jitter", "4")),
    Scenario("garbage datagrams 20 %", ("--garbage", "20")),
    Scenario("jitter 80 ms", ("--jitter", "80"), expect="STALE|LATENCY"),
    Scenario("constant delay 90 ms", ("--delay", "90"), expect="LATENCY"),
    Scenario("angle frozen", ("--freeze-after", str(ONSET)), expect="FROZEN", onset=ONSET, rig=dict(frozen_timeout=0.2)),
    Scenario("stale stream (same datagram resent)", ("--stale-after", str(ONSET)), expect="STALE", onset=ONSET),
    Scenario("NaN angle", ("--nan-after", str(ONSET)), expect="NONFINITE", onset=ONSET),
    Scenario("embedded side dies", ("--die-after", str(ONSET)), expect="STALE", onset=ONSET),
    Scenario("embedded side restarts", expect="STALE", run=_restart),
    Scenario("host hangs (embedded watchdog)", expect="WATCHDOG", run=_watchdog),
    Scenario("Ctrl-C during the trial", expect="KEYBOARD_INTERRUPT", run=_sigint),
    Scenario("NaN controller output", expect="NONFINITE", run=_nan_command),
    Scenario("angle limit", expect="ANGLE_LIMIT", rig=dict(angle_limits=(-1.1, 0.5), saturation_u=0.0)),
    Scenario("missed deadlines", expect="DEADLINES", rig=dict(max_missed_deadlines=3)),
    Scenario("attack: forged MEASUREMENT seq+1", run=_forge(1), rig=_PROXIED),
    Scenario("attack: forged MEASUREMENT seq+2^31-1", run=_forge(2**31 - 1), rig=_PROXIED),
    Scenario("attack: replayed MEASUREMENTs (this session)", run=_replay_measurements_in_session, rig=_PROXIED),
    Scenario("attack: replayed MEASUREMENTs (earlier session)", run=_replay_measurements_old_session, rig=_PROXIED),
    Scenario("attack: replayed COMMANDs (this session)", run=_replay_commands, rig=_PROXIED),
    Scenario("attack: replayed ARM + COMMANDs (earlier session)", run=_replay_old_session, rig=_PROXIED),
    Scenario("attack: ARM/COMMAND without the key", expect="refused:BAD_MAC", run=_raw_attack(_attack_wrong_key)),
    Scenario("attack: second host with the key", expect="refused:NOT_HOST",
             run=_raw_attack(_attack_second_host, with_host=True)),
    Scenario("attack: unsafe ARM (watchdog 0xFFFFFFFF, u +-1e6)", expect="refused:OUT_OF_RANGE",
             run=_raw_attack(_attack_bounds)),
    Scenario("attack: ARM with a stale device nonce", expect="refused:BAD_SESSION",
             run=_raw_attack(_attack_replayed_arm)),
    Scenario("attack: replayed HELLO/HEARTBEAT from another address (disarmed)", run=_replay_hello_heartbeat,
             rig=_PROXIED),
    Scenario("attack: HELLO/HEARTBEAT/ARM/COMMAND replayed after an emulator restart", expect="refused:BAD_SESSION",
             run=_replay_after_restart, rig=_PROXIED),
    Scenario("flood: 4000 datagrams from another address during a trial", expect="-|STALE|LATENCY|DEADLINES",
             run=_flood, rig=_PROXIED),
    Scenario("host killed mid-trial (SIGKILL)", expect="WATCHDOG", run=lambda ctx: _host_process(ctx, signal.SIGKILL)),
    Scenario("host terminated mid-trial (SIGTERM)", expect="KEYBOARD_INTERRUPT",
             run=lambda ctx: _host_process(ctx, signal.SIGTERM)),
    Scenario("embedded side frozen, then NaN controller output (run_trial)", expect="NONFINITE", run=_frozen_then_nan),
]
"""Every scenario of the full campaign."""

SHORT = ("nominal", "constant delay 90 ms", "embedded side dies", "attack: forged MEASUREMENT seq+2^31-1",
         "attack: replayed COMMANDs (this session)", "attack: unsafe ARM (watchdog 0xFFFFFFFF, u +-1e6)")
"""Names of the scenarios of ``--short`` (the test)."""


def _run_body(ctx: _Ctx, scenario: Scenario) -> tuple[str, bool]:
    """Run the scenario's body (or one plain trial); returns ``(detail, ok)``; never raises for the fault."""
    try:
        if scenario.run is not None:
            return scenario.run(ctx)
        ctx.start_emulator()
        rig = ctx.make_rig()
        ctx.t_arm = time.monotonic()
        rig.arm()
        if scenario.name == "missed deadlines":
            ctx.trial(before_step=lambda k: time.sleep(0.02) if k >= 20 else None)
        elif scenario.name == "angle limit":
            ctx.trial(controller=lambda phi, ref: 6.0)
        else:
            ctx.trial()
        c = rig.counters
        return f"{c['measurements']} measurements, {c['bad']} bad, {c['duplicates']} dup, {c['reordered']} reordered", True
    except Exception as exc:  # noqa: BLE001 - a failing scenario is a row, not a crash of the campaign
        return f"scenario raised {exc!r}", False
    finally:
        ctx.close()


def _remote_outcome(scenario: Scenario, remote: dict[str, Any], detail: str, ok_body: bool) -> Outcome:
    """The row of a case seen from outside the host (the host process was killed): the embedded side's stop."""
    reason = str(remote["reason"])
    ok = ok_body and reason in scenario.expect.split("|")
    return Outcome(scenario.name, reason, remote["t"], remote["rows"], remote["interrupted"], detail, scenario.expect, ok)


def run_scenario(scenario: Scenario, work: Path, key_file: Path, key: bytes) -> Outcome:
    """Run one scenario in ``work`` (a fresh folder); never raises for the fault itself."""
    from ..data import load_recording

    ctx = _Ctx(work, key_file, key, scenario)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", StopNotAcknowledged)
        detail, ok_body = _run_body(ctx, scenario)
    warned = [w for w in caught if issubclass(w.category, StopNotAcknowledged)]
    for w in caught:  # anything else goes on as it came
        if not issubclass(w.category, StopNotAcknowledged):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    stop = ctx.stop
    if ctx.remote is not None:
        return _remote_outcome(scenario, ctx.remote, detail, ok_body)
    reason = stop.reason.name if stop is not None else "-"
    if stop is not None and stop.acknowledged is False:
        reason += " (stop not ACKed, warned)" if warned else " (stop not ACKed, NOT warned)"
        ok_body = ok_body and bool(warned)
    t = None
    if stop is not None and ctx.stop_t is not None:
        if ctx.onset_t is not None:
            t0 = ctx.onset_t
        elif scenario.onset is not None:  # the emulator's faults start this long after the first ARM
            t0 = (ctx.t_arm if ctx.t_arm is not None else ctx.t_reset) + scenario.onset
        else:
            t0 = ctx.t_trial0 if ctx.t_trial0 is not None else ctx.t_reset
        t = ctx.stop_t - t0
    recs = sorted(p for p in (work / "rec").rglob("*.csv")) if (work / "rec").exists() else []
    rows = interrupted = None
    during_reset = stop is not None and ctx.t_trial0 is None
    if during_reset:
        rows = 0  # stopped while saturating in reset(): the trial (and its recording) had not started
        detail += "; stopped during reset() (saturation), before the trial's first sample"
    elif recs:
        rec = load_recording(max(recs, key=lambda p: p.stat().st_mtime_ns) if stop is None else
                             (stop.recording or recs[-1]))
        rows, interrupted = rec.n_samples, bool(rec.meta["interrupted"])
    if scenario.expect.startswith("refused:"):
        ok = ok_body
    else:
        ok = ok_body and (stop.reason.name if stop is not None else "-") in scenario.expect.split("|")
        if stop is not None and not during_reset:
            ok = ok and interrupted is True
    return Outcome(scenario.name, reason if not scenario.expect.startswith("refused:") else
                   scenario.expect.removeprefix("refused:").join(("refused ", "")), t, rows, interrupted, detail,
                   scenario.expect, ok)


def run_campaign(names: Sequence[str] | None = None, progress: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """Run the scenarios named (default: all), each in a fresh temporary folder with a fresh random key."""
    chosen = SCENARIOS if names is None else [s for s in SCENARIOS if s.name in names]
    if names is not None and len(chosen) != len(names):
        unknown = sorted(set(names) - {s.name for s in SCENARIOS})
        raise ValueError(f"unknown scenario(s) {unknown}; known: {[s.name for s in SCENARIOS]}")
    out = []
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # the proxy thread shares the GIL with the 100 Hz host loop
    with contextlib.ExitStack() as stack:
        stack.callback(sys.setswitchinterval, switch)
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="anodec-campaign-"))
        key_file = Path(tmp) / "lab.key"
        key = P.write_key_file(key_file)
        for i, sc in enumerate(chosen):
            work = Path(tmp) / f"s{i:02d}"
            work.mkdir()
            o = run_scenario(sc, work, key_file, key)
            out.append(o)
            if progress is not None:
                progress(o)
    return out


def format_table(outcomes: Sequence[Outcome]) -> str:
    """Markdown table of the outcomes."""
    lines = ["| fault / attack | stop reason | time to stop (s) | rows kept | interrupted | expected | ok | detail |",
             "|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        t = "-" if o.time_to_stop is None else f"{o.time_to_stop:.3f}"
        rows = "-" if o.rows_kept is None else str(o.rows_kept)
        intr = "-" if o.interrupted is None else str(o.interrupted).lower()
        lines.append(f"| {o.fault} | {o.stop_reason} | {t} | {rows} | {intr} | {o.expected.replace('|', ' or ')} | "
                     f"{'yes' if o.ok else '**NO**'} | {o.detail.replace('|', '/')} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m anodec.rig.campaign [--short] [--out FILE]``; exit status 1 if any outcome is unexpected."""
    ap = argparse.ArgumentParser(prog="python -m anodec.rig.campaign", description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--short", action="store_true", help=f"only {len(SHORT)} scenarios")
    ap.add_argument("--out", default=None, help="also write the Markdown report to this file (refuses to overwrite "
                                                "unless --overwrite)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    if args.out and Path(args.out).exists() and not args.overwrite:
        ap.error(f"{args.out} exists; pass --overwrite to replace it")
    start = time.monotonic()
    outcomes = run_campaign(SHORT if args.short else None,
                            progress=lambda o: print(f"  {o.fault}: {o.stop_reason} ({'ok' if o.ok else 'UNEXPECTED'})",
                                                     file=sys.stderr, flush=True))
    table = format_table(outcomes)
    bad = [o.fault for o in outcomes if not o.ok]
    summary = (f"{len(outcomes)} scenarios in {time.monotonic() - start:.0f} s, "
               f"{len(outcomes) - len(bad)} as expected" + (f"; UNEXPECTED: {bad}" if bad else ""))
    print(table)
    print()
    print(summary)
    if args.out:
        Path(args.out).write_text(_REPORT_HEAD + table + "\n\n" + summary + "\n")
    return 1 if bad else 0


_REPORT_HEAD = """# Rig fault campaign

Output of `python -m anodec.rig.campaign --out docs/rig-faults.md --overwrite` (every emulator fault
and every protocol attack against `UdpRig`; toy plant, loopback, a fresh random lab key, 100-sample
trials after 0.2 s saturation, PI controller, faults with an onset start 0.5 s after ARM).
*time to stop* is from the fault's onset to the driver's decision to stop (its SAFE_STOP goes
out at once; waiting for the ACK is not counted); it counts from the fault's onset where it has one (the `--*-after` time, the restart,
the hang, the signal, the NaN), else from the trial's first sample, or from the start of `reset()`
when the stop came during the saturation phase (rows kept 0: the trial had not started). *rows
kept* and *interrupted* are those of the trial's recording (the one of the stop, else the last one).
Attacks marked *refused* are answered by the embedded side with that code; the others go
through an on-path proxy without the key (`MitmProxy`, in a thread of the campaign process; the
driver then runs with `stale_timeout=0.06`, `max_missed_deadlines=50`). A stop the embedded side did
not acknowledge says so in the stop reason, and whether the driver warned (`StopNotAcknowledged`).
The replay cases resend recorded genuine datagrams byte for byte from another address (and, after
the restart, from the old host's address too); the flood is 4,000 datagrams (garbage, a wrong key,
replayed HELLO/HEARTBEAT) from another address in about a second, from a separate process, bounded in
count and time, loopback only; in the crash cases the host is a separate process killed from outside
(time to stop: from the signal to the embedded side's stop, from its event log). Timings are from a
shared 2-core development machine and vary from run to run.

"""


if __name__ == "__main__":
    sys.exit(main())

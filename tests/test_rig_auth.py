"""Protocol v2 security: every attack of issue 12 against the emulator and the driver (loopback only).

Raw attacks use :class:`anodec.rig.campaign.RawHost` (a second host, with or without the key);
on-path attacks (forgery, replay) use :class:`anodec.rig.campaign.MitmProxy` through
:func:`anodec.rig.campaign.run_scenario`. Each test starts its own emulator and kills it.
"""

from __future__ import annotations

import contextlib
import select
import signal
import subprocess
import sys
import time

import pytest

from anodec.rig import SafeStop, StopNotAcknowledged, StopReason, UdpRig, query_status
from anodec.rig import campaign as C
from anodec.rig import protocol as P

pytestmark = pytest.mark.rig


@pytest.fixture
def lab(tmp_path):
    key_file = tmp_path / "lab.key"
    key = P.write_key_file(key_file)
    started: list[C.EmulatorProcess] = []

    def start(*args: str, port: int = 0) -> C.EmulatorProcess:
        e = C.EmulatorProcess(key_file, args, port=port, log=tmp_path / f"emu_{len(started)}.jsonl")
        started.append(e)
        return e

    start.key, start.key_file, start.tmp = key, key_file, tmp_path
    yield start
    for e in started:
        e.close()


def status(lab, e) -> P.Status:
    for _ in range(5):
        st = query_status("127.0.0.1", e.port, timeout=0.3, key=lab.key)
        if st is not None:
            return st
    raise AssertionError("no STATUS")


def test_without_the_key_nothing_is_acted_on(lab):
    e = lab()
    raw = C.RawHost(e.port, b"a wrong key, but 32 bytes long!!")
    try:
        assert raw.arm() is None  # the replies cannot even be authenticated
        raw.send(P.Command(0, 0, u=6.0))
        raw.send(P.DisarmCommand(0, 0))
        time.sleep(0.05)
    finally:
        raw.close()
    st = status(lab, e)
    assert st.state == P.State.DISARMED and st.commands == 0 and st.rx_bad >= 3
    assert {ev["code"] for ev in e.events("bad")} == {"BAD_MAC"}


def test_replayed_and_older_commands_are_not_applied(lab):
    e = lab()
    raw = C.RawHost(e.port, lab.key)
    try:
        assert raw.arm().result == P.ErrorCode.OK
        good = raw.send(P.Command(0, 0, u=1.0))
        raw.send(P.Command(0, 0, u=2.0))
        time.sleep(0.03)
        raw.sock.send(raw.sent[-2])  # the u=1.0 datagram again, byte for byte
        err = raw.reply(good)
        assert isinstance(err, P.ErrorReport) and err.code == P.ErrorCode.REPLAY
        older = P.Command(raw.seq - 1, time.monotonic_ns(), raw.session, u=-3.0)  # a valid MAC, an older seq
        raw.sock.send(P.encode(older, lab.key))
        assert raw.reply(older).code == P.ErrorCode.REPLAY
        st = status(lab, e)
        assert st.state == P.State.ARMED and st.last_u == 2.0
    finally:
        raw.close()


def test_datagrams_of_an_earlier_session_are_rejected(lab):
    e = lab()
    raw = C.RawHost(e.port, lab.key)
    try:
        assert raw.arm().result == P.ErrorCode.OK
        raw.send(P.Command(0, 0, u=5.0))
        old_command, old_arm = raw.sent[-1], raw.sent[-2]
        raw.send(P.DisarmCommand(0, 0))
        assert raw.arm().result == P.ErrorCode.OK  # session 2
        raw.send(P.Command(0, 0, u=1.0))
        time.sleep(0.03)
        raw.sock.send(old_command)
        assert raw.reply(P.decode(old_command, lab.key)).code == P.ErrorCode.BAD_SESSION
        raw.sock.send(old_arm)  # its device nonce was spent when session 1 started
        assert raw.reply(P.decode(old_arm, lab.key)).result == P.ErrorCode.BAD_SESSION
        assert status(lab, e).last_u == 1.0
    finally:
        raw.close()


def test_only_the_armed_host_commands_until_it_lets_go(lab):
    e = lab()
    a, b = C.RawHost(e.port, lab.key), C.RawHost(e.port, lab.key)
    try:
        assert a.arm().result == P.ErrorCode.OK
        a.send(P.Command(0, 0, u=1.0))
        assert b.arm().result == P.ErrorCode.NOT_HOST
        b.session = a.session  # even with the session nonce: another address
        assert b.reply(b.send(P.Command(0, 0, u=-6.0))).code == P.ErrorCode.NOT_HOST
        assert b.reply(b.send(P.DisarmCommand(0, 0))).result == P.ErrorCode.NOT_HOST
        assert status(lab, e).last_u == 1.0
        # an authenticated SAFE_STOP is obeyed from anyone (fail safe) and frees the arm
        assert b.reply(b.send(P.SafeStopCommand(0, 0, reason=P.StopReason.USER))).result == P.ErrorCode.OK
        assert status(lab, e).state == P.State.SAFE_STOP
        assert b.arm().result == P.ErrorCode.OK
        assert a.reply(a.send(P.Command(0, 0, u=3.0))).code == P.ErrorCode.BAD_SESSION  # a's session is over
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("limits", [dict(watchdog_ms=0xFFFFFFFF), dict(watchdog_ms=0), dict(watchdog_ms=5000),
                                    dict(u_min=-1e6, u_max=1e6), dict(u_max=500.0), dict(p_mean=0.0),
                                    dict(p_mean=50.0)], ids=str)
def test_unsafe_arm_parameters_are_refused(lab, limits):
    e = lab()
    raw = C.RawHost(e.port, lab.key)
    try:
        assert raw.arm(**limits).result == P.ErrorCode.OUT_OF_RANGE
        raw.send(P.Command(0, 0, u=500.0))
        st = status(lab, e)
        assert st.state == P.State.DISARMED and st.last_u == 0.0
        assert "outside" in e.events("rejected")[-1]["detail"]
    finally:
        raw.close()


def test_driver_and_emulator_refuse_to_run_without_a_key(lab, monkeypatch):
    monkeypatch.delenv(P.KEY_ENV, raising=False)
    monkeypatch.delenv(P.KEY_FILE_ENV, raising=False)
    with pytest.raises(P.RigKeyError, match="no lab key"):
        UdpRig("127.0.0.1", 9)
    with pytest.raises(P.RigKeyError, match="loopback"):
        UdpRig("192.0.2.1", 9, insecure=True)
    boot = C._LEAN
    for extra in ([], ["--insecure", "--host", "0.0.0.0"]):
        p = subprocess.run([sys.executable, "-c", boot, "--port", "0", "--plant", "toy", *extra],
                           capture_output=True, text=True, timeout=30, env={"PATH": "/usr/bin:/bin"})
        assert p.returncode == 2 and ("no lab key" in p.stderr or "loopback" in p.stderr), p.stderr


def test_insecure_mode_on_loopback(tmp_path):
    e = subprocess.Popen([sys.executable, "-c", C._LEAN, "--port", "0", "--plant", "toy", "--insecure",
                          "--max-runtime", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = e.stdout.readline()
        assert "auth=insecure" in line
        port = int(line.split("port=")[1].split()[0])
        with UdpRig("127.0.0.1", port, insecure=True, saturation_time=0.1) as rig:
            rig.arm()
            rig.reset()
            for _ in range(10):
                rig.step(0.5)
        with pytest.raises(ConnectionError):  # the lab key cannot talk to an insecure emulator
            UdpRig("127.0.0.1", port, key=bytes(range(32)), connect_timeout=0.3)
    finally:
        e.kill()
        e.wait()
        e.stdout.close()
        e.stderr.close()


def test_arm_fails_when_nobody_answers(lab):
    e = lab()
    rig = UdpRig("127.0.0.1", e.port, key=lab.key, ack_timeout=0.05, connect_timeout=5.0)
    try:
        e.close()
        with pytest.raises(ConnectionError, match="no ACK"):
            rig.arm()
        assert not rig.armed
    finally:
        rig.close()


def test_unacknowledged_safe_stop_is_reported(lab):
    e = lab("--die-after", "0.3")
    with pytest.warns(StopNotAcknowledged, match="NOT acknowledged.*check the rig") as warned:
        with UdpRig("127.0.0.1", e.port, key=lab.key, saturation_time=0.1, connect_timeout=5.0) as rig:
            rig.arm()
            rig.reset()
            with pytest.raises(SafeStop) as info:
                for _ in range(100):
                    rig.step(0.0)
    assert info.value.reason == StopReason.STALE and info.value.acknowledged is False
    assert "NOT acknowledged" in str(info.value) and rig.last_stop_acknowledged is False
    assert len([w for w in warned if w.category is StopNotAcknowledged]) == 1  # close() does not warn twice


def test_unacknowledged_stop_at_close_warns(lab):
    e = lab()
    rig = UdpRig("127.0.0.1", e.port, key=lab.key, saturation_time=0.1, connect_timeout=5.0)
    rig.arm()
    e.proc.send_signal(signal.SIGSTOP)  # the embedded side hangs: nobody ACKs the stop of close()
    try:
        with pytest.warns(StopNotAcknowledged, match=r"SAFE_STOP sent at close\(\) \(USER\) was NOT acknowledged"):
            rig.close()
    finally:
        e.proc.send_signal(signal.SIGCONT)


def test_evaluate_names_an_unacknowledged_stop_and_warns(lab):
    from anodec import RigError, evaluate

    e = lab()
    rig = UdpRig("127.0.0.1", e.port, key=lab.key, saturation_time=0.1, connect_timeout=5.0)
    try:
        rig.arm()
        with pytest.warns(StopNotAcknowledged, match="controller output nan at sample 29.*NOT acknowledged"):
            with pytest.raises(RigError, match=r"controller output nan at sample 29 .*not sent.*NOT acknowledged by the "
                                               r"embedded side after 3 tries.*check the rig") as info:
                evaluate(rig, C.FreezeThenNaN(e.proc, at=29), [0.2] * 100)
        assert rig.last_stop is not None and rig.last_stop.acknowledged is False
        assert str(rig.last_stop.detail) in str(info.value)
    finally:
        e.proc.send_signal(signal.SIGCONT)
        rig.close()  # the stop is resent; not warned twice (the evaluate() stop has warned)


def test_constant_delay_is_noticed_from_the_command_echo(lab):
    e = lab("--delay", "90")
    with UdpRig("127.0.0.1", e.port, key=lab.key, saturation_time=0.3, connect_timeout=5.0, stale_timeout=0.06,
                max_echo_age=0.06) as rig:  # arrival-based staleness relaxed: the delay must be seen from the echo
        rig.arm()
        with pytest.raises(SafeStop, match="echoes a command sent") as info:
            rig.reset()
            for _ in range(50):
                rig.step(0.0)
    assert info.value.reason == StopReason.LATENCY
    assert info.value.acknowledged is True  # the (90 ms late) ACK to an earlier try counts
    assert status(lab, e).last_stop_reason == StopReason.LATENCY


ON_PATH = ["attack: forged MEASUREMENT seq+1", "attack: replayed MEASUREMENTs (this session)",
           "attack: replayed MEASUREMENTs (earlier session)", "attack: replayed ARM + COMMANDs (earlier session)",
           "embedded side restarts",
           # issue 30: replayed session messages, a flood, the host killed or terminated, an unacknowledged stop
           "attack: replayed HELLO/HEARTBEAT from another address (disarmed)",
           "attack: HELLO/HEARTBEAT/ARM/COMMAND replayed after an emulator restart",
           "flood: 4000 datagrams from another address during a trial", "host killed mid-trial (SIGKILL)",
           "host terminated mid-trial (SIGTERM)", "embedded side frozen, then NaN controller output (run_trial)"]


@pytest.mark.parametrize("name", ON_PATH)
def test_campaign_scenario(name, lab):
    scenario = next(s for s in C.SCENARIOS if s.name == name)
    work = lab.tmp / "work"
    work.mkdir()
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    try:
        out = C.run_scenario(scenario, work, lab.key_file, lab.key)
    finally:
        sys.setswitchinterval(switch)
    assert out.ok, out


_TIMING_STOPS = ("DEADLINES", "STALE", "LATENCY")  # what a loaded machine can cause in a 100 Hz loop


def test_short_campaign_runs_and_prints_the_table(capsys):
    rc = C.main(["--short"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ")]
    assert len(rows) == len(C.SHORT) + 1
    if rc == 0:
        assert f"{len(C.SHORT)} as expected" in out and "| constant delay 90 ms | LATENCY |" in out
        return
    # On a busy CI machine a 100 Hz loop may miss its deadlines: a scenario that expects no stop, or one that
    # expects a timing stop (the 90-ms delay: LATENCY) and got another one first, gets one retry, which must then
    # come out as expected; any other unexpected outcome (an attack that went through) fails at once.
    bad = [[cell.strip() for cell in line.strip("|").split("|")] for line in rows[1:] if "**NO**" in line]
    assert bad and all(stop.split(" ")[0] in _TIMING_STOPS and (expected == "-" or expected in _TIMING_STOPS)
                       for _, stop, *_, expected, _ok, _d in bad), out
    retried = C.run_campaign([name for name, *_ in bad])
    assert all(o.ok for o in retried), C.format_table(retried)


class _LyingDevice:
    """ACKs HELLO and ARM but streams measurements that do not show the arm armed in that session."""

    def __init__(self, key: bytes, stream_session: str) -> None:
        import socket
        import threading

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.port, self.key, self.mode = self.sock.getsockname()[1], key, stream_session
        self.peer, self.session, self.seq = None, 0, 0
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def send(self, msg):
        self.seq += 1
        self.sock.sendto(P.encode(type(msg)(self.seq, time.monotonic_ns(), msg.session, *msg.payload()), self.key),
                         self.peer)

    def run(self):
        next_tick = time.monotonic()
        while not self.done.is_set():
            try:
                data, self.peer = self.sock.recvfrom(P.MAX_DATAGRAM)
                msg = P.decode(data, self.key)
                if isinstance(msg, (P.Hello, P.ArmCommand, P.SafeStopCommand, P.DisarmCommand)):
                    if isinstance(msg, P.ArmCommand):
                        self.session = msg.session
                    self.send(P.Ack(0, 0, msg.session, acked_type=msg.TYPE, acked_seq=msg.seq, nonce=7))
            except (OSError, P.ProtocolError):
                pass
            if self.peer is not None and time.monotonic() >= next_tick:
                next_tick += 0.01
                session = self.session if self.mode == "same" else 0
                self.send(P.Measurement(0, 0, session, phi=0.1, state=P.State.DISARMED))

    def close(self):
        self.done.set()
        self.thread.join(timeout=2)
        self.sock.close()


@pytest.mark.parametrize("stream_session, match", [("same", "shows state 0"), ("zero", "no measurement of the new")])
def test_arm_reflects_what_the_stream_shows(stream_session, match):
    key = bytes(range(50, 82))
    dev = _LyingDevice(key, stream_session)
    try:
        rig = UdpRig("127.0.0.1", dev.port, key=key, ack_timeout=0.05, connect_timeout=2.0)
        try:
            with pytest.raises(ConnectionError, match=match):
                rig.arm()
            assert not rig.armed
        finally:
            rig.close()
    finally:
        dev.close()


def test_replayed_hello_and_heartbeat_do_not_redirect_the_stream(lab):
    e = lab()
    host, attacker = C.RawHost(e.port, lab.key), C.RawHost(e.port, lab.key)  # the attacker only replays bytes
    try:
        ack = host.subscribe()
        assert isinstance(ack, P.Ack) and host.measurements(0.1) > 0
        hello, heartbeat = host.sent[-2:]
        for _ in range(3):
            attacker.sock.send(hello)  # answered with an ACK (a fresh challenge the replayer cannot sign) ...
            attacker.sock.send(heartbeat)  # ... and a heartbeat whose challenge was spent (or is another address's)
        assert attacker.measurements(0.3) == 0 and host.measurements(0.1) > 0
        replayed = [ev for ev in e.events("rejected") if ev["type"] == "HEARTBEAT"]
        assert len(replayed) == 3 and {ev["code"] for ev in replayed} == {"BAD_SESSION"}
        assert len(e.events("subscribe")) == 1
        host.sock.send(heartbeat)  # even from the genuine host's address, the spent challenge does nothing
        assert len(e.events("subscribe")) == 1
        # a session, then the embedded side restarts with the same key: nothing recorded before works again
        assert host.arm().result == P.ErrorCode.OK
        host.send(P.Command(0, 0, u=2.0))
        recorded = list(host.sent)
        port = e.port
        e.close()
        e2 = lab(port=port)
        for d in recorded:
            attacker.sock.send(d)
            host.sock.send(d)
        time.sleep(0.1)
        assert attacker.measurements(0.2) == 0 and host.measurements(0.1) == 0  # the restarted side streams to no one
        st = status(lab, e2)
        assert st.state == P.State.DISARMED and st.last_u == 0.0
        assert not e2.events("subscribe") and not e2.events("session")
    finally:
        host.close()
        attacker.close()


def test_error_replies_are_bounded(lab):
    from anodec.rig.emulator import ERROR_BURST, ERROR_RATE

    e = lab()
    host, stranger = C.RawHost(e.port, lab.key), C.RawHost(e.port, lab.key)
    junk = [b"x", b"ANDC" + bytes(72), P.encode(P.Hello(1, 1, 5), b"a wrong key, but 32 bytes long!!")]
    try:
        for i in range(1500):  # unauthenticated datagrams from an address that is not the host's: no reply at all
            stranger.sock.send(junk[i % 3])
            if i % 50 == 49:
                time.sleep(0.002)  # paced a little, so that the kernel keeps most of them
        assert stranger.measurements(0.3) == 0
        got = 0
        with contextlib.suppress(BlockingIOError):
            stranger.sock.setblocking(False)
            while True:
                got += 1 if stranger.sock.recv(P.MAX_DATAGRAM) else 0
        assert got == 0
        assert isinstance(host.subscribe(), P.Ack)
        t0 = time.monotonic()
        for i in range(1500):  # the same from the host's own address: ERRORs, through the token bucket
            host.sock.send(junk[i % 3])
            if i % 50 == 49:
                time.sleep(0.002)
        errors, deadline = 0, time.monotonic() + 0.5
        while time.monotonic() < deadline:
            ready, _, _ = select.select([host.sock], [], [], 0.05)
            if ready:
                with contextlib.suppress(P.ProtocolError):
                    errors += isinstance(P.decode(host.sock.recv(P.MAX_DATAGRAM), lab.key), P.ErrorReport)
        elapsed = time.monotonic() - t0
        assert 0 < errors <= ERROR_BURST + ERROR_RATE * elapsed + 1, (errors, elapsed)
        st = status(lab, e)
        assert st.rx_bad > 1500 and st.state == P.State.DISARMED  # (the kernel may drop some of a burst)
    finally:
        host.close()
        stranger.close()

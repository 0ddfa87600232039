"""UdpRig against the emulator over loopback: closed loop, safety, faults, recordings.

Every test starts its own emulator subprocess on a free port (``--port 0``) and
kills it in teardown; every loop is bounded.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from anodec.data import RecordingWriter, load_recording
from anodec.rig import RigNotArmed, SafeStop, StopNotAcknowledged, StopReason, UdpRig, UdpRigOptions, check_rig, query_status
from anodec.rig import protocol as P
from anodec.rig import udp as udp_module

ROOT = Path(__file__).resolve().parents[1]
# Subprocesses import anodec.rig without running anodec/__init__.py (which imports torch, ~1.5 s per process):
# a stub parent package keeps each emulator / driver process start well under a second.
LEAN = (f"import sys, types; m = types.ModuleType('anodec'); m.__path__ = [{str(ROOT)!r} + '/anodec']; "
        "sys.modules['anodec'] = m; sys.argv[0] = 'anodec'; ")
KEY = bytes(range(100, 132))  # the test lab key (tests only)
FAST = dict(saturation_time=0.3, connect_timeout=5.0, key=KEY)


class Emu:
    """An emulator subprocess; ``port``, ``log`` (JSON-lines events), ``status()``."""

    def __init__(self, tmp_path: Path, *args: str, plant: str = "toy", port: int = 0, key: bytes | None = KEY) -> None:
        self.log_path = tmp_path / f"emu_{time.monotonic_ns()}.jsonl"
        boot = LEAN + "from anodec.rig.emulator import main; sys.exit(main(sys.argv[1:]))"
        auth = []
        if key is not None:
            key_file = tmp_path / f"key_{time.monotonic_ns()}.hex"
            key_file.write_text(key.hex() + "\n")
            key_file.chmod(0o600)  # a key file others may read is refused
            auth = ["--key-file", str(key_file)]
        cmd = [sys.executable, "-c", boot, "--port", str(port), "--plant", plant, "--max-runtime", "60",
               "--idle-exit", "30", "--log", str(self.log_path), *auth, *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        ready, _, _ = select.select([self.proc.stdout], [], [], 30)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith("READY"):
            self.close()
            raise RuntimeError(f"emulator did not start: {line!r}")
        self.port = int(line.split("port=")[1].split()[0])

    def status(self) -> P.Status:
        for _ in range(5):
            st = query_status("127.0.0.1", self.port, timeout=0.3, key=KEY)
            if st is not None:
                return st
        raise AssertionError("emulator does not answer STATUS_REQUEST")

    def events(self, kind: str | None = None) -> list[dict]:
        if not self.log_path.exists():
            return []
        ev = [json.loads(x) for x in self.log_path.read_text().splitlines() if x.strip()]
        return [e for e in ev if kind is None or e["event"] == kind]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.proc.stdout.close()
        self.proc.stderr.close()


@pytest.fixture
def emu(tmp_path):
    started: list[Emu] = []

    def start(*args: str, plant: str = "toy", **kw) -> Emu:
        e = Emu(tmp_path, *args, plant=plant, **kw)
        started.append(e)
        return e

    yield start
    for e in started:
        e.close()


def pi_controller(kp=2.0, ki=30.0, dt=0.01):
    state = {"i": 0.0}

    def step(phi, ref):
        e = ref - phi
        state["i"] += ki * e * dt
        return float(np.clip(kp * e + state["i"], -6, 6))

    return step


def run(rig, n, ref=0.3, controller=None, sleep=0.0):
    controller = controller or pi_controller()
    phi = rig.reset()
    phis = [phi]
    for _ in range(n - 1):
        if sleep:
            time.sleep(sleep)
        phi = rig.step(controller(phi, ref))
        phis.append(phi)
    return np.array(phis)


def expect_stop(rig, reason, n=300, **kw) -> tuple[SafeStop, float]:
    t = time.monotonic()
    with pytest.raises(SafeStop) as info:
        run(rig, n, **kw)
    assert info.value.reason == reason, info.value
    assert not rig.armed
    return info.value, time.monotonic() - t


def only_recording(tmp_path):
    csvs = sorted((tmp_path / "rec").rglob("*.csv"))
    csvs = [c for c in csvs if not c.name.endswith(".partial.csv")]
    assert len(csvs) == 1, csvs
    return load_recording(csvs[0])


# -- nominal ------------------------------------------------------------------------------------------
@pytest.mark.rig
def test_closed_loop_trial_real_time_on_twin(emu, tmp_path):
    e = emu("--setup", "1", plant="twin")
    n = 150
    with UdpRig("127.0.0.1", e.port, setup=1, recorder=tmp_path / "rec", stale_timeout=0.06,
                max_missed_deadlines=50, **FAST) as rig:
        check_rig(rig)
        rig.arm()
        t = time.monotonic()
        phis = run(rig, n, ref=0.2)
        elapsed = time.monotonic() - t
        stats = rig.trial_stats()
    assert (n - 1) * 0.01 + 0.3 - 0.02 < elapsed < (n - 1) * 0.01 + 0.3 + 0.5
    assert stats.n == n - 1 and stats.median_period_error_s < 1e-3
    print(f"\njitter on this machine: {stats}")
    assert phis[0] > 0.5  # saturated start
    assert abs(phis[-20:].mean() - 0.2) < 0.2
    rec = only_recording(tmp_path)
    assert rec.meta["interrupted"] is False and rec.meta["interrupt_reason"] is None
    assert rec.n_samples == n and rec.meta["simulated"] is True and rec.meta["source"] == "rig"
    np.testing.assert_allclose(rec.phi, phis, atol=1e-6)
    assert np.all(np.diff(rec["meas_seq"]) >= 0)
    assert rec.meta["jitter"]["n"] == n - 1
    st = e.status()
    assert st.state == P.State.SAFE_STOP and st.last_stop_reason == StopReason.USER  # close() stopped it


@pytest.mark.rig
def test_arming_required(emu):
    e = emu()
    with UdpRig("127.0.0.1", e.port, **FAST) as rig:
        with pytest.raises(RigNotArmed, match="arm"):
            rig.reset()
        with pytest.raises(RigNotArmed, match="arm"):
            rig.step(0.0)
        rig.arm()
        with pytest.raises(RigNotArmed, match="reset"):
            rig.step(0.0)
        assert e.status().commands == 0  # nothing was sent before arming
        rig.reset()
        rig.step(1.0)
        assert e.status().state == P.State.ARMED


def test_no_emulator_connection_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound but silent
        with pytest.raises(ConnectionError, match="no measurement"):
            UdpRig("127.0.0.1", port, connect_timeout=0.2, key=KEY)


def test_bad_parameters():
    with pytest.raises(ValueError, match="u_min"):
        UdpRig(u_min=5, u_max=1, key=KEY)
    with pytest.raises(ValueError, match="stop_action"):
        UdpRig(stop_action="explode", key=KEY)
    with pytest.raises(ValueError, match="setup"):
        UdpRig(setup=1.5, key=KEY)
    with pytest.raises(ValueError, match="limits has unknown keys"):
        UdpRig(limits={"dtt": 0.01}, key=KEY)
    with pytest.raises(ValueError, match="watchdog"):  # bounded on the host side too
        UdpRig(watchdog=0xFFFFFFFF / 1000, key=KEY)
    with pytest.raises(ValueError, match="hardware limits"):
        UdpRig(u_min=-1e6, u_max=1e6, key=KEY)


@pytest.mark.rig
def test_options_value_and_keywords_configure_the_driver_alike(emu, tmp_path):
    e = emu()
    kw = dict(setup=2, dt=0.02, limits={"u_max": 5.0}, stale_timeout=0.05, max_missed_deadlines=20, rate_limit=50.0,
              angle_limits=(-1.2, 1.2), stop_action="vent", command_mode="pressures", meta={"lab": "B"},
              recorder=tmp_path / "rec", **FAST)
    seen = []
    for how in ({**kw}, {"options": UdpRigOptions(**kw)}):
        with UdpRig("127.0.0.1", e.port, **how) as rig:
            seen.append((rig.options, rig._config_meta(), rig.miss_tolerance, rig.saturation_u, rig.spin_ns,
                         rig.ack_timeout, rig.recorder.directory.parent if rig.recorder else None))
    assert seen[0] == seen[1]
    options, meta, miss_tolerance, saturation_u, *_ = seen[0]
    assert options == UdpRigOptions(**kw)
    assert (meta["dt"], meta["u_max"], meta["max_echo_age"], meta["lab"]) == (0.02, 5.0, 0.05 + 5 * 0.02, "B")
    assert (miss_tolerance, saturation_u) == (0.01, 5.0)


@pytest.mark.rig
def test_clip_and_rate_limit(emu, tmp_path):
    e = emu()
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", rate_limit=100.0, **FAST) as rig:
        rig.arm()
        rig.reset()
        for u in [-50.0] * 20 + [np.float32(50.0)] * 20:
            rig.step(u)
    rec = only_recording(tmp_path)
    u = rec.u[:-1]
    assert u.min() == -6.0 and u.max() == 6.0
    assert np.all(np.abs(np.diff(np.r_[6.0, u])) <= 100.0 * 0.01 + 1e-6)
    assert rec["limited"][:-1].all()
    sent = [c["u"] for c in e.events("command")]
    assert max(abs(x) for x in sent) <= 6.0


# -- faults -------------------------------------------------------------------------------------------------
@pytest.mark.rig
@pytest.mark.parametrize("fault", ["--stale-after", "--die-after"])
def test_stale_or_dead_embedded_side_stops_fast(emu, tmp_path, fault):
    e = emu(fault, "0.6")
    dead = fault == "--die-after"  # nobody ACKs the stop: the driver warns
    with pytest.warns(StopNotAcknowledged, match="NOT acknowledged") if dead else contextlib.nullcontext():
        with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", **FAST) as rig:
            rig.arm()
            err, elapsed = expect_stop(rig, StopReason.STALE)
    # reaction: detected at the first deadline after the newest sample got older than stale_timeout,
    # i.e. at most stale_timeout + one period (+ scheduling slack) after the last fresh sample
    age_ms = float(err.detail.split("no new measurement for ")[1].split(" ms")[0])
    assert 30.0 < age_ms < 30.0 + 10.0 + 15.0
    assert 0.6 - 0.05 < elapsed < 0.6 + 0.3  # fault starts 0.6 s after ARM (ARM is sent at the start of reset)
    rec = only_recording(tmp_path)
    assert rec.meta["interrupted"] is True and rec.meta["interrupt_reason"].startswith("stale")
    assert 20 < rec.n_samples < 40
    if fault == "--die-after":
        assert e.proc.wait(timeout=5) == 3
    else:
        st = e.status()
        assert st.safe_stops >= 1 and st.last_stop_reason == StopReason.STALE and st.state == P.State.SAFE_STOP


@pytest.mark.rig
def test_packet_loss_tolerated_then_stale(emu, tmp_path):
    e = emu("--loss", "10", "--seed", "3")
    with UdpRig("127.0.0.1", e.port, stale_timeout=0.05, max_missed_deadlines=50, **FAST) as rig:
        rig.arm()
        run(rig, 100)
        assert rig.counters["measurements"] < 0.97 * (0.3 + 1.0) * 100
    e2 = emu("--loss", "80", "--seed", "3")
    with UdpRig("127.0.0.1", e2.port, **FAST) as rig:
        rig.arm()
        with pytest.raises(SafeStop) as info:
            run(rig, 200)
        assert info.value.reason == StopReason.STALE


@pytest.mark.rig
def test_duplicates_reordering_delay_jitter_garbage_tolerated(emu, tmp_path):
    e = emu("--duplicate", "30", "--reorder", "20", "--delay", "3", "--jitter", "4", "--garbage", "20")
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", stale_timeout=0.05, max_missed_deadlines=50,
                **FAST) as rig:
        rig.arm()
        run(rig, 100)
        c = rig.counters
        assert c["duplicates"] > 0 and c["reordered"] > 0 and c["bad"] > 0
    rec = only_recording(tmp_path)
    assert not rec.meta["interrupted"]
    assert np.all(np.diff(rec["meas_seq"]) >= 0)  # never went back to an older sample
    assert rec.meta["counters"]["bad"] > 0


@pytest.mark.rig
def test_large_jitter_stops(emu):
    e = emu("--jitter", "80")
    with UdpRig("127.0.0.1", e.port, **FAST) as rig:
        rig.arm()
        with pytest.raises(SafeStop) as info:
            run(rig, 200)
        assert info.value.reason == StopReason.STALE


@pytest.mark.rig
def test_frozen_sensor_stops(emu, tmp_path):
    e = emu("--freeze-after", "0.6")
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", frozen_timeout=0.2, **FAST) as rig:
        rig.arm()
        _, elapsed = expect_stop(rig, StopReason.FROZEN)
    assert 0.6 + 0.2 - 0.05 < elapsed < 0.6 + 0.2 + 0.15
    assert only_recording(tmp_path).meta["interrupt_reason"].startswith("frozen")
    assert e.status().last_stop_reason == StopReason.FROZEN


@pytest.mark.rig
def test_nan_measurement_stops(emu, tmp_path):
    e = emu("--nan-after", "0.6")
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", **FAST) as rig:
        rig.arm()
        _, elapsed = expect_stop(rig, StopReason.NONFINITE)
    assert elapsed < 0.6 + 0.03 + 0.1
    rec = only_recording(tmp_path)  # saved, all finite; the NaN is quoted in the reason
    assert rec.meta["interrupted"] and "nan" in rec.meta["interrupt_reason"]
    assert e.status().last_stop_reason == StopReason.NONFINITE


@pytest.mark.rig
def test_nan_command_stops_and_is_never_sent(emu):
    e = emu()
    with UdpRig("127.0.0.1", e.port, **FAST) as rig:
        rig.arm()
        rig.reset()
        rig.step(1.0)
        with pytest.raises(SafeStop, match="command u=nan") as info:
            rig.step(math.nan)
        assert info.value.reason == StopReason.NONFINITE
        with pytest.raises(RigNotArmed, match="nonfinite"):
            rig.reset()
        rig.arm()  # explicit re-arm goes on
        rig.reset()
        rig.step(0.0)
    assert all(math.isfinite(c["u"]) for c in e.events("command"))
    assert [s["reason"] for s in e.events("safe_stop")][:1] == [int(StopReason.NONFINITE)]


@pytest.mark.rig
def test_angle_limit_stops(emu, tmp_path):
    e = emu()
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", angle_limits=(-1.1, 0.5), saturation_u=0.0,
                **FAST) as rig:
        rig.arm()
        err, elapsed = expect_stop(rig, StopReason.ANGLE_LIMIT, controller=lambda phi, ref: 6.0)
        assert "angle_limits" in str(err)
    assert elapsed < 0.3 + 0.6
    assert e.status().last_stop_reason == StopReason.ANGLE_LIMIT
    phi = only_recording(tmp_path).phi  # the offending sample is recorded too (within the format's margin)
    assert phi[-1] > 0.5 and phi[:-1].max() <= 0.5


@pytest.mark.rig
def test_missed_deadlines_stop(emu, tmp_path):
    e = emu()
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", max_missed_deadlines=3, **FAST) as rig:
        rig.arm()
        err, _ = expect_stop(rig, StopReason.DEADLINES, sleep=0.02)
        assert "4 missed deadlines" in str(err)
    rec = only_recording(tmp_path)
    assert rec.n_samples == 5 and rec["overrun"][1:].min() > 0.005
    assert e.status().last_stop_reason == StopReason.DEADLINES


@pytest.mark.rig
def test_embedded_watchdog_stop_is_reported(emu):
    e = emu()
    with UdpRig("127.0.0.1", e.port, watchdog=0.05, **FAST) as rig:
        rig.arm()
        rig.reset()
        time.sleep(0.2)  # host "hangs": the embedded side stops by itself
        with pytest.raises(SafeStop) as info:
            rig.step(0.0)
        assert info.value.reason == StopReason.WATCHDOG
    assert e.events("stop")[0]["reason"] == "WATCHDOG"


# -- exit paths: exception, Ctrl-C, process exit --------------------------------------------------------------
@pytest.mark.rig
def test_exception_in_user_code_context_manager(emu, tmp_path):
    e = emu()
    with pytest.raises(ZeroDivisionError):
        with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", stop_action="vent", **FAST) as rig:
            rig.arm()
            rig.reset()
            for k in range(30):
                rig.step(1.0 / (20 - k))
    st = e.status()
    assert st.state == P.State.VENTED and st.vents == 1 and st.last_stop_reason == StopReason.EXCEPTION
    rec = only_recording(tmp_path)
    assert rec.meta["interrupted"] and "ZeroDivisionError" in rec.meta["interrupt_reason"]
    assert rec.n_samples == 21


def _failing_wait(exc: BaseException, before=None):
    """A stand-in for ``anodec.rig.udp.wait_until`` that raises ``exc`` (after calling ``before``)."""
    def wait_until(*args, **kw):
        if before is not None:
            before()
        raise exc
    return wait_until


@pytest.mark.rig
@pytest.mark.parametrize("where", ["reset", "step"])
@pytest.mark.parametrize("exc, reason, detail", [
    (KeyboardInterrupt(), StopReason.KEYBOARD_INTERRUPT, "Ctrl-C during {}()"),
    (KeyboardInterrupt("SIGTERM"), StopReason.KEYBOARD_INTERRUPT, "SIGTERM during {}()"),
    (OSError("link down"), StopReason.EXCEPTION, "exception during {}(): OSError('link down')"),
])
def test_interrupt_or_exception_inside_reset_or_step_stops_the_plant(emu, tmp_path, monkeypatch, where, exc, reason,
                                                                     detail):
    e = emu()
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", **FAST) as rig:
        rig.arm()
        if where == "step":
            rig.reset()
        monkeypatch.setattr(udp_module, "wait_until", _failing_wait(exc))  # while waiting for the next deadline
        with pytest.raises(type(exc)) as info:
            rig.reset() if where == "reset" else rig.step(1.0)
        monkeypatch.undo()
        assert info.value is exc  # propagates unchanged, after the stop
        assert not rig.armed and rig.counters["safe_stops"] == 1
        assert rig.last_stop is not None and (rig.last_stop.reason, rig.last_stop.detail) == (reason, detail.format(where))
    st = e.status()
    assert st.safe_stops == 1 and st.last_stop_reason == reason and st.state == P.State.SAFE_STOP
    if where == "reset":  # stopped during saturation: the trial had no row yet, nothing is saved
        assert not list((tmp_path / "rec").rglob("*.csv"))
        return
    rec = only_recording(tmp_path)
    assert rec.meta["interrupted"] and rec.meta["interrupt_reason"] == f"{reason.name.lower()}: {detail.format(where)}"


@pytest.mark.rig
@pytest.mark.parametrize("where, stops", [("reset", 0), ("step", 1)])
def test_exception_once_disarmed_stops_again_only_in_step(emu, monkeypatch, where, stops):
    """An exception raised after the driver disarmed itself (a stop that failed half way): reset() sends no second
    stop, step() does."""
    e = emu()
    with UdpRig("127.0.0.1", e.port, **FAST) as rig:
        rig.arm()
        if where == "step":
            rig.reset()
        monkeypatch.setattr(udp_module, "wait_until", _failing_wait(OSError("x"), lambda: setattr(rig, "_armed", False)))
        with pytest.raises(OSError):
            rig.reset() if where == "reset" else rig.step(1.0)
        monkeypatch.undo()
        assert rig.counters["safe_stops"] == stops


@pytest.mark.rig
@pytest.mark.parametrize("where", ["reset", "step"])
def test_unacknowledged_stop_on_ctrl_c_warns_at_the_callers_line(emu, monkeypatch, where):
    e = emu()
    with UdpRig("127.0.0.1", e.port, **FAST) as rig:
        rig.arm()
        if where == "step":
            rig.reset()
        monkeypatch.setattr(udp_module, "wait_until", _failing_wait(KeyboardInterrupt()))
        monkeypatch.setattr(rig, "_send_stop", lambda reason: False)  # nobody ACKs the stop
        with pytest.warns(StopNotAcknowledged, match="Ctrl-C during") as warned, pytest.raises(KeyboardInterrupt):
            rig.reset() if where == "reset" else rig.step(1.0)
        monkeypatch.undo()  # close() then sends a real stop
    assert [w.filename for w in warned] == [__file__]


DRIVER_SCRIPT = """
import signal, sys, time
# A shell without job control starts background jobs with SIGINT ignored, and children inherit
# that; restore Python's handler so the test sees what a user's Ctrl-C does.
signal.signal(signal.SIGINT, signal.default_int_handler)
from anodec.rig import UdpRig
mode, port, rec = sys.argv[1], int(sys.argv[2]), sys.argv[3]
rig = UdpRig("127.0.0.1", port, recorder=rec, saturation_time=0.2, connect_timeout=5.0, key=bytes.fromhex(sys.argv[4]),
             stale_timeout=0.06, max_missed_deadlines=50)  # exit paths under test, not timing on a loaded machine
rig.arm()
rig.reset()
print("RUNNING", flush=True)
for k in range({n}):
    rig.step(2.0)
    if mode == "raise" and k == 20:
        raise ValueError("user bug")
"""


@pytest.mark.rig
@pytest.mark.parametrize("mode, reason", [("sigint", StopReason.KEYBOARD_INTERRUPT),
                                          ("sigterm", StopReason.KEYBOARD_INTERRUPT), ("raise", StopReason.EXCEPTION),
                                          ("exit", StopReason.EXIT), ("sigkill", StopReason.WATCHDOG)])
def test_process_paths_send_safe_stop(emu, tmp_path, mode, reason):
    e = emu()
    script = tmp_path / "driver.py"
    script.write_text(DRIVER_SCRIPT.format(n=500 if mode.startswith("sig") else 40))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", LEAN + f"exec(open({str(script)!r}).read())", mode, str(e.port), str(tmp_path / "rec"), KEY.hex()],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        ready, _, _ = select.select([p.stdout], [], [], 20)
        if not (ready and p.stdout.readline().startswith("RUNNING")):
            p.kill()
            pytest.fail(f"driver script did not start: {p.communicate(timeout=10)[1][-3000:]}")
        if mode.startswith("sig"):
            time.sleep(0.3)
            p.send_signal({"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sigkill": signal.SIGKILL}[mode])
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
        p.stdout.close()
        p.stderr.close()
    assert (p.returncode == 0) == (mode == "exit"), err
    if mode in ("sigint", "sigterm", "sigkill"):  # ended as by that signal (a shell shows 128 + N), after the stop
        assert p.returncode == -{"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sigkill": signal.SIGKILL}[mode], err
    if mode == "sigkill":  # nothing ran on the host: the embedded watchdog stops the arm, the partial file survives
        time.sleep(0.2)
        st = e.status()
        assert st.state == P.State.SAFE_STOP and st.last_stop_reason == StopReason.WATCHDOG
        (partial,) = (tmp_path / "rec").rglob("*.partial.csv")
        stem = str(partial).removesuffix(".partial.csv")
        rec = load_recording(RecordingWriter.recover(stem))
        assert rec.meta["interrupted"] and 10 < rec.n_samples < 60
        return
    st = e.status()
    assert st.safe_stops == 1 and st.last_stop_reason == reason and st.state == P.State.SAFE_STOP
    rec = only_recording(tmp_path)
    if mode == "exit":
        assert rec.meta["interrupted"] is False and rec.n_samples == 41
    else:
        assert rec.meta["interrupted"] is True
        assert rec.meta["interrupt_reason"].startswith(reason.name.lower())
        if mode == "sigterm":  # handled like Ctrl-C, and named
            assert "SIGTERM" in rec.meta["interrupt_reason"]


@pytest.mark.rig
def test_consecutive_trials_pressure_mode_and_naming(emu, tmp_path):
    e = emu()
    with UdpRig("127.0.0.1", e.port, recorder=tmp_path / "rec", command_mode="pressures", p_mean=3.0,
                stale_timeout=0.06, max_missed_deadlines=50, watchdog=0.5, **FAST) as rig:  # naming under test, not timing
        rig.arm()
        rig.recorder.name_next("probe_0", meta={"purpose": "probing"})
        run(rig, 20)
        run(rig, 30)  # reset() ends the first trial as complete
        assert rig.end_trial() is not None and rig.end_trial() is None
    d = rig.recorder.directory
    a, b = load_recording(d / "probe_0"), load_recording(d / "trial_001")
    assert (a.n_samples, b.n_samples) == (20, 30) and a.meta["purpose"] == "probing"
    assert not a.meta["interrupted"] and not b.meta["interrupted"]
    cmds = [c for c in e.events("command") if c["mode"] == 1]
    assert cmds and all(abs(c["p_d1"] - c["p_d2"] - c["u"]) < 1e-5 and abs(c["p_d1"] + c["p_d2"] - 6) < 1e-5
                        for c in cmds)


@pytest.mark.rig
def test_emulator_survives_malformed_datagrams(emu):
    e = emu()
    good = P.encode(P.Heartbeat(1, 1), KEY)
    junk = [b"", b"x", b"\x00" * 200, good[:-1], good[:4] + b"\x09" + good[5:], good[:-1] + b"\x00", b"ANDC" + b"\x01" * 30]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.5)
        s.connect(("127.0.0.1", e.port))
        # subscribe (HELLO -> challenge -> HEARTBEAT): malformed datagrams are answered only from the host's address
        s.send(P.encode(P.Hello(1, 1, 77), KEY))
        ack = P.decode(s.recv(P.MAX_DATAGRAM), KEY)
        s.send(P.encode(P.Heartbeat(2, 2, 77, challenge=ack.nonce), KEY))
        while not isinstance(P.decode(s.recv(P.MAX_DATAGRAM), KEY), P.Measurement):
            pass
        for j in junk:
            s.send(j)
        replies = []
        deadline = time.monotonic() + 0.5
        while len(replies) < len(junk) and time.monotonic() < deadline:
            try:
                r = P.decode(s.recv(P.MAX_DATAGRAM), KEY)
            except TimeoutError:
                break
            if not isinstance(r, P.Measurement):  # the stream goes on meanwhile
                replies.append(r)
    assert len(replies) == len(junk) and all(isinstance(r, P.ErrorReport) for r in replies)
    assert {P.ErrorCode(r.code) for r in replies} >= {P.ErrorCode.BAD_LENGTH, P.ErrorCode.BAD_VERSION, P.ErrorCode.BAD_MAC}
    st = e.status()
    assert st.rx_bad == len(junk) and st.state == P.State.DISARMED
    with UdpRig("127.0.0.1", e.port, **FAST) as rig:  # still serves
        rig.arm()
        run(rig, 10)


def test_jitter_stats():
    from anodec.rig import jitter_stats

    d = np.arange(101) * 10_000_000
    t = d.copy()
    t[50] += 6_000_000  # one sample 6 ms late
    st = jitter_stats(t, d, 0.01, 0.005)
    assert st.n == 100 and st.missed_deadlines == 1 and st.median_period_error_s == 0.0
    assert abs(st.max_period_error_s - 0.006) < 1e-12 and abs(st.max_overrun_s - 0.006) < 1e-12


# -- design() against the emulator ------------------------------------------------------------------------------
@pytest.mark.rig  # ~12 s (7 real-time trials of 0.8 s plus tiny trainings): not marked slow, so `make test` runs it
def test_design_and_evaluate_against_emulator(emu, tmp_path):
    design_mod = pytest.importorskip("anodec.pipeline", reason="anodec.pipeline is not importable")
    if not hasattr(design_mod, "design"):
        pytest.skip("anodec.pipeline.design does not exist")
    e = emu("--setup", "1", plant="twin")
    with UdpRig("127.0.0.1", e.port, setup=1, recorder=tmp_path / "rec", stale_timeout=0.06, max_missed_deadlines=50,
                **FAST) as rig:
        rig.arm()
        result = design_mod.design(rig, seed=0, recipe="paper", model_steps=3, controller_steps=2, trial_duration=0.5, progress=False,
                                   backend="torch")
        trial = design_mod.evaluate(rig, result.controller, np.full(50, 0.3))
    assert trial.phi.shape == (50,) and np.isfinite(trial.rmse_deg)
    recs = sorted(p for p in (tmp_path / "rec").rglob("*.csv"))
    assert len(recs) == 7
    for p in recs:
        r = load_recording(p)
        assert not r.meta["interrupted"] and r.n_samples == 50

"""The background compile of the model backward and closed-loop kernels (``scheduler._prefetch_closed_loop``).

With an empty, writable numba cache it runs in a separate process that fills
the cache, and the foreground's first model backward and first closed loop
wait for it and load the kernels; with the kernels cached, or no writable
cache, a thread does the closed loop's work.
Each case runs in a subprocess with its own ``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from anodec import kernels
from anodec._engine import entries, scheduler

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json
import torch
from anodec import kernels
from anodec._engine import scheduler
before = scheduler._closed_loop_cached(torch.float32, 50)
scheduler._prefetch_closed_loop(torch.float32)
procs = len(scheduler._PREFETCH_PROCS)
kernels._warm_closed_loop(torch.float32, 50)  # the foreground's first closed loop of that layout
scheduler._join_prefetch()
print(json.dumps({"cached_before": before, "procs": procs, "log": scheduler._PREFETCH_LOG,
                  "cached_after": scheduler._closed_loop_cached(torch.float32, 50)}))
"""


MODEL_CHILD = r"""
import hashlib, json
import torch
from anodec import kernels
from anodec._engine import scheduler
torch.set_num_threads(1)
g = torch.Generator().manual_seed(0)
params = [(0.3 * torch.randn(*s, generator=g)).requires_grad_() for s in ((9, 10), (9,), (1, 9), (1,))]
u = torch.randn(5, 300, generator=g)
digest = hashlib.sha256()
for _ in range(3):  # a model's first training steps
    phi = kernels.model_rollout(*params, u, 0.01)
    for grad in torch.autograd.grad((phi * phi).mean(), params):
        digest.update(grad.numpy().tobytes())
log = list(scheduler._PREFETCH_LOG)
scheduler._join_prefetch()
print(json.dumps({"digest": digest.hexdigest(), "log": log}))
"""


def _run(cache: Path, mode: str = "1", child: str = CHILD) -> tuple[dict, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), OMP_NUM_THREADS="1", NUMBA_DEBUG_CACHE="1",
               ANODEC_KERNEL_PREFETCH=mode,
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", child], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stdout + proc.stderr


def test_cold_cache_compiles_in_a_process_and_the_foreground_loads(tmp_path):
    cache = tmp_path / "numba-cache"
    cold, log = _run(cache)
    assert cold["cached_before"] is False
    assert cold["procs"] == 1, "an empty writable cache must start a compile process"
    # the foreground's closed loop came at once, while the process was on the backward (it compiles it first):
    # the foreground compiled the forward itself, loaded the backward the process saved, then stopped it
    (kind, how, _, rc), (kind2, how2, seconds, rc2) = [tuple(e) for e in cold["log"]]
    assert (kind, how, rc) == ("torch.float32", "foreground: closed-loop forward", 0)
    assert (kind2, how2) == ("torch.float32", "process") and rc2 in (0, -9) and seconds > 0
    assert cold["cached_after"] is True
    saved = [line for line in log.splitlines() if "data saved to" in line]
    assert any("cl_fwd" in line for line in saved) and not any("cl_bwd" in line for line in saved)
    assert any("data loaded from" in line and "cl_bwd" in line for line in log.splitlines())
    # ANODEC_KERNEL_PREFETCH=process: the foreground compiles nothing, it loads both entry points
    only, log = _run(tmp_path / "numba-cache-process", "process")
    assert only["procs"] == 1 and [tuple(e)[1:4:2] for e in only["log"]] == [("process", 0)]
    assert log.count("data saved to") == 0 and log.count("data loaded from") >= 2
    # filled cache: no process, a thread loads them
    warm, log = _run(cache)
    assert warm["cached_before"] is True and warm["procs"] == 0
    assert [e[1] for e in warm["log"]] == ["thread"]
    assert log.count("data saved to") == 0
    # ANODEC_KERNEL_PREFETCH=thread: always the thread; =0: no prefetch at all
    thread, _ = _run(cache, "thread")
    assert thread["procs"] == 0 and [e[1] for e in thread["log"]] == ["thread"]
    off, _ = _run(cache, "0")
    assert off["procs"] == 0 and off["log"] == []


def test_a_bad_prefetch_mode_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("ANODEC_KERNEL_PREFETCH", "yes")
    with pytest.raises(ValueError, match=r"ANODEC_KERNEL_PREFETCH='yes': expected one of 1, process, thread, 0"):
        scheduler._prefetch_mode()
    monkeypatch.setenv("ANODEC_KERNEL_PREFETCH", "process")
    assert scheduler._prefetch_mode() == "process"


def test_cold_model_backward_compiles_in_the_process(tmp_path):
    """A model's first training forward pass starts the compile process, which compiles the model's backward
    entry point first (while the foreground compiles the forward one); the foreground's first backward pass
    waits for it and loads it, and the gradients are bit for bit those of an in-process compile."""
    process, log = _run(tmp_path / "cache-process", child=MODEL_CHILD)
    saved = [line for line in log.splitlines() if "data saved to" in line]
    assert saved and not any("model_bwd" in line for line in saved), "the foreground must not compile the backward"
    assert any("data loaded from" in line and "model_bwd" in line for line in log.splitlines())
    (kind, how, seconds, rc), = [tuple(e) for e in process["log"]]
    assert (kind, how, rc) == ("torch.float32", "process: model backward", 0) and seconds > 0
    alone, log = _run(tmp_path / "cache-alone", "0", child=MODEL_CHILD)
    assert any("data saved to" in line and "model_bwd" in line for line in log.splitlines())
    assert alone["log"] == [] and alone["digest"] == process["digest"]


def test_compile_process_compiles_the_foregrounds_specialisations():
    """``entries.compile_entries`` (what the compile process runs) calls the entry points with exactly the types
    the autograd functions pass: after the torch path compiled them, it adds no new specialisation."""
    g = torch.Generator().manual_seed(0)
    mp = [(0.3 * torch.randn(*s, generator=g)).requires_grad_() for s in ((3, 4), (3,), (1, 3), (1,))]
    cp = [(0.3 * torch.randn(*s, generator=g)).requires_grad_() for s in ((2, 4), (2,), (1, 2), (1,))]
    kernels.model_rollout(*mp, torch.randn(5, 6, generator=g), 0.01).sum().backward()
    for batch in (16, 50):
        phi, u = kernels.closed_loop_rollout(*mp, *cp, torch.rand(batch, 6, generator=g), 0.01, -1.0, 1.0)
        (phi.sum() + u.sum()).backward()
    before = {key: list(fn.signatures) for key, fn in entries._ENTRIES.items()}
    entries.compile_entries(["mf", "mb"], "float32", 5)
    for batch in (16, 50):
        entries.compile_entries(["cf", "cb"], "float32", batch)
    assert {key: list(fn.signatures) for key, fn in entries._ENTRIES.items()} == before


def test_the_compile_process_starts_without_torch(tmp_path):
    """The compile process's program imports the engine alone (not ``anodec/__init__``): with torch unimportable it
    still compiles a job and reports it."""
    code = "import sys\nsys.modules['torch'] = None\n" + entries.CHILD_PROGRAM
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT / "anodec"), "mf:float32:5"], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert proc.stdout.split() == ["mf:float32:5"]


def test_no_process_without_a_writable_cache(monkeypatch):
    monkeypatch.setattr(scheduler, "_writable", lambda folder: False)
    assert scheduler._spawn_prefetch(torch.float32, 50) is None
    monkeypatch.setattr(scheduler.sys, "executable", "")
    assert scheduler._spawn_prefetch(torch.float32, 50) is None


def test_robust_layout_hint(monkeypatch):
    """Inside ``_prefetch_for(16)`` (the robust recipe's batch) the prefetch prepares the 8-lane layout."""
    asked = []
    monkeypatch.setenv("ANODEC_KERNEL_PREFETCH", "1")
    monkeypatch.setattr(scheduler, "_PREFETCHED", set())
    monkeypatch.setattr(scheduler, "_NO_PROCESS", set())
    monkeypatch.setattr(scheduler, "_PREFETCH_PROCS", {})
    monkeypatch.setattr(scheduler, "_closed_loop_cached", lambda td, batch: False)
    monkeypatch.setattr(scheduler, "_spawn_prefetch", lambda td, batch, model_batch=None: asked.append(batch) or "proc")
    with scheduler._prefetch_for(16):
        scheduler._prefetch_closed_loop(torch.float32, early=True)  # a model's first training forward pass
        scheduler._prefetch_closed_loop(torch.float32)  # its first backward: once per (dtype, layout)
    scheduler._prefetch_closed_loop(torch.float32)  # outside: the paper recipe's batch, another layout
    assert asked == [16, 50]
    assert set(scheduler._PREFETCH_PROCS) == {(torch.float32, 8), (torch.float32, 64)}
    assert scheduler._PREFETCH_BATCH == 50


class _Hung:
    """A stand-in for a compile process that never ends."""

    def __init__(self):
        self.killed = False

    def has(self, job):
        return False

    def wait(self, timeout=None):
        if self.killed:
            return -9
        raise subprocess.TimeoutExpired("compile", timeout)

    def wait_job(self, job, timeout):
        return False

    def kill(self):
        self.killed = True


def test_a_hung_compile_process_is_stopped(monkeypatch):
    monkeypatch.setattr(scheduler, "_PREFETCH_TIMEOUT_S", 0.01)
    for wait in (lambda key: scheduler._await_closed_loop(key, False), lambda key: scheduler._join_prefetch()):
        hung = _Hung()
        entry = scheduler._ClosedLoopCompile(hung, 0.0, "cf:float32:50", "cb:float32:50")
        monkeypatch.setattr(scheduler, "_PREFETCH_PROCS", {(torch.float32, 64): entry})
        monkeypatch.setattr(scheduler, "_PREFETCH_LOG", [])
        wait((torch.float32, 64))
        assert hung.killed and scheduler._PREFETCH_PROCS == {}
        assert scheduler._PREFETCH_LOG[-1][1] == "process" and scheduler._PREFETCH_LOG[-1][3] in (-9, -1)


def test_a_model_backward_compile_that_never_reports_is_stopped(monkeypatch):
    """If the compile process ends or times out without the model backward, it is stopped and logged as not
    done (-1); the foreground then compiles the backward itself."""
    hung = _Hung()
    monkeypatch.setattr(scheduler, "_MODEL_PROCS", {(torch.float32, 8): (hung, "mb:float32:5", 0.0)})
    monkeypatch.setattr(scheduler, "_PREFETCH_LOG", [])
    scheduler._await_model_backward((torch.float32, 8))
    assert hung.killed and scheduler._MODEL_PROCS == {}
    assert scheduler._PREFETCH_LOG[-1][1] == "process: model backward" and scheduler._PREFETCH_LOG[-1][3] == -1


class _FakeCompile:
    """A stand-in for a compile process: ``done`` holds the jobs it has finished."""

    def __init__(self, done=()):
        self.done, self.asked, self.killed = set(done), [], False

    def has(self, job):
        return job in self.done

    def wait_job(self, job, timeout):
        self.asked.append(job)
        self.done.add(job)  # as if it finished it meanwhile
        return True

    def wait(self, timeout=None):
        return -9 if self.killed else 0

    def kill(self):
        self.killed = True


def _track(monkeypatch, proc, help_forward=True):
    key = (torch.float32, 64)
    entry = scheduler._ClosedLoopCompile(proc, 0.0, "cf:float32:50", "cb:float32:50", help_forward=help_forward)
    monkeypatch.setattr(scheduler, "_PREFETCH_PROCS", {key: entry})
    monkeypatch.setattr(scheduler, "_PREFETCH_LOG", [])
    return key, entry


def test_the_foreground_compiles_the_forward_while_the_process_is_on_the_backward(monkeypatch):
    proc = _FakeCompile()
    key, entry = _track(monkeypatch, proc)
    scheduler._await_closed_loop(key, forward=True)
    assert entry.helped and proc.asked == [], "the foreground must not wait for the forward"
    scheduler._await_closed_loop(key, forward=True)  # a second forward (validation, then training): still no wait
    assert proc.asked == []
    scheduler._await_closed_loop(key, forward=False)
    assert proc.asked == ["cb:float32:50"] and proc.killed, "waited for the backward, then stopped the process"
    assert scheduler._PREFETCH_PROCS == {}
    assert [e[1] for e in scheduler._PREFETCH_LOG] == ["foreground: closed-loop forward", "process"]


def test_the_foreground_waits_for_the_forward_once_the_process_is_on_it(monkeypatch):
    for done, help_forward in ((["cb:float32:50"], True), ([], False)):  # on the forward; or mode "process"
        proc = _FakeCompile(done)
        key, entry = _track(monkeypatch, proc, help_forward)
        scheduler._await_closed_loop(key, forward=True)
        assert not entry.helped and proc.asked == ["cf:float32:50"] and key in scheduler._PREFETCH_PROCS
        scheduler._await_closed_loop(key, forward=False)
        assert not proc.killed and scheduler._PREFETCH_PROCS == {}
        assert [e[1:4:2] for e in scheduler._PREFETCH_LOG] == [("process", 0)]


def test_an_interrupt_while_waiting_stops_the_process(monkeypatch):
    class Interrupted(_FakeCompile):
        def wait_job(self, job, timeout):
            raise KeyboardInterrupt

    proc = Interrupted(["cb:float32:50"])
    key, _ = _track(monkeypatch, proc)
    with pytest.raises(KeyboardInterrupt):
        scheduler._await_closed_loop(key, forward=True)
    assert proc.killed and scheduler._PREFETCH_PROCS == {}

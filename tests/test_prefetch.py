"""The background compile of the closed-loop kernels (``kernels._prefetch_closed_loop``).

With an empty, writable numba cache it runs in a separate process that fills
the cache, and the foreground's first closed loop waits for it and loads the
kernels; with the kernels cached, or no writable cache, a thread does the work.
Each case runs in a subprocess with its own ``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from anodec import kernels

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json
import torch
from anodec import kernels
before = kernels._closed_loop_cached(torch.float32, 50)
kernels._prefetch_closed_loop(torch.float32)
procs = len(kernels._PREFETCH_PROCS)
kernels._warm_closed_loop(torch.float32, 50)  # the foreground's first closed loop of that layout
kernels._join_prefetch()
print(json.dumps({"cached_before": before, "procs": procs, "log": kernels._PREFETCH_LOG,
                  "cached_after": kernels._closed_loop_cached(torch.float32, 50)}))
"""


def _run(cache: Path, mode: str = "1") -> tuple[dict, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), OMP_NUM_THREADS="1", NUMBA_DEBUG_CACHE="1",
               ANODEC_KERNEL_PREFETCH=mode,
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stdout + proc.stderr


def test_cold_cache_compiles_in_a_process_and_the_foreground_loads(tmp_path):
    cache = tmp_path / "numba-cache"
    cold, log = _run(cache)
    assert cold["cached_before"] is False
    assert cold["procs"] == 1, "an empty writable cache must start a compile process"
    (kind, how, seconds, rc), = [tuple(e) for e in cold["log"]]
    assert (kind, how, rc) == ("torch.float32", "process", 0) and seconds > 0
    assert cold["cached_after"] is True
    # the foreground compiled nothing: it loaded both closed-loop entry points the process saved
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


def test_no_process_without_a_writable_cache(monkeypatch):
    monkeypatch.setattr(kernels, "_writable", lambda folder: False)
    assert kernels._spawn_prefetch(torch.float32, 50) is None
    monkeypatch.setattr(kernels.sys, "executable", "")
    assert kernels._spawn_prefetch(torch.float32, 50) is None


def test_robust_layout_hint(monkeypatch):
    """Inside ``_prefetch_for(16)`` (the robust recipe's batch) the prefetch prepares the 8-lane layout."""
    asked = []
    monkeypatch.setenv("ANODEC_KERNEL_PREFETCH", "1")
    monkeypatch.setattr(kernels, "_PREFETCHED", set())
    monkeypatch.setattr(kernels, "_NO_PROCESS", set())
    monkeypatch.setattr(kernels, "_PREFETCH_PROCS", {})
    monkeypatch.setattr(kernels, "_closed_loop_cached", lambda td, batch: False)
    monkeypatch.setattr(kernels, "_spawn_prefetch", lambda td, batch: asked.append(batch) or "proc")
    with kernels._prefetch_for(16):
        kernels._prefetch_closed_loop(torch.float32, early=True)  # a model's first training forward pass
        kernels._prefetch_closed_loop(torch.float32)  # its first backward: once per (dtype, layout)
    kernels._prefetch_closed_loop(torch.float32)  # outside: the paper recipe's batch, another layout
    assert asked == [16, 50]
    assert set(kernels._PREFETCH_PROCS) == {(torch.float32, 8), (torch.float32, 64)}
    assert kernels._PREFETCH_BATCH == 50


class _Hung:
    """A stand-in for a compile process that never ends."""

    def __init__(self):
        self.killed = False

    def wait(self, timeout=None):
        if self.killed:
            return -9
        raise subprocess.TimeoutExpired("compile", timeout)

    def kill(self):
        self.killed = True


def test_a_hung_compile_process_is_stopped(monkeypatch):
    monkeypatch.setattr(kernels, "_PREFETCH_TIMEOUT_S", 0.01)
    hung = _Hung()
    monkeypatch.setattr(kernels, "_PREFETCH_PROCS", {(torch.float32, 64): (hung, 0.0)})
    monkeypatch.setattr(kernels, "_PREFETCH_LOG", [])
    kernels._await_prefetch((torch.float32, 64))
    assert hung.killed and kernels._PREFETCH_PROCS == {}
    assert kernels._PREFETCH_LOG[-1][1:] == ("process", kernels._PREFETCH_LOG[-1][2], -9)

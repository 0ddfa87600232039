"""Same seed, same bits: whether numba compiled the kernels in this process or loaded them from its cache.

Each case runs ``tests/determinism_probe.py`` (a short seeded training through
the fast kernels) in a subprocess with an empty ``NUMBA_CACHE_DIR`` (every
kernel compiled in that process), then again with the cache it filled (every
kernel loaded), and compares the weights bit for bit (sha256 of the state
dicts). The cold run also checks the structural reason this holds: the
compiled entry points call no other numba function (see the notes in
:mod:`anodec._engine`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).with_name("determinism_probe.py")


def _probe(cache: Path, *args: str, prefetch: str | None = None) -> dict:
    # the model-only case switches off the background compile of the closed loop (it would only add time);
    # with the controller, the closed loop compiles in the background thread, in this process (a cold cache's
    # default, a compile process, leaves the foreground only loading: see the last test)
    if prefetch is None:
        prefetch = "thread" if "--controller" in args else "0"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), OMP_NUM_THREADS="1", NUMBA_DEBUG_CACHE="1",
               ANODEC_KERNEL_PREFETCH=prefetch,
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(PROBE), *args], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    log = proc.stdout + proc.stderr
    out["saved"] = log.count("data saved to")
    out["loaded"] = log.count("data loaded from")
    return out


def _cold_vs_cached(tmp_path: Path, *args: str) -> None:
    cache = tmp_path / "numba-cache"
    cold = _probe(cache, *args, "--check-ir")
    assert cold["saved"] > 0 and cold["loaded"] == 0, "the first run must compile (empty cache)"
    assert cold["numba_calls"] == [], f"entry points call other numba functions: {cold['numba_calls']}"
    cached = _probe(cache, *args)
    assert cached["saved"] == 0 and cached["loaded"] > 0, "the second run must load every kernel from the cache"
    assert cached["model"] == cold["model"]
    assert cached["controller"] == cold["controller"]


def test_model_training_bit_identical_cold_and_cached(tmp_path):
    """Model kernels (8-lane entry points): fresh compile vs numba cache."""
    _cold_vs_cached(tmp_path)


@pytest.mark.slow
def test_design_training_bit_identical_cold_and_cached_and_threads(tmp_path):
    """Model and controller kernels (both lane layouts, closed loop compiled in the background
    prefetch thread in the cold run); then 2 threads give the same bits too, and so do cold runs
    whose closed loop compiles in the prefetch process (helped by the foreground, or alone)."""
    _cold_vs_cached(tmp_path, "--controller")
    one = _probe(tmp_path / "numba-cache", "--controller")
    two = _probe(tmp_path / "numba-cache", "--controller", "--threads", "2")
    assert (one["model"], one["controller"]) == (two["model"], two["controller"])
    # a cold cache with the default prefetch: the closed loop compiled in a separate process, loaded here
    # (its forward compiled here instead when the short training reaches it first); and with the process alone
    for mode in ("1", "process"):
        other = _probe(tmp_path / f"cache-{mode}", "--controller", prefetch=mode)
        assert other["saved"] > 0 and other["loaded"] > 0
        assert (other["model"], other["controller"]) == (one["model"], one["controller"])

"""The compile scheduler: what compiles the kernels when, in a background process, a thread or the foreground.

numba compiles an entry point the first time it is called for a dtype, and a
design's first call of each kernel would wait for it (tens of seconds on a
cold cache). When a model first trains, :func:`_prefetch_closed_loop` starts
a separate Python process (:data:`~anodec._engine.entries.CHILD_PROGRAM`)
that fills numba's cache with the model's backward and the closed loop's
kernels, or, when those are cached or no process is possible, a thread that
loads them; :func:`_await_model_backward` and :func:`_await_closed_loop`
decide, at the foreground's first use of each kernel, whether to wait for the
process or to compile meanwhile. :func:`_prefetch_for` tells it the
closed-loop batch a recipe uses. Keys are ``(torch dtype, lane width)``; the
module itself needs neither torch nor the compiled code.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import subprocess
import sys
import threading
import time
from typing import TYPE_CHECKING

from ._compiler import _ENGINE_DIR, _PACKAGE_DIR, _writable
from .entries import CHILD_PROGRAM, _entry, compile_entries
from .layout import _layout

if TYPE_CHECKING:
    import torch

__all__: list[str] = []

_PREFETCH_THREADS: list = []
_PREFETCH_PROCS: dict = {}  # (torch dtype, lane width) -> (the process compiling those closed-loop kernels, start)
_MODEL_PROCS: dict = {}  # (torch dtype, lane width) -> (the process compiling that model backward, its job, start)
_PREFETCHED: set = set()  # (torch dtype, lane width) prefetched in this process
_NO_PROCESS: set = set()  # (torch dtype, lane width) for which a thread does it (cached, or no process possible)
#: What each background compile did: dtype, "process" or "thread", wall seconds from its start to the end of the
#: thread, or for a process to the foreground's first closed loop of that layout (or exit), and the exit code;
#: and for the model backward a process compiled, ``"process: model backward"``, the seconds from the start to
#: the foreground's first backward pass, and 0 (done) or -1 (not done: the foreground compiled it).
_PREFETCH_LOG: list = []
_PREFETCH_BATCH = 50  # the paper recipe's controller batch (validation: 25, the same 64-lane layout)


def _prefetch_closed_loop(td: torch.dtype, early: bool = False, model_batch: int | None = None) -> None:
    """Compile the kernels of a controller design in the background.

    Called when a model is first trained with the fast kernels: ``design()``
    trains a controller next, and its
    kernels (the paper recipe's training batch 50 and validation batch 25:
    one 64-lane chunk; the robust recipe's 16 and 24: 8-lane chunks, see
    :func:`_prefetch_for`) then compile on the second core while the model
    trains, instead of blocking the controller phase.

    When numba's cache folder is writable and the kernels are not in it, the
    compile runs in a separate Python process that fills the cache, started
    at the model's first training forward pass (``early``; ``model_batch``:
    its batch size). That process first compiles the model's backward entry
    point (when it is not cached either) while the foreground compiles the
    forward one, then the closed loop's backward, then its forward. It
    imports numba and :mod:`anodec._engine.entries` only (no torch: about 1 s
    to start). The foreground's first model backward and first closed loop of
    those layouts wait for it and load the kernels from the cache, with one
    exception: when the foreground's first closed loop comes while the
    process is still on the closed loop's backward (a short model training),
    the foreground compiles the closed loop's forward itself meanwhile
    instead of waiting idle, and stops the process once it has the backward
    (see :func:`_await_closed_loop`; ``ANODEC_KERNEL_PREFETCH=process``: the
    foreground always waits, the behaviour before). A process, not a thread: numba's
    compiler runs mostly in Python and holds the GIL, so a compiling thread
    slows the model training it overlaps (``benchmarks/first_run.md``).
    Otherwise (cache already filled, folder not writable, no
    ``sys.executable``, or ``ANODEC_KERNEL_PREFETCH=thread``) a thread
    compiles or loads the closed loop's, from the model's first backward
    pass on (numba compiles under one global lock, so a thread started
    earlier would hold up the model kernels). ``ANODEC_KERNEL_PREFETCH=0``
    switches the prefetch off. Either way the code is the same: the entry
    points are self-contained, and loaded and compiled kernels give the same
    bits (``tests/test_determinism.py``).
    """
    batch = _PREFETCH_BATCH
    key = (td, _layout(batch)[1])
    if key in _PREFETCHED:  # every training step after the first: nothing more to read or check
        return
    mode = _prefetch_mode()
    if mode == "0":
        return
    t0 = time.perf_counter()
    if key not in _NO_PROCESS:  # decided once per layout: a process, or a thread later
        proc, mjob = None, None
        if mode != "thread" and not _closed_loop_cached(td, batch):
            if model_batch is not None and not _cached(("mb",), td, model_batch):
                mjob = _job(("mb",), td, model_batch)
            proc = _spawn_prefetch(td, batch, model_batch if mjob else None)
        if proc is not None:
            _PREFETCHED.add(key)
            _PREFETCH_PROCS[key] = _ClosedLoopCompile(proc, t0, _job(("cf",), td, batch), _job(("cb",), td, batch),
                                                      help_forward=mode == "1")
            if mjob is not None and model_batch is not None:
                _MODEL_PROCS[(td, _layout(model_batch)[1])] = (proc, mjob, t0)
            return
        _NO_PROCESS.add(key)
    if early:
        return
    _PREFETCHED.add(key)

    def run():
        try:
            compile_entries(("cf", "cb"), _np_name(td), batch)
        except Exception:  # a prefetch only: the foreground compiles on demand and reports errors
            pass
        _PREFETCH_LOG.append((str(td), "thread", time.perf_counter() - t0, 0))

    t = threading.Thread(target=run, name="anodec-kernels-prefetch", daemon=True)
    _PREFETCH_THREADS.append(t)
    t.start()


_PREFETCH_MODES = ("1", "process", "thread", "0")


def _prefetch_mode() -> str:
    """``ANODEC_KERNEL_PREFETCH`` (default ``"1"``), checked: one of :data:`_PREFETCH_MODES`."""
    mode = os.environ.get("ANODEC_KERNEL_PREFETCH", "1").strip() or "1"
    if mode not in _PREFETCH_MODES:
        raise ValueError(f"environment variable ANODEC_KERNEL_PREFETCH={mode!r}: expected one of "
                         f"{', '.join(_PREFETCH_MODES)} (1: the default background compile; process: the "
                         "foreground never compiles the closed loop itself; thread; 0: off)")
    return mode


class _ClosedLoopCompile:
    """A compile process working on one closed-loop layout, as :func:`_await_closed_loop` tracks it.

    ``forward_job`` / ``backward_job``: the process's names of the two
    entry points' jobs; ``help_forward``: whether the foreground may compile
    the forward itself when the process has not reached it; ``helped``: it
    did (the process is then stopped once it has the backward).
    """

    def __init__(self, proc, t0: float, forward_job: str, backward_job: str, help_forward: bool = True):
        self.proc, self.t0 = proc, t0
        self.forward_job, self.backward_job = forward_job, backward_job
        self.help_forward = help_forward
        self.helped = False


def _np_name(td: torch.dtype) -> str:
    """numpy's name of a torch dtype (``torch.float32`` -> ``"float32"``)."""
    return str(td).removeprefix("torch.")


def _job(kinds: tuple, td: torch.dtype, batch: int) -> str:
    """The compile process's name of a job (see ``entries._child_main``)."""
    return f"{','.join(kinds)}:{_np_name(td)}:{int(batch)}"


def _cached(kinds: tuple, td: torch.dtype, batch: int) -> bool:
    """Whether numba's cache holds the entry points ``kinds`` for ``batch`` and ``td``.

    Reads numba's cache index (the same check numba makes before it
    compiles); any doubt answers False.
    """
    npname = _np_name(td)
    w = _layout(batch)[1]
    try:
        for kind in kinds:
            fn = _entry(kind, w)
            cache, codegen = fn._cache, fn.targetctx.codegen()
            index = cache._cache_file._load_index()
            if not any(key[1] == codegen.magic_tuple() and key == cache._index_key(key[0], codegen)
                       and npname in str(key[0][0]) for key in index):
                return False
    except Exception:
        return False
    return True


def _closed_loop_cached(td: torch.dtype, batch: int) -> bool:
    """Whether numba's cache holds the closed-loop forward and backward entry points for ``batch`` and ``td``."""
    return _cached(("cf", "cb"), td, batch)


class _CompileProcess:
    """A background compile process (``entries.CHILD_PROGRAM``) and the jobs it has reported done.

    A reader thread collects the lines the process prints, one per finished
    job, so the foreground can wait for one job (:meth:`wait_job`) or for the
    whole process (:meth:`wait`).
    """

    def __init__(self, popen: subprocess.Popen):
        self.popen = popen
        self.done: set = set()  # the jobs reported done (the reader thread adds to it)
        self.ended = False
        self._cond = threading.Condition()
        threading.Thread(target=self._read, name="anodec-kernels-compile-reader", daemon=True).start()

    def _read(self) -> None:
        stdout = self.popen.stdout  # a pipe (stdout=PIPE)
        try:
            for line in stdout or ():
                with self._cond:
                    self.done.add(line.strip())
                    self._cond.notify_all()
        except (OSError, ValueError):  # the pipe closed under us
            pass
        finally:
            if stdout is not None:
                with contextlib.suppress(OSError):
                    stdout.close()
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def wait_job(self, job: str, timeout: float) -> bool:
        """Wait until ``job`` is done (True), the process has ended without it (False), or ``timeout`` s."""
        with self._cond:
            self._cond.wait_for(lambda: job in self.done or self.ended, timeout)
            return job in self.done

    def has(self, job: str) -> bool:
        """Whether ``job`` is reported done (now, without waiting)."""
        with self._cond:
            return job in self.done

    def wait(self, timeout: float | None = None) -> int:
        return self.popen.wait(timeout)

    def kill(self) -> None:
        self.popen.kill()


def _spawn_prefetch(td: torch.dtype, batch: int, model_batch: int | None = None):
    """Start a Python process that compiles into numba's cache the model backward entry point of
    ``model_batch`` trajectories (if given), then the closed loop's backward and forward of ``batch`` (None:
    not possible)."""
    from numba.core import config

    if not sys.executable:
        return None
    cache = config.CACHE_DIR or ""  # pyright: ignore[reportAttributeAccessIssue] - numba's own setting (from NUMBA_CACHE_DIR, or _ensure_cache_dir)
    if not _writable(cache or os.path.join(_ENGINE_DIR, "__pycache__")):
        return None
    env = dict(os.environ, ANODEC_KERNEL_PREFETCH="0", OMP_NUM_THREADS="1")
    if cache:
        env["NUMBA_CACHE_DIR"] = cache
    jobs = ([_job(("mb",), td, model_batch)] if model_batch is not None else []) + [
        _job(("cb",), td, batch), _job(("cf",), td, batch)]  # the backward first: the larger one
    try:  # cwd: the folder holding this package (not the package folder: its modules would shadow others)
        popen = subprocess.Popen([sys.executable, "-c", CHILD_PROGRAM, _PACKAGE_DIR, *jobs],
                                 cwd=os.path.dirname(_PACKAGE_DIR), env=env, stdin=subprocess.DEVNULL,
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    except OSError:
        return None
    return _CompileProcess(popen)


#: Seconds the foreground waits for a compile process before it stops it and compiles itself.
_PREFETCH_TIMEOUT_S = 600.0


def _await_closed_loop(key: tuple, forward: bool) -> None:
    """Before the foreground's closed-loop forward (``forward``) or backward entry point of ``key`` = (dtype,
    lane width) runs: wait for the compile process working on that layout, if one does (numba then loads the
    kernel from its cache; if the process failed or timed out, the caller compiles it).

    The forward: if the process has reported neither entry point done (it
    compiles the backward first), the foreground compiles the forward itself
    (on the call that follows) instead of waiting, and the process is
    stopped once it reports the backward; otherwise wait for the forward.
    The backward: wait for it, then for the process to end (stopped if the
    foreground compiled the forward). An interrupt while waiting (Ctrl-C)
    stops the process: numba writes its cache files whole (a temporary file,
    then a rename), so a stopped compile leaves no partial entry.
    """
    entry = _PREFETCH_PROCS.get(key)
    if entry is None:
        return
    proc = entry.proc
    if forward:
        if entry.helped:
            return
        if entry.help_forward and not proc.has(entry.forward_job) and not proc.has(entry.backward_job):
            entry.helped = True
            _PREFETCH_LOG.append((str(key[0]), "foreground: closed-loop forward", time.perf_counter() - entry.t0, 0))
            return
        job = entry.forward_job
    else:
        job = entry.backward_job
    try:
        ok = proc.wait_job(job, _PREFETCH_TIMEOUT_S)
    except BaseException:
        _PREFETCH_PROCS.pop(key, None)
        proc.kill()
        proc.wait()
        raise
    if forward and ok:
        return
    _PREFETCH_PROCS.pop(key, None)
    if not ok or entry.helped:  # failed or timed out; or only the forward is left, which the foreground has
        proc.kill()
    try:
        rc = proc.wait(timeout=_PREFETCH_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    _PREFETCH_LOG.append((str(key[0]), "process", time.perf_counter() - entry.t0, rc if ok else -1))


def _await_model_backward(key: tuple) -> None:
    """Wait for the process compiling the model backward entry point of ``key`` = (dtype, lane width), if one
    does (numba then loads it from its cache; if the process failed, timed out or was interrupted, the caller
    compiles it). An interrupt stops the process, as in :func:`_await_closed_loop`."""
    entry = _MODEL_PROCS.pop(key, None)
    if entry is None:
        return
    proc, job, t0 = entry
    try:
        ok = proc.wait_job(job, _PREFETCH_TIMEOUT_S)
    except BaseException:
        proc.kill()
        raise
    if not ok:
        proc.kill()
    _PREFETCH_LOG.append((str(key[0]), "process: model backward", time.perf_counter() - t0, 0 if ok else -1))


@contextlib.contextmanager
def _prefetch_for(batch: int):
    """Within the block, the background compile prepares the closed-loop layout of ``batch`` references
    (``design()`` with the robust recipe: its controller batch)."""
    global _PREFETCH_BATCH
    previous, _PREFETCH_BATCH = _PREFETCH_BATCH, int(batch)
    try:
        yield
    finally:
        _PREFETCH_BATCH = previous


@atexit.register
def _join_prefetch() -> None:
    """Wait for background compilations (never leave numba mid-compile at exit)."""
    while _PREFETCH_THREADS:
        _PREFETCH_THREADS.pop().join()
    _MODEL_PROCS.clear()  # the same processes as in _PREFETCH_PROCS
    for key in list(_PREFETCH_PROCS):  # as a backward pass would: stopped once the foreground needs nothing more
        _await_closed_loop(key, forward=False)

"""Running an entry point over the lane chunks of a batch: the thread split and the pooled work buffers.

:func:`set_num_threads` sets how many threads :func:`_run_chunks` splits the
chunks over (the kernels release the GIL; the chunking does not depend on the
thread count, so neither do the results). :class:`_Lease` hands out work
buffers pooled per shape and dtype, so a training loop allocates nothing
large after its first step. numpy and the standard library only.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["set_num_threads", "get_num_threads"]

_THREADS = 1
_EXECUTOR: ThreadPoolExecutor | None = None
_POOL: dict = {}
_POOL_LOCK = threading.Lock()
_POOL_DEPTH = 4


def set_num_threads(n: int) -> None:
    """Split the lane chunks of each rollout over ``n`` threads (default 1).

    Parameters
    ----------
    n : int
        Number of threads. The kernels release the GIL. Keep 1 when two
        training processes share two cores.
    """
    global _THREADS, _EXECUTOR
    n = int(n)
    if n < 1:
        raise ValueError("n must be >= 1")
    _THREADS = n
    if _EXECUTOR is not None:
        _EXECUTOR.shutdown(wait=True)
        _EXECUTOR = None
    if n > 1:
        _EXECUTOR = ThreadPoolExecutor(max_workers=n, thread_name_prefix="anodec-kernels")


def get_num_threads() -> int:
    """Number of threads a rollout uses (see :func:`set_num_threads`)."""
    return _THREADS


def _run_chunks(fn, nchunks: int) -> None:
    """Call ``fn(c_lo, c_hi)`` over a split of the chunks across the threads."""
    n = max(1, min(_THREADS, nchunks))
    if n == 1 or _EXECUTOR is None:
        fn(0, nchunks)
        return
    edges = np.linspace(0, nchunks, n + 1).round().astype(int)
    futs = [_EXECUTOR.submit(fn, int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    for f in futs:
        f.result()


class _Lease:
    """Pooled work buffers of one rollout, returned to the pool when collected.

    The autograd context keeps the lease alive until its graph is freed, so a
    second forward before the first backward never reuses live buffers.
    """

    __slots__ = ("key", "bufs")

    def __init__(self, key: tuple, make):
        self.key = key
        with _POOL_LOCK:
            free = _POOL.get(key)
            self.bufs = free.pop() if free else None
        if self.bufs is None:
            self.bufs = make()

    def __del__(self):
        try:
            with _POOL_LOCK:
                free = _POOL.setdefault(self.key, [])
                if len(free) < _POOL_DEPTH:
                    free.append(self.bufs)
        except Exception:  # interpreter shutdown: module globals already gone
            pass

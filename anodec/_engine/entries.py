"""The compiled entry points by kind and lane width, and compiling them without torch.

:func:`_entry` builds (once per process) the entry point of a kind (``"mf"``,
``"mb"``: the model's forward and backward; ``"cf"``, ``"cb"``: the closed
loop's; ``"cfz"``, ``"cbz"``: the closed loop with the anti-windup zone) for
a lane width; numba compiles it on its first call per dtype, or loads it
from its cache. :func:`compile_entries` calls entry points once with small
arguments of the foreground's types: what the background compile process
(:data:`CHILD_PROGRAM`, started by :mod:`anodec._engine.scheduler`) runs.
This module and those it imports use numpy and numba only (no torch, nothing
else of anodec), so that process starts in about a second.
"""

from __future__ import annotations

import threading

import numpy as np

from .closed_loop import _make_cl_bwd, _make_cl_fwd
from .layout import _WIDE, LANES, _consts, _layout
from .model import _make_model_bwd, _make_model_fwd

__all__ = ["compile_entries", "CHILD_PROGRAM"]


_MAKERS = {"mf": _make_model_fwd, "mb": _make_model_bwd, "cf": _make_cl_fwd, "cb": _make_cl_bwd,
           "cfz": lambda fixed: _make_cl_fwd(fixed, True), "cbz": lambda fixed: _make_cl_bwd(fixed, True)}
_ENTRIES: dict = {}
_ENTRIES_LOCK = threading.Lock()


def _entry(kind: str, width: int):
    """The compiled entry point ``kind`` (``"mf"``, ``"mb"``, ``"cf"``, ``"cb"``; ``"cfz"``, ``"cbz"``: the
    closed loop with the anti-windup zone) for a lane width.

    Built on first use; numba compiles it on its first call per dtype (or
    loads it from its cache).
    """
    key = (kind, width)
    fn = _ENTRIES.get(key)
    if fn is None:
        with _ENTRIES_LOCK:
            fn = _ENTRIES.get(key)
            if fn is None:
                fn = _ENTRIES[key] = _MAKERS[kind](width if width in _FIXED_WIDTHS else 0)
    return fn


#: Lane widths with a compiled-in trip count; any other width uses the runtime-width entry.
_FIXED_WIDTHS = (LANES, _WIDE)


def _example_args(kind: str, npd: np.dtype, batch: int, L: int = 2, Lc: int = 2, N: int = 4) -> tuple:
    """Small arguments of exactly the types :mod:`anodec.kernels` passes to entry point ``kind`` for ``batch``
    trajectories (C-contiguous arrays of ``npd``, Python ints and bools), so a call compiles, or loads, the
    same specialisation the training run uses (``tests/test_prefetch.py`` checks that it adds none)."""
    nch, w = _layout(batch)
    n1, nx = N - 1, L + Lc

    def e(*shape):
        return np.zeros(shape, npd)

    cs = _consts(0.01, npd)
    if kind == "mf":
        return (e(L, L + 1), e(L), e(L), e(1), e(nch, N, w), cs, e(nch, N, L, w), e(nch, n1, 4, L, w), e(nch, N, w),
                0, nch, e(L, w), e(w), e(L * w))
    if kind == "mb":
        return (e(L, L + 1), e(L), e(nch, N, w), cs, e(nch, N, L, w), e(nch, n1, 4, L, w), e(nch, N, w), False,
                e(nch, L, L + 1, w), e(nch, L, w), e(nch, L, w), e(nch, w), e(1, 1, w), 0, nch,
                e(L, w), e(L, w), e(4, L, w), e(L, w), e(L, w), e(w), e(w), e(w))
    if kind in ("cf", "cfz"):
        return (e(L, L + 1), e(L), e(L), e(1), e(Lc, Lc + 2), e(Lc), e(Lc), e(1), e(2), e(nch, N, w), cs,
                e(nch, N, nx, w), e(nch, n1, 4, nx, w), e(nch, n1, 4, w), e(nch, n1, 4, w), e(nch, N, w),
                e(nch, N, w), e(nch, N, w), 0, nch, e(nx, w), e(L * w), e(w), e(w), e(w), e(w), e(w))
    if kind in ("cb", "cbz"):
        return (e(L, L + 1), e(L), e(Lc, Lc + 2), e(Lc), e(2), e(nch, N, w), cs, e(nch, N, nx, w),
                e(nch, n1, 4, nx, w), e(nch, n1, 4, w), e(nch, n1, 4, w), e(nch, N, w), e(nch, N, w), e(nch, N, w),
                e(nch, N, w), False, False, e(1, L, L + 1, w), e(1, L, w), e(1, L, w), e(1, w),
                e(nch, Lc, Lc + 2, w), e(nch, Lc, w), e(nch, Lc, w), e(nch, w), e(nch, 2, w), e(1, N, w), 0, nch,
                e(nx, w), e(nx, w), e(4, nx, w), e(nx, w), e(L, w), e(w), e(w), e(w), e(w), e(w), e(w), e(w))
    raise ValueError(f"unknown entry point kind {kind!r}")


def compile_entries(kinds, dtype, batch: int) -> None:
    """Compile (or load from numba's cache) the entry points ``kinds`` for ``batch`` trajectories of ``dtype``.

    What the background compile process (:mod:`anodec._engine.scheduler`) runs: one
    small call of each entry point (the forward's outputs feed nothing, so the
    values do not matter, only the types).
    """
    npd = np.dtype(dtype)
    w = _layout(batch)[1]
    for kind in kinds:
        _entry(kind, w)(*_example_args(kind, npd, batch))


def _child_main(argv: list[str]) -> int:
    """The background compile process: ``argv`` holds jobs ``KINDS:DTYPE:BATCH`` (``KINDS`` comma-separated),
    done in order; after each one, its text is printed on a line of its own."""
    for job in argv:
        kinds, dtype, batch = job.split(":")
        compile_entries(kinds.split(","), dtype, int(batch))
        print(job, flush=True)
    return 0


#: The background compile process's program (``python -c``; argv: the package folder, then the jobs). It
#: imports this module (and the engine modules it imports) without ``anodec/__init__`` (which imports torch:
#: seconds on the critical path), under its own name, so numba's cache entries are those the foreground looks up.
CHILD_PROGRAM = (
    "import sys, types\n"
    "pkg = types.ModuleType('anodec')\n"
    "pkg.__path__ = [sys.argv[1]]\n"
    "sys.modules['anodec'] = pkg\n"
    "from anodec._engine import entries\n"
    "sys.exit(entries._child_main(sys.argv[2:]))\n"
)

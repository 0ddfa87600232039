"""The numba compiler customisation of the engine, and where numba caches what it compiles.

What every compiled function of :mod:`anodec._engine` is compiled with: the
``noalias`` pipeline, the helpers' ``alwaysinline`` lowering, the SLP
vectoriser for the entry points that take it, the option sets (``_JIT``,
``_JIT_SLP``, ``_INLINE``) and :func:`stamped_njit`, numba's ``njit`` with a
cache stamp over every source the kernels are built from. Importing this
module points numba's cache at a writable folder (:func:`_ensure_cache_dir`),
so every module that decorates a cached numba function imports it first.
It imports numba and the standard library only.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile

from numba import njit
from numba.core import lowering as _lowering
from numba.core.compiler import Compiler, DefaultPassBuilder
from numba.core.compiler_machinery import register_pass
from numba.core.typed_passes import NativeLowering

__all__ = ["stamped_njit", "ENGINE_SOURCES"]


def _writable(folder: str) -> bool:
    """Whether files can be created in ``folder`` (created if missing), tested by creating one."""
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return False
    return True


#: This subpackage's folder: numba caches the entry points in its ``__pycache__``.
_ENGINE_DIR = os.path.dirname(os.path.abspath(__file__))
#: The ``anodec`` package folder (numba caches :mod:`anodec._ff_kernel` in its ``__pycache__``).
_PACKAGE_DIR = os.path.dirname(_ENGINE_DIR)


def _ensure_cache_dir() -> str | None:
    """Point numba's cache at a user-writable folder if the package folder is read-only.

    numba writes its cache next to the source file (``anodec/_engine/__pycache__``
    for the entry points, ``anodec/__pycache__`` for :mod:`anodec._ff_kernel`).
    Unless ``NUMBA_CACHE_DIR`` is set, when either folder cannot be written (a
    read-only site-packages or image) the cache goes to
    ``$XDG_CACHE_HOME/anodec/numba`` (default ``~/.cache/anodec/numba``):
    ``NUMBA_CACHE_DIR`` is set for this process (and numba's config, if numba
    is already imported).

    Returns
    -------
    str or None
        The folder chosen, or None when numba's default (or the user's
        ``NUMBA_CACHE_DIR``) is kept.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    if all(_writable(os.path.join(folder, "__pycache__")) for folder in (_ENGINE_DIR, _PACKAGE_DIR)):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    folder = os.path.join(base, "anodec", "numba")
    os.environ["NUMBA_CACHE_DIR"] = folder
    config = sys.modules.get("numba.core.config")
    if config is not None:
        config.CACHE_DIR = folder  # pyright: ignore[reportAttributeAccessIssue] - numba's config is dynamic
    return folder


_ensure_cache_dir()  # before the first @njit(cache=True): numba picks its cache folder at decoration


class _NoAliasCompiler(Compiler):
    """numba's default pipeline with ``noalias`` on array arguments.

    Without it LLVM must assume any two arrays may overlap and the SLP
    vectoriser leaves the fixed-width lane loops scalar (about 4x slower).
    Every kernel below is only ever called with distinct (or disjoint, or
    read-only) arrays, which is what ``noalias`` promises.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.state.flags.noalias = True


def _nopython_pipeline_lowered_by(state, lowering):
    """numba's nopython pipeline with its ``NativeLowering`` pass replaced by ``lowering`` (a subclass)."""
    pm = DefaultPassBuilder.define_nopython_pipeline(state)
    pm.passes = [(lowering, d) if p is NativeLowering else (p, d) for p, d in pm.passes]
    pm.finalize()
    return pm


class _AlwaysInlineLower(_lowering.Lower):
    """Lowering that marks the function ``alwaysinline`` for LLVM."""

    def post_lower(self):
        super().post_lower()
        self.function.attributes.add("alwaysinline")


@register_pass(mutates_CFG=True, analysis_only=False)
class _AlwaysInlineNativeLowering(NativeLowering):
    _name = "anodec_alwaysinline_native_lowering"

    @property
    def lowering_class(self):
        return _AlwaysInlineLower


class _HelperCompiler(_NoAliasCompiler):
    """The ``noalias`` pipeline, and the function is marked ``alwaysinline`` for LLVM.

    The helpers are compiled on their own (with ``noalias`` arguments and a
    runtime lane count, so LLVM vectorises them in isolation) and LLVM then
    inlines them into every entry point that links them, without exception:
    the entry point's machine code calls no other numba function, so what it
    computes cannot depend on which copy of a helper the JIT linker binds a
    call to (see the notes in :mod:`anodec._engine`).
    """

    def define_pipelines(self):
        return [_nopython_pipeline_lowered_by(self.state, _AlwaysInlineNativeLowering)]


@register_pass(mutates_CFG=True, analysis_only=False)
class _SLPNativeLowering(NativeLowering):
    """numba's lowering with LLVM's SLP vectoriser on while this function's own module is optimised.

    numba switches the SLP vectoriser off by default (``NUMBA_SLP_VECTORIZE=0``),
    so the fixed-width (8-lane) loops, fully unrolled, stay scalar where the
    loop vectoriser does not reach them. It is on only inside this pass: the
    helpers were compiled before (while the entry point was typed) with the
    default, so what is linked in does not depend on which entry point
    compiled first. numba compiles under one global lock, so no other
    compilation sees the setting.

    On x86 the backend's machine combiner is off inside this pass too (LLVM's
    ``-x86-machine-combiner``, set back to its default, on, afterwards; this
    pass also emits the machine code). Under ``fastmath`` it reassociates
    chains of multiplications and additions where that shortens the critical
    path, which it judges per instruction: in the scalar code it leaves every
    lane's arithmetic as the IR has it, in the vectorised code it reordered
    the products of one group of lanes (two of the 8-lane closed loop's
    backward), so their float32 gradients changed in the last bits.
    """

    _name = "anodec_slp_native_lowering"

    def run_pass(self, state):
        from numba.core import config

        previous, config.SLP_VECTORIZE = config.SLP_VECTORIZE, 1  # pyright: ignore[reportAttributeAccessIssue]
        _machine_combiner(False)
        try:
            return super().run_pass(state)
        finally:
            _machine_combiner(True)
            config.SLP_VECTORIZE = previous  # pyright: ignore[reportAttributeAccessIssue]


def _machine_combiner(on: bool) -> None:
    """Switch LLVM's x86 machine combiner (``-x86-machine-combiner``) on or off; nothing off x86.

    The option exists only where LLVM's x86 backend does (an unknown option
    would end the process), so it is set only for an x86 process triple.
    """
    import llvmlite.binding as llvm

    if _X86:
        llvm.set_option("", f"-x86-machine-combiner={'true' if on else 'false'}")


def _is_x86() -> bool:
    import llvmlite.binding as llvm

    return llvm.get_process_triple().split("-", 1)[0] in ("x86_64", "i386", "i486", "i586", "i686")


_X86 = _is_x86()


class _SLPCompiler(_NoAliasCompiler):
    """The ``noalias`` pipeline with the SLP vectoriser on for the entry point's own optimisation.

    Used for the model entry points and the closed-loop ones of the 8- and
    64-lane layouts: there it makes the same bits as numba's default pipeline
    (the lanes are independent, and the vectoriser packs the lanes' identical
    scalar operations into vector ones; ``tests/test_kernels.py`` compares the
    two pipelines' outputs and gradients bit for bit) and the model's 8-lane
    backward kernel about twice as fast (``benchmarks/step_breakdown.md``),
    the 8-lane closed loop (the robust recipe's) about 1.5 times
    (``benchmarks/kernel_speed.md``). Where the vectoriser would put a shuffle
    between a product and the sum the backend contracts it into (an FMA in
    the scalar code, two roundings in the vector code), the kernel spells the
    FMA out (:func:`~anodec._engine._blocks._fma`).
    """

    def define_pipelines(self):
        return [_nopython_pipeline_lowered_by(self.state, _SLPNativeLowering)]


# Entry points: compiled, cached, GIL released, no reference counting (they
# allocate nothing; otherwise every array view costs an atomic incref/decref
# pair inside the stage loop: measured ~45% of the time).
_JIT = dict(cache=True, fastmath=True, nogil=True, error_model="numpy", boundscheck=False,
            pipeline_class=_NoAliasCompiler, _nrt=False)
# The model entry points and the fixed-width closed-loop ones: the same, with the SLP vectoriser (see :class:`_SLPCompiler`).
_JIT_SLP = dict(_JIT, pipeline_class=_SLPCompiler)
# Helpers: inlined into the entry points at numba-IR level, never compiled on
# their own (see the notes in :mod:`anodec._engine`: self-contained entry points).
_INLINE = dict(cache=True, fastmath=True, nogil=True, error_model="numpy", boundscheck=False,
               pipeline_class=_HelperCompiler, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)


#: The modules the compiled functions are built from (``tests/test_kernels.py`` checks the list). numba stamps
#: a function's cache entries with its own source file only, so an entry point cached before an edit of a helper
#: in another file would still be loaded; :func:`stamped_njit` stamps them with all of these files instead.
ENGINE_SOURCES = ("_compiler.py", "layout.py", "_blocks.py", "model.py", "closed_loop.py")


def _sources_stamp(paths) -> bytes | None:
    """sha256 over the names and bytes of ``paths`` (None if one cannot be read)."""
    h = hashlib.sha256()
    try:
        for path in paths:
            with open(path, "rb") as f:
                h.update(os.path.basename(path).encode() + b"\0" + f.read() + b"\0")
    except OSError:
        return None
    return h.digest()


_ENGINE_STAMP = _sources_stamp([os.path.join(_ENGINE_DIR, name) for name in ENGINE_SOURCES])


def stamped_njit(**options):
    """``numba.njit(**options)`` whose on-disk cache is stamped with all of :data:`ENGINE_SOURCES`.

    The options, and so the compiled code, are numba's own; only the stamp
    that numba compares before it loads a cached function changes (numba's is
    the function's own file's hash). Without ``cache=True``, or where the
    sources cannot be read, numba's stamp is kept.
    """
    def decorate(fn):
        dispatcher = njit(**options)(fn)
        cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
        if _ENGINE_STAMP is not None and cache_file is not None and hasattr(cache_file, "_source_stamp"):
            cache_file._source_stamp = _ENGINE_STAMP
        return dispatcher

    return decorate

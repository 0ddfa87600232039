"""The engine behind :mod:`anodec.kernels`: the compiled RK4 kernels, how numba compiles them, and when.

Private. :mod:`anodec.kernels` is the public face (the ``torch.autograd.Function``
wrappers, :func:`~anodec.kernels.model_rollout`, :func:`~anodec.kernels.closed_loop_rollout`,
:func:`~anodec.kernels.warmup`); the binding conventions (RK4 3/8 rule, holds, zero
initial states) are in its docstring. One job per module:

* :mod:`._compiler`: numba's compiler customisation (``noalias``, the helpers'
  ``alwaysinline`` lowering, the SLP vectoriser), the option sets, the cache
  folder and the cache stamp over the engine's sources.
* :mod:`.layout`: lane chunks (:func:`~.layout._layout`) and the per-call
  constant vector (:func:`~.layout._consts`).
* :mod:`._blocks`: the vectorising ``tanh`` and the RK4 stage helpers.
* :mod:`.model`, :mod:`.closed_loop`: the entry-point factories (forward and
  discrete adjoint) of the model rollout and of the closed loop.
* :mod:`.entries`: the entry points by kind and lane width, and compiling them
  without torch (what the background compile process runs).
* :mod:`.scheduler`: the background compile process, the prefetch thread and
  the foreground's waits.

The compiled side (every module but the scheduler) imports numpy and numba
only, nothing of torch or the rest of anodec, and this package's ``__init__``
imports nothing, so the compile process (:data:`.entries.CHILD_PROGRAM`)
starts in about a second. The scheduler runs in the foreground; it names
torch dtypes (its keys) in annotations only.

Implementation notes
--------------------
* Layout is ``[chunk, ..., variable, lane]``: trajectories are the innermost,
  unit-stride dimension, so every inner loop is a SIMD loop over trajectories.
  A batch is cut into chunks of a fixed lane width that depends only on the
  batch size (:func:`.layout._layout`), never on the number of threads; lanes
  are zero-padded. Padded lanes get zero output cotangents, so they add
  exactly nothing to the gradients.
* **One self-contained machine-code function per entry point.** Every helper
  is inlined (``_tanh`` at numba-IR level, ``inline="always"``; the stage
  helpers by LLVM, ``alwaysinline``) into the entry points (model
  forward/backward, closed loop forward/backward), which are built per lane
  width by a factory (the width is a closure constant, so the lane loops have
  a compile-time trip count and are fully unrolled; the fixed-width entry
  points, the model's and the closed loop's, are compiled with LLVM's SLP
  vectoriser, which numba leaves off by default, and which packs the unrolled
  lanes into vector instructions with the same bits, see
  ``_compiler._SLPCompiler``). The
  compiled code calls no other numba function. This is what makes results
  independent of the compile state: with helpers compiled as separate numba
  functions, each caller's object code carried its own (``linkonce_odr``)
  copy of every non-inlined helper, re-optimised in the caller's module,
  while the JIT linker resolves calls to the first definition of a symbol it
  has loaded. A process that compiled the kernels ran the helpers'
  stand-alone compilations, a process that loaded them from numba's cache ran
  the copies inside the cached entry object, and under ``fastmath`` the two
  are not bit-identical (issue 12, item 7).
* The entry points are compiled with ``noalias`` array arguments (scratch
  rows are separate arguments, allocated by the Python wrappers) and without
  numba's reference counting (they allocate nothing): with either missing,
  LLVM leaves the loops scalar or atomic incref/decref pairs dominate
  (measured 3-4x slower).
* ``tanh`` is a branch-free ``expm1`` by argument halving and squaring
  (``_blocks._tanh``, specialised per dtype). numba's ``math.tanh`` is a
  scalar libm call that blocks vectorisation unless Intel SVML is installed;
  this one vectorises and is accurate to <= 7 ulp in float64 and float32.
* numba's cache: an entry is found by the defining module's file and the
  function's qualified name (so the compile process imports these modules
  under their own names), and is fresh while its stamp matches. numba's stamp
  is the hash of the function's own file; the engine's functions are
  decorated by ``_compiler.stamped_njit``, whose stamp covers every module
  they are built from (``_compiler.ENGINE_SOURCES``), so editing a helper in
  :mod:`._blocks` recompiles the entry points of :mod:`.model` too. When the
  package folder is not writable, the cache goes to a user cache folder
  (``_compiler._ensure_cache_dir``).
* Compilation is lazy: an entry point is built and compiled the first time a
  rollout needs its (kind, lane width, dtype). When the cache is writable, a
  separate process compiles the model's backward entry point while the
  foreground compiles its forward one, then the closed-loop kernels a design
  needs next while its model trains (the backward first; if the foreground's
  first closed loop comes before the process reached the forward, the
  foreground compiles that one itself: :mod:`.scheduler`).
* Weight gradients are accumulated per lane and reduced once at the end (in
  float64, over chunks and lanes in a fixed order, in :mod:`anodec.kernels`).
"""

__all__: list[str] = []

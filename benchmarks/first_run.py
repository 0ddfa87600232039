"""A newcomer's first ``design()``: how long it waits for numba, cold cache vs filled cache.

Each measurement is a fresh subprocess running ``design()`` on the README's
``Tank`` plant with few steps (``--model-steps``, ``--controller-steps``), one
thread. "cold" uses an empty ``NUMBA_CACHE_DIR`` (every kernel compiled in
that process), "cached" reuses the cache the cold run filled; "after warmup"
runs ``anodec warmup`` into an empty cache first. Reported:

* wall time of the model and controller phases, cold and cached;
* **compile wait** = cold - cached (seconds a first run spends waiting for
  compilation, the number the 5 s goal is about), in wall time per phase and in
  CPU time of the main thread (which excludes the background prefetch and is
  far less sensitive to other processes on a shared machine);
* CPU seconds numba spent compiling in the ``design()`` process (with the
  default prefetch the closed-loop kernels compile in a separate process,
  which is not counted there; its wall time is reported instead);
* with ``--prefetch process process-only thread`` (the default), the same
  cold/cached pairs with the closed loop's background compile in a separate
  process that the foreground helps (the default, ``ANODEC_KERNEL_PREFETCH=1``:
  it compiles the closed loop's forward itself when its first closed loop
  comes before the process got there), in a separate process alone
  (``ANODEC_KERNEL_PREFETCH=process``, the default before) and in a thread
  of the ``design()`` process (``ANODEC_KERNEL_PREFETCH=thread``),
  alternating in one run.

Usage::

    python benchmarks/first_run.py [--model-steps 2000] [--controller-steps 200] [--repeats 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")

CHILD = r"""
import json, math, os, sys, time
t0 = time.perf_counter()
import torch
torch.set_num_threads(1)
import anodec
from anodec import training
t_import = time.perf_counter() - t0

class Tank:
    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0
    def reset(self):
        self.phi = 0.9
        return self.phi
    def step(self, u):
        self.phi += self.dt * (math.tanh(u / 3) - self.phi) / 0.3
        return self.phi

marks = {}
fit_model, fit_controller = training.fit_model, training.fit_controller
def timed(name, f):
    def g(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            marks[name] = time.perf_counter() - t
    return g
dmod = sys.modules[anodec.design.__module__]  # the pipeline module, wherever it lives
dmod.fit_model = timed("model_s", fit_model)
dmod.fit_controller = timed("controller_s", fit_controller)
t, tc = time.perf_counter(), time.thread_time()
anodec.design(Tank(), recipe="paper", seed=0, model_steps=int(sys.argv[1]), controller_steps=int(sys.argv[2]), progress=False)
marks["design_s"] = time.perf_counter() - t
marks["design_main_thread_cpu_s"] = time.thread_time() - tc
marks["import_s"] = t_import
from anodec import kernels
kernels._join_prefetch()
cpu = 0.0
for fn in kernels._ENTRIES.values():
    for sig in fn.signatures:
        md = fn.get_metadata(sig) or {}  # None when loaded from the cache
        cpu += sum(v.run for d in md.get("pipeline_times", {}).values() for v in d.values())
marks["numba_pipeline_cpu_s"] = cpu
marks["prefetch"] = kernels._PREFETCH_LOG
print(json.dumps(marks))
"""


MODES = {"process": "1", "process-only": "process", "thread": "thread"}  # --prefetch name -> ANODEC_KERNEL_PREFETCH
#: how the comparison table names each mode
LABELS = {"process": "process, foreground helps (default)", "process-only": "process only", "thread": "thread"}


def _env(cache: str, prefetch: str = "process") -> dict:
    """A child's environment: numba's cache at ``cache``, one thread, this checkout importable."""
    return dict(os.environ, NUMBA_CACHE_DIR=cache, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1",
                ANODEC_KERNEL_PREFETCH=MODES[prefetch],
                PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))


def _run(cache: str, ms: int, cs: int, prefetch: str = "process") -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(ms), str(cs)], env=_env(cache, prefetch),
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        raise SystemExit(f"design() subprocess failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _warmup(cache: str) -> float:
    """Wall time (s) of ``python -m anodec warmup`` into ``cache`` (what ``make venv`` runs after installing)."""
    import time

    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "anodec", "warmup"], env=_env(cache), capture_output=True, text=True,
                         cwd=ROOT)
    if out.returncode:
        raise SystemExit(f"anodec warmup failed:\n{out.stderr[-3000:]}")
    return time.perf_counter() - t


def _span(lo_hi: tuple[float, float]) -> str:
    return f"{lo_hi[0]:.2f} to {lo_hi[1]:.2f}"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-steps", type=int, default=2000)
    ap.add_argument("--controller-steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2, help="cold/cached pairs; the minimum is reported")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--markdown", metavar="PATH", help="also write the table as Markdown")
    ap.add_argument("--prefetch", nargs="+", choices=sorted(MODES), default=["process", "process-only", "thread"],
                    help="where the closed loop compiles in the background (the first one is the main table)")
    a = ap.parse_args(argv)
    load_before = os.getloadavg()[0]
    runs: dict = {m: [] for m in a.prefetch}
    warmed = []
    for _ in range(a.repeats):
        for mode in a.prefetch:
            with tempfile.TemporaryDirectory(prefix="anodec-numba-") as cache:
                cold = _run(cache, a.model_steps, a.controller_steps, mode)
                cached = _run(cache, a.model_steps, a.controller_steps, mode)
            runs[mode].append((cold, cached))
        with tempfile.TemporaryDirectory(prefix="anodec-numba-") as cache:
            w = _warmup(cache)
            after = _run(cache, a.model_steps, a.controller_steps, a.prefetch[0])
        warmed.append((w, after))
    keys = ("model_s", "controller_s", "design_s", "design_main_thread_cpu_s")

    def summary(pairs):
        best = {k: (min(c[k] for c, _ in pairs), min(w[k] for _, w in pairs)) for k in keys}
        wait = {k: (min(c[k] - w[k] for c, w in pairs), max(c[k] - w[k] for c, w in pairs)) for k in keys}
        cpu = min(c["numba_pipeline_cpu_s"] for c, _ in pairs)
        bg = [e[2] for c, _ in pairs for e in c["prefetch"] if e[1] in ("process", "thread")]
        mb = [e[2] for c, _ in pairs for e in c["prefetch"] if e[1] == "process: model backward"]
        return best, wait, cpu, (min(bg) if bg else float("nan")), (min(mb) if mb else float("nan"))

    pairs = runs[a.prefetch[0]]
    best, wait, cpu, bg, mb = summary(pairs)
    after = {k: min(w[k] for _, w in warmed) for k in keys}
    wait_after = {k: min(w[k] - c[k] for (_, w), (_, c) in zip(warmed, pairs)) for k in keys}
    lines = [f"First `design()` on the README's `Tank`, {a.model_steps} model + {a.controller_steps} controller steps, "
             f"float32, 1 thread, fresh subprocesses; minimum over {a.repeats} cold/cached pairs; load average "
             f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after (2 cores, shared). Command: "
             f"`python benchmarks/first_run.py --model-steps {a.model_steps} --controller-steps {a.controller_steps} "
             f"--repeats {a.repeats} --prefetch {' '.join(a.prefetch)}`. Background compile of the closed loop in the first table: "
             f"{LABELS[a.prefetch[0]]}.", "",
             "| phase | cold cache s | cached s | compile wait s (min-max over the pairs) | after `anodec warmup` s | its compile wait s |",
             "|---|---|---|---|---|---|"]
    names = {"model_s": "model phase (wall)", "controller_s": "controller phase (wall)", "design_s": "design() (wall)",
             "design_main_thread_cpu_s": "design(), main-thread CPU"}
    lines += [f"| {names[k]} | {best[k][0]:.2f} | {best[k][1]:.2f} | {_span(wait[k])} | {after[k]:.2f} | {wait_after[k]:.2f} |"
              for k in keys]
    lines += ["", f"`anodec warmup` into an empty cache (what `make venv` runs after installing), wall time: "
              f"{min(w for w, _ in warmed):.1f} s (minimum over {a.repeats}). The last two columns are the first "
              "`design()` after it, in a fresh process, and its difference to the cached run (about 0: nothing left "
              "to compile)."]
    lines += ["", "The main-thread CPU row is the least sensitive to other processes: its difference is the "
              "compilation done in the foreground (the closed-loop kernels compile in the background while "
              "the model trains; a wait for them would show in the controller phase's wall time)."]
    lines += ["", f"CPU seconds in numba's compile pipelines of the `design()` process: {cpu:.1f}; the background "
              f"compile of the closed loop, from its start until the foreground has both closed-loop entry points (wall): "
              f"{bg:.1f} s; of the model's backward kernel (in the same process, first; until the model's first "
              f"backward pass, wall): {mb:.1f} s."]
    if len(a.prefetch) > 1:
        sums = {m: summary(runs[m]) for m in a.prefetch}
        lines += ["", "Compile wait (cold - cached, s; minimum-maximum over the pairs) with the closed loop's background "
                  "compile in each place, the runs alternating in this one run:", "",
                  "| phase | " + " | ".join(LABELS[m] for m in a.prefetch) + " |", "|---|" + "---|" * len(a.prefetch)]
        lines += [f"| {names[k]} | " + " | ".join(_span(sums[m][1][k]) for m in a.prefetch) + " |" for k in keys]
        lines += ["| design() (wall), median of the pairs | "
                  + " | ".join(f"{statistics.median(c['design_s'] - w['design_s'] for c, w in runs[m]):.2f}"
                               for m in a.prefetch) + " |"]
        lines += ["| numba pipeline CPU s in the design() process | "
                  + " | ".join(f"{sums[m][2]:.1f}" for m in a.prefetch) + " |"]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(text)
    res = dict(pairs=pairs, runs=runs, warmed=warmed, compile_wait_s=wait, compile_wait_after_warmup_s=wait_after,
               numba_pipeline_cpu_s=cpu, model_steps=a.model_steps, controller_steps=a.controller_steps)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return res


if __name__ == "__main__":
    main()

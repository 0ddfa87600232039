"""The kernels' speed targets (issue 29): old against new entry points in one process, interleaved.

Three loss-and-gradient steps, float32, one thread, process CPU time:

* **robust**: ``fit_controller_ensemble``'s loss and its gradient as the robust recipe trains it (16 references
  x 500 steps, the mean tracking MSE over 3 frozen models plus ``lam`` times the distance to the start; a PI
  start with anti-windup and feedthrough, as ``RobustRecipe``'s defaults): 3 closed loops on two 8-lane chunks.
  Target <= 3.5 ms.
* **model**: ``fit_model``'s loss and gradients (``kernels._ModelObjective``: batch 5 trials x 500 RK4 steps,
  L = 9; one 8-lane chunk). Target <= 1.0 ms.
* **controller**: ``fit_controller``'s loss and gradient (the paper's layout: 50 constant references x 500
  steps, Lc = 5, ``u`` in [-6, 6]; one 64-lane chunk). Target <= 6 ms.

"old" is every entry point compiled by numba's default pipeline (no SLP vectoriser): for the robust recipe's
8-lane closed loop that is the code before this change (the same bits, ``tests/test_kernels.py``); the model's
entry points and the 64-lane closed loop's were already compiled with the SLP vectoriser before, so for those
two rows "old" is the kernels before that earlier change, and "new" the current ones. "new" is what the
library runs. Both are compiled at the start (the old ones without numba's cache: about a minute); then the
rounds alternate old and new, ``--calls`` calls each, and each keeps the minimum CPU time per call.

Usage::

    python benchmarks/kernel_speed.py [--rounds 10] [--calls 20] [--out benchmarks/kernel_speed.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("ANODEC_KERNEL_PREFETCH", "0")  # no background compile competing with the timed calls

import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from anodec import kernels  # noqa: E402
from anodec._engine import _compiler, closed_loop, entries, model  # noqa: E402
from anodec._version import source_commit  # noqa: E402
from anodec.controllers import NeuralODEController, pi_controller  # noqa: E402
from anodec.integration import simulate_closed_loop  # noqa: E402
from anodec.models import NeuralODEModel  # noqa: E402
from anodec.training import controller_loss  # noqa: E402

torch.set_num_threads(1)

DT, N = 0.01, 500
TARGETS_MS = {"robust": 3.5, "model": 1.0, "controller": 6.0}
LABELS = {"robust": "robust recipe's closed loop (`fit_controller_ensemble`, 16 references x 500, 3 models)",
          "model": "model step (`fit_model`, 5 trials x 500)",
          "controller": "controller step (`fit_controller`, 50 references x 500)"}


def _default_makers() -> dict:
    """The entry-point factories with numba's default pipeline (no SLP vectoriser), not cached."""
    jit = dict(_compiler._JIT, cache=False)
    return {"mf": lambda f: model._make_model_fwd(f, jit), "mb": lambda f: model._make_model_bwd(f, jit),
            "cf": lambda f: closed_loop._make_cl_fwd(f, False, jit), "cb": lambda f: closed_loop._make_cl_bwd(f, False, jit),
            "cfz": lambda f: closed_loop._make_cl_fwd(f, True, jit), "cbz": lambda f: closed_loop._make_cl_bwd(f, True, jit)}


def make_steps() -> dict:
    """The three loss-and-gradient steps (functions of no arguments), on fixed random data."""
    g = torch.Generator().manual_seed(0)
    f32 = torch.float32
    # robust: 3 frozen models, a PI start with anti-windup and feedthrough, 16 references (levels and ramps)
    models = [NeuralODEModel(9, seed=i, dtype=f32).requires_grad_(False) for i in range(3)]
    pi = pi_controller(2.0, 4.0, -6.0, 6.0, dtype=f32, anti_windup=True, feedthrough=True).requires_grad_(True)
    anchor = {k: v.detach().clone() for k, v in pi.state_dict().items()}
    levels = -0.5 + torch.rand(16, 1, generator=g, dtype=f32)
    ramp = torch.linspace(0, 1, N, dtype=f32) * (torch.rand(16, 1, generator=g, dtype=f32) - 0.5)
    refs = (levels + ramp).contiguous()
    pi_params = list(pi.parameters())

    def robust():
        losses = torch.stack([torch.mean((refs - simulate_closed_loop(m, pi, refs, dt=DT)[0]) ** 2) for m in models])
        dist = torch.sqrt(torch.stack([torch.sum((p - anchor[n]) ** 2) for n, p in pi.named_parameters()]).sum() + 1e-12)
        torch.autograd.grad(losses.mean() + 1e-3 * dist, pi_params)

    # model: fit_model's objective (loss and gradients straight from the kernels)
    m = NeuralODEModel(9, seed=0, dtype=f32)
    t = torch.arange(N, dtype=f32) * DT
    u = 2.0 * torch.sin(2 * torch.pi * (0.2 + 2 * torch.rand(5, 1, generator=g, dtype=f32)) * t)
    phi = 0.3 * torch.tanh(torch.cumsum(u, dim=1) * DT)
    objective = kernels._ModelObjective(u, phi, DT)
    m_params = list(m.parameters())

    def model_step():
        objective(*m_params)

    # controller: fit_controller's loss on the paper's layout
    frozen = NeuralODEModel(9, seed=1, dtype=f32).requires_grad_(False)
    ctl = NeuralODEController(5, -6.0, 6.0, seed=0, dtype=f32)
    ref50 = (-0.6 + 1.2 * torch.rand(50, 1, generator=g, dtype=f32)).expand(50, N).contiguous()
    c_params = list(ctl.parameters())

    def controller_step():
        torch.autograd.grad(controller_loss(frozen, ctl, ref50, DT, "fast", 4e-4), c_params)

    return {"robust": robust, "model": model_step, "controller": controller_step}


def _min_ms(fn, calls: int) -> float:
    best = float("inf")
    for _ in range(calls):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best * 1e3


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--rounds", type=int, default=10, help="alternating old/new rounds (default 10)")
    ap.add_argument("--calls", type=int, default=20, help="calls per round and variant (default 20)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "kernel_speed.md"))
    args = ap.parse_args(argv)
    load_before = os.getloadavg()
    steps = make_steps()
    t0 = time.perf_counter()
    variants = {}
    for name, makers in (("new", entries._MAKERS), ("old", _default_makers())):
        entries._MAKERS, entries._ENTRIES = makers, {}
        for fn in steps.values():  # compiles (old) or loads from numba's cache (new)
            fn()
        variants[name] = (makers, entries._ENTRIES)
    compile_s = time.perf_counter() - t0
    best = {(v, k): float("inf") for v in variants for k in steps}
    for _ in range(args.rounds):
        for v, (makers, ents) in variants.items():
            entries._MAKERS, entries._ENTRIES = makers, ents
            for k, fn in steps.items():
                fn()
                best[v, k] = min(best[v, k], _min_ms(fn, args.calls))
    entries._MAKERS, entries._ENTRIES = variants["new"]
    load_after = os.getloadavg()
    rows = []
    for k in steps:
        old, new = best["old", k], best["new", k]
        rows.append(f"| {LABELS[k]} | {old:.3f} | {new:.3f} | {new / old:.2f} | <= {TARGETS_MS[k]:g} | "
                    f"{'yes' if new <= TARGETS_MS[k] else 'no'} |")
    text = "\n".join([
        "# Kernel speed: old against new entry points, one process (issue 29)",
        "",
        f"`python benchmarks/kernel_speed.py --rounds {args.rounds} --calls {args.calls}` at commit {source_commit()}, "
        f"{_cpu_model()}, {os.cpu_count()} cores, python {platform.python_version()}, torch {torch.__version__}, "
        f"numba {__import__('numba').__version__}; load average {load_before[0]:.2f} before, {load_after[0]:.2f} "
        f"after (a shared machine: absolute times are noisy, the ratio of the two variants, measured interleaved, "
        f"less so). float32, one thread; minimum process CPU time per call over {args.rounds} alternating rounds "
        f"of {args.calls} calls; compiling took {compile_s:.0f} s.",
        "",
        "\"old\": every entry point compiled by numba's default pipeline (for the robust recipe's 8-lane closed loop "
        "the code before this change, with the same bits; the model's and the 64-lane closed loop's entry points "
        "already used the SLP vectoriser before, so there \"old\" is the kernels before that). \"new\": what the "
        "library runs (the SLP vectoriser on every fixed-width entry point; the same bits, `tests/test_kernels.py`).",
        "",
        "| step (loss and gradient) | old ms | new ms | new / old | target ms | met |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ])
    with open(args.out, "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

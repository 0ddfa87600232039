"""How training cost grows with the work: probing trials, trial length, references per batch, threads.

One optimizer step is what ``anodec.training`` runs, float32: for M, ``fit_model``'s
step (``training._model_step_fn``: the kernels' loss and gradients without autograd,
then clip 1.0 and Adam); for C, rollout (fast kernels) + loss + backward through
autograd + clip 1.0 and Adam (``training._Adam``, torch's arithmetic op for op).

* **M** (model step): batch = trials - 1 (one validation trial), ``N = duration / dt``.
* **C** (controller step): batch = references per step, horizon ``N = duration / dt``,
  frozen model (L = 9), controller Lc = 5.

Swept one at a time around the paper's point (6 trials, 5 s, 50 references):
trials 6, 12, 24, 48; trial length 5, 10, 20 s (model data and controller horizon
together); references per batch 10, 50, 200. "per design" is projected from the
measured step costs: 50,000 M + 12,000 C steps (the paper's), validation passes
and probing not included. The exponent is the least-squares slope of log cost
against log size (1 = linear).

Ensemble size K = 1, 4, 16 (the robust recipe, ``anodec.robust``): its K models
are K *separate* fits (``_fit_ensemble`` calls ``fit_model`` once per model), so
"M step" there is one Adam step of each of the K models (K independent optimizers,
batch 5 trials each); "C step" is one step of ``fit_controller_ensemble``'s loss
(a PI-started controller, ``batch_size = 16`` references, the tracking MSE
averaged over the K frozen models plus the distance to the start), i.e. K
closed-loop rollouts and their backward passes. "per design" for the ensemble
rows is projected with the recipe's step counts (3,000 M steps, i.e. 3,000 Adam steps of
each of the K models, + 1,500 C steps;
refits, retraining rounds and validation not included).

Two cores: the largest batches are also run with ``kernels.set_num_threads(2)``
(the lanes are cut into 64-lane chunks that the threads share, so only batches
of more than 64 trajectories have work for a second thread); the weights'
gradients are checked to be bit-identical to one thread.

Timings are minima over repeats (other processes only add time): process CPU
time for the one-thread rows, wall-clock time for the 1- vs 2-thread comparison;
the process is pinned to at most two cores.

Usage::

    python benchmarks/scaling.py [--quick] [--out benchmarks]   # writes scaling.md, scaling.json, scaling.png
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from anodec import kernels, training  # noqa: E402
from anodec.controllers import NeuralODEController, pi_controller  # noqa: E402
from anodec.integration import simulate_closed_loop  # noqa: E402
from anodec.models import NeuralODEModel  # noqa: E402
from anodec.robust import ROBUST  # noqa: E402
from anodec.training import controller_loss  # noqa: E402

torch.set_num_threads(1)
DT = 0.01
PAPER_M, PAPER_C = 50_000, 12_000
BASE = dict(trials=6, duration=5.0, refs=50)
SWEEPS = {"trials": [6, 12, 24, 48], "duration": [5.0, 10.0, 20.0], "refs": [10, 50, 200]}
ENSEMBLE = [1, 4, 16]


def _min_ms(step, n: int, warm: int = 2, clock=time.process_time) -> float:
    """Minimum over ``n`` calls of ``step`` in ms (process CPU time by default; wall time for threads)."""
    for _ in range(warm):
        step()
    best = float("inf")
    for _ in range(n):
        t0 = clock()
        step()
        best = min(best, clock() - t0)
    return best * 1e3


def _adam_step(params, loss_fn):
    """The controller loops' step (``anodec.training._adam_step``)."""
    opt = training._Adam(params, 1e-3, 1.0)
    return lambda: training._adam_step(opt, params, loss_fn)


def model_step(trials: int, duration: float):
    rng = np.random.default_rng(0)
    n = int(round(duration / DT))
    t = np.arange(n) * DT
    b = trials - 1
    u = sum(2.0 * np.sin(2 * np.pi * rng.uniform(0.2, 2.0, (b, 1)) * t + rng.uniform(0, 6.3, (b, 1)))
            for _ in range(3))
    y = 0.3 * np.tanh(np.cumsum(u, axis=1) * DT)
    u_t, y_t = torch.tensor(u, dtype=torch.float32), torch.tensor(y, dtype=torch.float32)
    model = NeuralODEModel(9, seed=0, dtype=torch.float32)
    return training._model_step_fn(model, u_t, y_t, DT, "fast", "linear", None, 1e-3, 1.0)


def controller_step(refs: int, duration: float):
    n = int(round(duration / DT))
    model = NeuralODEModel(9, seed=1, dtype=torch.float32).requires_grad_(False)
    ctl = NeuralODEController(5, -6.0, 6.0, seed=0, dtype=torch.float32)
    gen = torch.Generator().manual_seed(1)
    params = list(ctl.parameters())

    def loss():
        levels = torch.rand(refs, 1, generator=gen, dtype=torch.float64) * 1.2 - 0.6
        return controller_loss(model, ctl, levels.to(torch.float32).expand(refs, n).contiguous(), DT, "fast", 4e-4)

    return _adam_step(params, loss)


def ensemble_model_step(k: int, trials: int = BASE["trials"], duration: float = BASE["duration"]):
    """One Adam step of each of ``k`` separately fitted models (as ``anodec.robust._fit_ensemble``)."""
    steps = [model_step(trials, duration) for _ in range(k)]

    def step():
        for s in steps:
            s()

    return step


def ensemble_controller_step(k: int, duration: float = BASE["duration"], batch: int = ROBUST.batch_size):
    """One step of ``fit_controller_ensemble``'s loss on ``k`` frozen models (mean over models)."""
    n = int(round(duration / DT))
    models = [NeuralODEModel(9, seed=1 + j, dtype=torch.float32).requires_grad_(False) for j in range(k)]
    ctl = pi_controller(1.0, 2.0, -6.0, 6.0, seed=0, dtype=torch.float32)
    anchor = {name: p.detach().clone() for name, p in ctl.named_parameters()}
    for name, mask in ctl.structural.items():
        getattr(ctl, name).register_hook(functools.partial(torch.mul, other=mask.to(torch.float32)))
    gen = torch.Generator().manual_seed(1)
    params = list(ctl.parameters())

    def loss():
        ref = (torch.rand(batch, 1, generator=gen, dtype=torch.float64) * 1.2 - 0.6).to(torch.float32)
        ref = ref.expand(batch, n).contiguous()
        losses = torch.stack([torch.mean((ref - simulate_closed_loop(m, ctl, ref, dt=DT, backend="fast")[0]) ** 2)
                              for m in models])
        dist = torch.sqrt(sum(torch.sum((p - anchor[name]) ** 2) for name, p in ctl.named_parameters()) + 1e-12)
        return losses.mean() + ROBUST.lam * dist

    return _adam_step(params, loss)


def _grads_bits(threads: int, refs: int, duration: float) -> list[bytes]:
    """Controller gradients of one closed-loop loss with ``threads`` threads (for the bit-identity check)."""
    kernels.set_num_threads(threads)
    try:
        n = int(round(duration / DT))
        model = NeuralODEModel(9, seed=1, dtype=torch.float32).requires_grad_(False)
        ctl = NeuralODEController(5, -6.0, 6.0, seed=0, dtype=torch.float32)
        levels = torch.linspace(-0.6, 0.6, refs, dtype=torch.float32)[:, None].expand(refs, n).contiguous()
        controller_loss(model, ctl, levels, DT, "fast", 4e-4).backward()
        return [p.grad.numpy().tobytes() for p in ctl.parameters()]
    finally:
        kernels.set_num_threads(1)


def exponent(xs, ys) -> float:
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def run(quick: bool) -> dict:
    n = 6 if quick else 20
    rows = []
    for axis, values in SWEEPS.items():
        for v in values:
            p = dict(BASE, **{axis: v})
            m = _min_ms(model_step(p["trials"], p["duration"]), n)
            c = _min_ms(controller_step(p["refs"], p["duration"]), max(3, n // 2))
            rows.append(dict(axis=axis, value=v, model_batch=p["trials"] - 1, refs=p["refs"],
                             steps=int(round(p["duration"] / DT)), model_ms=m, controller_ms=c,
                             design_min=(PAPER_M * m + PAPER_C * c) / 1e3 / 60.0))
    ens = []
    for k in ENSEMBLE:
        m = _min_ms(ensemble_model_step(k), max(3, n // max(1, k // 2)))
        c = _min_ms(ensemble_controller_step(k), max(3, n // max(1, k // 2)))
        ens.append(dict(k=k, model_batch=BASE["trials"] - 1, refs=ROBUST.batch_size,
                        steps=int(round(BASE["duration"] / DT)), model_ms=m, controller_ms=c,
                        design_min=(ROBUST.model_steps * m + ROBUST.controller_steps * c) / 1e3 / 60.0))
    exps = {}
    for axis in SWEEPS:
        sel = [r for r in rows if r["axis"] == axis]
        xs = [r["value"] for r in sel]
        exps[axis] = dict(model=exponent(xs, [r["model_ms"] for r in sel]),
                          controller=exponent(xs, [r["controller_ms"] for r in sel]),
                          design=exponent(xs, [r["design_min"] for r in sel]))
    ks = [r["k"] for r in ens]
    exps["ensemble"] = dict(model=exponent(ks, [r["model_ms"] for r in ens]),
                            controller=exponent(ks, [r["controller_ms"] for r in ens]),
                            design=exponent(ks, [r["design_min"] for r in ens]))
    # two cores, same run: the largest closed-loop batch and the paper's batch
    cores = []
    try:
        ncpu = len(os.sched_getaffinity(0))
    except AttributeError:
        ncpu = os.cpu_count() or 1
    if ncpu >= 2:
        for refs in (50, 200):
            wall = time.perf_counter
            one = _min_ms(controller_step(refs, 5.0), max(3, n // 2), clock=wall)
            kernels.set_num_threads(2)
            try:
                two = _min_ms(controller_step(refs, 5.0), max(3, n // 2), clock=wall)
            finally:
                kernels.set_num_threads(1)
            identical = _grads_bits(1, refs, 5.0) == _grads_bits(2, refs, 5.0)
            cores.append(dict(refs=refs, chunks=kernels._layout(refs)[0], one_ms=one, two_ms=two, speedup=one / two,
                              bit_identical=identical))
    return dict(rows=rows, ensemble=ens, exponents=exps, cores=cores, repeats=n, machine=machine_info(), quick=quick)


def machine_info() -> dict:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    import numba

    return dict(cpu=cpu, cores=os.cpu_count(), python=platform.python_version(), torch=torch.__version__,
                numpy=np.__version__, numba=numba.__version__, load_before=os.getloadavg()[0])


def markdown(res: dict, cmd: str) -> str:
    m = res["machine"]
    lines = [f"Measured by `{cmd}` on {m['cpu']} ({m['cores']} cores, shared: load average "
             f"{m['load_before']:.1f} before, {os.getloadavg()[0]:.1f} after), torch {m['torch']}, numba {m['numba']}. "
             f"float32, one thread unless stated, minimum of {res['repeats']} steps (process CPU time; wall time for "
             "the thread comparison). "
             "\"design\" = 50,000 M + 12,000 C steps projected from the step costs (validation and probing excluded).",
             "",
             "| swept | value | model batch | refs/step | RK4 steps | M ms/step | C ms/step | design min |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['axis']} | {r['value']:g} | {r['model_batch']} | {r['refs']} | {r['steps']} | "
                     f"{r['model_ms']:.2f} | {r['controller_ms']:.2f} | {r['design_min']:.1f} |")
    base = [r for r in res["rows"] if all(r[k] == v for k, v in (("model_batch", BASE["trials"] - 1),
                                                                  ("refs", BASE["refs"]),
                                                                  ("steps", int(round(BASE["duration"] / DT)))))]
    if len(base) > 1:
        lines += ["", f"Noise: the paper's point (6 trials, 5 s, 50 references) is measured once per sweep; its "
                  f"{len(base)} measurements span M {min(r['model_ms'] for r in base):.2f}-"
                  f"{max(r['model_ms'] for r in base):.2f} ms and C {min(r['controller_ms'] for r in base):.2f}-"
                  f"{max(r['controller_ms'] for r in base):.2f} ms in this run."]
    if res.get("ensemble"):
        lines += ["", f"Ensemble size K (the robust recipe): M = one Adam step of each of the K models, which are "
                  f"K separate fits (batch {BASE['trials'] - 1} trials, 500 RK4 steps each); C = one step of "
                  f"`fit_controller_ensemble`'s loss (PI-started controller, {ROBUST.batch_size} references, mean "
                  f"over the K models: K closed-loop rollouts); design = {ROBUST.model_steps:,} M (each model's "
                  f"{ROBUST.model_steps:,} steps) + "
                  f"{ROBUST.controller_steps:,} C steps (the recipe's first fit and training; refits and "
                  "validation excluded).", "",
                  "| K models | M ms/step (all K) | C ms/step | design min |", "|---|---|---|---|"]
        for r in res["ensemble"]:
            lines.append(f"| {r['k']} | {r['model_ms']:.2f} | {r['controller_ms']:.2f} | {r['design_min']:.1f} |")
    lines += ["", "Fitted exponents (cost ~ size^k; 1 = linear):", "",
              "| swept | M step | C step | design |", "|---|---|---|---|"]
    for axis, e in res["exponents"].items():
        lines.append(f"| {axis} | {e['model']:.2f} | {e['controller']:.2f} | {e['design']:.2f} |")
    if res["cores"]:
        lines += ["", "Two cores for one design (closed-loop step, 5 s horizon; same run, shared machine: noisy):", "",
                  "| refs/step | 64-lane chunks | 1 thread ms | 2 threads ms | speed-up | gradients bit-identical |",
                  "|---|---|---|---|---|---|"]
        for c in res["cores"]:
            lines.append(f"| {c['refs']} | {c['chunks']} | {c['one_ms']:.2f} | {c['two_ms']:.2f} | "
                         f"{c['speedup']:.2f}x | {'yes' if c['bit_identical'] else 'NO'} |")
    return "\n".join(lines) + "\n"


def figure(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    axes_names = list(SWEEPS) + (["ensemble"] if res.get("ensemble") else [])
    fig, axes = plt.subplots(1, len(axes_names), figsize=(3.7 * len(axes_names), 3.4))
    labels = {"trials": "probing trials", "duration": "trial length / horizon (s)", "refs": "references per step",
              "ensemble": "ensemble size K (models)"}
    for ax, axis in zip(axes, axes_names):
        if axis == "ensemble":
            sel = res["ensemble"]
            xs = [r["k"] for r in sel]
        else:
            sel = [r for r in res["rows"] if r["axis"] == axis]
            xs = [r["value"] for r in sel]
        e = res["exponents"][axis]
        ax.loglog(xs, [r["model_ms"] for r in sel], "o-", label=f"M step (k={e['model']:.2f})")
        ax.loglog(xs, [r["controller_ms"] for r in sel], "s-", label=f"C step (k={e['controller']:.2f})")
        ax.set_xlabel(labels[axis])
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{x:g}" for x in xs])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("ms per optimizer step")
    fig.suptitle("anodec fast kernels: cost per optimizer step (float32, 1 thread)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 repeats instead of 20")
    ap.add_argument("--out", metavar="DIR", help="write scaling.md, scaling.json and scaling.png into DIR")
    a = ap.parse_args(argv)
    try:  # at most two cores: one for the 1-thread rows, two for the 2-thread comparison
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[-2:]))
    except (AttributeError, OSError):
        pass
    kernels.warmup(model_batches=(5, 11, 23, 47), closed_loop_batches=(10, 50, 200))
    res = run(a.quick)
    cmd = "python benchmarks/scaling.py" + (" --quick" if a.quick else "") + (f" --out {a.out}" if a.out else "")
    text = markdown(res, cmd)
    print(text)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "scaling.md"), "w") as f:
            f.write(text)
        with open(os.path.join(a.out, "scaling.json"), "w") as f:
            json.dump(res, f, indent=2)
        figure(res, os.path.join(a.out, "scaling.png"))
    return res


if __name__ == "__main__":
    main()

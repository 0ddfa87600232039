"""Where one model training step's time goes: fused kernels, glue, clip and Adam.

The model step of ``benchmarks/train_speed.py`` (batch 5 x 500 RK4 steps, L = 9,
float32, one thread), split into parts measured in the same run (process CPU
time, minimum over the repeats, so other processes only ever add time):

* ``forward kernel`` / ``backward kernel``: the compiled entry points alone, called on
  preallocated arrays (what no Python-side change can remove);
* ``loss and gradients``: the training path, ``anodec.kernels._ModelObjective``
  (the kernels, the loss and the output cotangent without autograd);
* ``clip and Adam``: ``anodec.training._Adam`` (torch's arithmetic, op for op);
* ``whole step``: the library's step (``anodec.training._model_step_fn``, what
  ``fit_model`` runs).

The same step through autograd (``model_loss(...).backward()``) and
``clip_grad_norm_`` + ``torch.optim.Adam`` (the library's path before) is timed in
the same run; both give the same bits (``tests/test_training.py``). Issue 14 asks
for the whole step at 1 ms or less.

Usage::

    python benchmarks/step_breakdown.py [--repeats 300] [--out benchmarks/step_breakdown.md]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# train_speed pins one thread and one core when it is imported, before numpy and torch load
sys.path.insert(0, os.path.dirname(__file__))
from train_speed import DT, L, machine_info, make_problem  # noqa: E402, I001

import numpy as np  # noqa: E402
import torch  # noqa: E402

from anodec import kernels, training  # noqa: E402
from anodec._engine import _compiler  # noqa: E402
from anodec._engine import model as model_kernels  # noqa: E402
from anodec.models import NeuralODEModel  # noqa: E402
from anodec.training import model_loss  # noqa: E402

torch.set_num_threads(1)


def _min_ms(fn, n: int, warm: int = 20) -> float:
    for _ in range(warm):
        fn()
    best = np.inf
    for _ in range(n):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return 1e3 * float(best)


def measure(repeats: int) -> dict[str, float]:
    P = make_problem(0)
    dtype = torch.float32

    def new_model() -> NeuralODEModel:
        model = NeuralODEModel(L, dtype=dtype)
        with torch.no_grad():
            for name, k in (("A1", "mA1"), ("b1", "mb1"), ("A2", "mA2"), ("b2", "mb2")):
                getattr(model, name).copy_(torch.tensor(P[k], dtype=dtype).reshape(getattr(model, name).shape))
        return model

    u, y = torch.tensor(P["u"], dtype=dtype), torch.tensor(P["y"], dtype=dtype)

    # the library's step (fit_model's) and its parts
    model = new_model()
    params = list(model.parameters())
    step = training._model_step_fn(model, u, y, DT, "fast", "linear", None, 1e-3, 1.0)
    objective = kernels._ModelObjective(u, y, DT)
    adam = training._Adam(params, 1e-3, 1.0)
    grads = objective(*params)[1]
    assert grads is not None

    def clip_adam():
        adam.step([g.clone() for g in grads])

    def clone_grads():
        [g.clone() for g in grads]

    # the same step through autograd and torch.optim (the previous path; the same bits)
    ref = new_model()
    ref_params = list(ref.parameters())
    opt = torch.optim.Adam(ref_params, lr=1e-3)

    def autograd_step():
        opt.zero_grad(set_to_none=True)
        loss = model_loss(ref, u, y, DT, "fast")
        loss.backward()
        torch.nn.utils.clip_grad_norm_(ref_params, 1.0)
        opt.step()

    def autograd_loss():
        ref.zero_grad(set_to_none=True)
        model_loss(ref, u, y, DT, "fast").backward()

    # the raw entry points on preallocated arrays, as the objective calls them
    npd = np.dtype(np.float32)
    W = model.A1.detach().numpy().copy()
    b1 = model.b1.detach().numpy().copy()
    a2 = model.A2.detach().numpy().reshape(-1).copy()
    b2 = model.b2.detach().numpy().reshape(-1).copy()
    B, N = u.shape
    nch, w = kernels._layout(B)
    cs = kernels._consts(DT, npd)
    uL = kernels._to_lanes(u.numpy(), nch, w)
    X, K = np.empty((nch, N, L, w), npd), np.empty((nch, N - 1, 4, L, w), npd)
    phiL = np.empty((nch, N, w), npd)
    fwd, bwd = kernels._entry("mf", w), kernels._entry("mb", w)
    s_f = kernels._scratch(npd, (L, w), w, L * w)
    s_b = kernels._scratch(npd, (L, w), (L, w), (4, L, w), (L, w), (L, w), w, w, w)
    gL = np.ones((nch, N, w), npd)
    gW, gb1 = np.empty((nch, L, L + 1, w), npd), np.empty((nch, L, w), npd)
    ga2, gb2, gu = np.empty((nch, L, w), npd), np.empty((nch, w), npd), np.empty((1, 1, w), npd)

    def kf():
        fwd(W, b1, a2, b2, uL, cs, X, K, phiL, 0, nch, *s_f)

    def kb():
        bwd(W, a2, uL, cs, X, K, gL, False, gW, gb1, ga2, gb2, gu, 0, nch, *s_b)

    # the same backward entry point from numba's default pipeline (no SLP vectoriser), for comparison
    bwd_default = model_kernels._make_model_bwd(w, dict(_compiler._JIT, cache=False))

    def kb_default():
        bwd_default(W, a2, uL, cs, X, K, gL, False, gW, gb1, ga2, gb2, gu, 0, nch, *s_b)

    kf()  # the backward reads the forward's states
    return {"whole step": _min_ms(step, repeats), "loss and gradients": _min_ms(lambda: objective(*params), repeats),
            "clip and Adam": _min_ms(clip_adam, repeats) - _min_ms(clone_grads, repeats),
            "forward kernel": _min_ms(kf, repeats), "backward kernel": _min_ms(kb, repeats),
            "autograd step": _min_ms(autograd_step, repeats), "autograd loss": _min_ms(autograd_loss, repeats),
            "backward kernel, default pipeline": _min_ms(kb_default, repeats)}


def report(r: dict[str, float], info: dict, repeats: int) -> str:
    kern = r["forward kernel"] + r["backward kernel"]
    whole = r["whole step"]
    rows = [("forward kernel", r["forward kernel"]), ("backward kernel", r["backward kernel"]),
            ("kernels together", kern),
            ("loss and gradients, the rest (`_ModelObjective` - kernels)", r["loss and gradients"] - kern),
            ("clip and Adam (`_Adam.step`)", r["clip and Adam"]),
            ("the rest (whole step - loss and gradients - clip and Adam)",
             whole - r["loss and gradients"] - r["clip and Adam"]),
            ("**whole step** (`fit_model`'s)", whole)]
    lines = [f"Measured by `python benchmarks/step_breakdown.py --repeats {repeats}` on {info['cpu']} "
             f"({info['cores']} cores), torch {info['torch']}, numba {info['numba']}: the model step of "
             "`benchmarks/train_speed.py` (batch 5 x 500 RK4 steps, L = 9, float32, one thread), process CPU time, "
             "minimum over the repeats; differences of minima, so the derived rows are approximate.", "",
             "| part | ms | share of the step |", "|---|---|---|"]
    lines += [f"| {name} | {ms:.3f} | {100 * ms / whole:.0f} % |" for name, ms in rows]
    old = r["autograd step"]
    lines += ["", "The same step through autograd and `torch.optim` (the library's path before; the same bits, "
              "`tests/test_training.py`), in this run:", "",
              "| part | ms |", "|---|---|",
              f"| loss and gradients through autograd (`model_loss(...).backward()`) | {r['autograd loss']:.3f} |",
              f"| zero_grad, `clip_grad_norm_` and `torch.optim.Adam` (step - loss) | {old - r['autograd loss']:.3f} |",
              f"| **whole step** | {old:.3f} |", "",
              f"The library's step takes {whole / old:.2f} times the autograd step's time."]
    rest = whole - kern
    if kern > 1.0:
        verdict = (f"The two kernels alone take {kern:.2f} ms, above the 1 ms that issue 14 asks for the whole step, so "
                   "no Python-side saving reaches it.")
    else:
        verdict = (f"The two kernels take {kern:.2f} ms; the other {rest:.2f} ms of the step are Python-side cost "
                   "(the loss, the cotangent and the lane sums, clip and Adam), so the 1 ms that issue 14 asks for the "
                   "whole step needs that cost removed too.")
    verdict += (" The model entry points are compiled with LLVM's SLP vectoriser (`anodec._engine._compiler._SLPCompiler`), which "
                "gives the same bits as numba's default pipeline (`tests/test_kernels.py`); any other change to the "
                "kernels' arithmetic that does not keep every bit would change every committed result.")
    ratio = r["backward kernel"] / r["forward kernel"]
    lines += ["", f"The backward kernel takes {ratio:.1f} times the forward kernel. {verdict}", "",
              "The same backward entry point compiled by numba's default pipeline (no SLP vectoriser: what the "
              f"kernels were before), measured in this run: {r['backward kernel, default pipeline']:.3f} ms, "
              f"{r['backward kernel, default pipeline'] / r['backward kernel']:.1f} times the vectorised one."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=300)
    p.add_argument("--out", default=None, help="write the markdown table here")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    kernels.warmup()
    text = report(measure(args.repeats), machine_info(), args.repeats)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

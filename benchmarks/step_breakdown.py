"""Where one model training step's time goes: fused kernels, autograd glue, optimizer.

The model step of ``benchmarks/train_speed.py`` (batch 5 x 500 RK4 steps, L = 9,
float32, one thread, the training path ``anodec.training.model_loss(..., "fast")``),
split into parts measured in the same run (process CPU time, minimum over the
repeats, so other processes only ever add time):

* ``forward kernel`` / ``backward kernel``: the compiled entry points alone, called on
  preallocated arrays (what no Python-side change can remove);
* ``loss forward + backward``: the same through torch autograd (lane layout, scratch
  arrays, the gradient sums, the MSE);
* ``whole step``: plus ``zero_grad``, the global-norm clip and Adam.

The differences give the glue and the optimizer's share. Issue 14 asks for the
whole step at 1 ms or less.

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

from anodec import _rk4, kernels  # noqa: E402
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
    model = NeuralODEModel(L, dtype=dtype)
    with torch.no_grad():
        for name, k in (("A1", "mA1"), ("b1", "mb1"), ("A2", "mA2"), ("b2", "mb2")):
            getattr(model, name).copy_(torch.tensor(P[k], dtype=dtype).reshape(getattr(model, name).shape))
    u, y = torch.tensor(P["u"], dtype=dtype), torch.tensor(P["y"], dtype=dtype)
    params = list(model.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = model_loss(model, u, y, DT, "fast")
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    def loss_fb():
        model_loss(model, u, y, DT, "fast").backward()

    def loss_f():
        with torch.no_grad():
            model_loss(model, u, y, DT, "fast")

    # the raw entry points on preallocated arrays, as _ModelRollout calls them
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
    bwd_default = _rk4._make_model_bwd(w, dict(_rk4._JIT, cache=False))

    def kb_default():
        bwd_default(W, a2, uL, cs, X, K, gL, False, gW, gb1, ga2, gb2, gu, 0, nch, *s_b)

    kf()  # the backward reads the forward's states
    return {"whole step": _min_ms(step, repeats), "loss forward + backward": _min_ms(loss_fb, repeats),
            "loss forward": _min_ms(loss_f, repeats), "forward kernel": _min_ms(kf, repeats),
            "backward kernel": _min_ms(kb, repeats), "backward kernel, default pipeline": _min_ms(kb_default, repeats)}


def report(r: dict[str, float], info: dict, repeats: int) -> str:
    kern = r["forward kernel"] + r["backward kernel"]
    rows = [("forward kernel", r["forward kernel"]), ("backward kernel", r["backward kernel"]),
            ("kernels together", kern),
            ("autograd and loss glue (loss forward + backward - kernels)", r["loss forward + backward"] - kern),
            ("zero_grad, clip and Adam (whole step - loss forward + backward)",
             r["whole step"] - r["loss forward + backward"]),
            ("**whole step**", r["whole step"])]
    lines = [f"Measured by `python benchmarks/step_breakdown.py --repeats {repeats}` on {info['cpu']} "
             f"({info['cores']} cores), torch {info['torch']}, numba {info['numba']}: the model step of "
             "`benchmarks/train_speed.py` (batch 5 x 500 RK4 steps, L = 9, float32, one thread), process CPU time, "
             "minimum over the repeats; differences of minima, so the derived rows are approximate.", "",
             "| part | ms | share of the step |", "|---|---|---|"]
    lines += [f"| {name} | {ms:.3f} | {100 * ms / r['whole step']:.0f} % |" for name, ms in rows]
    ratio = r["backward kernel"] / r["forward kernel"]
    rest = r["whole step"] - kern
    if kern > 1.0:
        verdict = (f"The two kernels alone take {kern:.2f} ms, above the 1 ms that issue 14 asks for the whole step, so "
                   "no Python-side saving reaches it.")
    else:
        verdict = (f"The two kernels take {kern:.2f} ms; the other {rest:.2f} ms of the step are Python-side cost "
                   "(autograd glue, zero_grad, clip and Adam), so the 1 ms that issue 14 asks for the whole step "
                   "needs that cost removed too.")
    verdict += (" The model entry points are compiled with LLVM's SLP vectoriser (`anodec._rk4._SLPCompiler`), which "
                "gives the same bits as numba's default pipeline (`tests/test_kernels.py`); any other change to the "
                "kernels' arithmetic that does not keep every bit would change every committed result.")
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

"""One deployed controller step (100 Hz loop): u_k from xi_c(t_k), then one RK4 step.

The controller ODE is linear with phi and ref held over the period, so one
3/8-rule RK4 step folds into ``xi_c <- M xi_c + N [phi; ref; 1]``
(``fold_linear_rk4``). The deployed implementation is
``NeuralODEController.runtime(dt)`` (:class:`anodec.controllers.NeuralControllerRuntime`),
the object ``anodec.evaluate`` and the rig loops call every period; it is
timed (median and p99, microseconds, 1 thread) beside torch eager running the
four RK4 stages, the obviously-correct reference it is checked against.

Usage::

    python benchmarks/controller_deploy.py [--n 20000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

torch.set_num_threads(1)
DT, LC, U_MIN, U_MAX = 0.01, 5, -6.0, 6.0


def _time_us(fn, n: int) -> tuple[float, float]:
    for _ in range(min(1000, n)):
        fn()
    ts = np.empty(n)
    pc = time.perf_counter_ns
    for i in range(n):
        t0 = pc()
        fn()
        ts[i] = pc() - t0
    ts /= 1e3
    return float(np.median(ts)), float(np.percentile(ts, 99))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--markdown", metavar="PATH", help="append the table as Markdown to PATH (the README block)")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    cA1 = rng.normal(0, 0.3, (LC, LC + 2))
    cb1 = rng.normal(0, 0.1, LC)
    a2 = rng.normal(0, 0.3, LC)
    b2 = 0.05
    phi, ref = 0.1, 0.3

    # torch eager, RK4 stages
    tA = torch.tensor(cA1)
    tb = torch.tensor(cb1)
    ta2 = torch.tensor(a2)
    xt = torch.zeros(LC, dtype=torch.float64)
    w = torch.tensor([phi, ref], dtype=torch.float64)

    def torch_step():
        nonlocal xt
        with torch.no_grad():
            u = (U_MAX - U_MIN) * (0.5 * torch.tanh(ta2 @ xt + b2) + 0.5) + U_MIN

            def f(x):
                return tA[:, :LC] @ x + tA[:, LC:] @ w + tb

            k1 = f(xt)
            k2 = f(xt + DT * k1 / 3)
            k3 = f(xt + DT * (k2 - k1 / 3))
            k4 = f(xt + DT * (k1 - k2 + k3))
            xt = xt + (k1 + 3 * (k2 + k3) + k4) * DT * 0.125
            return float(u)

    # anodec's own deployed form: what anodec.evaluate and the rig loop call every period
    from anodec.controllers import NeuralODEController

    ctl = NeuralODEController(LC, U_MIN, U_MAX, dtype=torch.float64)
    with torch.no_grad():
        ctl.A1.copy_(torch.tensor(cA1))
        ctl.b1.copy_(torch.tensor(cb1))
        ctl.A2.copy_(torch.tensor(a2)[None])
        ctl.b2.fill_(b2)
    runtime = ctl.runtime(DT)
    runtime.reset()

    def runtime_step():
        return runtime.step(phi, ref)

    # both agree
    us = [[s() for _ in range(50)] for s in (torch_step, runtime_step)]
    assert np.allclose(us[0], us[1], rtol=1e-12), "the deployed controller disagrees with the 4-stage RK4"
    res = {}
    for name, fn in (("anodec NeuralControllerRuntime.step (deployed)", runtime_step),
                     ("torch eager (4 stages, reference)", torch_step)):
        res[name] = _time_us(fn, a.n)
    print(f"one controller step (u_k, then one RK4 step), n={a.n}, 1 thread")
    print("| implementation | median us | p99 us |\n|---|---|---|")
    for k, (m, p) in res.items():
        print(f"| {k} | {m:.2f} | {p:.2f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({k: dict(median_us=m, p99_us=p) for k, (m, p) in res.items()}, f, indent=2)
    if a.markdown:
        lines = [f"\nThe deployed controller, one period (u_k, then one RK4 step of the 5-dim controller ODE), "
                 f"wall time per call, n = {a.n} (`python benchmarks/controller_deploy.py --markdown {a.markdown}`):\n",
                 "| implementation | median µs | p99 µs |", "|---|---|---|"]
        lines += [f"| {k} | {m:.2f} | {p:.2f} |" for k, (m, p) in res.items()]
        with open(a.markdown, "a") as f:
            f.write("\n".join(lines) + "\n")
    return res


if __name__ == "__main__":
    main()

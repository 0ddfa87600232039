"""The feedforward planner's step: compiled adjoint against torch autograd, measured in one run.

    python benchmarks/feedforward_speed.py   # writes benchmarks/feedforward_speed.md

One planner iteration (rollout of ``clip(u_ff + PI)`` on every model and the gradient of the loss with respect
to ``u_ff``) for 16 references of 500 samples on 3 models of latent size 9 (the PI-loop recipe's ensemble on a
5-s trial), one thread, best of 5 after a warm-up; and the two gradients' largest relative difference.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np
import torch

from anodec import feedforward as F
from anodec._io import atomic_write
from anodec._version import source_commit
from anodec.controllers import PID
from anodec.models import NeuralODEModel


def _best(fn, repeats: int = 5) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> int:
    torch.set_num_threads(1)
    models = [NeuralODEModel(9, seed=s) for s in range(3)]
    pid = PID(kp=20.0, ki=150.0, u_min=-6.0, u_max=6.0)
    rng = np.random.default_rng(0)
    refs = np.repeat(rng.uniform(-0.8, 0.8, (16, 5)), 100, axis=1)
    ff = rng.normal(0.0, 0.5, refs.shape)
    params, opts = F._stack(models), F.FeedforwardOptions()

    def compiled():
        return F._loss_and_grad(params, pid, ff, refs, 0.01, 1.0 / 6.0, opts)[1]

    def autograd():
        u = torch.tensor(ff, requires_grad=True)
        r = torch.tensor(refs)
        phi = F._rollout(params, pid, u, r, 0.01)
        loss = (((r[None] - phi) ** 2).mean(dim=(0, 2)) + opts.spread * phi.var(dim=0, unbiased=False).mean(-1)
                + opts.smooth * (((u[:, 1:] - u[:, :-1]) / 6.0) ** 2).mean(-1)).sum()
        loss.backward()
        assert u.grad is not None
        return u.grad.numpy()

    t_c, t_a = _best(compiled), _best(autograd, repeats=2)
    g_c, g_a = compiled(), autograd()
    rel = float(np.abs(g_c - g_a).max() / np.abs(g_a).max())
    text = (f"# The feedforward planner's step\n\nWritten by `python benchmarks/feedforward_speed.py` at commit {source_commit()} "
            f"on {platform.processor() or platform.machine()}, one thread. One planner iteration, 16 references x 500 samples x "
            f"3 models (latent 9):\n\n| implementation | time per iteration |\n|---|---|\n| compiled adjoint (`anodec._ff_kernel`) | "
            f"{1e3 * t_c:.1f} ms |\n| torch autograd (`anodec.feedforward._rollout`) | {1e3 * t_a:.0f} ms |\n\n"
            f"Speed-up {t_a / t_c:.0f}x; the gradients agree to {rel:.1e} (largest difference over the largest gradient). "
            f"A plan (`FeedforwardOptions.iterations={opts.iterations}`) costs about {opts.iterations + 1} iterations.\n")
    atomic_write(Path(__file__).with_name("feedforward_speed.md"), text.encode(), overwrite=True)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Short seeded training with the fast kernels; prints a digest of the weights (run as a script).

Used by ``tests/test_determinism.py`` in subprocesses with a fresh or a filled
``NUMBA_CACHE_DIR``. ``python tests/determinism_probe.py [--controller] [--threads N] [--check-ir]``
prints one JSON line: ``{"model": sha256, "controller": sha256 | null, "numba_calls": [...] | null}``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re

import numpy as np
import torch

from anodec import kernels
from anodec.controllers import NeuralODEController
from anodec.models import NeuralODEModel
from anodec.training import controller_loss, model_loss

DT = 0.01


def _digest(module: torch.nn.Module) -> str:
    h = hashlib.sha256()
    for name, p in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(p.detach().numpy().tobytes())
    return h.hexdigest()


def _adam(params, loss_fn, steps: int) -> None:
    opt = torch.optim.Adam(params, lr=1e-2)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", action="store_true", help="also train a controller (closed-loop kernels)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--check-ir", action="store_true", help="list calls from the entry points to other numba functions")
    ap.add_argument("--steps", type=int, default=30)
    a = ap.parse_args()
    torch.set_num_threads(1)
    kernels.set_num_threads(a.threads)
    rng = np.random.default_rng(0)
    n = 150
    t = np.arange(n) * DT
    u = sum(2.0 * np.sin(2 * np.pi * rng.uniform(0.2, 2.0, (5, 1)) * t + rng.uniform(0, 6.3, (5, 1))) for _ in range(3))
    y = 0.3 * np.tanh(np.cumsum(u, axis=1) * DT)
    u_t, y_t = torch.tensor(u, dtype=torch.float32), torch.tensor(y, dtype=torch.float32)
    model = NeuralODEModel(9, seed=0, dtype=torch.float32)
    _adam(list(model.parameters()), lambda: model_loss(model, u_t, y_t, DT, "fast"), a.steps)
    out = {"model": _digest(model), "controller": None, "numba_calls": None}
    if a.controller:
        model.requires_grad_(False)
        ctl = NeuralODEController(5, -6.0, 6.0, seed=0, dtype=torch.float32)
        gen = torch.Generator().manual_seed(1)
        for batch in (130, 5):  # both lane layouts (three 64-lane chunks, one 8-lane chunk)
            def loss(batch=batch):
                levels = torch.rand(batch, 1, generator=gen, dtype=torch.float64) * 1.2 - 0.6
                ref = levels.to(torch.float32).expand(batch, n).contiguous()
                return controller_loss(model, ctl, ref, DT, "fast", 4e-4)

            _adam(list(ctl.parameters()), loss, a.steps // 2)
        out["controller"] = _digest(ctl)
    if a.check_ir:
        kernels._join_prefetch()
        calls = set()
        for fn in kernels._ENTRIES.values():
            for ir in fn.inspect_llvm().values():
                # the CPython wrapper calls the entry point itself (a closure: "<locals>" in its name)
                calls |= {c for c in re.findall(r"call [^@]*@(_ZN\S+?)\(", ir) if "_3clocals_3e" not in c}
        out["numba_calls"] = sorted(calls)
    print(json.dumps(out))


if __name__ == "__main__":
    main()

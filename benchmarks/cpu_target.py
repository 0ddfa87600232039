"""Does a fixed numba CPU target make the training bits machine-independent, and what does it cost? (issue 29)

numba compiles the fused kernels for the host CPU (``NUMBA_CPU_NAME`` unset: the host's name and features, e.g.
AVX2/FMA), so two machines of different CPUs train different last float32 bits, which training amplifies.
``NUMBA_CPU_NAME=generic`` compiles for the baseline x86-64 instead: the same machine code on every x86-64 host.
This script runs, alternating in one run, fresh processes with the host target and with ``generic``; each trains
the model and the controller for a few hundred steps from a fixed seed (the README's ``Tank``), reports the
median time per step after warm-up and a digest of the trained weights.

What it shows on one machine: whether the two targets give different bits (they do: the issue measured it on
Setup 1), whether each is deterministic, and the speed cost of ``generic``. What it cannot show on one machine:
that ``generic`` gives the same bits on another CPU (the next machine that runs it can compare digests; the
machine name is printed beside them).

    python benchmarks/cpu_target.py [--pairs 2] [--markdown benchmarks/cpu_target.md]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import hashlib, json, math, time
import numpy as np, torch
torch.set_num_threads(1)
import anodec
from anodec.training import fit_controller, fit_model

class Tank:
    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0
    def reset(self):
        self.phi = 0.9; return self.phi
    def step(self, u):
        self.phi += self.dt * (math.tanh(u / 3) - self.phi) / 0.3; return self.phi

from anodec.signals import probing_inputs
data = anodec.probe(Tank(), probing_inputs(6, 5.0, 0.01, -6.0, 6.0, seed=0))
(u_tr, y_tr), (u_va, y_va) = data.train, data.val
fit_model(u_tr, y_tr, u_va, y_va, dt=0.01, steps=5, seed=0, progress=False)  # compile / load the kernels
t0 = time.perf_counter()
model, _ = fit_model(u_tr, y_tr, u_va, y_va, dt=0.01, steps=MODEL_STEPS, seed=0, progress=False)
t_model = (time.perf_counter() - t0) / MODEL_STEPS
kw = dict(phi_min=-1.0, phi_max=1.0, u_min=-6.0, u_max=6.0, duration=5.0, dt=0.01, seed=0, progress=False)
fit_controller(model, steps=2, **kw)
t0 = time.perf_counter()
controller, _ = fit_controller(model, steps=CONTROLLER_STEPS, **kw)
t_controller = (time.perf_counter() - t0) / CONTROLLER_STEPS
h = hashlib.sha256()
for m in (model, controller):
    for v in m.state_dict().values():
        h.update(v.detach().numpy().tobytes())
print(json.dumps({"model_ms": 1e3 * t_model, "controller_ms": 1e3 * t_controller, "digest": h.hexdigest()[:16]}))
"""


def run(target: str, model_steps: int, controller_steps: int) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "ANODEC_KERNEL_PREFETCH": "0"}
    env.pop("NUMBA_CPU_NAME", None)
    if target == "generic":
        env["NUMBA_CPU_NAME"] = "generic"
    code = CHILD.replace("MODEL_STEPS", str(model_steps)).replace("CONTROLLER_STEPS", str(controller_steps))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=Path(__file__).parents[1])
    if out.returncode != 0:
        raise SystemExit(f"{target}: the child failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=2, help="host/generic pairs, alternating (default: 2)")
    ap.add_argument("--model-steps", type=int, default=300, help="timed model steps per process (default: 300)")
    ap.add_argument("--controller-steps", type=int, default=60, help="timed controller steps per process (default: 60)")
    ap.add_argument("--markdown", metavar="PATH", help="also write the table as Markdown")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from anodec._version import source_commit

    rows: dict[str, list[dict]] = {"host": [], "generic": []}
    for i in range(a.pairs):
        for target in ("host", "generic") if i % 2 == 0 else ("generic", "host"):
            rows[target].append(run(target, a.model_steps, a.controller_steps))
            print(target, rows[target][-1], flush=True)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}"
    try:
        import numba

        machine += f", numba {numba.__version__}, host CPU name {numba.config.CPU_NAME or 'host'}"
        import llvmlite.binding as llvm

        machine += f" ({llvm.get_host_cpu_name()})"
    except Exception:  # noqa: BLE001 - informational only
        pass
    lines = [f"# numba CPU target: host against `generic` ({a.pairs} alternating pairs in one run)", "",
             f"`python benchmarks/cpu_target.py --pairs {a.pairs} --model-steps {a.model_steps} --controller-steps {a.controller_steps}`"
             f" on {machine}, at commit {source_commit()}. Each process trains from the same seed; the digest is of the trained weights.", "",
             "| target | model step ms (median, min-max) | controller step ms (median, min-max) | weight digests |", "|---|---|---|---|"]
    for target, rs in rows.items():
        m, c = [r["model_ms"] for r in rs], [r["controller_ms"] for r in rs]
        digests = sorted({r["digest"] for r in rs})
        lines.append(f"| {target} | {statistics.median(m):.2f} ({min(m):.2f}-{max(m):.2f}) | {statistics.median(c):.2f} "
                     f"({min(c):.2f}-{max(c):.2f}) | {', '.join(f'`{d}`' for d in digests)} |")
    ratio_m = statistics.median(r["model_ms"] for r in rows["generic"]) / statistics.median(r["model_ms"] for r in rows["host"])
    ratio_c = statistics.median(r["controller_ms"] for r in rows["generic"]) / statistics.median(r["controller_ms"] for r in rows["host"])
    same = {r["digest"] for r in rows["host"]} == {r["digest"] for r in rows["generic"]}
    lines += ["", f"`generic` / host, median step time: model {ratio_m:.2f}x, controller {ratio_c:.2f}x. "
              f"The two targets give {'the same' if same else 'different'} weights; each target gives "
              f"{'one digest' if all(len({r['digest'] for r in rs}) == 1 for rs in rows.values()) else 'several digests (not deterministic!)'} "
              "over its processes."]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.markdown:
        from anodec._io import atomic_write

        atomic_write(a.markdown, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

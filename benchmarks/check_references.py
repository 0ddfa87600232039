"""Does the feedforward recipe's rig check see what the evaluation references see? (the resonant link's failure)

For one plant and seed: the feedforward recipe's preview design with ``keep_rule="always"`` (so the preview is
returned whatever the check says), then the PI-loop recipe's pick and the preview, each on

- the eight references of the loop pool's draw (constants, steps and splines; the mean rule's check uses the two
  splines at indices 2 and 3, the families rule adds the constant and the step at 0 and 1), in the reachable band the
  recipe trains on;
- the same draw in the evaluation band;
- the plant's 16 evaluation references (family means).

Run::

    python benchmarks/check_references.py --plant resonant --seeds 0 1     # writes benchmarks/check_references.md
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch


def measure(plant: str, seed: int) -> dict:
    from anodec import evaluate
    from anodec.bench.methods import PAPER_BUDGET, Task, feedforward_recipe
    from anodec.plants.suite import PLANTS, evaluation_references, make_plant
    from anodec.recipes import DesignRun
    from anodec.recipes._robust_parts import _LOOP_TAG, reference_pool
    from anodec.signals import time_grid

    spec = PLANTS[plant]
    recipe = replace(feedforward_recipe(Task(plant, seed, "anodec_preview", PAPER_BUDGET)), keep_rule="always")
    rig = make_plant(plant, seed)
    run = DesignRun(progress=False)
    base = recipe.base.design(rig, seed=seed, trial_duration=spec.duration, run=run)
    preview = recipe.after_base(rig, base, seed=seed, trial_duration=spec.duration, run=run).controller
    lo, hi = base.config["reachable_band"]
    n = time_grid(spec.duration, float(rig.dt)).size

    def rmse(controller, ref):
        return evaluate(make_plant(plant, seed), controller, ref).rmse_deg

    out: dict = {"plant": plant, "seed": seed, "reachable": (lo, hi), "band": spec.band}
    for name, (a, b) in (("reachable band", (lo, hi)), ("evaluation band", spec.band)):
        pool = reference_pool(a, b, n, 8, dt=float(rig.dt), seed=seed ^ _LOOP_TAG)
        out[name] = [(rmse(base.controller, r), rmse(preview, r)) for r in pool]
    families: dict = {}
    for family, _, ref in evaluation_references(plant):
        families.setdefault(family, []).append((rmse(base.controller, ref), rmse(preview, ref)))
    out["evaluation"] = {f: tuple(np.mean(v, axis=0)) for f, v in families.items()}
    return out


def report(results: list[dict], commit: str, command: str) -> str:
    kinds = ["constant", "step", "spline", "spline"] * 2
    lines = [f"# The rig check's references against the evaluation references\n\nWritten by `{command}` at commit {commit}. "
             "RMSE (deg) of the PI-loop recipe's pick (base) and of the feedforward recipe's preview (kept whatever the "
             "check says), per reference of the loop pool's draw (index: family; the mean rule checks 2 and 3, the families "
             "rule 0 to 3), in the band the recipe trains on and in the evaluation band, and on the evaluation references "
             "(family means). `worse`: the preview's RMSE is above the base's.", ""]
    for r in results:
        lines += [f"## {r['plant']}, seed {r['seed']} (reachable band {r['reachable'][0]:.2f} to {r['reachable'][1]:.2f} rad, "
                  f"evaluation band {r['band'][0]:.2f} to {r['band'][1]:.2f})", "",
                  "| references | " + " | ".join(f"{i}: {k}" for i, k in enumerate(kinds)) + " |", "|---|" + "---|" * 8]
        for name in ("reachable band", "evaluation band"):
            cells = [f"{b:.2f} / {p:.2f}{' worse' if p > b else ''}" for b, p in r[name]]
            lines.append(f"| {name}: base / preview | " + " | ".join(cells) + " |")
        lines += ["", "| evaluation family | base | preview |", "|---|---|---|"]
        lines += [f"| {f} | {b:.2f} | {p:.2f} |" for f, (b, p) in r["evaluation"].items()]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from anodec._io import atomic_write
    from anodec._version import source_commit

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="resonant")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/check_references.md"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    commit = source_commit()
    results = [measure(args.plant, s) for s in args.seeds]
    command = f"python benchmarks/check_references.py --plant {args.plant} --seeds {' '.join(map(str, args.seeds))}"
    text = report(results, commit, command)
    atomic_write(args.out, text.encode(), overwrite=True)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

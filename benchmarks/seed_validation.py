"""A recipe decision checked on seeds it was not made on: the methods' RMSE and excess ratio on new seeds.

The feedforward recipe's default and its variants were compared on seeds 0-2 (``benchmarks/feedforward/summary.md``).
This reads sweep folders run on other seeds (``python -m anodec.bench --methods ... --seeds 3 4 5 --out build/valX``)
and writes, per plant, each method's mean RMSE ± std over those seeds and its excess ratio over the transient floor
(``anodec.bench.floor``; ``pi_tuned``'s mean over its own seeds, from ``--robust``, is the 1 of every plant, as in the
scoreboard), then the suite mean, and the plants where a method is worse than a reference method by more than the
other's spread.

Run::

    python benchmarks/seed_validation.py build/valA build/valB build/valRA build/valRB --reference anodec_robust \\
        --out benchmarks/feedforward/seeds_3_5.md
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from anodec._io import atomic_write
from anodec._version import source_commit
from anodec.bench.floor import _cell, plant_floors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--robust", type=Path, default=Path("benchmarks/robust"), help="the sweep with pi_tuned's rows")
    ap.add_argument("--reference", default="anodec_robust", help="the method the others must not be worse than")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    commit = source_commit()
    q = pd.concat([pd.read_csv(f / "control_quality.csv") for f in args.folders], ignore_index=True)
    tuned = pd.read_csv(args.robust / "control_quality.csv")
    tuned = tuned[tuned.method == "pi_tuned"].groupby(["plant", "seed"]).rmse.mean().groupby("plant").mean()
    per_seed = q.groupby(["plant", "method", "seed"]).rmse.mean()
    plants, methods = list(dict.fromkeys(q.plant)), list(dict.fromkeys(q.method))
    seeds = sorted(q.seed.unique())
    floors = {p: float(np.mean(list(plant_floors(p).values()))) for p in plants}
    lines = [f"# Seed validation\n\nWritten by `python benchmarks/seed_validation.py {' '.join(f'build/{f.name}' for f in args.folders)} "
             f"--reference {args.reference}` at commit {commit}, from sweeps on seeds {', '.join(map(str, seeds))} (their commits "
             "are in their folders' run logs). Mean tracking RMSE (deg) over each plant's 16 evaluation references, mean ± std "
             "over the seeds; the excess ratio in brackets (1: `pi_tuned`'s mean over seeds 0-2, 0: the floor):", "",
             "| method | " + " | ".join(plants) + " | suite excess |", "|---|" + "---|" * (len(plants) + 1)]
    for m in methods:
        cells, ex = [], []
        for p in plants:
            v = per_seed[p][m].values if m in per_seed[p] else np.array([])
            if v.size:
                e = (v.mean() - floors[p]) / (tuned[p] - floors[p])
                ex.append(e)
                cells.append(f"{_cell(v)} ({e:.2f})")
            else:
                cells.append("–")
        lines.append(f"| `{m}` | " + " | ".join(cells) + f" | {np.mean(ex):.2f} |")
    lines += ["", f"Plants where a method's mean is above `{args.reference}`'s by more than their larger std over seeds:", ""]
    for m in methods:
        if m == args.reference:
            continue
        worse = [p for p in plants if m in per_seed[p] and args.reference in per_seed[p]
                 and per_seed[p][m].mean() - per_seed[p][args.reference].mean() > max(per_seed[p][m].std(ddof=0), per_seed[p][args.reference].std(ddof=0))]
        higher = [p for p in plants if m in per_seed[p] and args.reference in per_seed[p] and per_seed[p][m].mean() > per_seed[p][args.reference].mean()]
        lines.append(f"- `{m}`: {', '.join(worse) or 'none'} (mean above it at all: {', '.join(higher) or 'none'})")
    text = "\n".join(lines) + "\n"
    atomic_write(args.out, text.encode(), overwrite=True)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

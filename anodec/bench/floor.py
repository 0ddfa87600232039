"""The transient floor of the scoreboard and each method's excess ratio over it (issue 27).

Every scoreboard reference starts from saturation, so part of every RMSE is the transient that no controller can
avoid. The **transient floor** of a reference is method-free: drive the plant at a full command (``u_min`` or
``u_max``, whichever gives less) until the angle first reaches the reference, and count zero error after that.
A method's **excess ratio** on a plant is its mean RMSE above the plant's mean floor over ``pi_tuned``'s:

    (mean RMSE of the method - mean floor) / (mean RMSE of pi_tuned - mean floor)

(means over the plant's evaluation references; the method's over seeds too), and over the suite the mean of the
plants' ratios. 1 is ``pi_tuned``; 0 is the floor itself.

    python -m anodec.bench.floor --out benchmarks/excess_ratio.md benchmarks benchmarks/robust
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["transient_floor", "plant_floors", "excess_ratios", "excess_ratio_seeds", "excess_markdown", "main"]

#: the baseline of the ratio
BASELINE = "pi_tuned"


def transient_floor(rig_factory, reference: np.ndarray) -> float:
    """The transient floor (deg) of ``reference`` on the plant ``rig_factory()`` makes (a fresh one per command).

    Full command ``u_min``, then ``u_max``: the error counts until the angle first reaches (crosses or meets) the
    reference, zero after; the lower of the two RMSEs over the whole trial.
    """
    reference = np.asarray(reference, float)
    n = reference.size
    best = math.inf
    for which in ("u_min", "u_max"):
        rig = rig_factory()
        u = float(getattr(rig, which))
        phi = float(rig.reset())
        side = np.sign(reference[0] - phi)
        err2 = 0.0
        for k in range(n):
            e = reference[k] - phi
            if side == 0 or np.sign(e) != side:
                break
            err2 += e * e
            if k < n - 1:
                phi = float(rig.step(u))
        best = min(best, math.degrees(math.sqrt(err2 / n)))
    return best


def plant_floors(name: str, seed: int = 0) -> dict[tuple[str, int], float]:
    """The transient floor of each of plant ``name``'s evaluation references: ``(family, index) -> deg``."""
    from ..plants.suite import evaluation_references, make_plant

    return {(family, index): transient_floor(lambda: make_plant(name, seed), ref) for family, index, ref in evaluation_references(name)}


def excess_ratios(quality, floors: dict[str, dict[tuple[str, int], float]]) -> dict[str, dict[str, float]]:
    """``method -> plant -> excess ratio`` for a scoreboard's per-reference rows (``load_results(out)[0]``).

    The method's mean RMSE is the mean over seeds of its per-seed means over the references; plants without
    ``pi_tuned`` or without floors are left out.
    """
    out: dict[str, dict[str, float]] = {}
    for plant, rows in quality.groupby("plant"):
        if plant not in floors:
            continue
        floor = float(np.mean(list(floors[str(plant)].values())))
        means = rows.groupby(["method", "seed"])["rmse"].mean().groupby("method").mean()
        if BASELINE not in means.index or not means[BASELINE] > floor:
            continue
        for method, value in means.items():
            out.setdefault(str(method), {})[str(plant)] = (float(value) - floor) / (float(means[BASELINE]) - floor)
    return out


def excess_ratio_seeds(quality, floors: dict[str, dict[tuple[str, int], float]]) -> dict[str, dict[str, dict[int, float]]]:
    """``method -> plant -> seed -> excess ratio``: each seed's mean RMSE against ``pi_tuned``'s mean over seeds."""
    out: dict[str, dict[str, dict[int, float]]] = {}
    for plant, rows in quality.groupby("plant"):
        if plant not in floors:
            continue
        floor = float(np.mean(list(floors[str(plant)].values())))
        per_seed = rows.groupby(["method", "seed"])["rmse"].mean()
        if BASELINE not in per_seed.index.get_level_values(0):
            continue
        base = float(per_seed[BASELINE].mean())
        if not base > floor:
            continue
        for (method, seed), value in per_seed.items():  # type: ignore[misc]
            out.setdefault(str(method), {}).setdefault(str(plant), {})[int(seed)] = (float(value) - floor) / (base - floor)
    return out


def _cell(values) -> str:
    v = np.asarray(list(values), float)
    return f"{v.mean():.2f} ± {v.std():.2f}" if v.size > 1 else f"{v.mean():.2f}"


def excess_markdown(folders: Sequence[str | Path], floors: dict[str, dict[tuple[str, int], float]]) -> str:
    """The floor per plant and every method's excess ratio, one table per sweep folder."""
    from ..plants.suite import PLANTS
    from .runner import load_results

    plants = [p for p in PLANTS if p in floors]
    lines = ["| plant | transient floor, mean over the references (deg) |", "|---|---|"]
    lines += [f"| {p} | {np.mean(list(floors[p].values())):.2f} |" for p in plants]
    for folder in folders:
        quality, _ = load_results(folder)
        ratios = excess_ratios(quality, floors)
        seeds = excess_ratio_seeds(quality, floors)
        methods = sorted(ratios, key=lambda m: (m != BASELINE, float(np.mean(list(ratios[m].values())))))
        lines += ["", f"Excess ratio over the floor, against `{BASELINE}` (1: `{BASELINE}`, 0: the floor), sweep `{Path(folder).as_posix()}`: "
                  f"mean ± std over seeds (each seed's mean RMSE against `{BASELINE}`'s mean over seeds); the last column is the "
                  "mean over the plants the method has (their count in brackets), ± the std over seeds of the per-seed means over "
                  "those plants:", "",
                  "| method | " + " | ".join(plants) + " | suite |", "|---|" + "---|" * (len(plants) + 1)]
        for m in methods:
            cells = [_cell(seeds[m][p].values()) if p in ratios[m] else "–" for p in plants]
            common = sorted(set.intersection(*(set(seeds[m][p]) for p in ratios[m])))
            per_seed_suite = [float(np.mean([seeds[m][p][k] for p in ratios[m]])) for k in common]
            spread = f" ± {np.std(per_seed_suite):.2f}" if len(per_seed_suite) > 1 else ""
            suite = float(np.mean(list(ratios[m].values())))
            lines.append(f"| `{m}` | " + " | ".join(cells) + f" | {suite:.2f}{spread} ({len(ratios[m])}) |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m anodec.bench.floor [--out PATH] FOLDER ...``: the floors and the excess ratios of the sweeps."""
    from .._version import source_commit
    from ..plants.suite import PLANTS

    ap = argparse.ArgumentParser(prog="python -m anodec.bench.floor", description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="sweep folders (with control_quality.csv)")
    ap.add_argument("--seed", type=int, default=0, help="plant seed of the floor's trials (sensor noise; default: 0)")
    ap.add_argument("--out", default=None, help="also write the tables as markdown to this file")
    a = ap.parse_args(argv)
    floors = {name: plant_floors(name, a.seed) for name, spec in PLANTS.items() if spec.available()}
    cmd = "python -m anodec.bench.floor " + (f"--out {a.out} " if a.out else "") + " ".join(a.folders)
    text = f"# The transient floor and the excess ratio\n\nWritten by `{cmd}` at commit {source_commit()} (`anodec.bench.floor`: definitions there; " \
        "the sweeps' own commits are in their folders' `control_quality_runs.jsonl` / summaries).\n\n" + \
        excess_markdown(a.folders, floors)
    print(text)
    if a.out:
        from .._io import atomic_write

        atomic_write(a.out, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

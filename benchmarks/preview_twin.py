"""The preview recipe on the twin of both setups over seeds: Table I's references against the PI (2, 30).

Notebook 09 runs seed 0; this runs the same design (``anodec.paper.reproduce.feedforward_design``, cached under
``cache/``) for each seed and writes, per setup and seed, the references won, the mean RMSE reduction, each family's
mean RMSE and its reduction, what the rig kept, the horizon and the rig time, then the mean ± std over seeds, beside
the robust recipe's base pick on the same seed where the rig kept it (the preview's only alternative). Issue 27's
twin targets are printed beside them.

Run::

    python benchmarks/preview_twin.py --seeds 0 1 2     # writes benchmarks/preview_twin.md
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import pandas as pd
import torch


def rows_for(seed: int) -> list[dict]:
    from anodec.paper import reproduce as rp

    out = []
    for setup in rp.SETUPS:
        wide, _, config, _ = rp.run_feedforward_evaluation(setup, seed, progress=False)
        f = config["feedforward"]
        row = {"setup": setup, "seed": seed, "n": len(wide), "won": int((wide.anodec_rmse < wide.pid_rmse).sum()),
               "reduction_pct": float(100 * (1 - wide.anodec_rmse / wide.pid_rmse).mean()), "kept": f["kept"],
               "horizon_s": float(f.get("horizon_s", float("nan"))), "rig_time_s": float(config["rig_time_s"])}
        for family, g in wide.groupby("references", sort=False):
            row[f"{family}_pid"] = float(g.pid_rmse.mean())
            row[f"{family}_ours"] = float(g.anodec_rmse.mean())
            row[f"{family}_reduction_pct"] = float(100 * (1 - g.anodec_rmse.mean() / g.pid_rmse.mean()))
        out.append(row)
    return out


def report(df: pd.DataFrame, commit: str) -> str:
    families = [c[:-4] for c in df.columns if c.endswith("_pid")]
    lines = [f"# The preview recipe on the twin over seeds\n\nWritten by `python benchmarks/preview_twin.py --seeds "
             f"{' '.join(map(str, sorted(df.seed.unique())))}` at commit {commit} ({platform.machine()}, torch {torch.__version__}). "
             "The feedforward recipe (`recipe=\"feedforward\"`, its default preview controller) designed on the twin of each setup "
             "(notebook 09's design; seed 0 is notebook 09's), evaluated on the committed references of Table I against the "
             "PI (kp 2, ki 30) on the same noise. Reduction: the mean over references of `1 - RMSE / RMSE_PI`; per family: "
             "of the family's mean RMSE.", "",
             "| setup | seed | won | mean reduction | " + " | ".join(f"{f}: ours / PI (deg)" for f in families)
             + " | kept | H (s) | rig time (s) |", "|---|---|---|---|" + "---|" * len(families) + "---|---|---|"]
    for _, r in df.iterrows():
        cells = [f"{r[f + '_ours']:.2f} / {r[f + '_pid']:.2f} ({r[f + '_reduction_pct']:.0f} %)" for f in families]
        lines.append(f"| {r.setup} | {r.seed} | {r.won} of {r.n} | {r.reduction_pct:.1f} % | " + " | ".join(cells)
                     + f" | {r.kept} | {r.horizon_s:.2f} | {r.rig_time_s:.0f} |")
    lines += ["", "Mean ± std over seeds:", "", "| setup | won (each seed) | mean reduction | "
              + " | ".join(f"{f} reduction" for f in families) + " | " + " | ".join(f"{f} ours (deg)" for f in families)
              + " | preview kept |", "|---|---|---|" + "---|" * (2 * len(families)) + "---|"]
    for setup, g in df.groupby("setup"):
        red = [f"{g[f + '_reduction_pct'].mean():.1f} ± {g[f + '_reduction_pct'].std(ddof=0):.1f} %" for f in families]
        ours = [f"{g[f + '_ours'].mean():.2f} ± {g[f + '_ours'].std(ddof=0):.2f}" for f in families]
        kept = int((g.kept == "feedforward").sum())
        lines.append(f"| {setup} | {', '.join(map(str, g.won))} of {g.n.iloc[0]} | {g.reduction_pct.mean():.1f} ± "
                     f"{g.reduction_pct.std(ddof=0):.1f} % | " + " | ".join(red) + " | " + " | ".join(ours)
                     + f" | {kept} of {len(g)} |")
    lines += ["", "Issue 27's twin targets: Setup 1, 16 of 16 better than PI (2, 30) with what the design learned kept, at least "
              "60 % lower mean RMSE, splines at most 3.0°; Setup 2, every family at least 40 % below PI (2, 30)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from anodec._io import atomic_write
    from anodec._version import source_commit

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/preview_twin.md"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    df = pd.DataFrame([r for s in args.seeds for r in rows_for(s)])
    text = report(df, source_commit())
    atomic_write(args.out, text.encode(), overwrite=True)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

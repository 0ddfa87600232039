"""The robust recipe's scoreboard: merge sweep folders, then tables against the tuned PI and the ablations.

    python benchmarks/robust_report.py --inputs build/robust_a build/robust_b --out benchmarks/robust

Each input folder is the ``--out`` of one ``python -m anodec.bench`` invocation
(the sweep may be split by plants across processes); their CSVs are merged into
``OUT/control_quality.csv`` and ``OUT/control_quality_designs.csv`` and the
summary goes to ``OUT/summary.md``. ``DIR@OLD=NEW`` reads the rows of method
``OLD`` in ``DIR`` as method ``NEW`` (a recipe renamed since that sweep ran). ``--paper FILE`` adds the paper recipe's
rows from another scoreboard CSV (for reference: another sweep, another budget).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

ORDER = ["pi_paper", "pi_tuned", "pi_tuned_robust", "pi_oracle", "anodec_paper", "anodec_robust", "robust_no_loop",
         "robust_single_model", "robust_no_integral", "robust_constant_refs", "robust_paper_class",
         "robust_no_feedthrough", "robust_no_anti_windup", "robust_aw_zone", "robust_tune_6", "robust_tune_6_check", "robust_check_tuner",
         "robust_no_margin", "robust_no_tuner_data",
         "robust_keep_mean", "robust_previous_default", "robust_loop_refs_3", "robust_no_snapshots", "robust_loop_2",
         "robust_zoh", "robust_lag_20ms", "robust_gain_30", "robust_cl_probe_2", "robust_cl_probe_3"]


def _read(spec: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    folder, _, rename = spec.partition("@")
    q = pd.read_csv(Path(folder) / "control_quality.csv")
    d = pd.read_csv(Path(folder) / "control_quality_designs.csv")
    if rename:
        old, sep, new = rename.partition("=")
        if not sep or not old or not new:
            raise SystemExit(f"--inputs {spec!r}: expected DIR or DIR@OLD=NEW")
        q = q[q.method == old].assign(method=new)
        d = d[d.method == old].assign(method=new)
    return q, d


def merge(inputs: list[str], out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    parts = [_read(spec) for spec in inputs]
    quality = pd.concat([q for q, _ in parts], ignore_index=True)
    designs = pd.concat([d for _, d in parts], ignore_index=True)
    quality = quality.drop_duplicates(["plant", "seed", "method", "references", "index"], keep="last")
    designs = designs.drop_duplicates(["plant", "seed", "method"], keep="last")
    out.mkdir(parents=True, exist_ok=True)
    quality.to_csv(out / "control_quality.csv", index=False)
    designs.to_csv(out / "control_quality_designs.csv", index=False)
    return quality, designs


def _cell(values: np.ndarray) -> str:
    return f"{values.mean():.2f} ± {values.std(ddof=0):.2f}" if values.size > 1 else f"{values.mean():.2f}"


#: earlier defaults that screens were run beside, shown next to them
SCREEN_BESIDE = ("robust_no_snapshots",)

#: the first table: the baselines and the recipe; every other method goes to the ablation table
MAIN = ["pi_paper", "pi_tuned", "pi_tuned_robust", "pi_oracle", "anodec_paper", "anodec_robust"]


def summary(quality: pd.DataFrame, designs: pd.DataFrame, paper: pd.DataFrame | None) -> str:
    if paper is not None:
        quality = pd.concat([quality, paper], ignore_index=True)
    per_seed = quality.groupby(["plant", "method", "seed"], sort=False).rmse.mean().reset_index()
    # `pi_tuned_<variant>`: the tuned PI given that variant's (larger) rig time; a baseline, not a column
    methods = [m for m in ORDER if m in set(per_seed.method)] + sorted(
        m for m in set(per_seed.method) - set(ORDER) if not _is_matched_pi(m))
    seeds = sorted(set(per_seed.seed))
    head = ["Mean tracking RMSE over each plant's 16 evaluation references (deg), mean ± std over seeds "
            f"({', '.join(map(str, seeds))}); in brackets: change of the mean against `pi_tuned_robust` "
            "(the tuned PI given the robust recipe's rig time) on the same seeds. A column marked with its seeds is "
            "a screen on fewer seeds: read it against the other columns' seed-0 values, not as a result.", ""]
    full = {m for m in methods if set(per_seed[per_seed.method == m].seed) == set(seeds)}
    main = [m for m in methods if m in MAIN]
    ablations = ["anodec_robust"] + [m for m in methods if m not in MAIN and m in full]
    screens = [m for m in methods if m not in full]
    lines = head + _table(quality, per_seed, main)
    if len(ablations) > 1:
        lines += ["", "Ablations: each row of the recipe's options changed one at a time (`anodec.bench.ROBUST_VARIANTS`), "
                  "same seeds and references:", ""] + _table(quality, per_seed, ablations)
    if screens:
        s0 = sorted(set.intersection(*(set(per_seed[per_seed.method == m].seed) for m in screens)))
        # the baselines, the default and the defaults the screens ran beside (the full ablations are in the table above)
        cols = [m for m in ("pi_tuned_robust", "pi_oracle", "anodec_robust", *SCREEN_BESIDE) if m in full] + screens
        lines += ["", f"Screens: options tried on seed {', '.join(map(str, s0))} only (and not adopted where the "
                  "seed-0 value is no better), beside every other method on the same seed:", ""]
        lines += _table(quality, per_seed[per_seed.seed.isin(s0)], cols)
    lines += _costs(designs, methods)
    return "\n".join(lines) + "\n"


def _is_matched_pi(method: str) -> bool:
    return method.startswith("pi_tuned_robust_")


def _ratio(per_seed: pd.DataFrame, plant: str, method: str, baseline: str) -> float | None:
    """Mean RMSE of ``method`` on ``plant`` over that of ``baseline`` on the same seeds (None: no common seeds)."""
    rows = per_seed[(per_seed.plant == plant) & (per_seed.method == method)]
    base = per_seed[(per_seed.plant == plant) & (per_seed.method == baseline)].set_index("seed").rmse
    if method == baseline or rows.empty or not all(s in base.index for s in rows.seed):
        return None
    return float(rows.rmse.mean() / float(np.mean([base[s] for s in rows.seed])))


def _table(quality: pd.DataFrame, per_seed: pd.DataFrame, methods: list[str]) -> list[str]:
    plants = list(dict.fromkeys(quality.plant))
    all_seeds = set(per_seed.seed)

    def label(m: str) -> str:  # a method run on fewer seeds (a screen) says which
        s = sorted(set(per_seed[per_seed.method == m].seed))
        return f"`{m}`" if set(s) == all_seeds else f"`{m}` (seed {', '.join(map(str, s))})"

    lines = ["| plant | " + " | ".join(label(m) for m in methods) + " |", "|---|" + "---|" * len(methods)]
    ratios: dict[str, list[float]] = {m: [] for m in methods}
    for plant in plants:
        cells = []
        for m in methods:
            rows = per_seed[(per_seed.plant == plant) & (per_seed.method == m)]
            v = rows.rmse.to_numpy()
            if v.size == 0:
                cells.append("–")
                continue
            rel = ""
            r = _ratio(per_seed, plant, m, "pi_tuned_robust")  # against the baseline on the same seeds
            if r is not None:
                ratios[m].append(r)
                rel = f" ({100 * (r - 1):+.0f} %)"
            cells.append(_cell(v) + rel)
        lines.append(f"| {plant} | " + " | ".join(cells) + " |")
    lines.append("| **mean ratio to `pi_tuned_robust`** | " + " | ".join(
        f"{np.mean(ratios[m]):.2f} ({len(ratios[m])} plants)" if ratios[m] else "–" for m in methods) + " |")
    lines.append("| **plants better than `pi_tuned_robust`** | " + " | ".join(
        f"{sum(r < 1 for r in ratios[m])} of {len(ratios[m])}" if ratios[m] else "–" for m in methods) + " |")
    # variants that use more rig time than the default: against the tuned PI given that rig time too
    matched = {m: f"pi_tuned_{m}" for m in methods if f"pi_tuned_{m}" in set(per_seed.method)}
    if matched:
        rm = {m: [r for p in plants if (r := _ratio(per_seed, p, m, matched.get(m, "pi_tuned_robust"))) is not None]
              if m.startswith(("anodec_robust", "robust_")) else [] for m in methods}
        lines.append("| mean ratio to the tuned PI given the same rig time; plants better | " + " | ".join(
            f"{np.mean(rm[m]):.2f}; {sum(r < 1 for r in rm[m])} of {len(rm[m])}" if rm[m] else "–" for m in methods) + " |")
    # against the 30-s tuned PI as well
    base30 = per_seed[per_seed.method == "pi_tuned"].groupby("plant").rmse.mean()
    r30 = {m: [per_seed[(per_seed.plant == p) & (per_seed.method == m)].rmse.mean() / base30[p] for p in plants
               if p in base30.index and len(per_seed[(per_seed.plant == p) & (per_seed.method == m)])] for m in methods}
    lines.append("| mean ratio to `pi_tuned` (30 s) | " + " | ".join(
        f"{np.mean(r30[m]):.2f}" if r30[m] else "–" for m in methods) + " |")
    oracle = per_seed[per_seed.method == "pi_oracle"].groupby("plant").rmse.mean()
    ro = {m: [per_seed[(per_seed.plant == p) & (per_seed.method == m)].rmse.mean() / oracle[p] for p in plants
              if p in oracle.index and len(per_seed[(per_seed.plant == p) & (per_seed.method == m)])] for m in methods}
    lines.append("| mean ratio to `pi_oracle` | " + " | ".join(f"{np.mean(ro[m]):.2f}" if ro[m] else "–" for m in methods) + " |")
    return lines


def _costs(designs: pd.DataFrame, methods: list[str]) -> list[str]:
    lines = ["", "Design cost (mean over plants and seeds) and the candidate the rig trials kept:", "",
              "| method | design time s (mean, max) | rig time s (mean) | kept: tuned PI start / trained controller | failed |",
              "|---|---|---|---|---|"]
    for m in methods:
        d = designs[designs.method == m]
        if d.empty:
            continue
        ok = d[d.status == "ok"]
        kept = ""
        if m.startswith(("anodec_robust", "robust_")):
            chosen = [json.loads(i).get("chosen", "") for i in ok["info"]]
            kept = f"{sum(c == 'start' for c in chosen)} / {sum(c != 'start' for c in chosen)}"
        failed = int((d.status != "ok").sum())
        lines.append(f"| `{m}` | {ok.design_time_s.mean():.0f}, {ok.design_time_s.max():.0f} | {ok.rig_time_s.mean():.0f} | "
                     f"{kept or '–'} | {failed} |")
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--inputs", nargs="+", required=True,
                   help="sweep folders (python -m anodec.bench --out), each optionally DIR@OLD=NEW (see above)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/robust"))
    p.add_argument("--paper", type=Path, default=None, help="scoreboard CSV with anodec_paper rows to show beside")
    p.add_argument("--command", default="", help="the command lines that made the inputs (written into the summary)")
    args = p.parse_args()
    quality, designs = merge(args.inputs, args.out)
    paper = None
    if args.paper is not None:
        paper = pd.read_csv(args.paper)
        paper = paper[paper.method == "anodec_paper"]
    text = "# The robust recipe on the plant suite\n\n"
    if args.command:
        text += f"Produced by {args.command}, then `python benchmarks/robust_report.py " + " ".join(
            f"--inputs {' '.join(map(str, args.inputs))}".split()) + f" --out {args.out}" + (
            f" --paper {args.paper}" if args.paper else "") + "`.\n\n"
    if paper is not None:
        text += f"The `anodec_paper` column comes from `{args.paper}` (another sweep), for reference.\n\n"
    text += summary(quality, designs, paper)
    (args.out / "summary.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

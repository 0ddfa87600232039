"""The feedforward recipes' scoreboard: merge sweep folders, then tables against the tuned PI, the PI-loop recipe and the floor.

    python benchmarks/feedforward_report.py --inputs build/ff_a build/ff_b --out benchmarks/feedforward

Each input folder is the ``--out`` of one ``python -m anodec.bench --methods anodec_ff anodec_preview
pi_tuned_anodec_ff`` invocation (split by plants across processes), or of ``--methods pi_ff``; their CSVs are merged into
``OUT/control_quality.csv`` / ``OUT/control_quality_designs.csv`` (and the run logs into
``OUT/control_quality_runs.jsonl``), and the summary goes to ``OUT/summary.md``. The rows of
``pi_tuned``, ``pi_tuned_robust``, ``anodec_robust`` and ``pi_oracle`` come from ``--robust``
(default ``benchmarks/robust``: the PI-loop recipe's sweep, same plants, seeds and references). A cell in more than one
input keeps the last one's rows, so a new method's sweep is merged into the committed folder with
``--inputs benchmarks/feedforward build/pi_ff``.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd

from anodec._io import atomic_write
from anodec._version import source_commit
from anodec.bench.floor import _cell, excess_ratio_seeds, plant_floors

BASELINE = "pi_tuned_anodec_ff"
FROM_ROBUST = ["pi_tuned", "pi_tuned_robust", "anodec_robust", "pi_oracle"]
ORDER = ["pi_tuned", "pi_tuned_robust", BASELINE, "pi_tuned_anodec_preview_families", "pi_oracle", "pi_ff", "anodec_robust", "anodec_ff",
         "anodec_preview", "anodec_preview_families", "anodec_preview_families_slack", "anodec_no_window", "anodec_ff_always"]


def _merge(inputs: list[Path], out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    qs = [pd.read_csv(f / "control_quality.csv") for f in inputs]
    ds = [pd.read_csv(f / "control_quality_designs.csv") for f in inputs]
    q, d = pd.concat(qs, ignore_index=True), pd.concat(ds, ignore_index=True)
    # a cell run again (a later input, e.g. a new method's sweep merged into the committed folder) replaces the earlier one
    d = d.drop_duplicates(subset=["plant", "seed", "method"], keep="last")
    q = q.merge(d[["plant", "seed", "method"]], how="inner").drop_duplicates(
        subset=["plant", "seed", "method", "references", "index"], keep="last")
    if inputs != [out]:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / "control_quality.csv", q.to_csv(index=False).encode(), overwrite=True)
        atomic_write(out / "control_quality_designs.csv", d.to_csv(index=False).encode(), overwrite=True)
        lines = []
        for f in inputs:  # the run logs, their --out folders named as build/<folder> (no machine paths in committed files)
            log = f / "control_quality_runs.jsonl"
            for line in log.read_text().splitlines() if log.exists() else []:
                entry = json.loads(line)
                if "command" in entry and f != out:
                    entry["command"] = re.sub(r"--out \S+", f"--out build/{f.name}", entry["command"])
                lines.append(json.dumps(entry))
        atomic_write(out / "control_quality_runs.jsonl", ("\n".join(lines) + "\n").encode(), overwrite=True)
    return q, d


def _ratio_table(plants, methods, seeds_of, baseline: str) -> list[str]:
    what = {BASELINE: "the tuned PI given the same rig time as `anodec_ff` and `anodec_preview`",
            "pi_tuned_anodec_preview_families": "the tuned PI given the same rig time as `anodec_preview_families`, the "
                                                "recommended recipe (and its variants)",
            }.get(baseline, "the tuned PI given the rig time of `anodec_robust`, 10 s less than the mean-rule feedforward recipes'")
    lines = ["", f"Ratio to `{baseline}` ({what}; per seed, the method's mean RMSE over that seed's mean of the baseline), "
             "mean ± std over seeds; `suite`: the mean over the plants ± the std over seeds of the per-seed means; `better`: "
             "plants where the mean ratio is below 1:", "",
             "| method | " + " | ".join(plants) + " | suite | better |", "|---|" + "---|" * (len(plants) + 2)]
    for m in methods:
        if m == baseline:
            continue
        per_plant, by_seed = {}, {}
        for p in plants:
            a, b = seeds_of(p, m), seeds_of(p, baseline)
            common = sorted(set(a.index) & set(b.index))
            if common:
                per_plant[p] = [a[s] / b[s] for s in common]
                for s, r in zip(common, per_plant[p]):
                    by_seed.setdefault(s, []).append(r)
        if not per_plant:
            continue
        suite = np.mean([np.mean(v) for v in per_plant.values()])
        full = [np.mean(v) for v in by_seed.values() if len(v) == len(per_plant)]
        spread = np.std(full) if len(full) > 1 else 0.0
        better = sum(np.mean(v) < 1 for v in per_plant.values())
        lines.append(f"| `{m}` | " + " | ".join(_cell(per_plant[p]) if p in per_plant else "–" for p in plants)
                     + f" | {suite:.2f} ± {spread:.2f} | {better} of {len(per_plant)} |")
    return lines


def summary(q: pd.DataFrame, d: pd.DataFrame, robust: Path, commit: str) -> str:
    rq = pd.read_csv(robust / "control_quality.csv")
    quality = pd.concat([rq[rq.method.isin(FROM_ROBUST)], q], ignore_index=True)
    per_seed = quality.groupby(["plant", "method", "seed"])["rmse"].mean().reset_index()
    plants = list(dict.fromkeys(q.plant))
    methods = [m for m in ORDER if m in set(per_seed.method)]

    def seeds_of(p: str, m: str) -> pd.Series:
        return per_seed[(per_seed.plant == p) & (per_seed.method == m)].set_index("seed").rmse

    lines = [f"# The feedforward recipes' scoreboard\n\nWritten by `python benchmarks/feedforward_report.py` at commit {commit}, "
             "from the sweeps' rows (their commits: `control_quality_runs.jsonl` here, and `benchmarks/robust`'s for "
             f"{', '.join(f'`{m}`' for m in FROM_ROBUST)}). Mean tracking RMSE (deg) over each plant's 16 evaluation "
             "references, mean ± std over seeds 0, 1, 2:", "",
             "| method | " + " | ".join(plants) + " |", "|---|" + "---|" * len(plants)]
    for m in methods:
        lines.append(f"| `{m}` | " + " | ".join(_cell(seeds_of(p, m).values) if len(seeds_of(p, m)) else "–" for p in plants) + " |")

    for baseline in ("pi_tuned_anodec_preview_families", BASELINE, "pi_tuned_robust"):
        if baseline in methods:
            lines += _ratio_table(plants, methods, seeds_of, baseline)

    floors = {p: plant_floors(p) for p in plants}
    ex = excess_ratio_seeds(quality, floors)
    lines += ["", "Excess ratio over the transient floor (`anodec.bench.floor`: 1 is `pi_tuned`, 0 the floor; the floor is the "
              "RMSE a trial cannot avoid from the saturated start at the input limits), mean ± std over seeds; `suite`: mean over "
              "the plants:", "",
              "| method | " + " | ".join(plants) + " | suite |", "|---|" + "---|" * (len(plants) + 1)]
    for m in methods:
        if m not in ex:
            continue
        cells = [_cell(ex[m][p].values()) if p in ex[m] else "–" for p in plants]
        suite = np.mean([np.mean(list(ex[m][p].values())) for p in ex[m]])
        lines.append(f"| `{m}` | " + " | ".join(cells) + f" | {suite:.2f} |")

    lines += ["", "What each feedforward design kept, and the preview horizon. The rig check: `keep_rule=\"mean\"` (`anodec_ff`, "
              "`anodec_preview`): on the two loop references (splines), the feedforward replaces the PI-loop recipe's pick only "
              "when 5 % better on their mean; `\"families\"` (`anodec_preview_families`, the default): on a constant, a step and "
              "the two loop references, only when no family's mean RMSE ratio is above 1 and their mean is below 0.95. The "
              "ratio column is the mean over the check references (families: the mean of the families' ratios, the largest "
              "in brackets):", "",
              "| method | plant | kept the feedforward | check: feedforward / base pick (RMSE ratio, per seed) "
              "| preview horizon (s) |", "|---|---|---|---|---|"]
    for m in ("anodec_ff", "anodec_preview", "anodec_preview_families", "anodec_preview_families_slack", "anodec_no_window",
              "anodec_ff_always"):
        rows = d[(d.method == m) & (d.status == "ok")]
        for p in plants:
            infos = [json.loads(i)["feedforward"] for i in rows[rows.plant == p].sort_values("seed")["info"]]
            if not infos:
                continue
            kept = sum(i["kept"] == "feedforward" for i in infos)
            ratios = ", ".join(f"{np.mean(list(i['family_ratios'].values())):.2f} ({max(i['family_ratios'].values()):.2f})"
                               if i.get("keep_rule") == "families" else
                               f"{np.mean(i['feedforward_rig_rmse_per_reference_deg']) / np.mean(i['base_rig_rmse_per_reference_deg']):.2f}"
                               for i in infos)
            horizon = ", ".join(f"{i['horizon_s']:.2f}" for i in infos) if "horizon_s" in infos[0] else "–"
            lines.append(f"| `{m}` | {p} | {kept} of {len(infos)} | {ratios} | {horizon} |")
    rows = d[(d.method == "pi_ff") & (d.status == "ok")]
    if len(rows):
        lines += ["", "`pi_ff` (the tuned PI plus the static map's inverse, read ahead by the dead time, both measured with the PI "
                  "in the loop on two staircase trials, `anodec.feedforward.fit_static_inverse`, in the rig time of "
                  "`anodec_preview_families`, kept if 5 % better than the PI alone on the mean of a step and a spline): levels "
                  "that settled (of 9), the dead time, and whether the feedforward was kept, per seed:", "",
                  "| plant | levels settled | dead time (s) | feedforward kept |", "|---|---|---|---|"]
        for p in plants:
            infos = [json.loads(i) for i in rows[rows.plant == p].sort_values("seed")["info"]]
            if infos:
                lines.append(f"| {p} | " + ", ".join(str(len(i["static_map"]["levels"])) for i in infos) + " | "
                             + ", ".join(f"{i['static_map']['delay_s']:.2f}" for i in infos) + " | "
                             + ", ".join("yes" if i["feedforward"] else "no" for i in infos) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", nargs="+", type=Path, default=[Path("benchmarks/feedforward")])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/feedforward"))
    ap.add_argument("--robust", type=Path, default=Path("benchmarks/robust"))
    args = ap.parse_args(argv)
    commit = source_commit()  # before the merge rewrites the committed CSVs
    q, d = _merge(list(args.inputs), args.out)
    text = summary(q, d, args.robust, commit)
    atomic_write(args.out / "summary.md", text.encode(), overwrite=True)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

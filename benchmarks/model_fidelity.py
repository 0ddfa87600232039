"""Do the models predict the closed loop? The RMSE the ensemble predicted beside the one the rig measured.

Reads the designs of a feedforward sweep (``python -m anodec.bench --methods anodec_ff ...``): every
``anodec_ff`` design logs, on its loop references (training references, never evaluation ones), the rig
RMSE of the tuned PI start and of the feedforward controller, and the RMSE its final ensemble predicts
for each. Writes one table per plant (mean +- std over seeds) to ``benchmarks/model_fidelity.md``.

    python benchmarks/model_fidelity.py [SWEEP_FOLDER ...] [--out benchmarks/model_fidelity.md]

The final ensemble was refit on the loop round's trials, which include the PI start's trials on these
references: its PI prediction is partly in-sample, the feedforward's is not (it never ran before).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from anodec._io import atomic_write
from anodec._version import source_commit
from anodec.bench.floor import _cell
from anodec.bench.runner import load_results


def _rows(folder: Path, method: str) -> list[dict]:
    _, designs = load_results(folder)
    out = []
    for _, d in designs[(designs.method == method) & (designs.status == "ok")].iterrows():
        info = json.loads(d["info"])
        ff = info.get("feedforward") or {}
        start = next((h for h in info.get("history", []) if h.get("candidate") in ("start", "tuned PI")), None)
        if not ff or start is None:
            continue
        out.append({"plant": d["plant"], "seed": int(d["seed"]),
                    "pi_measured": float(start["rig_rmse_deg"]), "pi_predicted": float(ff["pi_predicted_rmse_deg"]),
                    "ff_measured": float(np.mean(ff["feedforward_rig_rmse_per_reference_deg"])),
                    "ff_predicted": float(ff["feedforward_predicted_rmse_deg"]), "kept": ff["kept"]})
    return out


def table(rows: list[dict]) -> str:
    plants = list(dict.fromkeys(r["plant"] for r in rows))
    lines = ["| plant | seeds | PI start: predicted | measured | predicted / measured | feedforward: predicted | measured "
             "| predicted / measured | feedforward kept |", "|---|---|---|---|---|---|---|---|---|"]
    for p in plants:
        rs = [r for r in rows if r["plant"] == p]
        lines.append(f"| {p} | {len(rs)} | {_cell([r['pi_predicted'] for r in rs])} | {_cell([r['pi_measured'] for r in rs])} | "
                     f"{_cell([r['pi_predicted'] / r['pi_measured'] for r in rs])} | {_cell([r['ff_predicted'] for r in rs])} | "
                     f"{_cell([r['ff_measured'] for r in rs])} | {_cell([r['ff_predicted'] / r['ff_measured'] for r in rs])} | "
                     f"{sum(r['kept'] == 'feedforward' for r in rs)} of {len(rs)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", default=["benchmarks/feedforward"])
    ap.add_argument("--method", action="append", default=None, help="repeatable (default: anodec_ff and anodec_preview)")
    ap.add_argument("--out", default="benchmarks/model_fidelity.md")
    args = ap.parse_args(argv)
    methods = args.method or ["anodec_ff", "anodec_preview"]
    tables = []
    for method in methods:
        rows = [r for f in args.folders for r in _rows(Path(f), method)]
        if rows:
            tables.append(f"`{method}` (the feedforward column: its {'plan' if method == 'anodec_ff' else 'preview'}):\n\n" + table(rows))
    if not tables:
        print(f"no {methods} designs with a feedforward summary in {args.folders}", file=sys.stderr)
        return 1
    text = (f"# Model fidelity in closed loop: predicted beside measured RMSE (deg)\n\n"
            f"Written by `python benchmarks/model_fidelity.py {' '.join(args.folders)}` at commit {source_commit()}, "
            f"from the {', '.join(f'`{m}`' for m in methods)} designs of those sweeps (their own commits are in their "
            "`control_quality_runs.jsonl`). Each design's loop references (two training references, never evaluation ones): "
            "the rig RMSE of the tuned PI start and of the feedforward controller, beside what the design's final model "
            "ensemble predicts for each (mean over its models). Mean ± std over seeds. The final ensemble was refit on the "
            "loop round's trials, which include the PI start's on these references, so the PI's prediction is partly "
            "in-sample; the feedforward's is not.\n\n" + "\n\n".join(tables) + "\n")
    atomic_write(Path(args.out), text.encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

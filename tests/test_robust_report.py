"""benchmarks/robust_report.py: a variant's fair baseline (`pi_tuned_<variant>`) is a row, not a column."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def report():
    spec = importlib.util.spec_from_file_location("robust_report", ROOT / "benchmarks" / "robust_report.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _quality(rows):
    return pd.DataFrame([{"plant": p, "seed": s, "method": m, "references": "step", "index": 0, "rmse": r}
                         for p, s, m, r in rows])


def test_matched_baseline_is_a_row_against_its_variant(report):
    rows = []
    for seed in (0, 1, 2):
        for plant, base in (("a", 10.0), ("b", 4.0)):
            rows += [(plant, seed, "pi_tuned", base), (plant, seed, "pi_tuned_robust", base),
                     (plant, seed, "pi_oracle", 0.8 * base), (plant, seed, "anodec_robust", 0.9 * base),
                     (plant, seed, "robust_tune_6", 0.9 * base), (plant, seed, "pi_tuned_robust_tune_6", 0.5 * base)]
    quality = _quality(rows)
    designs = pd.DataFrame([{"plant": p, "seed": s, "method": m, "status": "ok", "design_time_s": 1.0,
                             "rig_time_s": 1.0, "eval_time_s": 0.0, "info": '{"chosen": "start"}'}
                            for p, s, m, _ in rows])
    text = report.summary(quality, designs, None)
    assert "`pi_tuned_robust_tune_6`" not in text  # a baseline, not a column
    row = next(line for line in text.splitlines() if line.startswith("| mean ratio to the tuned PI given the same"))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    # ablation table columns: anodec_robust, robust_tune_6 -> against pi_tuned_robust (0.9) and against its own (1.8)
    assert cells == ["0.90; 2 of 2", "1.80; 0 of 2"]

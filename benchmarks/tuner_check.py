"""Does a change to :func:`anodec.tune_pid` move the scoreboard's tuned PIs? Runs the tuner on every suite plant.

Run it once with the old package on the path and once with the new one, then compare::

    PYTHONPATH=/path/to/old python benchmarks/tuner_check.py run old.json
    PYTHONPATH=$PWD        python benchmarks/tuner_check.py run new.json
    python benchmarks/tuner_check.py compare old.json new.json

Each run tunes on a fresh ``make_plant(plant, seed)`` with ``seed=seed`` and the rig-time budgets the
scoreboard gives the tuner (``pi_tuned``, the robust recipe's own call, ``pi_tuned_robust``, ``pi_tuned_anodec_ff``),
and records the gains, the rig time, the trial counts and how close every evaluated candidate came to the new
bounds (the command's chatter in each trial, the relay's angle-noise estimate). Nothing in the package reads it.
"""

from __future__ import annotations

import json
import sys
import time
import warnings

import numpy as np


class _Recorder:
    """Wraps a rig; records every trial's angles and commands."""

    def __init__(self, rig) -> None:
        self.rig = rig
        self.dt, self.u_min, self.u_max, self.phi_min, self.phi_max = rig.dt, rig.u_min, rig.u_max, rig.phi_min, rig.phi_max
        self.trials: list[tuple[list[float], list[float]]] = []

    def reset(self) -> float:
        phi = float(self.rig.reset())
        self.trials.append(([phi], []))
        return phi

    def step(self, u: float) -> float:
        phi = float(self.rig.step(u))
        self.trials[-1][0].append(phi)
        self.trials[-1][1].append(float(u))
        return phi


def _budgets(plant: str) -> dict[str, float]:
    from anodec.bench.methods import PAPER_BUDGET, anodec_rig_time, feedforward_rig_time, robust_rig_time
    from anodec.plants.suite import PLANTS

    d = PLANTS[plant].duration
    return {"robust recipe (3 trials)": max(3.0 * d, 6.0), "pi_tuned": anodec_rig_time(plant, PAPER_BUDGET),
            "pi_tuned_robust": robust_rig_time(plant, PAPER_BUDGET), "pi_tuned_anodec_ff": feedforward_rig_time(plant, PAPER_BUDGET)}


def run(out: str, seeds=(0, 1, 2)) -> None:
    from anodec.plants.suite import PLANTS, make_plant
    from anodec.tuning import tune_pid

    rows = []
    for plant, spec in PLANTS.items():
        if not spec.available():
            print(f"{plant}: skipped ({spec.requires} not installed)", flush=True)
            continue
        for seed in seeds:
            for name, budget in _budgets(plant).items():
                rig = _Recorder(make_plant(plant, seed))
                start = time.perf_counter()
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    pid = tune_pid(rig, seed=seed, budget_s=budget)
                r = pid.tuning
                assert r is not None
                span = float(rig.u_max) - float(rig.u_min)
                chatter = [float(np.mean(np.abs(np.diff(u)))) / span for _, u in rig.trials if len(u) > 1]
                row = {"plant": plant, "seed": seed, "budget": name, "budget_s": budget, "kp": pid.kp, "ki": pid.ki,
                       "rig_time_s": r.rig_time_s, "trials": r.trials, "aborted": r.aborted, "rule": r.rule,
                       "candidates": len(r.history), "best_cost": r.best_cost,
                       "max_kp": max(h["kp"] for h in r.history), "min_ti_samples": min(h["kp"] / h["ki"] for h in r.history) / float(rig.dt),
                       "chatter_per_trial": chatter, "wall_s": time.perf_counter() - start,
                       "warnings": [str(w.message) for w in caught]}
                for extra in ("noise", "kp_max", "ki_max", "beyond_bounds", "chattered", "hold_still_cost", "best_median",
                              "hold_still_median", "relay_attempts"):
                    if hasattr(r, extra):  # the new tuner's bookkeeping
                        row[extra] = getattr(r, extra)
                rows.append(row)
                print(f"{plant:13s} seed {seed} {name:24s} kp={pid.kp:.6g} ki={pid.ki:.6g} rig {r.rig_time_s:.2f} s  "
                      f"{r.rule}  ({row['wall_s']:.1f} s)", flush=True)
    with open(out, "w") as f:
        json.dump(rows, f, indent=1, default=float)


def compare(old_path: str, new_path: str) -> None:
    with open(old_path) as f:
        old = {(r["plant"], r["seed"], r["budget"]): r for r in json.load(f)}
    with open(new_path) as f:
        new = {(r["plant"], r["seed"], r["budget"]): r for r in json.load(f)}
    print("| plant | seed | budget | old kp, ki | new kp, ki | rig time old / new (s) | changed? | why |")
    print("|---|---|---|---|---|---|---|---|")
    for key, o in old.items():
        n = new.get(key)
        if n is None:
            print(f"| {key[0]} | {key[1]} | {key[2]} | | missing | | | |")
            continue
        same = all(o[k] == n[k] for k in ("kp", "ki", "rig_time_s", "trials", "candidates", "best_cost"))
        why = "" if same else f"{n['rule']}; {n.get('beyond_bounds', 0)} beyond the bounds, {n.get('chattered', 0)} chattered"
        if same and o["rule"] != n["rule"]:
            why = f"rule text only: {n['rule']!r}"
        if n.get("warnings"):
            why += " WARN: " + "; ".join(n["warnings"])
        print(f"| {key[0]} | {key[1]} | {key[2]} ({o['budget_s']:g} s) | {o['kp']:.6g}, {o['ki']:.6g} | {n['kp']:.6g}, {n['ki']:.6g} "
              f"| {o['rig_time_s']:.2f} / {n['rig_time_s']:.2f} | {'no' if same else 'YES'} | {why} |")


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "run":
        run(sys.argv[2], tuple(int(s) for s in sys.argv[3].split(",")) if len(sys.argv) > 3 else (0, 1, 2))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        sys.exit(__doc__)

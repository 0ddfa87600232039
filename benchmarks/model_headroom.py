"""How much better than the rig-tuned PI do the robust recipe's models let a controller get? A diagnostic.

``python benchmarks/model_headroom.py --plants ... --seeds 0 --out build/headroom.jsonl`` runs, per plant and seed,
the robust recipe up to its models (``RobustRecipe(loop_rounds=0, controller_steps=1)``: the default's tuner,
probing and ensemble), then two searches from the rig-tuned PI start ``(kp0, ki0)``, each scored on the models
(the recipe's 24 validation references) and on the plant (its 16 evaluation references):

* ``pi``: PI gains on the ensemble's closed loop inside boxes around ``(kp0, ki0)`` (a 7 x 7 log grid and two
  3 x 3 refinements; the class PI with anti-windup and feedthrough on the models, the clipped PID on the plant,
  as ``pi_oracle`` scores it). A PI refined on the models would be a cheap rig candidate.
* ``train``: ``fit_controller_ensemble`` from the PI start with the recipe's settings and with a larger learning
  rate, no pull towards the start, or more steps: is the controller training held back by its settings?

``--report build/headroom.jsonl`` prints the tables of ``benchmarks/model_headroom.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

#: name -> (kp low, kp high, ki low, ki high) as factors of the rig-tuned gains
BOXES = {"kp_down_4": (1 / 4, 1.0, 1 / 4, 4.0), "kp_down_8": (1 / 8, 1.0, 1 / 8, 8.0),
         "kp_2_8": (1 / 8, 2.0, 1 / 8, 8.0), "both_8": (1 / 8, 8.0, 1 / 8, 8.0)}
#: name -> fit_controller_ensemble options that differ from the recipe's (1,500 steps, lr 1e-3, lam 1e-3)
TRAININGS = {"recipe": {}, "lr_1e-2": {"lr": 1e-2}, "no_pull": {"lam": 0.0}, "steps_4000_lr_3e-3": {"steps": 4000, "lr": 3e-3}}


def _box_search(models, kp0, ki0, box, refs, dt, u_min, u_max):
    """The box's PI gains with the lowest ensemble closed-loop MSE on ``refs``: ``(mse, kp, ki)``."""
    from anodec.controllers import pi_controller
    from anodec.robust import _model_cost

    dtype = models[0].A1.dtype
    lo_p, hi_p = math.log(kp0 * box[0]), math.log(kp0 * box[1])
    lo_i, hi_i = math.log(ki0 * box[2]), math.log(ki0 * box[3])
    costs: dict = {}

    def cost(lkp: float, lki: float) -> None:
        lkp, lki = min(max(lkp, lo_p), hi_p), min(max(lki, lo_i), hi_i)
        key = (round(lkp, 9), round(lki, 9))
        if key not in costs:
            c = pi_controller(math.exp(lkp), math.exp(lki), u_min, u_max, dtype=dtype, anti_windup=True,
                              feedthrough=True)
            costs[key] = (_model_cost(models, c, refs, dt), math.exp(lkp), math.exp(lki))

    gp, gi = np.linspace(lo_p, hi_p, 7), np.linspace(lo_i, hi_i, 7)
    for a in gp:
        for b in gi:
            cost(float(a), float(b))
    sp, si = gp[1] - gp[0], gi[1] - gi[0]
    for _ in range(2):
        sp, si = sp / 2, si / 2
        _, kp, ki = min(costs.values())
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                cost(math.log(kp) + a * sp, math.log(ki) + b * si)
    return min(costs.values())


def run(plant: str, seed: int) -> dict:
    import torch

    from anodec import design, evaluate
    from anodec.bench.methods import PAPER_BUDGET, Task, _grid_cost, _references, robust_recipe
    from anodec.controllers import pi_controller
    from anodec.plants.suite import PLANTS, make_plant
    from anodec.robust import _model_cost, reference_pool
    from anodec.signals import time_grid
    from anodec.training import fit_controller_ensemble

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    task = Task(plant, seed, "anodec_robust", PAPER_BUDGET)
    spec = PLANTS[plant]
    rig = make_plant(plant, seed)
    full = robust_recipe(task)  # the default's training settings
    recipe = robust_recipe(task, loop_rounds=0, controller_steps=1, rig_snapshots=())  # stops after the models
    res = design(rig, seed=seed, recipe=recipe, trial_duration=spec.duration, progress=False)
    c = res.config
    kp0, ki0 = c["pi_start"]["kp"], c["pi_start"]["ki"]
    lo, hi = c["reachable_band"]
    dt, u_min, u_max = float(rig.dt), float(rig.u_min), float(rig.u_max)
    dtype = res.ensemble[0].A1.dtype
    n = time_grid(spec.duration, dt).size
    pool = torch.as_tensor(reference_pool(lo, hi, n, full.pool_size, dt=dt, seed=seed), dtype=dtype)
    val = torch.as_tensor(reference_pool(lo, hi, n, 24, dt=dt, seed=seed + 1), dtype=dtype)
    refs = _references(task)

    def on_models(ctrl) -> float:
        return math.degrees(math.sqrt(_model_cost(res.ensemble, ctrl, val, dt)))

    def on_plant(ctrl) -> float:
        return float(np.mean([evaluate(make_plant(plant, seed), ctrl, ref).rmse_deg for _, _, ref in refs]))

    start = pi_controller(kp0, ki0, u_min, u_max, seed=seed, dtype=dtype, anti_windup=True, feedthrough=True)
    out: dict = {"plant": plant, "seed": seed, "kp0": kp0, "ki0": ki0, "start_pid_plant_deg": _grid_cost(task, refs, kp0, ki0),
                 "start_models_deg": on_models(start), "start_plant_deg": on_plant(start), "pi": {}, "train": {}}
    for name, box in BOXES.items():
        mse, kp, ki = _box_search(res.ensemble, kp0, ki0, box, val, dt, u_min, u_max)
        out["pi"][name] = {"kp": kp, "ki": ki, "models_deg": math.degrees(math.sqrt(mse)),
                           "plant_deg": _grid_cost(task, refs, kp, ki)}
    for name, options in TRAININGS.items():
        kw = {"steps": full.controller_steps, "batch_size": full.batch_size, "lam": full.lam,
              "lr": full.controller_lr, **options}
        ctrl, fit = fit_controller_ensemble(res.ensemble, start, pool, val, dt=dt, seed=seed, progress=False, **kw)
        out["train"][name] = {"best_step": fit.best_step, "models_deg": on_models(ctrl), "plant_deg": on_plant(ctrl)}
    out["time_s"] = time.perf_counter() - t0
    return out


def _gmean(xs) -> float:
    return math.exp(float(np.mean(np.log(xs))))


def report(path: Path) -> str:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    lines = ["PI gains refined on the models inside a box around the rig-tuned start (kp, ki; RMSE in degrees on the "
             "models / on the plant; the PID on the plant):", "",
             "| plant | seed | start kp, ki | start: models / plant | " + " | ".join(f"`{b}`" for b in BOXES) + " |",
             "|" + "---|" * (4 + len(BOXES))]
    for r in rows:
        cells = [r["plant"], str(r["seed"]), f"{r['kp0']:.3g}, {r['ki0']:.3g}",
                 f"{r['start_models_deg']:.2f} / {r['start_pid_plant_deg']:.2f}"]
        cells += [f"{x['kp']:.3g}, {x['ki']:.3g}; {x['models_deg']:.2f} / **{x['plant_deg']:.2f}**"
                  for x in (r["pi"][b] for b in BOXES)]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("| **plant RMSE / start's (geometric mean); better than the start** | | | | " + " | ".join(
        f"{_gmean([r['pi'][b]['plant_deg'] / r['start_pid_plant_deg'] for r in rows]):.2f}; "
        f"{sum(r['pi'][b]['plant_deg'] < r['start_pid_plant_deg'] for r in rows)} of {len(rows)}" for b in BOXES) + " |")
    lines += ["", "Controller training from the PI start (the class PI: `start`), settings changed one at a time "
              "(best step; RMSE in degrees on the models / on the plant):", "",
              "| plant | seed | start: models / plant | " + " | ".join(f"`{t}`" for t in TRAININGS) + " |",
              "|" + "---|" * (3 + len(TRAININGS))]
    for r in rows:
        cells = [r["plant"], str(r["seed"]), f"{r['start_models_deg']:.2f} / {r['start_plant_deg']:.2f}"]
        cells += [f"{x['best_step']}; {x['models_deg']:.2f} / **{x['plant_deg']:.2f}**"
                  for x in (r["train"][t] for t in TRAININGS)]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("| **models' RMSE / start's (geometric mean)** | | | " + " | ".join(
        f"{_gmean([r['train'][t]['models_deg'] / r['start_models_deg'] for r in rows]):.3f}" for t in TRAININGS) + " |")
    lines.append("| **plant RMSE / start's (geometric mean)** | | | " + " | ".join(
        f"{_gmean([r['train'][t]['plant_deg'] / r['start_plant_deg'] for r in rows]):.3f}" for t in TRAININGS) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plants", nargs="+", default=None, help="plant names (default: all installed)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--out", type=Path, help="append one JSON line per (plant, seed) here")
    p.add_argument("--report", type=Path, help="print the markdown tables of a --out file and exit")
    a = p.parse_args(argv)
    if a.report is not None:
        print(report(a.report))
        return 0
    from anodec.plants.suite import plant_names

    for plant in a.plants or plant_names(available_only=True):
        for seed in a.seeds:
            line = json.dumps(run(plant, seed))
            print(line, flush=True)
            if a.out is not None:
                with a.out.open("a") as f:
                    f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

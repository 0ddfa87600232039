"""Effect of the input hold on Table I (issue 11, item 1): the paper recipe with a zero-order hold.

Three variants of the paper recipe on the committed probing data of both twin
setups, one seed, paper scale (50,000 model steps, 12,000 controller steps):

(a) ``hold="linear"``: the model's input linearly interpolated between samples,
    the controller trained on the continuous closed loop (the paper recipe as
    the reproduction runs it). **Not rerun**: read from the committed
    ``figures/rmse_per_reference.csv``.
(b) ``hold=("zoh", "linear")``: the model's input held over each sample, as the
    twin (and the rig) apply it; controller as in (a).
(c) ``hold="zoh"``: the model of (b) and the controller trained on the sampled
    loop exactly as deployed (``u_k``, ``phi_k``, ``ref_k`` held over each step).

(b) and (c) share one model per setup: the script calls ``fit_model`` once and
``fit_controller`` twice with the arguments ``anodec.design(rig,
dataset=probing_data(setup), seed=seed, hold=...)`` passes (``--check`` verifies
that, bit for bit, with a few steps). Evaluation is the reproduction's own:
``anodec.paper.reproduce.evaluate_references`` with ``baseline_pid()`` (the PI
(2, 30)) on every committed reference, aggregated by ``table1`` and
``headline``. The PI column is recomputed and checked against the committed
CSV.

Results go to ``benchmarks/zoh_effect_per_reference.csv`` (one row per
variant, setup and reference; a setup already there is not retrained) and
``benchmarks/zoh_effect.md``.

Usage (one core, one process; about 15-25 min per setup)::

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/zoh_effect.py [--setups 1 2] [--seed 0]
    PYTHONPATH=. python benchmarks/zoh_effect.py --check     # the shortcut equals design(), few steps
    PYTHONPATH=. python benchmarks/zoh_effect.py --report    # only rewrite the markdown from the CSV
    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/zoh_effect.py --seeds 1 2   # more seeds, all three variants
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CSV = HERE / "zoh_effect_per_reference.csv"
SEEDS_CSV = HERE / "zoh_effect_seeds.csv"
RUNS = HERE / "zoh_effect_runs.json"
MD = HERE / "zoh_effect.md"
COMMITTED = ROOT / "figures" / "rmse_per_reference.csv"

VARIANTS = {
    "a_linear": "(a) linear (committed)",
    "b_zoh_model": "(b) ZOH model",
    "c_zoh_sampled": "(c) ZOH model + sampled controller",
}
CONTROLLER_HOLD = {"b_zoh_model": "linear", "c_zoh_sampled": "zoh"}
COMMAND = "OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/zoh_effect.py --setups 1 2 --seed 0"


def _fit_model_args(data, seed: int, steps: int) -> tuple[tuple, dict]:
    """What ``design(rig, dataset=data, seed=seed, model_steps=steps)`` passes to ``fit_model``."""
    (u_tr, y_tr), (u_va, y_va) = data.train, data.val
    return (u_tr, y_tr, u_va, y_va), dict(dt=data.dt, steps=steps, lr=1e-3, seed=seed, backend="fast",
                                          dtype=torch.float32, progress=False)


def _fit_controller_args(data, seed: int, steps: int) -> dict:
    """What ``design(rig, dataset=data, seed=seed, controller_steps=steps)`` passes to ``fit_controller``."""
    return dict(phi_min=data.phi_min, phi_max=data.phi_max, u_min=data.u_min, u_max=data.u_max, duration=data.duration,
                dt=data.dt, steps=steps, lr=1e-3, seed=seed, backend="fast", progress=False)


def _linear_run(setup: int, seed: int, model_steps: int, controller_steps: int) -> tuple[pd.DataFrame, dict]:
    """Variant (a) trained here (for the seeds beyond 0, which have no committed figures)."""
    from anodec.paper import reproduce as rp
    from anodec.training import fit_controller, fit_model

    data = rp.probing_data(setup)
    args, kwargs = _fit_model_args(data, seed, model_steps)
    t0 = time.perf_counter()
    model, mfit = fit_model(*args, **kwargs)
    t_model = time.perf_counter() - t0
    t0 = time.perf_counter()
    controller, cfit = fit_controller(model, **_fit_controller_args(data, seed, controller_steps))
    t_ctrl = time.perf_counter() - t0
    wide = rp.wide_rmse(rp.evaluate_references(setup, {"pid": rp.baseline_pid(), "anodec": controller})[0])
    wide.insert(0, "variant", "a_linear")
    print(f"seed {seed} setup {setup} a_linear: model best step {mfit.best_step}, mean RMSE ANODEC "
          f"{wide.anodec_rmse.mean():.2f} deg", flush=True)
    return wide, {"model": {"hold": "linear", "best_step": mfit.best_step, "best_val_loss": mfit.best_val_loss,
                            "train_s": t_model},
                  "a_linear": {"best_step": cfit.best_step, "best_val_loss": cfit.best_val_loss, "train_s": t_ctrl}}


def run_setup(setup: int, seed: int, model_steps: int, controller_steps: int) -> tuple[pd.DataFrame, dict]:
    from anodec.paper import reproduce as rp
    from anodec.training import fit_controller, fit_model

    data = rp.probing_data(setup)
    args, kwargs = _fit_model_args(data, seed, model_steps)
    t0 = time.perf_counter()
    model, mfit = fit_model(*args, **kwargs, hold="zoh")
    t_model = time.perf_counter() - t0
    print(f"setup {setup}: ZOH model {t_model:.0f} s, best step {mfit.best_step}, val loss {mfit.best_val_loss:.3g}", flush=True)
    info = {"model": {"hold": "zoh", "best_step": mfit.best_step, "best_val_loss": mfit.best_val_loss,
                      "stopped": mfit.stopped, "train_s": t_model}}
    parts = []
    for variant, chold in CONTROLLER_HOLD.items():
        t0 = time.perf_counter()
        controller, cfit = fit_controller(model, **_fit_controller_args(data, seed, controller_steps), hold=chold)
        t_ctrl = time.perf_counter() - t0
        rmse, _ = rp.evaluate_references(setup, {"pid": rp.baseline_pid(), "anodec": controller})
        wide = rp.wide_rmse(rmse)
        wide.insert(0, "variant", variant)
        parts.append(wide)
        info[variant] = {"controller_hold": chold, "best_step": cfit.best_step, "best_val_loss": cfit.best_val_loss,
                         "stopped": cfit.stopped, "train_s": t_ctrl}
        print(f"setup {setup} {variant}: controller {t_ctrl:.0f} s, best step {cfit.best_step}; mean RMSE "
              f"ANODEC {wide.anodec_rmse.mean():.2f} deg, PI {wide.pid_rmse.mean():.2f} deg", flush=True)
    return pd.concat(parts, ignore_index=True), info


def check(seed: int = 0, model_steps: int = 40, controller_steps: int = 10) -> None:
    """The shared-model shortcut gives bit for bit what ``design()`` gives (few steps, Setup 1)."""
    from anodec.paper import reproduce as rp
    from anodec.pipeline import design
    from anodec.training import fit_controller, fit_model

    data = rp.probing_data(1)
    args, kwargs = _fit_model_args(data, seed, model_steps)
    model, _ = fit_model(*args, **kwargs, hold="zoh")
    for variant, chold in CONTROLLER_HOLD.items():
        controller, _ = fit_controller(model, **_fit_controller_args(data, seed, controller_steps), hold=chold)
        result = design(rp.twin(1), recipe="paper-text", dataset=data, seed=seed, model_steps=model_steps, controller_steps=controller_steps,
                        progress=False, hold=("zoh", chold))
        for mine, theirs in ((model, result.model), (controller, result.controller)):
            for (name, p), q in zip(mine.state_dict().items(), theirs.state_dict().values()):
                assert torch.equal(p, q), f"{variant}: {name} differs from design()"
        print(f"{variant}: identical to design(hold=('zoh', {chold!r}))")


def _cell(values: pd.Series) -> str:
    from anodec.metrics import mean_std

    m, s = mean_std(values)
    return f"{m:.2f} ± {s:.2f}"


def report(seed: int) -> str:
    from anodec.paper import reproduce as rp

    committed = pd.read_csv(COMMITTED)
    rows = [committed.assign(variant="a_linear")]
    if CSV.exists():
        rows.append(pd.read_csv(CSV))
    allv = pd.concat(rows, ignore_index=True)
    runs = json.loads(RUNS.read_text()) if RUNS.exists() else {}
    present = [v for v in VARIANTS if (allv.variant == v).any()]
    lines = [
        "# Effect of the input hold on Table I (issue 11, item 1)",
        "",
        "The paper recipe (50,000 model steps, 12,000 controller steps, committed probing data, seed "
        f"{seed}) with the model's input linearly interpolated between samples (a: the committed "
        "`figures/rmse_per_reference.csv`, not rerun), held over each sample as the twin applies it (b), and "
        "with the controller also trained on the sampled loop exactly as deployed (c). RMSE in degrees on the "
        "twin, mean ± std over the references of each family (`anodec.paper.reproduce.table1`); PI is the "
        "paper's PI (2, 30). One seed: a single training run per cell, so differences of a few tenths of a "
        "degree are within what another seed could change (section \"More seeds\").",
        "",
        f"Command: `{COMMAND}`; the section \"More seeds\" below: `{COMMAND.replace('--seed 0', '--seeds 1 2')}` "
        f"(`--report` rewrites this file from `{CSV.name}` and `{SEEDS_CSV.name}`).",
        "",
        "| setup | references | N | PI (2, 30) | " + " | ".join(VARIANTS[v] for v in present) + " |",
        "|---|---|---|---|" + "---|" * len(present),
    ]
    for setup in sorted(allv.setup.unique()):
        base = allv[(allv.variant == "a_linear") & (allv.setup == setup)]
        for family in base.references.unique():
            fam = base[base.references == family]
            cells = []
            for v in present:
                sel = allv[(allv.variant == v) & (allv.setup == setup) & (allv.references == family)]
                cells.append(_cell(sel.anodec_rmse) if len(sel) else "–")
            lines.append(f"| {setup} | {rp.FAMILY_NAMES.get(family, family)} | {len(fam)} | {_cell(fam.pid_rmse)} | "
                         + " | ".join(cells) + " |")
    lines += ["", "References won (ANODEC RMSE < PI's), mean RMSE reduction (mean over references of 1 - ANODEC/PI, "
              "`anodec.paper.reproduce.headline`) and mean RMSE:", "",
              "| setup | " + " | ".join(VARIANTS[v] for v in present) + " |", "|---|" + "---|" * len(present)]
    for setup in sorted(allv.setup.unique()):
        cells = []
        for v in present:
            sel = allv[(allv.variant == v) & (allv.setup == setup)]
            if not len(sel):
                cells.append("–")
                continue
            h = rp.headline(sel)[f"setup{setup}"]
            cells.append(f"{h['anodec_wins']}/{h['n']} won, {h['mean_reduction_pct']:+.1f} %, "
                         f"{h['mean_rmse_anodec']:.2f}° (PI {h['mean_rmse_pid']:.2f}°)")
        lines.append(f"| {setup} | " + " | ".join(cells) + " |")
    if runs:
        lines += ["", "Training (this run; for (a) see `figures/reproduce_timings.json`):", "",
                  "| setup | what | best step | best validation loss | train time (s) |", "|---|---|---|---|---|"]
        for key in sorted(runs):
            if not key.startswith("setup"):
                continue
            r = runs[key]
            m = r["model"]
            lines.append(f"| {key[5:]} | ZOH model | {m['best_step']} | {m['best_val_loss']:.4g} (ZOH rollout) | "
                         f"{m['train_s']:.0f} |")
            for v in CONTROLLER_HOLD:
                if v in r:
                    c = r[v]
                    lines.append(f"| {key[5:]} | controller {VARIANTS[v][:3]} ({c['controller_hold']} loop) | "
                                 f"{c['best_step']} | {c['best_val_loss']:.4g} | {c['train_s']:.0f} |")
        machine = runs.get("machine")
        if machine:
            lines += ["", f"Machine: {machine}."]
    if SEEDS_CSV.exists():
        lines += _seeds_report(allv, runs)
    if CSV.exists():
        chk = pd.read_csv(CSV).merge(committed, on=["setup", "references", "index"], suffixes=("", "_committed"))
        dev = float(np.max(np.abs(chk.pid_rmse - chk.pid_rmse_committed))) if len(chk) else float("nan")
        lines += ["", f"Check: the PI RMSE recomputed in this run differs from the committed CSV by at most {dev:.4f}° "
                  "(the CSV has 4 decimals), so (a) and (b)/(c) are evaluated on the same trials."]
    return "\n".join(lines) + "\n"


def _seeds_report(seed0: pd.DataFrame, runs: dict) -> list[str]:
    """Mean RMSE and references won per seed and variant (seed 0 from the tables above)."""
    from anodec.paper import reproduce as rp

    more = pd.read_csv(SEEDS_CSV)
    allv = pd.concat([seed0.assign(seed=0), more], ignore_index=True)
    seeds = sorted(allv.seed.unique())
    lines = ["", "## More seeds", "",
             "Beyond the one seed asked for: the same three variants with seeds "
             + ", ".join(str(s) for s in seeds if s) + " (variant (a) trained here, "
             "`--seeds ...`). Per cell: mean RMSE over all references of the setup (degrees) and references won "
             "against the PI; the last column is mean ± std over the seeds (`ddof=0`) of the mean RMSE. "
             "Seed 0 of (a) is the committed figure.", "",
             "| setup | variant | " + " | ".join(f"seed {s}" for s in seeds) + " | over seeds |",
             "|---|---|" + "---|" * (len(seeds) + 1)]
    for setup in sorted(allv.setup.unique()):
        pid = allv[(allv.setup == setup) & (allv.variant == "a_linear") & (allv.seed == 0)].pid_rmse.mean()
        for v in VARIANTS:
            cells, means = [], []
            for sd in seeds:
                sel = allv[(allv.variant == v) & (allv.setup == setup) & (allv.seed == sd)]
                if not len(sel):
                    cells.append("–")
                    continue
                h = rp.headline(sel)[f"setup{setup}"]
                means.append(h["mean_rmse_anodec"])
                cells.append(f"{h['mean_rmse_anodec']:.2f}° ({h['anodec_wins']}/{h['n']})")
            over = f"{np.mean(means):.2f} ± {np.std(means):.2f}" if len(means) > 1 else "–"
            lines.append(f"| {setup} | {VARIANTS[v].replace(' (committed)', '')} | " + " | ".join(cells) + f" | {over} |")
        lines.append(f"| {setup} | PI (2, 30) | " + " | ".join(f"{pid:.2f}°" for _ in seeds) + f" | {pid:.2f} |")
    lines += ["", "Per seed, change of the setup's mean RMSE (degrees; negative: better):", "",
              "| setup | change | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |", "|---|---|" + "---|" * (len(seeds) + 1)]
    for setup in sorted(allv.setup.unique()):
        m = {(v, sd): allv[(allv.variant == v) & (allv.setup == setup) & (allv.seed == sd)].anodec_rmse.mean()
             for v in VARIANTS for sd in seeds}
        for label, (x, y) in {"(b) - (a): ZOH model": ("b_zoh_model", "a_linear"),
                              "(c) - (b): sampled controller": ("c_zoh_sampled", "b_zoh_model"),
                              "(c) - (a): both": ("c_zoh_sampled", "a_linear")}.items():
            d = [m[(x, sd)] - m[(y, sd)] for sd in seeds]
            lines.append(f"| {setup} | {label} | " + " | ".join("–" if np.isnan(v) else f"{v:+.2f}" for v in d)
                         + f" | {np.nanmean(d):+.2f} |")
    lines += _reading(allv, seeds)
    steps = [f"seed0_setup{st}: ZOH model best step {runs[f'setup{st}']['model']['best_step']}"
             for st in sorted(allv.setup.unique()) if f"setup{st}" in runs]
    for key in sorted(runs):
        if key.startswith("seed"):
            r = runs[key]
            steps.append(f"{key}: linear model best step {r['a']['model']['best_step']}, ZOH model best step "
                         f"{r['bc']['model']['best_step']}")
    if steps:
        lines += ["", "Early-stopping snapshots of the models: " + "; ".join(steps) + "."]
    return lines


def _reading(allv: pd.DataFrame, seeds: list) -> list[str]:
    """A short reading of the per-seed changes (every number computed here)."""
    def mean(v, setup, sd):
        return allv[(allv.variant == v) & (allv.setup == setup) & (allv.seed == sd)].anodec_rmse.mean()

    setups = sorted(allv.setup.unique())
    db = {(st, sd): mean("b_zoh_model", st, sd) - mean("a_linear", st, sd) for st in setups for sd in seeds}
    dc = {(st, sd): mean("c_zoh_sampled", st, sd) - mean("b_zoh_model", st, sd) for st in setups for sd in seeds}
    db = {k: v for k, v in db.items() if not np.isnan(v)}
    dc = {k: v for k, v in dc.items() if not np.isnan(v)}
    if not db:
        return []
    worst = max(db, key=lambda k: -db[k])
    rest = [v for k, v in db.items() if k != worst]
    text = (f"Reading: the ZOH model lowers the setup's mean RMSE in {sum(v < 0 for v in db.values())} of {len(db)} "
            f"(setup, seed) runs. The largest change, {db[worst]:+.2f}° (Setup {worst[0]}, seed {worst[1]}), is far "
            "beyond the others, which change by "
            f"{min(rest):+.2f}° to {max(rest):+.2f}°: one early-stopping snapshot can move a closed loop that much "
            "(issue 11: the linear model that Setup 2's 50,000-step run keeps gives a wrong closed loop), so it is "
            "not the typical effect of the hold." if rest else "")
    for st in setups:
        vals = [v for (s2, _), v in dc.items() if s2 == st]
        if vals:
            text += (f" Training the controller on the sampled loop changes Setup {st} by {min(vals):+.2f}° to "
                     f"{max(vals):+.2f}° (worse in {sum(v > 0 for v in vals)} of {len(vals)} seeds).")
    text += (" Where (c) is worse than (b), it is kept as measured: the sampled-loop training is the deployed loop, "
             "but at 12,000 steps the controller's validation loss is still falling (best step at or near the "
             "last), so the comparison is between two unconverged optimisations.")
    return ["", text]


def run_seeds(seeds: list[int], setups: list[int], model_steps: int, controller_steps: int) -> None:
    done = pd.read_csv(SEEDS_CSV) if SEEDS_CSV.exists() else None
    runs = json.loads(RUNS.read_text()) if RUNS.exists() else {}
    for seed in seeds:
        for setup in setups:
            if done is not None and ((done.setup == setup) & (done.seed == seed)).any():
                print(f"seed {seed} setup {setup}: already in {SEEDS_CSV.name}, skipped")
                continue
            wa, ia = _linear_run(setup, seed, model_steps, controller_steps)
            wbc, ibc = run_setup(setup, seed, model_steps, controller_steps)
            wide = pd.concat([wa, wbc], ignore_index=True)
            wide.insert(0, "seed", seed)
            done = wide if done is None else pd.concat([done, wide], ignore_index=True)
            tmp = SEEDS_CSV.with_suffix(".tmp")
            done.to_csv(tmp, index=False, float_format="%.4f")
            os.replace(tmp, SEEDS_CSV)
            runs[f"seed{seed}_setup{setup}"] = {"a": ia, "bc": ibc}
            RUNS.with_suffix(".tmp").write_text(json.dumps(runs, indent=2, sort_keys=True) + "\n")
            os.replace(RUNS.with_suffix(".tmp"), RUNS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--setups", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model-steps", type=int, default=50_000)
    ap.add_argument("--controller-steps", type=int, default=12_000)
    ap.add_argument("--check", action="store_true", help="verify the shared-model shortcut against design() and exit")
    ap.add_argument("--report", action="store_true", help="only rewrite the markdown from the CSV")
    ap.add_argument("--seeds", type=int, nargs="+", help="more seeds (>= 1): all three variants, (a) trained here")
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.check:
        check(a.seed)
        return
    if a.seeds:
        if 0 in a.seeds or (a.model_steps, a.controller_steps) != (50_000, 12_000):
            raise SystemExit("--seeds: seeds >= 1 at paper scale (seed 0 is the main run)")
        run_seeds(a.seeds, a.setups, a.model_steps, a.controller_steps)
    elif not a.report:
        if (a.model_steps, a.controller_steps, a.seed) != (50_000, 12_000, 0):
            raise SystemExit("this benchmark records the paper-scale, seed-0 run only (see --check for a quick test)")
        done = pd.read_csv(CSV) if CSV.exists() else None
        runs = json.loads(RUNS.read_text()) if RUNS.exists() else {}
        runs["machine"] = f"{platform.machine()}, {os.cpu_count()} CPUs, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}"
        for setup in a.setups:
            if done is not None and (done.setup == setup).any():
                print(f"setup {setup}: already in {CSV.name}, skipped")
                continue
            wide, info = run_setup(setup, a.seed, a.model_steps, a.controller_steps)
            done = wide if done is None else pd.concat([done, wide], ignore_index=True)
            tmp = CSV.with_suffix(".tmp")
            done.to_csv(tmp, index=False, float_format="%.4f")
            os.replace(tmp, CSV)
            runs[f"setup{setup}"] = info
            RUNS.with_suffix(".tmp").write_text(json.dumps(runs, indent=2, sort_keys=True) + "\n")
            os.replace(RUNS.with_suffix(".tmp"), RUNS)
    text = report(a.seed)
    MD.write_text(text)
    print(text)


if __name__ == "__main__":
    main()

"""The paper recipe as its authors ran it: each difference from the paper's text alone, and together.

Reading the authors' code (chain_control) beside the paper shows where the
text is silent or ambiguous and their code decides (``docs/paper_fidelity.md``
cites the files). This script trains the paper recipe on the committed probing
data of both twin setups, once per variant and seed, and evaluates every
variant on the committed Table I references beside PI (2, 30):

- ``text``: the paper's text read literally, this package's recipe before
  (:data:`anodec.recipes.PAPER_TEXT`);
- ``zoh``: the input held over each sample (model) and the controller trained on
  the sampled loop, ``u_k`` from the state before the step;
- ``same_sample``: the controller on the sampled loop with ``u_k`` from the
  state after the step that takes ``phi_k`` (the model as in ``text``);
- ``updates``: 12,000 epochs of 5 updates of 6 references (the model as in ``text``);
- ``absolute``: the absolute error in both losses (the paper's equations as written);
- ``authors``: ``zoh`` + ``same_sample`` + ``updates``, the squared error
  (:data:`anodec.recipes.PAPER`, ``recipe="paper"``).

Run (about 12 min per setup and seed on one core; the two setups in two processes)::

    python benchmarks/paper_fidelity.py --setups 1 --out benchmarks/paper_fidelity/s1 &
    python benchmarks/paper_fidelity.py --setups 2 --out benchmarks/paper_fidelity/s2
    python benchmarks/paper_fidelity.py --report benchmarks/paper_fidelity/s1 benchmarks/paper_fidelity/s2

Each finished run is appended to ``<out>/runs.jsonl`` (a rerun skips what is
there); ``--report`` writes ``benchmarks/paper_fidelity.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

VARIANTS: dict[str, dict] = {
    "text": {},
    "authors": {"model_hold": "zoh", "controller_hold": "zoh", "same_sample": True, "controller_batch_size": 6,
                "controller_minibatches": 5},
    "same_sample": {"controller_hold": "zoh", "same_sample": True},
    "updates": {"controller_batch_size": 6, "controller_minibatches": 5},
    "absolute": {"loss": "absolute"},
    "zoh": {"model_hold": "zoh", "controller_hold": "zoh"},
}


def _commit() -> str:
    from anodec._version import source_commit

    return source_commit()


def run(setups: list[int], seeds: list[int], variants: list[str], out: Path, steps: tuple[int, int] | None = None) -> None:
    from anodec.paper import reproduce as rp
    from anodec.recipes import PAPER, PAPER_TEXT

    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("ANODEC_CACHE_DIR", str(out / "cache"))
    runs = out / "runs.jsonl"
    done = set()
    if runs.exists():
        for line in runs.read_text().splitlines():
            r = json.loads(line)
            done.add((r["setup"], r["seed"], r["variant"]))
    commit = _commit()
    for setup in setups:
        data = rp.probing_data(setup)
        for variant, seed in [(v, s) for v in variants for s in seeds]:  # every seed of a variant before the next variant
            if (setup, seed, variant) in done:
                continue
            config = rp.TrainConfig.of(PAPER_TEXT, setup, seed=seed, **VARIANTS[variant])
            if steps is not None:  # a smoke run
                config = rp.TrainConfig.of(PAPER_TEXT, setup, seed=seed, model_steps=steps[0],
                                           controller_steps=steps[1], **VARIANTS[variant])
            elif variant == "authors":
                assert config == rp.TrainConfig.of(PAPER, setup, seed=seed), "the authors' variant is recipe='paper'"
            start = time.perf_counter()
            model, model_fit, _ = rp.learn_model(config, data, progress=False)
            controller, fit, _ = rp.learn_controller(config, model, data, progress=False)
            train_s = time.perf_counter() - start
            rmse, _ = rp.evaluate_references(setup, {"pid": rp.baseline_pid(), "anodec": controller})
            wide = rp.wide_rmse(rmse)
            check = rp.model_closed_loop_check(setup, model, data)
            pred = rp.predict(model, data)
            row = {
                "setup": setup, "seed": seed, "variant": variant, "commit": commit, "config": config.__dict__,
                "train_s": round(train_s, 1),
                "model_val_rmse_deg": float(np.degrees(np.sqrt(np.mean((pred[-1] - data.phi[-1]) ** 2)))),
                "controller_best_step": int(fit.best_step), "controller_steps_done": int(fit.steps_done),
                "model_check_gap_deg": float(np.mean(np.abs(check.pid_rmse_model - check.pid_rmse_twin))),
                "per_reference": wide[["references", "index", "pid_rmse", "anodec_rmse"]].to_dict("records"),
            }
            with open(runs, "a") as f:
                f.write(json.dumps(row) + "\n")
            h = rp.headline(wide)["all"]
            print(f"setup {setup} seed {seed} {variant:12s}: {h['anodec_wins']}/{h['n']} won, "
                  f"{h['mean_reduction_pct']:.1f} % lower, train {train_s:.0f} s", flush=True)


def _stats(values, digits: int = 2) -> str:
    a = np.asarray(values, float)
    return f"{a.mean():.{digits}f} ± {a.std(ddof=1) if len(a) > 1 else 0.0:.{digits}f}"


def _each(values, digits: int = 0) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


def report(folders: list[Path], path: Path) -> str:
    rows = [json.loads(line) for folder in folders for line in (folder / "runs.jsonl").read_text().splitlines()]
    commits = sorted({r["commit"] for r in rows})
    lines = [
        "# The paper recipe as its authors ran it",
        "",
        "Written by `python benchmarks/paper_fidelity.py --report ...` (the run commands are in the script's docstring) "
        f"from runs at {', '.join(commits)}, on {platform.processor() or platform.machine()}. "
        "The twin's committed probing data and Table I references (`data/`), PI (2, 30) beside each controller on the "
        "same noise; mean ± standard deviation over seeds. *won*: references where ANODEC's RMSE is below the PI's; "
        "*lower*: the mean over references of 1 - ANODEC/PI (the paper's 45.9 % on Setup 1); *model gap*: the mean "
        "|RMSE of PI (2, 30) on the model - on the twin| over 9 constant references (notebook 03's check); "
        "*best step*: the controller snapshot kept (of 12,000); *train*: model and controller training, wall time on a "
        "machine shared by two sweeps (a model in the cache from an earlier variant is not counted).",
        "",
        "Variants (`docs/paper_fidelity.md` gives the sources): "
        + "; ".join(f"`{k}`: {', '.join(f'{a}={b}' for a, b in v.items()) or 'the paper text'}" for k, v in VARIANTS.items()),
        "",
    ]
    for setup in sorted({r["setup"] for r in rows}):
        lines += [f"## Setup {setup}", "", "| variant | seeds | won (per seed) | lower (%) | lower per seed (%) | steps | "
                  "double steps | splines | model val RMSE (deg) | model gap (deg) | best step | train (s) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        pid_lines = {}
        for variant in VARIANTS:
            rs = [r for r in rows if r["setup"] == setup and r["variant"] == variant]
            if not rs:
                continue
            won, lower, fam = [], [], {"step": [], "double_step": [], "spline": []}
            for r in rs:
                pr = r["per_reference"]
                won.append(sum(p["anodec_rmse"] < p["pid_rmse"] for p in pr))
                lower.append(100 * np.mean([1 - p["anodec_rmse"] / p["pid_rmse"] for p in pr]))
                for f in fam:
                    fam[f].append(np.mean([p["anodec_rmse"] for p in pr if p["references"] == f]))
                    pid_lines.setdefault(f, np.mean([p["pid_rmse"] for p in pr if p["references"] == f]))
            n = len(rs[0]["per_reference"])
            lines.append(
                f"| `{variant}` | {', '.join(str(r['seed']) for r in rs)} | {_each(won)} of {n} | {_stats(lower, 1)} | "
                f"{_each(lower, 1)} | {_stats(fam['step'])} | "
                f"{_stats(fam['double_step'])} | {_stats(fam['spline'])} | {_stats([r['model_val_rmse_deg'] for r in rs])} | "
                f"{_stats([r['model_check_gap_deg'] for r in rs])} | {_each([r['controller_best_step'] for r in rs])} | "
                f"{_stats([r['train_s'] for r in rs], 0)} |")
        lines.append(f"| PI (2, 30) | | | | | {pid_lines.get('step', float('nan')):.2f} | "
                     f"{pid_lines.get('double_step', float('nan')):.2f} | {pid_lines.get('spline', float('nan')):.2f} | | | | |")
        lines.append("")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setups", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/paper_fidelity/runs"))
    ap.add_argument("--steps", type=int, nargs=2, metavar=("MODEL", "CONTROLLER"), help="a smoke run's step counts")
    ap.add_argument("--report", type=Path, nargs="+", metavar="FOLDER")
    ap.add_argument("--md", type=Path, default=Path("benchmarks/paper_fidelity.md"))
    args = ap.parse_args(argv)
    if args.report:
        print(report(args.report, args.md))
        return 0
    run(args.setups, args.seeds, args.variants, args.out, None if args.steps is None else tuple(args.steps))
    return 0


if __name__ == "__main__":
    sys.exit(main())

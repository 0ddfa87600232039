"""The command line: ``anodec`` / ``python -m anodec``.

(About 800 lines, one job: the command line. Each subcommand's argument checks, run and output are here so that
``anodec --help`` and the library stay separate; the plant and data adapters (``RecordedData``, ``_plant``) could
move beside the subcommands that use them.)

Subcommands
-----------
``reproduce``
    Execute the paper's notebooks with papermill for Setup 1 and Setup 2 (in parallel with ``--jobs 2``),
    then the Table I notebook. Needs a checkout of the repository (``--root``, ``ANODEC_ROOT`` or the
    current folder or one above it; see :mod:`anodec.paper.paths`). Executed copies go to
    ``<root>/build/notebooks/``; the source notebooks are never written.
``design``
    Probe a plant (the twin ``--twin N``, a UDP rig ``--udp HOST:PORT``, a MuJoCo model ``--mujoco PATH``)
    or take recorded data (``--data DIR``), learn model and controller, print the fit quality and a short
    evaluation against a PI, and save both checkpoints (with ``dt`` and the ranges) under ``--out``.
``evaluate``
    Run a saved controller and the PI on a few references on a plant; print the RMSE of each.
``tune-pid``
    Tune a PI(D) on a plant with :func:`anodec.tune_pid` (when that is installed).
``warmup``
    Compile the training kernels (or load them from numba's cache) in this environment once, so that the
    first ``design()`` does not wait for the compiler; ``make venv`` runs it after installing.
``export``
    :func:`anodec.export.main`: a controller checkpoint as JSON / C99 / python-control.

Every argument is checked by :func:`_validate_args` before any work starts; a bad one gets one line on
stderr and exit status 2. Bare ``anodec`` prints the help and exits 0.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ._version import __version__

__all__ = ["SETUP_NOTEBOOKS", "TABLE_NOTEBOOK", "DEFAULT_RECIPE_NOTEBOOK", "PREVIEW_RECIPE_NOTEBOOK", "ArgumentError", "build_parser", "main", "run_notebook"]

SETUP_NOTEBOOKS = (
    "01_data.ipynb",
    "02_model_learning.ipynb",
    "03_controller_learning.ipynb",
    "04_evaluation.ipynb",
    "05_disturbances.ipynb",
    "07_more_probing_data.ipynb",
)
TABLE_NOTEBOOK = "06_table1.ipynb"
#: run last (it reads the paper recipe's per-reference table); the robust recipe, beyond the paper
DEFAULT_RECIPE_NOTEBOOK = "08_default_recipe.ipynb"
#: run after it: the feedforward (preview) recipe, beside the PI, the paper's and the robust recipe
PREVIEW_RECIPE_NOTEBOOK = "09_preview_recipe.ipynb"
#: the file names ``design`` writes under ``--out`` (checkpoints: ``.pt`` + ``.json``)
DESIGN_FILES = ("model", "controller")


class ArgumentError(ValueError):
    """A command-line argument that cannot work; reported as one line, exit status 2."""


def _log(message: str) -> None:
    print(message, flush=True)


# ---------------------------------------------------------------------------------------------------
# reproduce


def run_notebook(name: str, parameters: dict, output_dir: Path) -> float:
    """Execute ``<root>/notebooks/<name>`` with papermill into ``output_dir``; return the seconds it took."""
    import papermill

    from .paper import paths

    output_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    papermill.execute_notebook(
        str(paths.notebooks_dir() / name),
        str(output_dir / name),
        parameters=parameters,
        kernel_name="python3",
        progress_bar=False,
        cwd=str(paths.repo_root()),
    )
    return time.perf_counter() - start


def _run_setup(setup: int, params: dict, output: Path) -> dict:
    timings = {}
    for name in SETUP_NOTEBOOKS:
        _log(f"[setup {setup}] {name} ...")
        keep = {k: v for k, v in params.items() if not (name == "01_data.ipynb" and k not in ("setup", "quick"))}
        seconds = run_notebook(name, {"setup": setup, **keep}, output / f"setup{setup}")
        timings[name] = round(seconds, 1)
        _log(f"[setup {setup}] {name} done in {seconds:.0f} s")
    return timings


def _check(root: Path, args: argparse.Namespace) -> int:
    """``anodec reproduce --check``: the regenerated result tables against the committed ones (anodec.paper.check)."""
    from .paper import paths
    from .paper.check import CheckError, check_results, committed_reader

    try:
        report = check_results(paths.figures_dir(), committed_reader(root, args.rev, against=args.against))
    except CheckError as exc:
        raise ArgumentError(str(exc)) from None
    print(report.summary())
    return 0 if report.ok else 1


def _reproduce(args: argparse.Namespace) -> int:
    from .paper import paths
    from .paper.artefacts import artefact

    root = paths.find_root()
    if args.check:
        return _check(root, args)
    start = time.perf_counter()
    setups = (1, 2) if args.setup == "all" else (int(args.setup),)
    # --force empties the setups' training caches once, so each notebook trains at most what is missing.
    if args.force and not args.only_setup_notebooks:
        import shutil

        for setup in setups:
            shutil.rmtree(paths.cache_dir() / f"setup{setup}", ignore_errors=True)
    if not args.only_setup_notebooks:
        # Compile the training kernels in a process of their own first: numba's freshly compiled
        # code and the code it loads from its cache can differ in the last float32 bits, which
        # training amplifies. With the cache filled first, every notebook process loads the same
        # code, and a fresh clone reproduces the committed figures.
        _log("compiling / loading the training kernels ...")
        subprocess.run([sys.executable, "-c", "from anodec import kernels; kernels.warmup()"], check=True, cwd=root)
    params: dict[str, Any] = {"seed": args.seed, "model_steps": args.model_steps, "controller_steps": args.controller_steps}
    if args.quick:
        params["quick"] = True  # the notebooks' papermill parameter (ANODEC_QUICK is set as well, for the subprocesses)
        os.environ["ANODEC_QUICK"] = "1"
    output = Path(args.output) if args.output else paths.build_dir() / "notebooks"
    timings: dict = {}
    if args.only_setup_notebooks or len(setups) == 1 or args.jobs == 1:
        for setup in setups:
            timings[f"setup{setup}"] = _run_setup(setup, params, output)
    else:
        # One process per setup; each pins its numerical libraries to one core.
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
        procs = {}
        for setup in setups:
            cmd = [sys.executable, "-m", "anodec", "reproduce", "--setup", str(setup), "--seed", str(args.seed),
                   "--model-steps", str(args.model_steps), "--controller-steps", str(args.controller_steps),
                   "--output", str(output), "--root", str(root), "--only-setup-notebooks", *(["--quick"] if args.quick else [])]
            procs[setup] = subprocess.Popen(cmd, env=env, cwd=root)
        failed = [s for s, p in procs.items() if p.wait() != 0]
        if failed:
            _log(f"reproduce: setup(s) {failed} failed; see the executed notebooks in {output}")
            return 1
        for setup in setups:
            log = output / f"setup{setup}" / "timings.json"
            timings[f"setup{setup}"] = json.loads(log.read_text()) if log.exists() else {}
    if args.only_setup_notebooks:
        for setup in setups:
            (output / f"setup{setup}" / "timings.json").write_text(json.dumps(timings[f"setup{setup}"], indent=2) + "\n")
        return 0
    if len(setups) == 2:
        _log(f"[both] {TABLE_NOTEBOOK} ...")
        timings[TABLE_NOTEBOOK] = round(run_notebook(TABLE_NOTEBOOK, params, output), 1)
        _log(f"[both] {DEFAULT_RECIPE_NOTEBOOK} ...")
        recipe_params = {k: v for k, v in params.items() if k in ("seed", "quick")}
        timings[DEFAULT_RECIPE_NOTEBOOK] = round(run_notebook(DEFAULT_RECIPE_NOTEBOOK, recipe_params, output), 1)
        _log(f"[both] {PREVIEW_RECIPE_NOTEBOOK} ...")
        timings[PREVIEW_RECIPE_NOTEBOOK] = round(run_notebook(PREVIEW_RECIPE_NOTEBOOK, recipe_params, output), 1)
    total = time.perf_counter() - start
    timings["total_s"] = round(total, 1)
    timings["forced"] = bool(args.force)
    (output / "timings.json").write_text(json.dumps(timings, indent=2) + "\n")
    if len(setups) == 2 and not args.quick:
        from .paper.report import update_readme

        (root / "figures" / artefact("timings")).write_text(json.dumps(timings, indent=2) + "\n")
        _log("README blocks updated: " + (", ".join(update_readme()) or "none"))
    figures = paths.build_dir() / "quick" / "figures" if args.quick else paths.figures_dir()
    _log(f"reproduce: done in {total / 60:.1f} min; executed notebooks in {output}, figures in {figures}")
    return 0


# ---------------------------------------------------------------------------------------------------
# plants


class RecordedData:
    """A stand-in plant for ``design --data``: the ranges and ``dt`` of the recordings; it cannot be run."""

    def __init__(self, dt: float, u_min: float, u_max: float, phi_min: float, phi_max: float) -> None:
        self.dt, self.u_min, self.u_max, self.phi_min, self.phi_max = dt, u_min, u_max, phi_min, phi_max

    def reset(self) -> float:
        raise RuntimeError("recorded data cannot be run in closed loop")

    def step(self, u: float) -> float:
        raise RuntimeError("recorded data cannot be run in closed loop")


def _load_data_dir(folder: str) -> tuple[Any, str]:
    """Every recording in ``folder`` (sorted by name; the last one validates) as ``(ProbingData, phi unit)``."""
    import numpy as np

    from .data import load_recording
    from .pipeline import ProbingData

    csvs = sorted(p for p in Path(folder).glob("*.csv") if p.with_suffix(".json").is_file())
    if len(csvs) < 2:
        raise ArgumentError(f"--data {folder}: found {len(csvs)} recordings (CSV + JSON sidecar); design needs at least 2 (the last one validates). "
                            "A plain CSV log can be converted with anodec.data.import_csv")
    loaded = [(p, load_recording(p)) for p in csvs]
    skipped = [p.name for p, r in loaded if not {"u", "phi"} <= set(r.columns)]
    loaded = [(p, r) for p, r in loaded if {"u", "phi"} <= set(r.columns)]
    if skipped:
        _log(f"--data {folder}: {len(skipped)} recording(s) without both u and phi columns skipped "
             f"(e.g. reference files): {', '.join(skipped[:3])}{' ...' if len(skipped) > 3 else ''}")
    if len(loaded) < 2:
        raise ArgumentError(f"--data {folder}: found {len(loaded)} trial recordings with u and phi columns; design needs at least 2 "
                            "(the last one validates)")
    csvs, recs = [p for p, _ in loaded], [r for _, r in loaded]
    first = recs[0].meta
    for p, r in zip(csvs, recs):
        for key in ("sample_rate_hz", "u_min", "u_max", "phi_min", "phi_max"):
            if r.meta[key] != first[key]:
                raise ArgumentError(f"--data {folder}: {p.name} has {key}={r.meta[key]}, {csvs[0].name} has {first[key]}; the recordings must agree")
        if len(r.u) != len(recs[0].u):
            raise ArgumentError(f"--data {folder}: {p.name} has {len(r.u)} samples, {csvs[0].name} has {len(recs[0].u)}; the trials must be equally long")
    data = ProbingData(
        u=np.stack([r.u for r in recs]), phi=np.stack([r.phi for r in recs]), dt=1.0 / float(first["sample_rate_hz"]),
        u_min=float(first["u_min"]), u_max=float(first["u_max"]), phi_min=float(first["phi_min"]), phi_max=float(first["phi_max"]), n_val=1,
    )
    return data, str(first["units"].get("phi", "rad"))


def _mujoco_class() -> Any:
    try:
        from .plants import MujocoRig
    except ImportError as exc:
        raise ArgumentError(f"--mujoco needs anodec.plants.MujocoRig, which this installation does not have ({exc})") from None
    return MujocoRig


def _tune_pid_function() -> Any:
    try:
        from .tuning import tune_pid
    except ImportError as exc:
        raise ArgumentError(f"tune-pid needs anodec.tune_pid, which this installation does not have ({exc})") from None
    return tune_pid


def _parse_udp(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ArgumentError(f"--udp {text!r}: expected HOST:PORT with a port in 1..65535, e.g. 192.168.1.20:9870")
    return host, int(port)


def _plant(args: argparse.Namespace) -> tuple[Any, str, str]:
    """The plant the arguments name: ``(rig, description, phi unit)``."""
    if getattr(args, "udp", None):
        from .rig.udp import UdpRig

        host, port = _parse_udp(args.udp)
        return UdpRig(host, port, key_file=args.key_file), f"UDP rig at {host}:{port}", "rad"
    if getattr(args, "mujoco", None):
        try:
            rig = _mujoco_class()(args.mujoco, actuator=args.actuator, joint=args.joint)
        except ImportError as exc:
            raise ArgumentError(f"--mujoco needs the mujoco package (pip install 'anodec[mujoco]'): {exc}") from None
        except ValueError as exc:
            raise ArgumentError(f"--mujoco {args.mujoco}: {exc}") from None
        units = getattr(rig, "units", None)
        unit = units.get("phi", "rad") if isinstance(units, dict) else str(getattr(rig, "unit", "rad"))
        return rig, f"MuJoCo model {args.mujoco}", unit
    from .plants.twin import PneumaticArmTwin

    return PneumaticArmTwin(args.twin, seed=args.seed), f"digital twin of Setup {args.twin}", "rad"


def _close(rig: Any) -> None:
    close = getattr(rig, "close", None)
    if callable(close):
        close()


# ---------------------------------------------------------------------------------------------------
# evaluation


def eval_references(n: int, duration: float, dt: float, phi_min: float, phi_max: float, seed: int) -> list[tuple[str, Any]]:
    """``n`` seeded references inside the middle 80 % of ``[phi_min, phi_max]``: :func:`anodec.signals.evaluation_references`."""
    from .signals import evaluation_references

    return evaluation_references(n, duration, dt, phi_min, phi_max, seed)


def _evaluation_table(rig: Any, controllers: dict, references: list, unit: str, trials: dict | None = None) -> list[dict]:
    """RMSE per reference and controller; ``trials`` (optional) receives each controller's trials by label."""
    from .metrics import rmse_in_unit
    from .pipeline import evaluate

    rows = []
    for name, ref in references:
        row: dict[str, Any] = {"reference": name}
        for label, controller in controllers.items():
            trial = evaluate(rig, controller, ref)
            if trials is not None:
                trials.setdefault(label, []).append(trial)
            row[label], row["unit"] = rmse_in_unit(trial.phi, trial.reference, unit)
        rows.append(row)
    return rows


def _print_evaluation(rows: list[dict], labels: Sequence[str], where: str) -> None:
    if not rows:
        return
    unit = rows[0]["unit"]
    _log(f"evaluation on {where}: RMSE [{unit}] per reference")
    _log("  " + "reference".ljust(16) + "".join(label.rjust(12) for label in labels))
    for row in rows:
        _log("  " + row["reference"].ljust(16) + "".join(f"{row[label]:12.3f}" for label in labels))
    means = {label: sum(r[label] for r in rows) / len(rows) for label in labels}
    _log("  " + "mean".ljust(16) + "".join(f"{means[label]:12.3f}" for label in labels))
    if "anodec" in means and "pi" in means:
        wins = sum(r["anodec"] < r["pi"] for r in rows)
        _log(f"  ANODEC beats the PI on {wins} of {len(rows)} references")


def _pi(args: argparse.Namespace, u_min: float, u_max: float) -> Any:
    from .controllers import PID

    return PID(kp=args.pi_kp, ki=args.pi_ki, kd=0.0, u_min=u_min, u_max=u_max)


# ---------------------------------------------------------------------------------------------------
# design / evaluate / tune-pid


def _recipe_options(items: Sequence[str]) -> dict:
    """``--recipe-option KEY=VALUE`` items as :class:`~anodec.robust.RobustRecipe` keyword arguments (typed by the defaults)."""
    from dataclasses import fields

    from .robust import ROBUST, RobustRecipe

    kinds = {f.name: type(getattr(ROBUST, f.name)) for f in fields(RobustRecipe)}
    out: dict = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in kinds:
            raise ArgumentError(f"--recipe-option {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(kinds))}")
        kind, raw = kinds[key], raw.strip()
        try:
            if kind is bool:
                value: Any = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}[raw.lower()]
            elif kind is tuple:
                value = tuple(float(x) for x in raw.split(",") if x.strip())
            else:
                value = kind(raw)
        except (KeyError, ValueError):
            what = {bool: "true or false", tuple: "comma-separated numbers (or nothing)"}.get(kind, kind.__name__)
            raise ArgumentError(f"--recipe-option {key}: expected {what}, got {raw!r}") from None
        out[key] = value
    try:
        RobustRecipe(**out)
    except ValueError as exc:
        raise ArgumentError(f"--recipe-option: {exc}") from None
    return out


#: ``--recipe`` values that run :class:`~anodec.recipes.PaperRecipe` (they take ``--model-steps`` etc. and ``--data``)
_PAPER_RECIPES = ("paper", "paper-text")


def _design(args: argparse.Namespace) -> int:
    import torch

    from . import checkpoint, design
    from .integration import simulate_model
    from .metrics import rmse_in_unit
    from .robust import RobustRecipe

    out = Path(args.out)
    options = _recipe_options(args.recipe_option or [])
    paper = args.recipe in _PAPER_RECIPES
    if options and paper:
        raise ArgumentError("--recipe-option sets options of the robust recipe; add --recipe robust")
    if args.data and not paper:
        raise ArgumentError(f"--recipe {args.recipe} runs trials on the plant; it cannot design from --data {args.data} "
                            "(use --recipe paper, or a plant)")
    if args.data:
        dataset, unit = _load_data_dir(args.data)
        rig: Any = RecordedData(dataset.dt, dataset.u_min, dataset.u_max, dataset.phi_min, dataset.phi_max)
        where = f"recorded data in {args.data} ({dataset.u.shape[0]} trials of {dataset.duration:g} s)"
    else:
        dataset = None
        rig, where, unit = _plant(args)
    name = "the feedforward recipe (its PI-loop base" if args.recipe == "feedforward" else "the robust recipe"
    close = ")" if args.recipe == "feedforward" else ""
    steps = (f"{args.model_steps:,} model steps, {args.controller_steps:,} controller steps"
             + (" (the paper's text read literally)" if args.recipe == "paper-text" else "") if paper
             else f"{name}'s defaults{close}" if not options
             else f"{name} with " + ", ".join(f"{k}={v!r}" for k, v in options.items()) + close)
    _log(f"design: {where}; {steps}, seed {args.seed}")
    try:
        if paper:
            result = design(rig, seed=args.seed, model_steps=args.model_steps, controller_steps=args.controller_steps,
                            trial_duration=args.trial_duration, n_trials=args.n_trials, dataset=dataset, progress=not args.no_progress,
                            recipe=args.recipe)
        else:  # the PI-loop recipe takes its step counts from its own options (--recipe-option)
            from dataclasses import replace

            from .recipes import FEEDFORWARD

            recipe: Any = RobustRecipe(**options) if options else args.recipe
            if args.recipe == "feedforward" and options:  # --recipe-option sets its base's (the PI-loop recipe's) options
                recipe = replace(FEEDFORWARD, base=RobustRecipe(**options))
            result = design(rig, seed=args.seed, trial_duration=args.trial_duration, progress=not args.no_progress,
                            recipe=recipe)
        data = result.dataset
        with torch.no_grad():
            prediction = simulate_model(result.model, torch.as_tensor(data.u).to(result.model.A1.dtype), dt=data.dt).double().numpy()
        n_val = data.n_val
        train_rmse, shown = rmse_in_unit(prediction[:-n_val], data.phi[:-n_val], unit)
        val_rmse, _ = rmse_in_unit(prediction[-n_val:], data.phi[-n_val:], unit)
        _log(f"model fit: RMSE {train_rmse:.3f} {shown} on the {data.u.shape[0] - n_val} training trials, "
             f"{val_rmse:.3f} {shown} on the validation trial (best step {result.model_fit.best_step:,})")
        _log(f"controller: best closed-loop loss {result.controller_fit.best_val_loss:.4g} on the model (step {result.controller_fit.best_step:,})")
        if not paper:
            chosen = next((h["chosen"] for h in result.config["history"] if "chosen" in h), "round 0")
            if "feedforward" in result.config:
                chosen = result.config["feedforward"]["kept"]
            _log(f"{args.recipe} recipe: kept {chosen!r} ({type(result.controller).__name__}); rig time {result.config['rig_time_s']:.0f} s")
        rows: list[dict] = []
        trials: dict = {}
        report_trials: dict = {}
        baselines: dict = {}
        eval_rig: Any = rig
        eval_where = where
        if isinstance(rig, RecordedData) and (args.eval_references or args.report):
            from .plants.model_rig import ModelRig

            eval_rig = ModelRig.from_dataset(result.model, data)
            eval_where = "the learned model (recorded data: no plant to run)"
        refs = eval_references(args.eval_references or 6, data.duration, data.dt, data.phi_min, data.phi_max, args.seed)
        if args.eval_references:
            rows = _evaluation_table(eval_rig, {"pi": _pi(args, data.u_min, data.u_max), "anodec": result.controller}, refs, unit,
                                     trials)
            _print_evaluation(rows, ("pi", "anodec"), eval_where)
        if args.report:  # its trials now, while the plant is open; the file once the checkpoints are saved
            report_trials, baselines = _report_trials(args, result, eval_rig, refs, trials)
    finally:
        _close(rig)
    ranges = {"u_min": data.u_min, "u_max": data.u_max, "phi_min": data.phi_min, "phi_max": data.phi_max}
    extra = {**result.config, "plant": where, "unit": unit, "model_rmse": {"train": train_rmse, "validation": val_rmse, "unit": shown},
             "evaluation": rows, "pi": {"kp": args.pi_kp, "ki": args.pi_ki}}
    out.mkdir(parents=True, exist_ok=True)
    for name, module in zip(DESIGN_FILES, (result.model, result.controller)):
        # a PID (the PI-loop recipe kept its tuned PI start) is a JSON-only checkpoint; `anodec export` takes both
        checkpoint.save(module, out / name, seed=args.seed, data_hash=data.fingerprint(), extra=extra, dt=data.dt, ranges=ranges,
                        overwrite=args.overwrite)
    _log(f"design: model and controller saved under {out} ({result.config['train_time_s']:.0f} s of training); "
         f"export with: anodec export {out / 'controller.pt'} --out {out / 'export'}")
    if args.report:
        from .design_report import report

        path = report(result, args.report, references=refs, trials=report_trials, baselines=baselines, unit=unit,
                      where=eval_where, overwrite=args.overwrite)
        _log(f"design: report written to {path}")
    return 0


def _report_trials(args: argparse.Namespace, result: Any, rig: Any, refs: list, trials: dict) -> tuple[dict, dict]:
    """``design --report``'s trials by controller: the evaluation's (PI and the kept controller, not run again), and
    the robust recipe's tuned PI on the same references. Returns ``(trials, baselines)``."""
    from .design_report import default_baselines, kept_label
    from .pipeline import evaluate

    data = result.dataset
    pi_name = f"PI ({args.pi_kp:g}, {args.pi_ki:g})"
    baselines = {pi_name: _pi(args, data.u_min, data.u_max), **(default_baselines(result) if args.recipe not in _PAPER_RECIPES else {})}
    baselines = {name: c for name, c in baselines.items() if c is not result.controller}
    done = {kept_label(result): trials.get("anodec"), pi_name: trials.get("pi")}
    for name, controller in {kept_label(result): result.controller, **baselines}.items():
        if not done.get(name):
            done[name] = [evaluate(rig, controller, ref) for _, ref in refs]
    return done, baselines


def _evaluate(args: argparse.Namespace) -> int:
    from . import checkpoint
    from .controllers import NeuralODEController

    meta = checkpoint.read_sidecar(args.checkpoint)
    controller = checkpoint.load(args.checkpoint)
    if not isinstance(controller, NeuralODEController):
        raise ArgumentError(f"{args.checkpoint}: holds a {type(controller).__name__}; evaluate needs a controller checkpoint")
    rig, where, unit = _plant(args)
    try:
        dt = meta.get("dt")
        if dt is not None and not math.isclose(float(dt), float(rig.dt)):
            raise ArgumentError(f"{args.checkpoint}: trained for dt={dt} s, the plant runs at dt={rig.dt} s")
        duration = args.duration if args.duration is not None else float(meta.get("extra", {}).get("trial_duration", 5.0))
        refs = eval_references(args.references, duration, float(rig.dt), float(rig.phi_min), float(rig.phi_max), args.seed)
        rows = _evaluation_table(rig, {"pi": _pi(args, float(rig.u_min), float(rig.u_max)), "anodec": controller}, refs, unit)
    finally:
        _close(rig)
    _print_evaluation(rows, ("pi", "anodec"), where)
    if args.out:
        from ._io import atomic_write

        path = Path(args.out) / "evaluation.json"
        atomic_write(path, json.dumps({"plant": where, "checkpoint": str(args.checkpoint), "seed": args.seed, "rows": rows}, indent=2).encode(),
                     overwrite=args.overwrite)
        _log(f"evaluate: results in {path}")
    return 0


def _tune_pid(args: argparse.Namespace) -> int:
    from .errors import PoorTuningError

    tune = _tune_pid_function()
    rig, where, _ = _plant(args)
    try:
        _log(f"tune-pid: {where}, seed {args.seed}, budget {args.budget_s:g} s of rig time")
        try:
            pid = tune(rig, seed=args.seed, budget_s=args.budget_s, on_poor=args.on_poor)
        except PoorTuningError as exc:
            print(f"anodec tune-pid: {exc}", file=sys.stderr)
            return 1
    finally:
        _close(rig)
    gains = {k: float(getattr(pid, k)) for k in ("kp", "ki", "kd", "u_min", "u_max") if hasattr(pid, k)}
    _log("tune-pid: " + ", ".join(f"{k}={v:.6g}" for k, v in gains.items()))
    if args.out:
        from ._io import atomic_write

        path = Path(args.out) / "pid.json"
        atomic_write(path, json.dumps({"plant": where, "seed": args.seed, "budget_s": args.budget_s, **gains}, indent=2).encode(), overwrite=args.overwrite)
        _log(f"tune-pid: gains in {path}")
    return 0


# ---------------------------------------------------------------------------------------------------
# validation (before any work)


def _positive_int(args: argparse.Namespace, name: str, *, zero_ok: bool = False) -> None:
    value = getattr(args, name, None)
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < (0 if zero_ok else 1):
        flag = "--" + name.replace("_", "-")
        raise ArgumentError(f"{flag} must be a {'non-negative' if zero_ok else 'positive'} integer, got {value!r}")


def _positive_finite(args: argparse.Namespace, name: str) -> None:
    value = getattr(args, name, None)
    if value is None:
        return
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ArgumentError(f"--{name.replace('_', '-')} must be a finite positive number, got {value!r}")


def _finite(args: argparse.Namespace, name: str) -> None:
    value = getattr(args, name, None)
    if value is not None and not math.isfinite(value):
        raise ArgumentError(f"--{name.replace('_', '-')} must be finite, got {value!r}")


def _writable_folder(flag: str, folder: str | os.PathLike) -> None:
    """``folder`` is, or can be created as, a folder this process may write in."""
    path = Path(folder).expanduser()
    if path.exists() and not path.is_dir():
        raise ArgumentError(f"{flag} {folder}: exists and is not a folder")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ArgumentError(f"{flag} {folder}: cannot write there ({probe} is not a folder)")
    import tempfile

    try:  # really write (os.access says yes to root everywhere)
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        raise ArgumentError(f"{flag} {folder}: cannot write there ({probe}: {exc.strerror or exc})") from None


def _warmup(args: argparse.Namespace) -> int:
    import numpy as np

    from . import kernels
    from ._engine import _compiler

    start = time.perf_counter()
    dtypes = tuple(np.float32 if d == "f32" else np.float64 for d in args.dtype)
    kernels.warmup(dtypes=dtypes)
    entries = sum(len(fn.signatures) for fn in kernels._ENTRIES.values())
    cache = os.environ.get("NUMBA_CACHE_DIR") or str(Path(_compiler._ENGINE_DIR) / "__pycache__")
    print(f"anodec warmup: {entries} kernel entry points ({', '.join(args.dtype)}) ready in "
          f"{time.perf_counter() - start:.1f} s; numba cache: {cache}")
    return 0


def _validate_args(args: argparse.Namespace) -> None:
    """Check every argument before any work starts; raise :class:`ArgumentError` with one line otherwise.

    Checks: step counts and counts positive integers, the seed a non-negative integer, durations and
    budgets finite and positive, PI gains finite, output folders writable (and existing checkpoints not
    overwritten without ``--overwrite``), input files and folders present, ``--udp`` as ``HOST:PORT``,
    optional components (MuJoCo, ``tune_pid``) importable, and a reproduction root found.
    """
    for name in ("model_steps", "controller_steps", "n_trials", "jobs"):
        _positive_int(args, name)
    for name in ("seed", "eval_references", "references"):
        _positive_int(args, name, zero_ok=True)
    if getattr(args, "seed", None) is not None and args.seed > 2**32 - 1:
        raise ArgumentError(f"--seed must be at most 2**32 - 1, got {args.seed}")
    if getattr(args, "key_file", None) and not Path(args.key_file).is_file():
        raise ArgumentError(f"--key-file {args.key_file}: no such file")
    for name in ("trial_duration", "duration", "budget_s"):
        _positive_finite(args, name)
    for name in ("pi_kp", "pi_ki"):
        _finite(args, name)
    if getattr(args, "n_trials", None) is not None and args.n_trials < 2:
        raise ArgumentError(f"--n-trials must be at least 2 (the last trial validates), got {args.n_trials}")
    if getattr(args, "udp", None):
        _parse_udp(args.udp)
    if getattr(args, "mujoco", None):
        if not Path(args.mujoco).is_file():
            raise ArgumentError(f"--mujoco {args.mujoco}: no such file")
        _mujoco_class()
    if getattr(args, "data", None) and not Path(args.data).is_dir():
        raise ArgumentError(f"--data {args.data}: no such folder")
    if getattr(args, "checkpoint", None):
        from .checkpoint import CheckpointError, read_sidecar

        try:
            read_sidecar(args.checkpoint)
        except (CheckpointError, OSError) as exc:
            raise ArgumentError(f"{args.checkpoint}: not a readable checkpoint ({exc})") from None
    if args.command == "tune-pid":
        _tune_pid_function()
    if args.command == "reproduce":
        from .paper import paths

        if args.root:
            if not paths.is_root(args.root):
                raise ArgumentError(f"--root {args.root}: not a checkout of the anodec repository (expected notebooks/, data/ and pyproject.toml)")
            os.environ[paths.ROOT_ENV] = str(Path(args.root).resolve())  # papermill kernels and subprocesses inherit it
        try:
            paths.find_root()
        except paths.RootNotFoundError as exc:
            raise ArgumentError(str(exc)) from None
        if args.output:
            _writable_folder("--output", args.output)
    if getattr(args, "out", None):
        _writable_folder("--out", args.out)
        if args.command == "design" and not args.overwrite:
            existing = [str(Path(args.out) / f"{n}{s}") for n in DESIGN_FILES for s in (".pt", ".json") if (Path(args.out) / f"{n}{s}").exists()]
            if existing:
                raise ArgumentError(f"--out {args.out}: already holds {existing[0]}; choose another folder or pass --overwrite")
        if args.command == "design" and getattr(args, "report", None):
            report = Path(args.report)
            if not report.parent.is_dir():
                raise ArgumentError(f"--report {args.report}: no folder {report.parent} to write it in")
            if report.is_dir() or (report.exists() and not args.overwrite):
                raise ArgumentError(f"--report {args.report}: exists; choose another file or pass --overwrite")
        if args.command in ("evaluate", "tune-pid") and not args.overwrite:
            target = Path(args.out) / ("evaluation.json" if args.command == "evaluate" else "pid.json")
            if target.exists():
                raise ArgumentError(f"--out {args.out}: already holds {target}; choose another folder or pass --overwrite")


# ---------------------------------------------------------------------------------------------------
# parser


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)``; an option whose default is None says its default in its help text."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or action.default is argparse.SUPPRESS or "default" in text or isinstance(action, argparse._StoreTrueAction):
            if isinstance(action, argparse._StoreTrueAction) and "default" not in text:
                return text + " (default: off)"
            return text
        return super()._get_help_string(action) or text


def _plant_options(p: argparse.ArgumentParser, *, data: bool) -> None:
    group = p.add_argument_group("plant (one of; default: the twin)")
    ex = group.add_mutually_exclusive_group()
    ex.add_argument("--twin", "--setup", dest="twin", type=int, choices=(1, 2), default=1,
                    help="the digital twin of the paper's Setup 1 (horizontal) or 2 (vertical, loaded); --setup is the old name")
    ex.add_argument("--udp", metavar="HOST:PORT", default=None, help="a real rig behind the UDP protocol of docs/protocol.md (default: not used)")
    group.add_argument("--key-file", metavar="PATH", default=None,
                       help="the lab key of the UDP rig (default: the file named by $ANODEC_RIG_KEY_FILE, else the hex in $ANODEC_RIG_KEY)")
    ex.add_argument("--mujoco", metavar="PATH", default=None, help="an MJCF model with one actuator and one hinge joint (needs the [mujoco] extra; default: not used)")
    group.add_argument("--actuator", metavar="NAME", default=None, help="--mujoco: the actuator to drive (default: the model's only actuator)")
    group.add_argument("--joint", metavar="NAME", default=None, help="--mujoco: the hinge joint whose angle is phi (default: the model's only hinge joint)")
    if data:
        ex.add_argument("--data", metavar="DIR", default=None,
                        help="recorded probing trials instead of a plant: every recording (CSV + JSON sidecar) in DIR, sorted by name, the last one validates; "
                             "plain logs: anodec.data.import_csv (default: not used)")


def _pi_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pi-kp", type=float, default=2.0, help="proportional gain of the PI baseline (the paper's: 2 bar/rad)")
    p.add_argument("--pi-ki", type=float, default=30.0, help="integral gain of the PI baseline (the paper's: 30 bar/(rad s))")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``anodec`` / ``python -m anodec``."""
    fmt = _HelpFormatter
    parser = argparse.ArgumentParser(prog="anodec", description="ANODEC: automatic neural-ODE controller design for soft robots.", formatter_class=fmt)
    parser.add_argument("--version", action="version", version=f"anodec {__version__}", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    rep = sub.add_parser("reproduce", formatter_class=fmt, help="run the paper's notebooks with papermill and regenerate figures/ (needs a checkout)",
                         description="Execute the notebooks of a checkout of the repository with papermill (Setup 1 and 2, then Table I).")
    rep.add_argument("--root", default=None, help="the checkout (default: $ANODEC_ROOT, else the current folder or the first one above it with notebooks/, data/, pyproject.toml)")
    rep.add_argument("--setup", choices=("1", "2", "all"), default="all", help="which setup; all: both, then Table I")
    rep.add_argument("--seed", type=int, default=0, help="training seed")
    rep.add_argument("--model-steps", type=int, default=50_000, help="Adam steps of model learning (paper: 50,000)")
    rep.add_argument("--controller-steps", type=int, default=12_000, help="Adam steps of controller learning (paper: 12,000)")
    rep.add_argument("--jobs", type=int, default=2, help="setups run in parallel, one core each")
    rep.add_argument("--force", action="store_true", help="empty the training cache of the chosen setups first, so everything is retrained")
    rep.add_argument("--quick", action="store_true", help="few steps, figures under <root>/build/quick (what CI checks; the notebooks' quick parameter)")
    rep.add_argument("--output", default=None, help="folder for the executed notebooks (default: <root>/build/notebooks)")
    rep.add_argument("--check", action="store_true",
                     help="run nothing: compare the result tables in figures/ with the committed ones within the stated tolerances "
                          "(anodec.paper.check.TOLERANCES) and the same conclusions; exit 1 if not (make reproduce ends with it)")
    rep.add_argument("--rev", default="HEAD", help="with --check: the git revision holding the committed results (default: HEAD)")
    rep.add_argument("--against", default=None, metavar="DIR", help="with --check: a folder of committed result files instead of git (default: none, read them with git)")
    rep.add_argument("--only-setup-notebooks", action="store_true", help=argparse.SUPPRESS)
    rep.set_defaults(func=_reproduce)

    des = sub.add_parser("design", formatter_class=fmt, help="probe a plant (or take recorded data), learn model and controller, evaluate, save",
                         description="Design a controller: probe, learn the neural-ODE model, learn the controller on it; print fit quality and "
                                     "a short evaluation against a PI; save both checkpoints (with dt and ranges).")
    _plant_options(des, data=True)
    des.add_argument("--seed", type=int, default=0, help="seed of the probing inputs, initialisations, reference draws (and the twin's noise)")
    des.add_argument("--recipe", choices=("paper", "paper-text", "pi-loop", "robust", "feedforward"), default="paper",
                     help="paper: the paper's Algorithm as its authors ran it (default); paper-text: as the paper's text reads "
                          "(docs/paper_fidelity.md); pi-loop (alias robust): anodec.recipes.robust (PI start with integral action, "
                          "feedthrough and anti-windup, ensemble, data in the loop; needs a plant to run, not --data; its step counts are "
                          "--recipe-option values, --model-steps etc. apply to paper only); feedforward: anodec.recipes.feedforward (the "
                          "pi-loop recipe, then a feedforward of the reference window trained on its models, kept if the rig says "
                          "it is better; --recipe-option sets its pi-loop options)")
    des.add_argument("--recipe-option", action="append", metavar="KEY=VALUE", default=None,
                     help="with --recipe robust: one option of anodec.robust.RobustRecipe (repeatable), e.g. ensemble=5, "
                          "keep_rule=mean, tuner_data=false, rig_snapshots=0.1,0.33 (default: none, the recipe's defaults)")
    des.add_argument("--model-steps", type=int, default=50_000, help="Adam steps of model learning (paper: 50,000)")
    des.add_argument("--controller-steps", type=int, default=12_000, help="Adam steps of controller learning (paper: 12,000)")
    des.add_argument("--trial-duration", type=float, default=5.0, help="length of each probing trial and the training horizon in s (paper: 5)")
    des.add_argument("--n-trials", type=int, default=6, help="probing trials, the last one validates (paper: 6)")
    des.add_argument("--eval-references", type=int, default=3, help="references of the short evaluation after the design (0: none)")
    _pi_options(des)
    des.add_argument("--out", "--output", dest="out", default="anodec-design", help="folder for model.pt/.json and controller.pt/.json (relative to the current folder)")
    des.add_argument("--report", metavar="PATH", default=None,
                     help="also write a self-contained HTML design report there: data, fit, kept controller, loop view, "
                          "tracking against the PI (default: none)")
    des.add_argument("--overwrite", action="store_true", help="replace checkpoints already in --out (and --report) (default: refuse)")
    des.add_argument("--no-progress", action="store_true", help="no progress bars")
    des.set_defaults(func=_design)

    ev = sub.add_parser("evaluate", formatter_class=fmt, help="run a saved controller and the PI on a few references on a plant",
                        description="Evaluate a controller checkpoint against the PI baseline on seeded references (steps, double steps, splines).")
    ev.add_argument("checkpoint", help="controller checkpoint: the .pt file or its base name (sidecar .json beside it)")
    _plant_options(ev, data=False)
    ev.add_argument("--references", type=int, default=6, help="number of references")
    ev.add_argument("--duration", type=float, default=None, help="length of each reference in s (default: the training horizon recorded in the checkpoint, else 5)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the references (and the twin's noise)")
    _pi_options(ev)
    ev.add_argument("--out", default=None, help="folder for evaluation.json (default: print only)")
    ev.add_argument("--overwrite", action="store_true", help="replace an evaluation.json already in --out (default: refuse)")
    ev.set_defaults(func=_evaluate)

    tp = sub.add_parser("tune-pid", formatter_class=fmt, help="tune a PI(D) on a plant (anodec.tune_pid)",
                        description="Tune a PI(D) on a plant with anodec.tune_pid and print its gains.")
    _plant_options(tp, data=False)
    tp.add_argument("--seed", type=int, default=0, help="seed of the tuner's experiments")
    tp.add_argument("--budget-s", type=float, default=120.0, help="rig time the tuner may use, in s")
    tp.add_argument("--on-poor", choices=("warn", "raise"), default="warn",
                    help="gains that track no better than holding the start angle: warn and still print them, or fail "
                         "with exit status 1 and write no pid.json")
    tp.add_argument("--out", default=None, help="folder for pid.json (default: print only)")
    tp.add_argument("--overwrite", action="store_true", help="replace a pid.json already in --out (default: refuse)")
    tp.set_defaults(func=_tune_pid)

    wu = sub.add_parser("warmup", formatter_class=fmt, help="compile the training kernels into numba's cache once (make venv runs it)",
                        description="Compile (or load from numba's cache) every kernel entry point that design() uses, with the paper's "
                                    "recipe and the robust one, so that the first design in this environment does not wait for the compiler.")
    wu.add_argument("--dtype", nargs="+", choices=("f32", "f64"), default=["f32"],
                    help="floating-point types to prepare (design() trains in f32)")
    wu.set_defaults(func=_warmup)

    # `anodec export ...` is handed to anodec.export.main as it is (its own parser, its own help).
    sub.add_parser("export", add_help=False, help="export a controller checkpoint as JSON / C99 / python-control (anodec export --help)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``anodec`` / ``python -m anodec``; returns the exit status (0 ok, 2 bad arguments)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "export":
        from .export import main as export_main

        return int(export_main(argv[1:]))
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    prog = f"anodec {args.command}"
    try:
        _validate_args(args)
        return int(args.func(args))
    except ArgumentError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        if getattr(exc, "signal_name", None) == "SIGTERM" or exc.args[:1] == ("SIGTERM",):
            # ended by SIGTERM (a design turns it into an interruption): say so, and exit with SIGTERM's status
            print(f"{prog}: {exc}", file=sys.stderr)
            return 128 + 15
        raise

"""Command line: ``python -m anodec reproduce`` (the papermill pipeline) and ``python -m anodec design``.

``python -m anodec reproduce --setup all`` executes the notebooks of
``notebooks/`` with papermill for Setup 1 and Setup 2 (in parallel with
``--jobs 2``), then the Table I notebook. Executed copies go to
``build/notebooks/``; the source notebooks are never written.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .paper.artefacts import artefact
from .paper.paths import BUILD_DIR, NOTEBOOKS_DIR, REPO_ROOT

__all__ = ["SETUP_NOTEBOOKS", "TABLE_NOTEBOOK", "main", "run_notebook"]

SETUP_NOTEBOOKS = (
    "01_data.ipynb",
    "02_model_learning.ipynb",
    "03_controller_learning.ipynb",
    "04_evaluation.ipynb",
    "05_disturbances.ipynb",
    "07_more_probing_data.ipynb",
)
TABLE_NOTEBOOK = "06_table1.ipynb"


def run_notebook(name: str, parameters: dict, output_dir: Path) -> float:
    """Execute ``notebooks/<name>`` with papermill into ``output_dir``; return the seconds it took."""
    import papermill

    output_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    papermill.execute_notebook(
        str(NOTEBOOKS_DIR / name),
        str(output_dir / name),
        parameters=parameters,
        kernel_name="python3",
        progress_bar=False,
        cwd=str(REPO_ROOT),
    )
    return time.perf_counter() - start


def _log(message: str) -> None:
    print(message, flush=True)


def _run_setup(setup: int, params: dict, output: Path) -> dict:
    timings = {}
    for name in SETUP_NOTEBOOKS:
        _log(f"[setup {setup}] {name} ...")
        keep = {k: v for k, v in params.items() if not (name == "01_data.ipynb" and k != "setup")}
        seconds = run_notebook(name, {"setup": setup, **keep}, output / f"setup{setup}")
        timings[name] = round(seconds, 1)
        _log(f"[setup {setup}] {name} done in {seconds:.0f} s")
    return timings


def _reproduce(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    setups = (1, 2) if args.setup == "all" else (int(args.setup),)
    # --force empties the setups' training caches once, so each notebook trains at most what is missing.
    if args.force and not args.only_setup_notebooks:
        import shutil

        from .paper.paths import CACHE_DIR

        for setup in setups:
            shutil.rmtree(CACHE_DIR / f"setup{setup}", ignore_errors=True)
    if not args.only_setup_notebooks:
        # Compile the training kernels in a process of their own first: numba's freshly compiled
        # code and the code it loads from its cache can differ in the last float32 bits, which
        # training amplifies. With the cache filled first, every notebook process loads the same
        # code, and a fresh clone reproduces the committed figures.
        _log("compiling / loading the training kernels ...")
        subprocess.run([sys.executable, "-c", "from anodec import kernels; kernels.warmup()"], check=True, cwd=REPO_ROOT)
    params = {"seed": args.seed, "model_steps": args.model_steps, "controller_steps": args.controller_steps}
    output = Path(args.output)
    env = dict(os.environ)
    if args.quick:
        env["ANODEC_QUICK"] = "1"
    timings: dict = {}
    if args.only_setup_notebooks or len(setups) == 1 or args.jobs == 1:
        if args.quick:
            os.environ["ANODEC_QUICK"] = "1"
        for setup in setups:
            timings[f"setup{setup}"] = _run_setup(setup, params, output)
    else:
        # One process per setup; each pins its numerical libraries to one core.
        env.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
        procs = {}
        for setup in setups:
            cmd = [sys.executable, "-m", "anodec", "reproduce", "--setup", str(setup), "--seed", str(args.seed),
                   "--model-steps", str(args.model_steps), "--controller-steps", str(args.controller_steps),
                   "--output", str(output), "--only-setup-notebooks"]
            procs[setup] = subprocess.Popen(cmd, env=env, cwd=REPO_ROOT)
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
        if args.quick:
            os.environ["ANODEC_QUICK"] = "1"
        timings[TABLE_NOTEBOOK] = round(run_notebook(TABLE_NOTEBOOK, params, output), 1)
    total = time.perf_counter() - start
    timings["total_s"] = round(total, 1)
    timings["forced"] = bool(args.force)
    (output / "timings.json").write_text(json.dumps(timings, indent=2) + "\n")
    if len(setups) == 2 and not args.quick:
        from .paper.report import update_readme

        (REPO_ROOT / "figures" / artefact("timings")).write_text(json.dumps(timings, indent=2) + "\n")
        _log("README blocks updated: " + (", ".join(update_readme()) or "none"))
    _log(f"reproduce: done in {total / 60:.1f} min; executed notebooks in {output}, figures in {'build/quick/figures' if args.quick else 'figures/'}")
    return 0


def _int_at_least(low: int, high: int | None = None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {'inf' if high is None else high}], "
                                             f"got {value}")
        return value

    return parse


def _positive_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def check_output_folder(out: Path, names: Sequence[str], overwrite: bool = False) -> None:
    """Fail now, before any training, if ``out`` cannot receive ``names`` (unwritable, or files exist).

    Raises
    ------
    SystemExit
        With a message naming the folder or file.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        import tempfile

        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise SystemExit(f"design: output folder {out} is not writable ({exc.strerror or exc}); nothing was trained") from None
    if not overwrite:
        taken = [str(out / n) for n in names if (out / n).exists()]
        if taken:
            raise SystemExit(f"design: {', '.join(taken)} exist(s); choose another --output or pass --overwrite "
                             "(nothing was trained)")


def _design(args: argparse.Namespace) -> int:
    out = Path(args.output)
    names = [f"{stem}{suffix}" for stem in ("model", "controller") for suffix in (".pt", ".json")]
    check_output_folder(out, names, args.overwrite)
    from . import checkpoint, design
    from .plants.twin import PneumaticArmTwin

    rig = PneumaticArmTwin(args.setup, seed=args.seed)
    result = design(rig, seed=args.seed, model_steps=args.model_steps, controller_steps=args.controller_steps, trial_duration=args.trial_duration)
    checkpoint.save(result.model, out / "model", seed=args.seed, data_hash=result.dataset.fingerprint(), extra=result.config, overwrite=args.overwrite)
    checkpoint.save(result.controller, out / "controller", seed=args.seed, data_hash=result.dataset.fingerprint(), extra=result.config, overwrite=args.overwrite)
    _log(f"design: model and controller saved under {out} ({result.config['train_time_s']:.0f} s of training)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m anodec``."""
    parser = argparse.ArgumentParser(prog="python -m anodec", description="ANODEC: automatic neural-ODE control design.")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="run every notebook with papermill and regenerate figures/")
    rep.add_argument("--setup", choices=("1", "2", "all"), default="all", help="which setup (default: all, then Table I)")
    rep.add_argument("--seed", type=_int_at_least(0, 2**32 - 1), default=0, help="training seed (default 0)")
    rep.add_argument("--model-steps", type=_int_at_least(1), default=50_000, help="Adam steps of model learning (paper: 50,000)")
    rep.add_argument("--controller-steps", type=_int_at_least(1), default=12_000, help="Adam steps of controller learning (paper: 12,000)")
    rep.add_argument("--jobs", type=_int_at_least(1), default=2, help="setups run in parallel, one core each (default 2)")
    rep.add_argument("--force", action="store_true", help="empty the training cache of the chosen setups first, so everything is retrained")
    rep.add_argument("--quick", action="store_true", help="few steps, outputs under build/quick (what CI checks)")
    rep.add_argument("--output", default=str(BUILD_DIR / "notebooks"), help="folder for executed notebooks (default build/notebooks)")
    rep.add_argument("--only-setup-notebooks", action="store_true", help=argparse.SUPPRESS)
    rep.set_defaults(func=_reproduce)
    des = sub.add_parser("design", help="probe the twin, learn model and controller, save them")
    des.add_argument("--setup", type=int, choices=(1, 2), default=1)
    des.add_argument("--seed", type=_int_at_least(0, 2**32 - 1), default=0)
    des.add_argument("--model-steps", type=_int_at_least(1), default=50_000)
    des.add_argument("--controller-steps", type=_int_at_least(1), default=12_000)
    des.add_argument("--trial-duration", type=_positive_float, default=5.0)
    des.add_argument("--output", default=str(BUILD_DIR / "design"))
    des.add_argument("--overwrite", action="store_true", help="replace model.* / controller.* in --output")
    des.set_defaults(func=_design)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m anodec``."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))

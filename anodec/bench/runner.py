"""The sweep: every (plant, seed, method) is one task, on Ray when it is installed, else in this process.

Results are appended to ``OUT/control_quality.csv`` (one row per reference)
and ``OUT/control_quality_designs.csv`` (one row per task: status, design
and rig time, details) as each task finishes; a task counts as done once its
designs row is written, so an interrupted sweep resumes where it stopped and
keeps everything finished. Each task seeds everything it draws from its
``(plant, seed, method)``, so Ray and in-process runs give the same numbers.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .methods import METHODS, Budget, Task, cannot_run

__all__ = ["QUALITY_CSV", "DESIGNS_CSV", "RUNS_LOG", "run_task", "run_sweep", "load_results", "run_log", "SweepReport"]

QUALITY_CSV = "control_quality.csv"
DESIGNS_CSV = "control_quality_designs.csv"
RUNS_LOG = "control_quality_runs.jsonl"
QUALITY_COLUMNS = ["plant", "seed", "method", "references", "index", "rmse"]
DESIGN_COLUMNS = ["plant", "seed", "method", "status", "design_time_s", "rig_time_s", "eval_time_s", "info"]
#: an evaluation trial fails when the angle leaves the declared range by more than this fraction of it (a plant that is broken or diverging, not an overshoot)
RANGE_TOLERANCE = 0.5


def _references(task: Task):
    from ..plants.suite import evaluation_references

    refs = evaluation_references(task.plant)
    return refs if task.budget.n_references is None else refs[: task.budget.n_references]


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}"[:300]


def run_task(task: Task) -> dict:
    """Design with ``task.method`` on a fresh plant, then evaluate on every reference (fresh plant too).

    Returns
    -------
    dict
        ``{"design": {...designs row...}, "rows": [...quality rows...]}``. A method
        that does not apply, or cannot run at the task's budget (:func:`~anodec.bench.methods.cannot_run`,
        asked before designing), gives status ``n/a: ...``; a design or an evaluation
        that raises, returns a non-finite angle or leaves the range gives
        ``failed: ...`` and no quality rows.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    base = {"plant": task.plant, "seed": task.seed, "method": task.method}
    design_row = {**base, "status": "ok", "design_time_s": math.nan, "rig_time_s": math.nan, "eval_time_s": math.nan, "info": "{}"}
    if task.method not in METHODS:
        design_row["status"] = f"failed: unknown method {task.method!r}; known: {', '.join(METHODS)}"
        return {"design": design_row, "rows": []}
    from ..plants.suite import PLANTS, make_plant

    spec = PLANTS.get(task.plant)
    if spec is None:
        design_row["status"] = f"failed: unknown plant {task.plant!r}; known: {', '.join(PLANTS)}"
        return {"design": design_row, "rows": []}
    if not spec.available():
        design_row["status"] = f"failed: plant needs the optional {spec.requires!r} package (pip install 'anodec[{spec.requires}]')"
        return {"design": design_row, "rows": []}
    reason = cannot_run(task.method, task.budget)
    if reason is not None:
        design_row["status"] = f"n/a: {reason}"
        return {"design": design_row, "rows": []}
    start = time.perf_counter()
    try:
        d = METHODS[task.method](task)
    except Exception as exc:  # noqa: BLE001 - one line per failed cell, the sweep goes on
        design_row["status"] = f"failed: design raised {_one_line(exc)}"
        design_row["design_time_s"] = time.perf_counter() - start
        frames = traceback.extract_tb(exc.__traceback__)[-3:]
        # file names without folders: the designs CSV gets committed, machine paths must not
        design_row["info"] = json.dumps({"where": [f"{os.path.basename(f.filename)}:{f.lineno} in {f.name}" for f in frames]})
        return {"design": design_row, "rows": []}
    design_row.update(design_time_s=d.design_time_s or (time.perf_counter() - start), rig_time_s=d.rig_time_s,
                      info=json.dumps(d.info, default=float, allow_nan=True))
    if d.controller is None:
        design_row["status"] = d.note or "n/a"
        return {"design": design_row, "rows": []}
    from .. import evaluate

    rows = []
    start = time.perf_counter()
    try:
        rig = make_plant(task.plant, task.seed)
        lo, hi = float(rig.phi_min), float(rig.phi_max)
        tol = RANGE_TOLERANCE * (hi - lo)
        refs = _references(task)
        if callable(getattr(d.controller, "prepare", None)):  # a preview controller: plan every reference in one batch
            d.controller.prepare([ref for _, _, ref in refs])  # type: ignore[union-attr]
        for family, index, ref in refs:
            trial = evaluate(rig, d.controller, ref)
            out = (trial.phi < lo - tol) | (trial.phi > hi + tol)
            if out.any():
                k = int(np.argmax(out))
                raise RuntimeError(f"angle {trial.phi[k]:.3g} rad left the range [{lo}, {hi}] at sample {k} of {family} {index}")
            rmse = trial.rmse_deg
            if not math.isfinite(rmse):
                raise RuntimeError(f"non-finite RMSE on {family} {index}")
            rows.append({**base, "references": family, "index": index, "rmse": rmse})
    except Exception as exc:  # noqa: BLE001
        design_row["status"] = f"failed: evaluation: {_one_line(exc)}"
        rows = []
    design_row["eval_time_s"] = time.perf_counter() - start
    return {"design": design_row, "rows": rows}


class _Writer:
    """Appends finished tasks to the two CSVs (quality rows first, the designs row last = done)."""

    def __init__(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.quality, self.designs = out / QUALITY_CSV, out / DESIGNS_CSV
        for path, cols in ((self.quality, QUALITY_COLUMNS), (self.designs, DESIGN_COLUMNS)):
            if not path.exists() or path.stat().st_size == 0:
                with open(path, "w", newline="") as f:
                    csv.writer(f).writerow(cols)

    @staticmethod
    def _append(path: Path, cols: list[str], rows: list[dict]) -> None:
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            for r in rows:
                w.writerow({c: (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c]) for c in cols})
            f.flush()
            os.fsync(f.fileno())

    def append(self, result: dict) -> None:
        self._append(self.quality, QUALITY_COLUMNS, result["rows"])
        self._append(self.designs, DESIGN_COLUMNS, [result["design"]])


def load_results(out: str | Path):
    """Read a sweep folder: ``(quality, designs)`` DataFrames of finished tasks (latest run of each).

    Quality rows of a task whose designs row is missing (interrupted while
    writing) are dropped.
    """
    import pandas as pd

    out = Path(out)
    qpath, dpath = out / QUALITY_CSV, out / DESIGNS_CSV
    if not dpath.exists():
        return pd.DataFrame(columns=QUALITY_COLUMNS), pd.DataFrame(columns=DESIGN_COLUMNS)
    designs = pd.read_csv(dpath, keep_default_na=False, na_values=["nan", "NaN"])
    for col in ("design_time_s", "rig_time_s", "eval_time_s"):
        designs[col] = pd.to_numeric(designs[col], errors="coerce")
    designs = designs.drop_duplicates(["plant", "seed", "method"], keep="last").reset_index(drop=True)
    quality = pd.read_csv(qpath) if qpath.exists() else pd.DataFrame(columns=QUALITY_COLUMNS)
    keys = set(zip(designs.plant, designs.seed, designs.method))
    if len(quality):
        mask = [k in keys for k in zip(quality.plant, quality.seed, quality.method)]
        quality = quality.loc[mask].drop_duplicates(["plant", "seed", "method", "references", "index"], keep="last")
    return quality.reset_index(drop=True), designs


def run_log(out: str | Path) -> list[dict]:
    """The entries of ``OUT/control_quality_runs.jsonl`` (a ``start`` and an ``end`` entry per sweep invocation), oldest first."""
    path = Path(out) / RUNS_LOG
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@dataclass
class SweepReport:
    """What :func:`run_sweep` did."""

    tasks: int = 0
    skipped: int = 0
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    task_time_s: float = 0.0
    backend: str = "in-process"
    workers: int = 1
    startup_s: float = 0.0
    lines: list = field(default_factory=list)


def _ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def run_sweep(
    plants: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    budget: Budget,
    out: str | Path,
    *,
    address: str | None = None,
    workers: int | None = None,
    use_ray: bool | None = None,
    log: Callable[[str], None] | None = print,
    meta: dict | None = None,
) -> SweepReport:
    """Run every (plant, seed, method) task not already in ``out``; append results as tasks finish.

    Parameters
    ----------
    plants, methods, seeds : sequence
        The sweep's axes.
    budget : Budget
        Step counts and grid sizes.
    out : str or pathlib.Path
        Results folder (created; existing results are kept and their tasks skipped).
    address : str, optional
        Ray cluster address (``"auto"`` or ``"HOST:PORT"``); default: start a local Ray.
    workers : int, optional
        Local Ray workers (default: one per core); 1 without Ray.
    use_ray : bool, optional
        Force Ray on or off; default: on when ``ray`` is installed.
    log : callable, optional
        Receives one line per finished task.
    meta : dict, optional
        Extra fields for the run log (e.g. the command line).

    Returns
    -------
    SweepReport
    """
    out = Path(out)
    previous = run_log(out)
    if previous and previous[0].get("budget") != asdict(budget):
        raise ValueError(f"{out} holds results of another budget ({previous[0].get('budget')}); this run has {asdict(budget)}. "
                         "Use another --out folder, so results of different budgets never mix.")
    writer = _Writer(out)
    from .._version import source_commit

    _log_run(out, {"event": "start", "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "commit": source_commit(), "plants": list(plants),
                   "methods": list(methods), "seeds": [int(s) for s in seeds], "budget": asdict(budget), **(meta or {})})
    _, designs = load_results(out)
    done = set(zip(designs.plant, designs.seed.astype(int), designs.method))
    tasks = [Task(p, int(s), m, budget) for p in plants for s in seeds for m in methods]
    todo = [t for t in tasks if t.key not in done]
    # seed by seed (an interrupted sweep leaves whole seeds), heavy designs first within a seed
    todo.sort(key=lambda t: (t.seed, t.method != "anodec_paper", t.method != "pi_oracle"))
    rep = SweepReport(tasks=len(tasks), skipped=len(tasks) - len(todo))
    ray_on = _ray_available() if use_ray is None else bool(use_ray)
    if ray_on and not _ray_available():
        raise ImportError("use_ray=True needs the optional 'ray' package: pip install 'anodec[sweep]'")
    start = time.perf_counter()

    def finish(res: dict) -> None:
        writer.append(res)
        d = res["design"]
        rep.ran += 1
        rep.task_time_s += float(np.nansum([d["design_time_s"], d["eval_time_s"]]))
        if str(d["status"]).startswith("failed"):
            rep.failed += 1
        mean = f", mean RMSE {np.mean([r['rmse'] for r in res['rows']]):.2f} deg" if res["rows"] else ""
        line = f"[{rep.ran + rep.skipped}/{rep.tasks}] {d['plant']} seed {d['seed']} {d['method']}: {d['status']}{mean}"
        rep.lines.append(line)
        if log:
            log(line)

    if ray_on and todo:
        import ray

        os.environ.setdefault("OMP_NUM_THREADS", "1")
        started_here = not ray.is_initialized()
        t_init = time.perf_counter()
        if started_here:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                n = workers or os.cpu_count() or 1
                env = {"OMP_NUM_THREADS": "1"}
                if os.environ.get("PYTHONPATH"):
                    env["PYTHONPATH"] = os.environ["PYTHONPATH"]
                ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
        rep.backend = f"ray ({address or 'local'})"
        rep.workers = int(ray.cluster_resources().get("CPU", 1))
        remote = ray.remote(num_cpus=1)(run_task)
        rep.startup_s = time.perf_counter() - t_init
        pending = [remote.remote(t) for t in todo]
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                finish(ray.get(ready[0]))
        finally:
            if started_here:
                ray.shutdown()
    else:
        for t in todo:
            finish(run_task(t))
    rep.wall_s = time.perf_counter() - start
    entry = {"event": "end", "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "plants": list(plants), "methods": list(methods),
             "seeds": [int(s) for s in seeds], "budget": asdict(budget), "tasks": rep.tasks, "ran": rep.ran,
             "skipped": rep.skipped, "failed": rep.failed, "wall_s": rep.wall_s, "task_time_s": rep.task_time_s,
             "backend": rep.backend, "workers": rep.workers, "startup_s": rep.startup_s, "cpus": os.cpu_count(), **(meta or {})}
    _log_run(out, entry)
    return rep


def _log_run(out: Path, entry: dict) -> None:
    with open(out / RUNS_LOG, "a") as f:
        f.write(json.dumps(entry) + "\n")
        f.flush()
        os.fsync(f.fileno())

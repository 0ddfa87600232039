"""Compare regenerated result files with the committed ones, within stated tolerances.

On the machine that made ``figures/``, ``make reproduce`` gives the committed files bit for bit. On another
machine the trained weights differ in the last float32 bits (numba compiles the kernels for the host CPU), so
the ANODEC columns move a little while every conclusion stays. ``python -m anodec reproduce --check`` (run at
the end of ``make reproduce``) says which of the two happened: it reads every result table in ``figures/`` and
the committed version of it (``git show REV:figures/NAME``, or a folder given with ``--against``), compares
each numeric column within the tolerance of its quantity (:data:`TOLERANCES`), requires the conclusions to be
identical (which controller wins on each reference and each family, the counts of references won, the
integers and labels), and prints the largest differences.

What is compared: the CSV and JSON tables the notebooks write (:data:`CHECKED`). Not compared: the Markdown
tables (rendered from those CSVs), the figures (images), and the timings.
"""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

__all__ = ["Tolerance", "TOLERANCES", "CHECKED", "Difference", "CheckReport", "CheckError", "check_results", "committed_reader"]


class CheckError(RuntimeError):
    """The committed results cannot be read (no git checkout, unknown revision, missing folder)."""


@dataclass(frozen=True)
class Tolerance:
    """``|new - old| <= max(abs, rel * |old|)``, in the column's unit."""

    abs: float
    rel: float = 0.0
    why: str = ""

    def allows(self, old: float, new: float) -> bool:
        if math.isnan(old) or math.isnan(new):
            return math.isnan(old) and math.isnan(new)
        return abs(new - old) <= max(self.abs, self.rel * abs(old))


_PI = Tolerance(0.01, why="the PI on the twin: no training, the same on every machine up to printing")
_ANODEC = Tolerance(0.5, 0.05, why="ANODEC on the twin: weights move in the last float32 bits across CPUs (seen: 0.35 deg)")
_ON_MODEL = Tolerance(1.0, 0.1, why="the PI on the learned model: follows the model's weights")

#: column (CSV) or key (JSON) -> its tolerance; integer and text columns are compared exactly
TOLERANCES: dict[str, Tolerance] = {
    "pid_rmse": _PI, "pid_mean": _PI, "pid_std": _PI, "pid_rmse_twin": _PI, "mean_rmse_pid": _PI,
    "final_twin": Tolerance(1e-3, why="rad; the PI on the twin"),
    "anodec_rmse": _ANODEC, "anodec_mean": _ANODEC, "anodec_std": _ANODEC, "anodec_rmse_6_trials": _ANODEC,
    "mean_rmse_anodec": _ANODEC,
    "mean_reduction_pct": Tolerance(5.0, why="percentage points; a mean of the ANODEC/PI ratios"),
    "peak_deviation_deg": _ANODEC, "error_after_deg": _ANODEC,
    "pid_rmse_model": _ON_MODEL, "final_model": Tolerance(0.05, why="rad; the PI on the learned model"),
    "model_check_gap_deg": _ON_MODEL,
    "rmse_deg": Tolerance(0.05, 0.05, why="the model's fit (seen: 0.0012 deg across CPUs)"),
    "validation_rmse_deg": Tolerance(0.05, 0.05, why="the model's fit"),
    "t_start": Tolerance(1e-9, why="s; set by the notebook, not learned"),
    "reference": Tolerance(1e-9, why="rad; set by the notebook, not learned"),
}

#: the result tables compared (glob patterns in ``figures/``)
CHECKED = ("rmse_setup*.csv", "rmse_per_reference.csv", "table1.csv", "model_fit_setup*.csv", "model_closed_loop_setup*.csv",
           "disturbances_setup*.csv", "more_probing_setup*.csv", "default_recipe_per_reference.csv", "preview_recipe_per_reference.csv",
           "headline.json")

#: (a, b) column pairs whose order is a conclusion: which controller has the lower RMSE
_WINNERS = (("anodec_rmse", "pid_rmse"), ("anodec_mean", "pid_mean"), ("mean_rmse_anodec", "mean_rmse_pid"))


@dataclass(frozen=True)
class Difference:
    """One value that differs between the committed and the regenerated file."""

    file: str
    row: str
    column: str
    old: str
    new: str
    excess: float  # |new - old| / allowed (> 1: outside the tolerance); inf for an exact field or a conclusion
    kind: str  # "numeric", "exact" or "conclusion"

    def line(self) -> str:
        ratio = "" if math.isinf(self.excess) else f" ({self.excess:.2f} of the tolerance)"
        return f"{self.file} [{self.row}] {self.column}: {self.old} -> {self.new}{ratio}"


@dataclass
class CheckReport:
    """What :func:`check_results` found."""

    files: list[str] = field(default_factory=list)
    identical: list[str] = field(default_factory=list)
    differences: list[Difference] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    @property
    def failures(self) -> list[Difference]:
        """Differences outside their tolerance, and every changed conclusion or exact field."""
        return [d for d in self.differences if d.excess > 1.0]

    @property
    def ok(self) -> bool:
        return not self.failures and not self.missing

    def summary(self, largest: int = 10) -> str:
        lines = [f"reproduce --check: {len(self.files)} result files, {len(self.identical)} byte-identical to the committed ones"]
        for name in self.missing:
            lines.append(f"  missing: {name} (committed, not regenerated)")
        numeric = sorted((d for d in self.differences if d.kind == "numeric"), key=lambda d: -d.excess)
        if numeric:
            lines.append(f"  largest differences ({len(numeric)} values differ):")
            lines += [f"    {d.line()}" for d in numeric[:largest]]
        for d in self.differences:
            if d.kind != "numeric":
                lines.append(f"  {d.kind} changed: {d.line()}")
        lines.append("reproduce --check: " + ("OK: within the tolerances, the same conclusions" if self.ok
                                              else f"FAILED: {len(self.failures)} value(s) outside the tolerances or changed conclusions "
                                                   "(after a change of the method that moves results, commit the regenerated files)"))
        return "\n".join(lines)


def committed_reader(root: Path, rev: str = "HEAD", *, against: str | Path | None = None) -> Callable[[str], str | None]:
    """A function giving the committed text of ``figures/NAME`` (None if absent).

    From git revision ``rev`` of the checkout ``root``, or, with ``against``, from the folder ``against``.

    Raises
    ------
    CheckError
        If ``root`` is no git checkout with ``rev``, or ``against`` is no folder.
    """
    if against is not None:
        folder = Path(against)
        if not folder.is_dir():
            raise CheckError(f"{folder}: not a folder of committed results (--against)")
        return lambda name: (folder / name).read_text() if (folder / name).is_file() else None
    try:
        subprocess.run(["git", "-C", str(root), "rev-parse", "--verify", f"{rev}^{{commit}}"], check=True, capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        raise CheckError(f"{root}: cannot read the committed results at {rev!r} with git ({exc}); "
                         "pass --against DIR with a copy of the committed figures/") from None

    def read(name: str) -> str | None:
        out = subprocess.run(["git", "-C", str(root), "show", f"{rev}:figures/{name}"], capture_output=True, text=True)
        return out.stdout if out.returncode == 0 else None

    return read


def _number(text: str) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _compare_value(file: str, row: str, column: str, old, new, out: list[Difference]) -> None:
    if str(old) == str(new):
        return
    tol = TOLERANCES.get(column)
    a, b = _number(old), _number(new)
    if tol is None or a is None or b is None:
        out.append(Difference(file, row, column, str(old), str(new), math.inf, "exact"))
        return
    allowed = max(tol.abs, tol.rel * abs(a))
    excess = math.inf if (math.isnan(a) != math.isnan(b)) else (abs(b - a) / allowed if allowed else math.inf)
    out.append(Difference(file, row, column, str(old), str(new), excess, "numeric"))


def _winner(record: Mapping, a: str, b: str) -> str | None:
    x, y = _number(record.get(a)), _number(record.get(b))  # type: ignore[arg-type]
    if x is None or y is None:
        return None
    return a if x < y else b if y < x else "tie"


def _compare_records(file: str, old: list[dict], new: list[dict], out: list[Difference]) -> None:
    if len(old) != len(new):
        out.append(Difference(file, "-", "rows", str(len(old)), str(len(new)), math.inf, "exact"))
        return
    for i, (o, n) in enumerate(zip(old, new)):
        label = ",".join(str(o.get(k)) for k in ("key", "setup", "references", "index", "trial", "role", "reference", "n_trials", "disturbance") if k in o) or str(i)
        if set(o) != set(n):
            out.append(Difference(file, label, "columns", ",".join(sorted(o)), ",".join(sorted(n)), math.inf, "exact"))
            continue
        for column in o:
            _compare_value(file, label, column, o[column], n[column], out)
        for a, b in _WINNERS:
            if a in o and b in o and _winner(o, a, b) != _winner(n, a, b):
                out.append(Difference(file, label, f"lower of {a}/{b}", str(_winner(o, a, b)), str(_winner(n, a, b)), math.inf, "conclusion"))


def _records(name: str, text: str) -> list[dict]:
    if name.endswith(".csv"):
        return list(csv.DictReader(io.StringIO(text)))
    data = json.loads(text)
    return [{"key": key, **value} for key, value in sorted(data.items()) if isinstance(value, dict)]


def check_results(figures: Path, committed: Callable[[str], str | None], patterns: Sequence[str] = CHECKED) -> CheckReport:
    """Compare the result tables in ``figures`` with what ``committed(name)`` gives (see the module docstring)."""
    report = CheckReport()
    names = sorted({p.name for pattern in patterns for p in figures.glob(pattern)})
    for pattern in patterns:  # committed files that were not regenerated
        if "*" not in pattern and pattern not in names and committed(pattern) is not None:
            report.missing.append(pattern)
    for name in names:
        report.files.append(name)
        new_text = (figures / name).read_text()
        old_text = committed(name)
        if old_text is None:
            continue  # a new result file: nothing to compare with
        if old_text == new_text:
            report.identical.append(name)
            continue
        _compare_records(name, _records(name, old_text), _records(name, new_text), report.differences)
    return report

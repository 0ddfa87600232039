"""Import a plain CSV log from a user's own logger (no sidecar, no checksum).

Re-exported as :func:`anodec.data.import_csv`.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import pathlib
from typing import Mapping

import numpy as np

from .data import Recording, RecordingError

__all__ = ["import_csv", "TIME_UNITS"]

#: accepted units of the time column and their factor to seconds
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


def _where(path: pathlib.Path, line: int, column: str | None = None) -> str:
    return f"{path}: line {line}" + (f", column {column!r}" if column is not None else "")


def import_csv(
    path: str | os.PathLike,
    *,
    t: str = "t",
    u: str = "u",
    y: str = "y",
    reference: str | None = None,
    units: Mapping[str, str],
    delimiter: str = ",",
    time_tolerance: float = 1e-6,
    u_min: float | None = None,
    u_max: float | None = None,
    y_min: float | None = None,
    y_max: float | None = None,
    setup: int | None = None,
) -> Recording:
    """Load a plain CSV log (header line, one row per sample) as a :class:`~anodec.data.Recording`.

    The plant output ``y`` becomes the recording's ``phi`` column; its unit
    (``units["y"]``) is carried in ``meta["units"]["phi"]`` and
    ``meta["output_unit"]``, so reports can use it
    (:func:`anodec.metrics.rmse_in_unit`). Lines that are empty or start with
    ``#`` are skipped; other columns are ignored.

    Parameters
    ----------
    path : path-like
        The CSV file.
    t, u, y : str
        Header names of the time, input and output columns.
    reference : str, optional
        Header name of a reference column (closed-loop logs).
    units : mapping
        Units by role: ``"u"`` and ``"y"`` required (e.g.
        ``{"u": "bar", "y": "mm"}``), ``"t"`` one of :data:`TIME_UNITS`
        (default ``"s"``; converted to seconds); ``"reference"`` defaults to
        the unit of ``y``.
    delimiter : str
        Field separator.
    time_tolerance : float
        Largest deviation (s) of a time stamp from the uniform grid
        ``t0 + k dt``, ``dt`` the mean step. Above it the import fails naming
        the line. With a tolerance above the recording format's 1e-6 s the
        stamps are replaced by the grid and kept as column ``t_logged``.
    u_min, u_max, y_min, y_max : float, optional
        The plant's ranges; default the range of the data (flagged
        ``meta["ranges_from_data"]``).
    setup : int, optional
        A setup number to store in the metadata.

    Returns
    -------
    Recording
        ``kind="trial"``, ``source="csv"``, columns ``t`` (s), ``u``, ``phi``
        (the output) and optionally ``reference``.

    Raises
    ------
    RecordingError
        Missing file or columns, a short row, a non-numeric or non-finite
        value, fewer than two samples, non-increasing or non-uniform time,
        bad units or ranges; the message names the file, the line and the
        column.
    """
    path = pathlib.Path(path)
    units = dict(units or {})
    missing_units = [k for k in ("u", "y") if not units.get(k)]
    if missing_units:
        raise RecordingError(f"{path}: units must name the unit of {missing_units}, e.g. units={{'u': 'bar', 'y': 'mm'}}")
    unknown = sorted(set(units) - {"t", "u", "y", "reference"})
    if unknown:
        raise RecordingError(f"{path}: units has unknown key(s) {unknown}; expected 't', 'u', 'y', 'reference'")
    t_unit = units.get("t", "s")
    if t_unit not in TIME_UNITS:
        raise RecordingError(f"{path}: time unit {t_unit!r} not supported; expected one of {sorted(TIME_UNITS)}")
    if not (isinstance(time_tolerance, (int, float)) and math.isfinite(time_tolerance) and time_tolerance > 0):
        raise RecordingError(f"{path}: time_tolerance must be a positive number of seconds, got {time_tolerance!r}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: CSV file not found") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{path}: not UTF-8 text ({exc})") from None

    roles = {"t": t, "u": u, "phi": y}
    if reference is not None:
        roles["reference"] = reference
    reader = csv.reader(text.splitlines(), delimiter=delimiter)
    header, header_line, index = None, 0, {}
    values: dict[str, list[float]] = {role: [] for role in roles}
    lines: list[int] = []
    for row in reader:
        line = reader.line_num
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header, header_line = [c.strip() for c in row], line
            absent = [f"{name!r} ({arg})" for arg, name in zip(("t", "u", "y", "reference"), (t, u, y, reference))
                      if name is not None and name not in header]
            if absent:
                raise RecordingError(f"{_where(path, line)}: missing column(s) {', '.join(absent)}; the header has {header}")
            index = {role: header.index(name) for role, name in roles.items()}
            continue
        for role, j in index.items():
            name = roles[role]
            if j >= len(row):
                raise RecordingError(f"{_where(path, line, name)}: row has {len(row)} field(s), the header {len(header)}")
            cell = row[j].strip()
            try:
                v = float(cell)
            except ValueError:
                raise RecordingError(f"{_where(path, line, name)}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise RecordingError(f"{_where(path, line, name)}: {cell!r} is not finite (expected a finite number)")
            values[role].append(v)
        lines.append(line)
    if header is None:
        raise RecordingError(f"{path}: empty file; expected a header line and samples")
    if len(lines) < 2:
        raise RecordingError(f"{path}: {len(lines)} sample(s) after the header at line {header_line}; need at least 2")

    cols = {role: np.asarray(v, float) for role, v in values.items()}
    time = cols["t"] * TIME_UNITS[t_unit]
    steps = np.diff(time)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0)) + 1
        raise RecordingError(f"{_where(path, lines[k], t)}: time {values['t'][k]!r} does not increase "
                             f"(previous line {lines[k - 1]}: {values['t'][k - 1]!r})")
    n = time.size
    dt = (time[-1] - time[0]) / (n - 1)
    grid = time[0] + np.arange(n) * dt
    dev = np.abs(time - grid)
    if (dev > time_tolerance).any():
        k = int(np.argmax(dev > time_tolerance))
        raise RecordingError(
            f"{_where(path, lines[k], t)}: time {values['t'][k]!r} {t_unit} is {dev[k]:.3g} s off the uniform grid "
            f"(mean step dt={dt:.6g} s, step here {steps[k - 1] if k else steps[0]:.6g} s, tolerance {time_tolerance:g} s); "
            "non-uniform sampling. Resample the log, or pass a larger time_tolerance for logger jitter"
        )
    out_cols = {"t": grid if time_tolerance > 1e-6 else time, "u": cols["u"], "phi": cols["phi"]}
    if "reference" in cols:
        out_cols["reference"] = cols["reference"]
    out_units = {"t": "s", "u": units["u"], "phi": units["y"]}
    if "reference" in cols:
        out_units["reference"] = units.get("reference", units["y"])
    if time_tolerance > 1e-6:
        out_cols["t_logged"] = time
        out_units["t_logged"] = "s"

    ranges, from_data = {}, []
    for key, given, data in (("u_min", u_min, cols["u"].min()), ("u_max", u_max, cols["u"].max()),
                             ("phi_min", y_min, cols["phi"].min()), ("phi_max", y_max, cols["phi"].max())):
        if given is None:
            from_data.append(key.replace("phi", "y"))
            given = float(data)
        elif not (isinstance(given, (int, float)) and math.isfinite(given)):
            raise RecordingError(f"{path}: {key.replace('phi', 'y')} must be a finite number, got {given!r}")
        ranges[key] = float(given)
    for lo, hi, name in (("u_min", "u_max", "u"), ("phi_min", "phi_max", "y")):
        if ranges[lo] == ranges[hi] and (lo.replace("phi", "y") in from_data):
            ranges[lo], ranges[hi] = ranges[lo] - 0.5, ranges[hi] + 0.5  # a constant column
        if not ranges[lo] < ranges[hi]:
            raise RecordingError(f"{path}: need {name}_min < {name}_max, got {ranges[lo]!r}, {ranges[hi]!r}")
    for role, lo, hi in (("u", "u_min", "u_max"), ("phi", "phi_min", "phi_max")):
        a = cols[role]
        bad = (a < ranges[lo] - 1e-9) | (a > ranges[hi] + 1e-9)
        if bad.any():
            k = int(np.argmax(bad))
            raise RecordingError(f"{_where(path, lines[k], roles[role])}: value {float(a[k])!r} outside the given range "
                                 f"[{ranges[lo]!r}, {ranges[hi]!r}]")

    return Recording.new(
        out_cols,
        setup=setup,
        source="csv",
        sample_rate_hz=1.0 / dt,
        units=out_units,
        output_unit=units["y"],
        input_unit=units["u"],
        source_file=path.name,
        source_sha256=hashlib.sha256(raw).hexdigest(),
        source_columns={role: name for role, name in roles.items()},
        source_lines=[lines[0], lines[-1]],
        ranges_from_data=from_data,
        phi_margin=0.0,
        **ranges,
    )

"""Recording format: one CSV of samples plus a JSON sidecar, written atomically.

(Over 1,100 lines and three jobs: the format and its validating loader, the crash-consistent writers
(``save_recording``, ``RecordingWriter``, ``recover``) and ``import_csv``. A split into a loader, a writer and an
import module is the next step (issue 26); they share only the format's constants and checks.)

A recording ``<stem>`` is two files:

``<stem>.csv``
    A header line with the column names, then one line per sample. Required
    columns: ``t`` (s), ``u`` (bar), ``phi`` (rad) for a trial
    (``meta["kind"] == "trial"``), or ``t`` and ``reference`` (rad) for an
    evaluation reference (``kind == "reference"``). Optional columns:
    ``reference`` and extras such as ``p1``, ``p2`` (bar); every column needs a
    unit in ``meta["units"]``.
``<stem>.json``
    The metadata (:data:`REQUIRED_META`), the column order, the row count and
    the SHA-256 of the CSV bytes.

The two files are written as one unit (:func:`anodec._io.write_unit`): both
are fsynced under pending names first, then get their final names, the JSON
sidecar last; the sidecar is the commit mark. A crash (even ``SIGKILL``)
leaves either nothing new under the final names or a complete pending unit
that the next save, the next :class:`RecordingWriter` of the stem, or
:meth:`RecordingWriter.recover` finishes; a CSV without its sidecar is an
incomplete save, never a recording. Nothing is overwritten unless asked
(``overwrite=True``); of two concurrent saves of one stem exactly one wins,
the other raises :class:`RecordingExistsError`. A stem is kept whole
(``run.v2`` -> ``run.v2.csv``). The ``t`` column is written with as many digits
as it needs to keep every sample time to 1 ns or exactly (a trial at
``t_0 = 1e9`` s keeps its 10 ms steps). ``format_version`` other than
:data:`SUPPORTED_FORMAT_VERSIONS` is refused.
:func:`load_recording` validates everything and raises :class:`RecordingError`
naming the file, the line/row and the field. :class:`RecordingWriter` streams
rows during a trial and always saves what it has, flagged ``interrupted``.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import io
import json
import math
import os
import pathlib
import re
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ._io import (
    FILE_MODE,
    atomic_write,
    drop_temps,
    folder_lock,
    hold_file,
    in_use,
    pending_path,
    read_json,
    settle_unit,
    write_unit,
)
from ._version import __version__
from .errors import RecordingError, RecordingExistsError

__all__ = [
    "FORMAT_VERSION",
    "TIME_UNITS",
    "import_csv",
    "SUPPORTED_FORMAT_VERSIONS",
    "REQUIRED_META",
    "Recording",
    "RecordingError",
    "RecordingExistsError",
    "RecordingWriter",
    "save_recording",
    "load_recording",
    "validate_recording",
    "rounded",
    "recording_paths",
    "software_version",
    "utc_now_iso",
]

FORMAT_VERSION = 1
#: versions :func:`load_recording` reads (anything else is refused, naming the version)
SUPPORTED_FORMAT_VERSIONS = (1,)

#: metadata keys every recording must have
REQUIRED_META = (
    "kind", "sample_rate_hz", "units", "seed", "source", "start_time", "software_version",
    "interrupted", "interrupt_reason", "param_hash", "u_min", "u_max", "phi_min", "phi_max",
)

_REQUIRED_COLUMNS = {"trial": ("t", "u", "phi"), "reference": ("t", "reference")}
_DEFAULT_UNITS = {"t": "s", "u": "bar", "phi": "rad", "reference": "rad", "p1": "bar", "p2": "bar"}
#: significant digits written per column (t gets more so long trials keep 1 us)
_DIGITS = {"t": 9, "reference": 6, "p1": 5, "p2": 5}
_DEFAULT_DIGITS = 7
#: default tolerance on |phi| beyond [phi_min, phi_max] (compliant end stops, sensor offset)
DEFAULT_PHI_MARGIN = 0.1


def software_version() -> str:
    """The ``anodec`` version string (:data:`anodec.__version__`)."""
    return __version__


def utc_now_iso() -> str:
    """The current time as ISO 8601 UTC with seconds, e.g. ``2025-01-31T12:00:00Z``."""
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def recording_paths(path: str | os.PathLike) -> tuple[pathlib.Path, pathlib.Path]:
    """``(<stem>.csv, <stem>.json)`` for ``path`` given with or without a ``.csv``/``.json`` suffix."""
    p = pathlib.Path(path)
    if p.suffix in (".csv", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".csv"), p.with_name(p.name + ".json")


@dataclass
class Recording:
    """Samples and metadata of one trial or one evaluation reference.

    Attributes
    ----------
    columns : dict of str to numpy.ndarray
        Equal-length 1-D float arrays; ``t`` (s), ``u`` (bar), ``phi`` (rad),
        optional ``reference`` (rad) and extras (``p1``, ``p2`` in bar, ...).
    meta : dict
        At least :data:`REQUIRED_META`. ``units`` maps every column to its
        unit; ``u_min``/``u_max``/``phi_min``/``phi_max`` bound the values
        (``phi`` may exceed by ``meta.get("phi_margin", 0.1)`` rad).
    """

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def t(self) -> np.ndarray:
        """Sample times (s)."""
        return self.columns["t"]

    @property
    def u(self) -> np.ndarray:
        """Commands (bar)."""
        return self.columns["u"]

    @property
    def phi(self) -> np.ndarray:
        """Measured angles (rad)."""
        return self.columns["phi"]

    @property
    def reference(self) -> np.ndarray | None:
        """Reference angles (rad), or None."""
        return self.columns.get("reference")

    @property
    def n_samples(self) -> int:
        """Number of rows."""
        return len(self.columns["t"]) if "t" in self.columns else 0

    @classmethod
    def new(
        cls,
        columns: Mapping[str, ArrayLike],
        *,
        source: str,
        setup: int | None = None,
        seed: int | None = None,
        param_hash: str | None = None,
        kind: str = "trial",
        sample_rate_hz: float = 100.0,
        u_min: float = -6.0,
        u_max: float = 6.0,
        phi_min: float = -1.0,
        phi_max: float = 1.0,
        start_time: str | None = None,
        units: Mapping[str, str] | None = None,
        **extra: Any,
    ) -> "Recording":
        """Build a recording with complete metadata (defaults for the paper's rig).

        Parameters
        ----------
        columns : mapping of str to array_like
            The samples.
        source : {"twin", "rig", "reference"}
            Where the samples come from.
        setup : int, optional
            Free metadata: which hardware setup or configuration (the paper's 1 or 2); None if not applicable.
        seed, param_hash : optional
            Seed and twin parameter hash (None for the real rig).
        kind : {"trial", "reference"}
            Which required columns apply.
        sample_rate_hz, u_min, u_max, phi_min, phi_max : float
            Sampling and declared ranges.
        start_time : str, optional
            ISO 8601 UTC; default now.
        units : mapping, optional
            Units of non-standard columns.
        **extra
            Further metadata.

        Returns
        -------
        Recording
        """
        cols = {k: np.asarray(v, float) for k, v in columns.items()}
        all_units = {k: _DEFAULT_UNITS.get(k, "") for k in cols}
        all_units.update(units or {})
        meta = {
            "kind": kind, "setup": setup, "sample_rate_hz": float(sample_rate_hz), "units": all_units,
            "seed": seed, "source": source, "start_time": start_time or utc_now_iso(),
            "software_version": software_version(), "interrupted": False, "interrupt_reason": None,
            "param_hash": param_hash, "u_min": float(u_min), "u_max": float(u_max),
            "phi_min": float(phi_min), "phi_max": float(phi_max),
        }
        meta.update(extra)
        return cls(cols, meta)


# ---------------------------------------------------------------------------
# validation

def _fail(where: str, msg: str) -> RecordingError:
    return RecordingError(f"{where}: {msg}")


def _check_meta(meta: Mapping, where: str) -> None:
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise _fail(where, f"metadata is missing {missing}; a recording needs {list(REQUIRED_META)}")
    if not isinstance(meta["kind"], str) or meta["kind"] not in _REQUIRED_COLUMNS:
        raise _fail(where, f"meta field 'kind' must be one of {sorted(_REQUIRED_COLUMNS)}, got {meta['kind']!r}")
    for key in ("sample_rate_hz", "u_min", "u_max", "phi_min", "phi_max"):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _fail(where, f"meta field {key!r} must be a finite number, got {v!r}")
    if meta["sample_rate_hz"] <= 0:
        raise _fail(where, f"meta field 'sample_rate_hz' must be > 0, got {meta['sample_rate_hz']!r}")
    if not meta["u_min"] < meta["u_max"] or not meta["phi_min"] < meta["phi_max"]:
        raise _fail(where, f"meta ranges need u_min < u_max and phi_min < phi_max, got u=[{meta['u_min']}, "
                           f"{meta['u_max']}], phi=[{meta['phi_min']}, {meta['phi_max']}]")
    if not isinstance(meta["interrupted"], bool):
        raise _fail(where, f"meta field 'interrupted' must be true/false, got {meta['interrupted']!r}")
    if meta["interrupted"] and not meta["interrupt_reason"]:
        raise _fail(where, "meta field 'interrupt_reason' must say why when 'interrupted' is true")
    if not isinstance(meta["units"], Mapping) or not all(isinstance(k, str) and isinstance(v, str)
                                                         for k, v in meta["units"].items()):
        raise _fail(where, f"meta field 'units' must map column -> unit (strings), got {meta['units']!r}")
    margin = meta.get("phi_margin", DEFAULT_PHI_MARGIN)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not math.isfinite(margin) or margin < 0:
        raise _fail(where, f"meta field 'phi_margin' must be a finite number >= 0 (rad), got {margin!r}")


def _row_label(i: int, header: bool) -> str:
    return f"line {i + 2} (data row {i + 1})" if header else f"row {i}"


def validate_recording(rec: Recording, where: str = "<recording>", *, from_file: bool = False) -> None:
    """Check a recording; raise :class:`RecordingError` naming ``where``, the row and the field.

    Checks: metadata keys and ranges, required and declared columns, equal
    lengths, 1-D finite values, uniform sampling at ``1/sample_rate_hz``
    starting anywhere, ``u`` within ``[u_min, u_max]``, ``phi`` and
    ``reference`` within ``[phi_min, phi_max]`` (``phi`` with ``phi_margin``).

    Parameters
    ----------
    rec : Recording
    where : str
        Name used in messages (the file name).
    from_file : bool
        Report rows as file lines (header is line 1).
    """
    meta = rec.meta
    _check_meta(meta, where)
    cols = rec.columns
    required = _REQUIRED_COLUMNS[meta["kind"]]
    missing = [c for c in required if c not in cols]
    if missing:
        raise _fail(where, f"missing column(s) {missing}; a {meta['kind']} needs {list(required)}, got {list(cols)}")
    no_unit = [c for c in cols if c not in meta["units"]]
    if no_unit:
        raise _fail(where, f"column(s) {no_unit} have no unit in meta['units'] ({meta['units']})")
    n = None
    for name, arr in cols.items():
        a = np.asarray(arr)
        if a.ndim != 1:
            raise _fail(where, f"column {name!r} must be 1-D, got shape {a.shape}")
        if n is None:
            n, first = a.shape[0], name
        elif a.shape[0] != n:
            raise _fail(where, f"length mismatch: column {name!r} has {a.shape[0]} rows, {first!r} has {n}")
        bad = ~np.isfinite(a.astype(float))
        if bad.any():
            i = int(np.argmax(bad))
            raise _fail(where, f"{_row_label(i, from_file)}, field {name!r}: value {float(a[i])!r} is not finite "
                               "(expected a finite number)")
    if n == 0:
        raise _fail(where, "no samples")
    t = np.asarray(cols["t"], float)
    dt = 1.0 / float(meta["sample_rate_hz"])
    if n > 1:  # pyright: ignore[reportOptionalOperand]
        expected = t[0] + np.arange(n) * dt  # pyright: ignore[reportArgumentType, reportCallIssue]
        dev = np.abs(t - expected)
        # 1 us plus a few float64 ulps of the time itself: at t_0 = 1e9 s that is ~2 us, so collapsed or
        # rounded sample times are refused (a relative tolerance would allow a whole second there)
        tol = 1e-6 + 16 * np.spacing(np.abs(expected))
        if (dev > tol).any():
            i = int(np.argmax(dev > tol))
            step = t[i] - t[i - 1] if i > 0 else float("nan")
            raise _fail(where, f"{_row_label(i, from_file)}, field 't': {float(t[i])!r} s, expected {float(expected[i])!r} s "
                               f"(uniform sampling at sample_rate_hz={meta['sample_rate_hz']}, dt={dt} s; "
                               f"step here {float(step)!r} s)")
    eps = 1e-9
    checks = [("u", meta["u_min"], meta["u_max"])]
    margin = float(meta.get("phi_margin", DEFAULT_PHI_MARGIN))
    checks.append(("phi", meta["phi_min"] - margin, meta["phi_max"] + margin))
    checks.append(("reference", meta["phi_min"], meta["phi_max"]))
    for name, lo, hi in checks:
        if name not in cols:
            continue
        a = np.asarray(cols[name], float)
        bad = (a < lo - eps) | (a > hi + eps)
        if bad.any():
            i = int(np.argmax(bad))
            raise _fail(where, f"{_row_label(i, from_file)}, field {name!r}: value {float(a[i])!r} outside the declared "
                               f"range [{lo!r}, {hi!r}]")


# ---------------------------------------------------------------------------
# writing

def _fmt(name: str) -> str:
    return f"%.{_DIGITS.get(name, _DEFAULT_DIGITS)}g"


def _time_fmt(t: np.ndarray) -> str:
    """Fewest significant digits (>= 9) that keep every sample time to 1 ns or exactly."""
    t = np.asarray(t, float)
    for digits in range(_DIGITS["t"], 18):
        f = f"%.{digits}g"
        back = np.array([float(f % v) for v in t])
        if np.all((np.abs(back - t) <= 1e-9) | (back == t)):
            return f
    return "%.17g"


def _csv_bytes(rec: Recording, order: Sequence[str]) -> bytes:
    buf = io.StringIO()
    buf.write(",".join(order) + "\n")
    arrays = [np.asarray(rec.columns[c], float) for c in order]
    fmts = [_time_fmt(a) if c == "t" else _fmt(c) for c, a in zip(order, arrays)]
    for i in range(arrays[0].shape[0]):
        buf.write(",".join(f % a[i] for f, a in zip(fmts, arrays)) + "\n")
    return buf.getvalue().encode("ascii")


def _canonical_order(cols: Sequence[str]) -> list[str]:
    head = [c for c in ("t", "u", "phi", "reference") if c in cols]
    return head + [c for c in cols if c not in head]


def rounded(values: np.ndarray, name: str = "u") -> np.ndarray:
    """``values`` rounded to the digits the CSV stores for column ``name`` (so a file round-trips exactly)."""
    f = _fmt(name)
    return np.array([float(f % v) for v in np.asarray(values, float).ravel()]).reshape(np.shape(values))


def save_recording(path: str | os.PathLike, recording: Recording, *, overwrite: bool = False) -> pathlib.Path:
    """Validate and write ``<path>.csv`` and ``<path>.json`` atomically.

    Parameters
    ----------
    path : path-like
        The stem (a ``.csv`` or ``.json`` suffix is dropped; other dots are kept). The folder must exist.
    recording : Recording
    overwrite : bool
        Replace an existing recording of that stem (default: refuse).

    Returns
    -------
    pathlib.Path
        The CSV path.

    Raises
    ------
    RecordingError
        If the recording is invalid (nothing is written).
    RecordingExistsError
        If ``<path>.csv`` or ``<path>.json`` exists and ``overwrite`` is false,
        a concurrent save of the stem won, or a :class:`RecordingWriter` is
        recording to it (nothing is written).

    Examples
    --------
    >>> save_recording(tmp / "trial", Recording.new(columns, source="twin"))  # doctest: +SKIP
    PosixPath('.../trial.csv')
    """
    csv_path, json_path = recording_paths(path)
    return _save(csv_path, json_path, recording, overwrite=overwrite)


def _partials(csv_path: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """``<stem>.partial.csv`` and ``<stem>.partial.json``: what a :class:`RecordingWriter` streams to."""
    stem = csv_path.with_suffix("")
    return stem.with_name(stem.name + ".partial.csv"), stem.with_name(stem.name + ".partial.json")


def _settle(csv_path: pathlib.Path, json_path: pathlib.Path) -> str | None:
    """Finish (or undo) a save of this stem that died; call it holding :func:`anodec._io.folder_lock`."""
    drop_temps(_partials(csv_path)[1])  # a writer killed while writing its partial sidecar
    if csv_path.exists() and not json_path.exists() and not pending_path(json_path).exists():
        _adopt_orphan(csv_path, json_path, set_aside=False)  # before settle_unit drops the temporary sidecars
    return settle_unit([csv_path, json_path], remove=_partials(csv_path))


def _exists_error(p: pathlib.Path) -> RecordingExistsError:
    csv_path, json_path = recording_paths(p)
    if p == csv_path and not json_path.exists():
        return RecordingExistsError(f"{p}: exists without its sidecar {json_path.name}: an incomplete save (an older "
                                    f"anodec was interrupted); RecordingWriter.recover({str(p.with_suffix(''))!r}) "
                                    "completes it or sets it aside")
    return RecordingExistsError(f"{p}: exists; refusing to overwrite a recording (choose another stem, "
                                "or pass overwrite=True)")


def _save(csv_path: pathlib.Path, json_path: pathlib.Path, recording: Recording, *, overwrite: bool,
          writer: bool = False) -> pathlib.Path:
    """:func:`save_recording`; ``writer``: the close of this stem's :class:`RecordingWriter` (its partial files go)."""
    validate_recording(recording, str(csv_path))
    order = _canonical_order(list(recording.columns))
    data = _csv_bytes(recording, order)
    meta = dict(recording.meta)
    meta.update({
        "format_version": FORMAT_VERSION,
        "columns": order,
        "n_rows": int(recording.n_samples),
        "csv_file": csv_path.name,
        "csv_sha256": hashlib.sha256(data).hexdigest(),
    })
    side = (json.dumps(meta, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()
    partials = _partials(csv_path)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with folder_lock(csv_path.parent) as locked:
        if locked:
            _settle(csv_path, json_path)
        if not writer and partials[0].exists():
            raise RecordingExistsError(f"{partials[0]}: a RecordingWriter is recording to this stem, or was and "
                                       f"crashed (then RecordingWriter.recover({str(csv_path.with_suffix(''))!r}) "
                                       "saves what it has); choose another stem")
        write_unit([(csv_path, data), (json_path, side)], overwrite=overwrite, remove=partials if writer else (),
                   exists=_exists_error)
    return csv_path


# ---------------------------------------------------------------------------
# loading

#: most columns a recording may declare
MAX_COLUMNS = 1024
#: a number as :func:`save_recording` writes it (``float()`` would also take ``1_0``, `` 1`` or ``0x1p3``-like text)
_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)", re.IGNORECASE)
#: a byte a data row of a clean file may hold (anything else takes the slow path that names the line)
_ROW_BYTE = re.compile(rb"[^0-9eE+\-.,\n]")
#: bytes of CSV parsed per block (bounds the parser's working memory)
_BLOCK_BYTES = 32 * 2**20
#: type of each metadata field a sidecar may carry (None allowed where listed)
_META_TYPES: dict[str, tuple[type, ...]] = {
    "source": (str,), "start_time": (str,), "software_version": (str,), "interrupt_reason": (str, type(None)),
    "seed": (int, type(None)), "param_hash": (str, type(None)), "setup": (int, type(None)),
    "csv_file": (str,),
}


def _check_sidecar(meta: dict, where: str) -> None:
    """Types and bounds of the sidecar's own fields and of the metadata (before anything uses them)."""
    for key in ("format_version", "columns", "n_rows", "csv_sha256"):
        if key not in meta:
            raise RecordingError(f"{where}: sidecar field {key!r} missing")
    fv = meta["format_version"]
    if isinstance(fv, bool) or not isinstance(fv, int) or fv not in SUPPORTED_FORMAT_VERSIONS:
        raise RecordingError(f"{where}: sidecar field 'format_version' is {fv!r}; this anodec reads "
                             f"{list(SUPPORTED_FORMAT_VERSIONS)} (a newer anodec wrote it, or the file is damaged)")
    cols = meta["columns"]
    if not isinstance(cols, list) or not cols or not all(isinstance(c, str) and c for c in cols) \
            or len(set(cols)) != len(cols) or len(cols) > MAX_COLUMNS:
        raise RecordingError(f"{where}: sidecar field 'columns' must be a list of 1 to {MAX_COLUMNS} distinct "
                             f"column names, got {_short(cols)}")
    n = meta["n_rows"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise RecordingError(f"{where}: sidecar field 'n_rows' must be a whole number >= 0, got {_short(n)}")
    digest = meta["csv_sha256"]
    if not isinstance(digest, str) or not re.fullmatch(r"[0-9a-f]{64}", digest):
        raise RecordingError(f"{where}: sidecar field 'csv_sha256' must be a SHA-256 hex digest, got {_short(digest)}")
    for key, types in _META_TYPES.items():
        if key in meta and (isinstance(meta[key], bool) or not isinstance(meta[key], types)):
            names = " or ".join("null" if t is type(None) else {"str": "a string", "int": "an integer"}[t.__name__]
                                for t in types)
            raise RecordingError(f"{where}: meta field {key!r} must be {names}, got {_short(meta[key])}")
    _check_meta(meta, where)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _parse_rows(data: bytes, start: int, header: list[str], n_rows: int, where: str) -> list[np.ndarray]:
    """The columns (``n_rows`` values each) of the data rows from byte ``start`` on.

    A clean file (only number characters, one line per row) is parsed by
    numpy's C reader block by block, without a Python float per value; any
    other file, by the strict line-by-line reader that names the line and
    the field of the first problem.
    """
    ncol = len(header)
    if n_rows and data.endswith(b"\n") and data.count(b"\n", start) == n_rows and not _ROW_BYTE.search(data, start):
        columns = [np.empty(n_rows) for _ in header]
        row, pos = 0, start
        fh = io.BytesIO(data)  # shares the bytes, no copy
        try:
            while pos < len(data):
                end = data.rfind(b"\n", pos, pos + _BLOCK_BYTES) + 1 if len(data) - pos > _BLOCK_BYTES else len(data)
                if end <= pos:  # a line longer than a block
                    break
                rows = data.count(b"\n", pos, end)
                fh.seek(pos)
                block = np.loadtxt(fh, delimiter=",", comments=None, dtype=float, ndmin=2, max_rows=rows)
                if block.shape != (rows, ncol):
                    break
                for j, col in enumerate(columns):
                    col[row:row + rows] = block[:, j]
                row, pos = row + rows, end
        except ValueError:  # a field that is not a number: the strict reader below names it
            pass
        else:
            if row == n_rows and pos == len(data):
                return columns
    text = data[start:].decode("ascii")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if len(lines) != n_rows:
        raise RecordingError(f"{where}: length mismatch: {len(lines)} data rows, sidecar says n_rows={n_rows}")
    values = np.empty((len(lines), ncol))
    for i, line in enumerate(lines):
        fields = line.split(",")
        if len(fields) != ncol:
            raise RecordingError(f"{where}: {_row_label(i, True)}: {len(fields)} fields, expected {ncol} ({header})")
        for j, cell in enumerate(fields):
            if not _NUMBER.fullmatch(cell):
                raise RecordingError(f"{where}: {_row_label(i, True)}, field {header[j]!r}: {cell!r} is not a number "
                                     "(expected a decimal like -1.25e-3)")
            values[i, j] = float(cell)
    return [values[:, j].copy() for j in range(ncol)]


def load_recording(path: str | os.PathLike) -> Recording:
    """Read and validate a recording written by :func:`save_recording`.

    Parameters
    ----------
    path : path-like
        The stem, or the ``.csv`` / ``.json`` file.

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        Missing sidecar or CSV (an incomplete save is named so), bad or
        oversized JSON, sidecar fields of the wrong type, missing metadata,
        checksum mismatch, missing or extra columns, rows with the wrong field
        count, unparsable (``1_0`` included), NaN or inf values, wrong row
        count, non-uniform or wrong sampling, values outside the declared
        ranges. Nothing else: every message names the file and the field or
        line.
    """
    csv_path, json_path = recording_paths(path)
    stem = str(csv_path.with_suffix(""))
    if pending_path(json_path).exists():
        raise RecordingError(f"{json_path}: a save of this recording is under way, or was interrupted before it was "
                             f"in place; RecordingWriter.recover({stem!r}) (or the next save of the stem) finishes it")
    if not csv_path.is_file():
        raise RecordingError(f"{csv_path}: CSV file not found")
    if not json_path.is_file():
        raise RecordingError(f"{json_path}: JSON sidecar not found (every recording needs <stem>.csv and "
                             f"<stem>.json; a CSV alone is an incomplete save: RecordingWriter.recover({stem!r}) "
                             "completes it or sets it aside)")
    meta = read_json(json_path, RecordingError)
    _check_sidecar(meta, str(json_path))
    try:
        data = csv_path.read_bytes()
    except OSError as exc:
        raise RecordingError(f"{csv_path}: cannot read ({exc})") from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != meta["csv_sha256"]:
        raise RecordingError(f"{csv_path}: checksum mismatch: sha256 {digest}, sidecar {json_path.name} says "
                             f"{meta['csv_sha256']} (file changed or truncated)")
    where = str(csv_path)
    if not data.isascii():
        try:
            data.decode("ascii")
        except UnicodeDecodeError as exc:
            raise RecordingError(f"{where}: not ASCII text ({exc})") from None
    end = data.find(b"\n")
    if not data:
        raise RecordingError(f"{where}: empty file (expected a header line)")
    header = data[:end if end >= 0 else len(data)].decode("ascii").split(",")
    declared = list(meta["columns"])
    missing = [c for c in declared if c not in header]
    extra = [c for c in header if c not in declared]
    if missing or extra or len(set(header)) != len(header):
        raise RecordingError(f"{where}: line 1 (header): columns {header} do not match the sidecar's {declared}"
                             f" (missing {missing}, extra {extra})")
    parsed = _parse_rows(data, end + 1 if end >= 0 else len(data), header, meta["n_rows"], where)
    del data
    columns = dict(zip(header, parsed))
    for key in ("columns", "n_rows", "csv_file", "csv_sha256", "format_version"):
        meta.pop(key, None)
    rec = Recording(columns, meta)
    validate_recording(rec, where, from_file=True)
    return rec


# ---------------------------------------------------------------------------
# streaming

class RecordingWriter:
    """Stream rows of a trial to disk and always end with a saved recording.

    Rows are kept in memory and appended (flushed, not fsynced, every
    ``flush_every`` rows) to ``<stem>.partial.csv`` so even a hard crash
    leaves data; :meth:`recover` turns that into a recording. :meth:`close`
    (or leaving the ``with`` block) saves ``<stem>.csv/.json`` and removes the
    partial files in one commit (a kill in between leaves something
    :meth:`recover` finishes). While it records, the writer holds a lock on
    the partial file: :meth:`recover`, :func:`save_recording` and a second
    writer of the stem refuse it. On an exception inside the ``with`` block, or
    when fewer than ``expected_rows`` rows arrived, the recording is saved
    with ``interrupted=True`` and a reason, and the exception propagates.

    Parameters
    ----------
    path : path-like
        Stem of the recording.
    columns : sequence of str
        Column names in row order (``t``, ``u``, ``phi`` for a trial).
    meta : dict
        Metadata as for :meth:`Recording.new` (missing standard keys get
        defaults: ``kind="trial"``, ``interrupted=False``, ``start_time=now``...).
    expected_rows : int, optional
        Planned number of rows; fewer at close means interrupted.
    flush_every : int
        Rows between flushes of the partial file.

    Examples
    --------
    >>> with RecordingWriter(stem, ["t", "u", "phi"], meta, expected_rows=500) as w:  # doctest: +SKIP
    ...     for k in range(500):
    ...         w.append(k * 0.01, u[k], phi[k])
    """

    def __init__(
        self,
        path: str | os.PathLike,
        columns: Sequence[str],
        meta: Mapping,
        *,
        expected_rows: int | None = None,
        flush_every: int = 100,
    ) -> None:
        self.csv_path, self.json_path = recording_paths(path)
        self.stem = self.csv_path.with_suffix("")
        self.columns = list(columns)
        if len(set(self.columns)) != len(self.columns) or not self.columns:
            raise ValueError(f"columns must be non-empty and unique, got {self.columns}")
        m = dict(meta)
        m.setdefault("kind", "trial")
        m.setdefault("start_time", utc_now_iso())
        m.setdefault("software_version", software_version())
        m.setdefault("interrupted", False)
        m.setdefault("interrupt_reason", None)
        m.setdefault("seed", None)
        m.setdefault("param_hash", None)
        m.setdefault("sample_rate_hz", 100.0)
        for k, v in (("u_min", -6.0), ("u_max", 6.0), ("phi_min", -1.0), ("phi_max", 1.0)):
            m.setdefault(k, v)
        units = {c: _DEFAULT_UNITS.get(c, "") for c in self.columns}
        units.update(m.get("units") or {})
        m["units"] = units
        _check_meta(m, str(self.csv_path))
        required = _REQUIRED_COLUMNS[m["kind"]]
        if any(c not in self.columns for c in required):
            raise RecordingError(f"{self.csv_path}: columns {self.columns} lack required {list(required)}")
        self.meta = m
        self.expected_rows = expected_rows
        self.flush_every = max(1, int(flush_every))
        self._rows: list[tuple[float, ...]] = []
        self._closed = False
        self._result: pathlib.Path | None = None
        self.partial_path, self._partial_meta = _partials(self.csv_path)
        if not self.csv_path.parent.is_dir():
            raise RecordingError(f"{self.csv_path.parent}: folder not found (a RecordingWriter writes into an "
                                 "existing folder)")
        with folder_lock(self.csv_path.parent) as locked:
            if locked:
                _settle(self.csv_path, self.json_path)  # a save that died complete is finished first
            for p in (self.csv_path, self.json_path):
                if p.exists():
                    raise RecordingExistsError(f"{p}: exists; a RecordingWriter never replaces a recording "
                                               "(choose another stem)")
            for p in (self.partial_path, self._partial_meta):
                if p.exists():
                    raise RecordingExistsError(
                        f"{p}: another RecordingWriter is recording to this stem, or one crashed: then recover it "
                        f"first with RecordingWriter.recover({str(self.stem)!r}) (or move it away)")
            atomic_write(self._partial_meta, (json.dumps(self.meta, sort_keys=True) + "\n").encode(), overwrite=False)
            fd = os.open(self.partial_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
            hold_file(fd)  # recover() refuses while this writer lives
            self._fh = os.fdopen(fd, "w")
        self._fh.write(",".join(self.columns) + "\n")
        m2 = self.meta
        margin = float(m2.get("phi_margin", DEFAULT_PHI_MARGIN))
        self._bounds = {"u": (m2["u_min"], m2["u_max"]), "phi": (m2["phi_min"] - margin, m2["phi_max"] + margin),
                        "reference": (m2["phi_min"], m2["phi_max"])}

    def append(self, *values: float, **named: float) -> None:
        """Add one row, positionally in column order or by name.

        Raises
        ------
        RecordingError
            If a value is missing, not finite, or outside the declared range
            (the row is not added).
        """
        if self._closed:
            raise RuntimeError(f"{self.csv_path}: RecordingWriter is closed")
        if named:
            if values:
                raise TypeError("give the row positionally or by name, not both")
            missing = [c for c in self.columns if c not in named]
            extra = [k for k in named if k not in self.columns]
            if missing or extra:
                raise RecordingError(f"{self.csv_path}: row {len(self._rows)}: missing fields {missing}, "
                                     f"unknown fields {extra}")
            values = tuple(named[c] for c in self.columns)
        if len(values) != len(self.columns):
            raise RecordingError(f"{self.csv_path}: row {len(self._rows)}: {len(values)} values, expected "
                                 f"{len(self.columns)} ({self.columns})")
        for name, v in zip(self.columns, values):
            if isinstance(v, (bool, np.bool_, str, bytes)):
                raise RecordingError(f"{self.csv_path}: row {len(self._rows)}, field {name!r}: {v!r} is not a number")
        row = tuple(float(v) for v in values)
        for name, v in zip(self.columns, row):
            if not math.isfinite(v):
                raise RecordingError(f"{self.csv_path}: row {len(self._rows)}, field {name!r}: {v!r} is not finite")
            if name in self._bounds:
                lo, hi = self._bounds[name]
                if not lo - 1e-9 <= v <= hi + 1e-9:
                    raise RecordingError(f"{self.csv_path}: row {len(self._rows)}, field {name!r}: {v!r} outside "
                                         f"[{lo}, {hi}]")
        self._rows.append(row)
        self._fh.write(",".join(repr(v) for v in row) + "\n")
        if len(self._rows) % self.flush_every == 0:
            self._fh.flush()

    def __len__(self) -> int:
        return len(self._rows)

    def close(self, *, interrupted: bool = False, reason: str | None = None) -> pathlib.Path | None:
        """Save what was recorded; returns the CSV path (None if no row arrived: nothing to save).

        Parameters
        ----------
        interrupted : bool
            Mark the recording interrupted.
        reason : str, optional
            Why (required wording is free; default explains a short count).
        """
        if self._closed:
            return self._result
        self._closed = True
        self._fh.close()
        n = len(self._rows)
        if self.expected_rows is not None and n < self.expected_rows and not interrupted:
            interrupted, reason = True, reason or f"closed after {n} of {self.expected_rows} expected rows"
        meta = dict(self.meta)
        if interrupted:
            meta["interrupted"] = True
            meta["interrupt_reason"] = reason or "interrupted"
        if n == 0:
            self._result = None
            with folder_lock(self.csv_path.parent):
                for p in (self.partial_path, self._partial_meta):
                    p.unlink(missing_ok=True)
        else:
            arr = np.asarray(self._rows, float)
            rec = Recording({c: arr[:, j] for j, c in enumerate(self.columns)}, meta)
            # one commit: the recording appears and the partial files go together
            self._result = _save(self.csv_path, self.json_path, rec, overwrite=False, writer=True)
        return self._result

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.close(interrupted=True, reason=f"{exc_type.__name__}: {exc}")

    @staticmethod
    def recover(path: str | os.PathLike) -> pathlib.Path:
        """Finish what a crash left of recording ``path``; returns the CSV of the recording it leaves.

        In order: a save that was complete but not yet in place is finished;
        a CSV without its sidecar (left by an older anodec) gets the leftover
        temporary sidecar whose checksum matches it, or, when none does, is set
        aside as ``<stem>.csv.orphan`` with a warning (kept, never a
        recording); a ``<stem>.partial.csv`` of a :class:`RecordingWriter`
        killed mid-trial becomes an interrupted recording (a torn last line is
        dropped; the partial files go in the same commit); the partial files
        of a recording that was saved are removed.

        Raises
        ------
        RecordingError
            Nothing to recover (when partial files without a complete row were
            there, the message says they were removed: the stem is free).
        RecordingExistsError
            A live :class:`RecordingWriter` is recording to the stem, or a
            recording and different partial files of it both exist.

        Examples
        --------
        >>> rec = load_recording(RecordingWriter.recover("runs/trial-3"))  # doctest: +SKIP
        >>> rec.meta["interrupted"], rec.meta["interrupt_reason"]  # doctest: +SKIP
        (True, 'recovered from a partial file after a crash')
        """
        csv_path, json_path = recording_paths(path)
        part, part_meta = _partials(csv_path)
        if not csv_path.parent.is_dir():
            raise RecordingError(f"{csv_path.parent}: folder not found; nothing to recover")
        with folder_lock(csv_path.parent):
            if in_use(part):
                raise RecordingExistsError(f"{part}: a RecordingWriter is recording to this stem now; "
                                           "recover only what a dead writer left")
            _settle(csv_path, json_path)
            if csv_path.exists() and not json_path.exists():
                _adopt_orphan(csv_path, json_path)
            if json_path.exists():
                if part.exists() or part_meta.exists():
                    _drop_saved_partials(csv_path, json_path)
                return csv_path
            if not part_meta.exists():
                if part.exists():
                    raise RecordingError(f"{part}: no {part_meta.name} beside it (not left by a RecordingWriter); "
                                         "nothing recovered")
                raise RecordingError(f"{csv_path.with_suffix('')}: nothing to recover (no recording, no partial files)")
            meta = read_json(part_meta, RecordingError)
            header, rows = _partial_rows(part)
            if not rows:
                for p in (part, part_meta):
                    p.unlink(missing_ok=True)
                raise RecordingError(f"{part}: no complete row was recorded before the crash; removed "
                                     f"{part.name} and {part_meta.name} (nothing to recover, the stem is free)")
            arr = np.asarray(rows, float)
            meta["interrupted"] = True
            meta["interrupt_reason"] = meta.get("interrupt_reason") or "recovered from a partial file after a crash"
            rec = Recording({c: arr[:, j] for j, c in enumerate(header)}, meta)
            return _save(csv_path, json_path, rec, overwrite=False, writer=True)


def _partial_rows(part: pathlib.Path) -> tuple[list[str], list[list[float]]]:
    """Header and complete rows of a partial CSV (up to the first torn or bad line)."""
    try:
        lines = part.read_bytes().decode("ascii", errors="replace").split("\n")
    except FileNotFoundError:
        return [], []
    header = lines[0].split(",")
    rows = []
    for line in lines[1:-1]:  # the last piece has no line end: torn (or empty)
        cells = line.split(",")
        if len(cells) != len(header) or not all(_NUMBER.fullmatch(c) for c in cells):
            break
        vals = [float(c) for c in cells]
        if not all(math.isfinite(v) for v in vals):
            break
        rows.append(vals)
    return header, rows


def _adopt_orphan(csv_path: pathlib.Path, json_path: pathlib.Path, *, set_aside: bool = True) -> None:
    """A CSV without sidecar (an older anodec killed between the two): complete it or (``set_aside``) set it aside."""
    data = csv_path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    pattern = re.compile(re.escape(f".{json_path.name}.") + r"[a-z0-9_]{8}\.tmp")
    for tmp in sorted(csv_path.parent.iterdir()):
        if not pattern.fullmatch(tmp.name):
            continue
        try:
            meta = read_json(tmp, RecordingError)
        except RecordingError:
            continue
        if meta.get("csv_sha256") == digest:
            atomic_write(json_path, tmp.read_bytes(), overwrite=False)
            return
    if not set_aside:
        return
    orphan = csv_path.with_name(csv_path.name + ".orphan")
    try:
        os.link(csv_path, orphan)
    except FileExistsError:
        raise RecordingExistsError(f"{csv_path}: no sidecar, and {orphan.name} (where it would be set aside) "
                                   "exists; move one of them away") from None
    csv_path.unlink()
    warnings.warn(f"{csv_path}: a CSV without its sidecar (a save interrupted by an older anodec; its metadata "
                  f"is lost); set aside as {orphan.name}, the stem is free", stacklevel=3)


def _drop_saved_partials(csv_path: pathlib.Path, json_path: pathlib.Path) -> None:
    """Remove the partial files of a writer that died after its recording was saved (an older anodec)."""
    part, part_meta = _partials(csv_path)
    try:
        saved = read_json(json_path, RecordingError)
        meta = read_json(part_meta, RecordingError)
        same = meta.get("start_time") == saved.get("start_time") and (
            not part.exists() or len(_partial_rows(part)[1]) == saved.get("n_rows"))
    except RecordingError:
        same = False
    if not same:
        raise RecordingExistsError(f"{csv_path}: a recording and the partial files {part.name}, {part_meta.name} of a "
                                   "different one both exist; move one of them away")
    for p in (part, part_meta):
        p.unlink(missing_ok=True)


# ---------------------------------------------------------------- plain CSV logs (no sidecar)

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
        typical = float(np.median(steps))
        gap = np.abs(steps - typical) > max(0.25 * typical, 2 * time_tolerance)
        if gap.any():  # a missing, extra or late sample: name its line, not where the mean grid first drifts off
            k = int(np.argmax(gap)) + 1
            raise RecordingError(
                f"{_where(path, lines[k], t)}: time {values['t'][k]!r} {t_unit} comes {steps[k - 1]:.6g} s after the "
                f"previous sample (line {lines[k - 1]}), the typical step is {typical:.6g} s: a missing or extra sample; "
                "non-uniform sampling. Resample the log, or fill the gap")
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

"""Real-time loop helpers: absolute-deadline waiting, jitter statistics, trial recording.

The host loop runs on absolute monotonic deadlines ``t0 + k*dt`` (never
``sleep(dt)``, which drifts by the loop's own run time): :func:`wait_until`
sleeps (while serving I/O) until shortly before the deadline, then spins.
:func:`jitter_stats` summarises a trial's timing; :class:`TrialRecorder` saves
each trial while it runs in the :mod:`anodec.data` recording format, so a trial
cut short is on disk and marked ``interrupted`` with its reason.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from ..data import RecordingError, RecordingWriter

__all__ = ["wait_until", "JitterStats", "jitter_stats", "TrialRecorder", "RECORD_COLUMNS", "RECORD_UNITS"]


def wait_until(deadline_ns: int, poll: Callable[[float], None], spin_ns: int = 1_000_000) -> int:
    """Wait until the monotonic clock reaches ``deadline_ns``, serving I/O meanwhile.

    Parameters
    ----------
    deadline_ns : int
        Absolute ``time.monotonic_ns()`` deadline.
    poll : callable
        ``poll(timeout_s)`` blocks at most ``timeout_s`` waiting for and handling
        input (e.g. ``select`` then drain a socket); ``poll(0.0)`` must not block.
    spin_ns : int
        The last ``spin_ns`` before the deadline are busy-waited (calling
        ``poll(0.0)``) to avoid the scheduler's wake-up latency.

    Returns
    -------
    int
        ``time.monotonic_ns()`` on return (``>= deadline_ns``).
    """
    while True:
        now = time.monotonic_ns()
        remaining = deadline_ns - now
        if remaining <= 0:
            poll(0.0)  # late: still take in what arrived
            return now
        if remaining > spin_ns:
            poll((remaining - spin_ns) / 1e9)
        else:
            poll(0.0)


@dataclass(frozen=True)
class JitterStats:
    """Timing summary of one trial.

    Attributes
    ----------
    n : int
        Number of periods measured.
    median_period_error_s, p99_period_error_s, max_period_error_s : float
        Median, 99th percentile and maximum of ``|t_{k+1} - t_k - dt|`` (s).
    median_overrun_s, p99_overrun_s, max_overrun_s : float
        Same for the lateness ``t_k - deadline_k`` (s, >= 0).
    missed_deadlines : int
        Samples later than their deadline by more than the miss tolerance.
    """

    n: int
    median_period_error_s: float
    p99_period_error_s: float
    max_period_error_s: float
    median_overrun_s: float
    p99_overrun_s: float
    max_overrun_s: float
    missed_deadlines: int

    def as_dict(self) -> dict:
        """Plain dict (for JSON metadata)."""
        return asdict(self)

    def __str__(self) -> str:
        return (f"{self.n} periods: period error median {self.median_period_error_s * 1e6:.0f} us, "
                f"p99 {self.p99_period_error_s * 1e6:.0f} us, max {self.max_period_error_s * 1e6:.0f} us; "
                f"overrun p99 {self.p99_overrun_s * 1e6:.0f} us; {self.missed_deadlines} missed deadlines")


def jitter_stats(t_ns, deadline_ns, dt: float, miss_tolerance: float) -> JitterStats:
    """Compute :class:`JitterStats` from actual and planned sample times.

    Parameters
    ----------
    t_ns, deadline_ns : array_like of int
        Actual (``time.monotonic_ns()``) and planned sample times, same length.
    dt : float
        Nominal period (s).
    miss_tolerance : float
        A sample later than its deadline by more than this (s) is a missed deadline.

    Returns
    -------
    JitterStats
    """
    t = np.asarray(t_ns, dtype=np.int64)
    d = np.asarray(deadline_ns, dtype=np.int64)
    if t.shape != d.shape or t.ndim != 1:
        raise ValueError(f"t_ns and deadline_ns must be 1-D of equal length, got {t.shape} and {d.shape}")
    over = np.maximum(t - d, 0) / 1e9
    err = np.abs(np.diff(t) / 1e9 - dt) if t.size > 1 else np.zeros(0)

    def q(x, p):
        return float(np.percentile(x, p)) if x.size else 0.0

    return JitterStats(
        n=int(err.size),
        median_period_error_s=q(err, 50), p99_period_error_s=q(err, 99),
        max_period_error_s=float(err.max()) if err.size else 0.0,
        median_overrun_s=q(over, 50), p99_overrun_s=q(over, 99),
        max_overrun_s=float(over.max()) if over.size else 0.0,
        missed_deadlines=int((over > miss_tolerance).sum()),
    )


RECORD_COLUMNS = (
    "t", "u", "phi", "k", "t_host", "overrun", "meas_age", "echo_age", "p1", "p2",
    "status", "state", "meas_seq", "cmd_seq", "echo_lag", "limited",
)
"""Columns of a rig trial recording, one row per sample k (all finite).

``t`` nominal time k*dt (s); ``k`` the sample index (exact integer); ``u`` command applied on [t_k, t_{k+1}) after
clipping and rate limiting (bar; on the last row of a trial, the value the
embedded side then holds: the last command, or 0 after a safe stop); ``phi``
angle phi_k (rad); ``t_host`` host monotonic time of the sample relative to
t_0 (s); ``overrun`` lateness behind the deadline (s); ``meas_age`` age of the
measurement when used (s, since its arrival); ``echo_age`` upper bound on its age
from the command it echoes (s since that command was sent; -1 before the first
echo); ``p1``, ``p2`` measured pressures (bar); ``status``,
``state`` the embedded status word and state; ``meas_seq`` the measurement's
sequence number counted from the trial's first one; ``cmd_seq`` the host
command sequence number sent at this sample counted from the trial's first
(-1: none sent, e.g. last row or safe stop); ``echo_lag`` how many host
commands the embedded side was behind when it sent this measurement (0: it
had applied the latest one); ``limited`` 1 if the controller's request was
clipped or rate limited (or was not finite), else 0.
"""

RECORD_UNITS = {
    "t": "s", "u": "bar", "phi": "rad", "k": "count", "t_host": "s", "overrun": "s", "meas_age": "s",
    "echo_age": "s", "p1": "bar",
    "p2": "bar", "status": "bitfield", "state": "enum", "meas_seq": "count", "cmd_seq": "count",
    "echo_lag": "count", "limited": "bool",
}
"""Unit of each of :data:`RECORD_COLUMNS` (``meta["units"]`` of the recordings)."""


class TrialRecorder:
    """Record each rig trial to disk while it runs, as :mod:`anodec.data` recordings.

    Each recorder is one session and writes into a new folder
    ``directory / "session_<UTC time>[_n]"`` (:attr:`directory`), so a second
    session on the same ``directory`` never touches the first one's files. Trial
    ``i`` goes to ``<session folder> / f"{prefix}{i:03d}"`` (``.csv`` + ``.json``)
    unless :meth:`name_next` sets a name; an existing stem is refused. Rows stream through
    :class:`anodec.data.RecordingWriter` (flushed to ``<stem>.partial.csv`` on
    every row); :meth:`finish` saves the recording atomically, ``interrupted``
    False, or True with ``interrupt_reason``. After a hard crash (power, SIGKILL)
    ``anodec.data.RecordingWriter.recover(stem)`` turns the partial file into an
    interrupted recording.

    Parameters
    ----------
    directory : str or Path
        Parent of the session folders; created if missing.
    prefix : str
        File name prefix.
    meta : mapping, optional
        Metadata added to every trial.

    Attributes
    ----------
    root : Path
        ``directory`` as given.
    directory : Path
        This session's folder (new, empty at construction).
    paths : list of Path
        CSV paths of the trials saved so far.
    dropped : int
        Rows the recording format refused (a non-finite or out-of-range angle at a
        safe stop: the value is quoted in ``interrupt_reason`` instead).
    """

    def __init__(self, directory: str | os.PathLike, prefix: str = "trial_", meta: Mapping | None = None) -> None:
        import datetime as _dt

        self.root = Path(directory)
        self.root.mkdir(parents=True, exist_ok=True)
        base = "session_" + _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        for n in range(1, 10_000):
            folder = self.root / (base if n == 1 else f"{base}_{n}")
            try:
                folder.mkdir()
                break
            except FileExistsError:
                continue
        else:  # pragma: no cover
            raise RecordingError(f"{self.root}: no free session folder name for {base}")
        self.directory = folder
        self.prefix = prefix
        self.meta = dict(meta or {})
        self.index = 0
        self.paths: list[Path] = []
        self.dropped = 0
        self._next_name: str | None = None
        self._next_meta: dict = {}
        self._writer = None
        self.current: Path | None = None

    def name_next(self, name: str, meta: Mapping | None = None) -> None:
        """Set the file stem and extra metadata of the next trial."""
        self._next_name, self._next_meta = str(name), dict(meta or {})

    @property
    def active(self) -> bool:
        """Whether a trial is open."""
        return self._writer is not None

    def begin(self, meta: Mapping) -> Path:
        """Open a new trial; returns the stem of its files."""
        if self._writer is not None:
            self.finish(interrupted=True, reason="superseded by a new trial before it was finished")
        name = self._next_name or f"{self.prefix}{self.index:03d}"
        stem = self.directory / name
        full = {**self.meta, **self._next_meta, **meta, "trial_index": self.index,
                "units": dict(RECORD_UNITS)}
        self._next_name, self._next_meta = None, {}
        self._writer = RecordingWriter(stem, RECORD_COLUMNS, full, flush_every=1)
        self._dropped_notes: list[str] = []
        self.index += 1
        self.current = stem
        return stem

    def append(self, row: Mapping[str, float]) -> bool:
        """Write one sample row (keys :data:`RECORD_COLUMNS`); False if the format refused it."""
        if self._writer is None:
            return False
        try:
            self._writer.append(**{c: row[c] for c in RECORD_COLUMNS})
        except RecordingError as exc:
            self.dropped += 1
            if len(self._dropped_notes) < 5:
                self._dropped_notes.append(str(exc))
            return False
        return True

    def finish(self, interrupted: bool = False, reason: str | None = None, meta: Mapping | None = None) -> Path | None:
        """Save the open trial (no-op if none); returns its CSV path (None if it had no row)."""
        if self._writer is None:
            return None
        writer, self._writer = self._writer, None
        writer.meta.update(dict(meta or {}))
        if self._dropped_notes:
            writer.meta["dropped_rows"] = list(self._dropped_notes)
        path = writer.close(interrupted=bool(interrupted), reason=reason)
        if path is not None:
            self.paths.append(Path(path))
        return path

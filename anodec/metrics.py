"""Tracking metrics: RMSE, and the step-response metrics of a closed-loop trial.

:func:`step_metrics` / :func:`trial_metrics` give overshoot, 10-90 % rise time,
settling time (2 % band of the step size by default), steady-state error, IAE and
RMSE of one trial, per constant segment of its reference (a step has one, a
double step two); a spline reference gets RMSE and IAE only. :func:`family_metrics`
averages them per reference family.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["rmse_deg", "rmse_in_unit", "format_rmse", "mean_std", "FAMILIES", "StepMetrics", "TrialMetrics",
           "FamilyMetrics", "classify_reference", "step_metrics", "trial_metrics", "family_metrics"]

#: unit names treated as radians (reported in degrees)
RADIAN_UNITS = ("rad", "radian", "radians")


def rmse_deg(phi, reference) -> float:
    """Root-mean-square tracking error in degrees.

    Parameters
    ----------
    phi, reference : array_like
        Measured and reference angles (rad), same shape.

    Returns
    -------
    float
        ``sqrt(mean((phi - reference)^2))`` converted to degrees.
    """
    phi, reference = np.asarray(phi, float), np.asarray(reference, float)
    if phi.shape != reference.shape:
        raise ValueError(f"phi {phi.shape} and reference {reference.shape} must have the same shape")
    if phi.size == 0:
        raise ValueError("rmse_deg needs at least one sample")
    return float(np.degrees(np.sqrt(np.mean((phi - reference) ** 2))))


def rmse_in_unit(y, reference, unit: str) -> tuple[float, str]:
    """Root-mean-square tracking error in the plant's output unit.

    Radians are reported in degrees (as :func:`rmse_deg`); every other unit
    as it is (a plant logged in mm gives mm).

    Parameters
    ----------
    y, reference : array_like
        Measured output and reference, same shape, in ``unit``.
    unit : str
        Unit of ``y`` (e.g. ``recording.meta["units"]["phi"]``).

    Returns
    -------
    value : float
    unit : str
        ``"deg"`` for radians, else ``unit``.
    """
    y, reference = np.asarray(y, float), np.asarray(reference, float)
    if y.shape != reference.shape:
        raise ValueError(f"y {y.shape} and reference {reference.shape} must have the same shape")
    if y.size == 0:
        raise ValueError("rmse_in_unit needs at least one sample")
    if not isinstance(unit, str):
        raise TypeError(f"unit must be a string such as 'rad' or 'mm', got {unit!r}")
    value = float(np.sqrt(np.mean((y - reference) ** 2)))
    if unit.strip().lower() in RADIAN_UNITS:
        return float(np.degrees(value)), "deg"
    return value, unit


def format_rmse(y, reference, unit: str, digits: int = 2) -> str:
    """``"RMSE 1.23 deg"`` / ``"RMSE 0.45 mm"``: :func:`rmse_in_unit` as text."""
    value, shown = rmse_in_unit(y, reference, unit)
    return f"RMSE {value:.{digits}f} {shown}".rstrip()


def mean_std(values) -> tuple[float, float]:
    """Mean and standard deviation (``ddof=0``, as NumPy) over a set of RMSEs.

    Parameters
    ----------
    values : array_like
        One value per reference.

    Returns
    -------
    mean, std : float
    """
    values = np.asarray(values, float).ravel()
    if values.size == 0:
        raise ValueError("mean_std needs at least one value")
    return float(values.mean()), float(values.std())


# ---------------------------------------------------------------------------
# step-response metrics

#: the reference families of :func:`classify_reference` (the paper's: ``step``, ``double_step``, ``spline``)
FAMILIES = ("step", "double_step", "steps", "spline")


@dataclass(frozen=True)
class StepMetrics:
    """The response to one constant segment of a reference.

    All times are from the segment's first sample; levels and errors are in the
    signal's own unit (rad for an angle).

    Attributes
    ----------
    start : float
        Time of the segment's first sample (s).
    level : float
        The reference there.
    size : float
        The step ``level - y0`` with ``y0`` the measurement at the segment's first
        sample (for the first segment: the start state, not a previous reference).
    overshoot_pct : float
        ``100 max(0, max_k sign(size) (y_k - level)) / |size|`` over the segment.
    rise_time_s : float
        10-90 % rise time: from the first sample where ``sign(size) (y - y0)``
        reaches ``0.1 |size|`` to the first where it reaches ``0.9 |size|``;
        NaN if the 90 % level is never reached within the segment.
    settling_time_s : float
        Time after which ``|y - level| <= band |size|`` until the segment's end
        (the first sample after the last one outside the band); NaN if the last
        sample is still outside (not settled).
    steady_state_error : float
        Mean of ``level - y`` over the segment's last ``tail`` fraction.
    iae : float
        Integral of ``|level - y|`` over the segment (unit times s), rectangle rule.
    """

    start: float
    level: float
    size: float
    overshoot_pct: float
    rise_time_s: float
    settling_time_s: float
    steady_state_error: float
    iae: float


@dataclass(frozen=True)
class TrialMetrics:
    """Tracking metrics of one closed-loop trial (:func:`trial_metrics`).

    For a piecewise-constant reference (``family`` ``"step"``, ``"double_step"``,
    ``"steps"``) the step metrics summarise :attr:`steps`: the largest overshoot,
    rise and settling time over the segments (NaN if any segment never rose or
    settled) and the last segment's steady-state error. For a ``"spline"`` (a
    reference that is not piecewise constant) there are no step segments:
    :attr:`steps` is empty and the step metrics are NaN; only ``rmse`` and
    ``iae`` apply.

    Attributes
    ----------
    family : str
        One of :data:`FAMILIES`.
    rmse : float
        Root-mean-square of ``reference - y`` over the trial (signal unit).
    iae : float
        Integral of ``|reference - y|`` over the trial (signal unit times s).
    overshoot_pct, rise_time_s, settling_time_s, steady_state_error : float
        As described above.
    band : float
        The settling band, a fraction of each step's size.
    steps : tuple of StepMetrics
        One per constant segment, in time order.
    """

    family: str
    rmse: float
    iae: float
    overshoot_pct: float
    rise_time_s: float
    settling_time_s: float
    steady_state_error: float
    band: float
    steps: tuple[StepMetrics, ...] = ()


@dataclass(frozen=True)
class FamilyMetrics:
    """Means of :class:`TrialMetrics` over the trials of one family (:func:`family_metrics`).

    ``rmse``, ``iae`` and ``overshoot_pct`` are means over all ``n_trials``;
    ``rise_time_s`` and ``settling_time_s`` over the ``n_rose`` / ``n_settled``
    trials where they are defined (NaN if none), ``abs_steady_state_error`` the mean
    of ``|steady_state_error|`` over the trials that have one (not the splines).
    """

    family: str
    n_trials: int
    rmse: float
    iae: float
    overshoot_pct: float
    rise_time_s: float
    settling_time_s: float
    abs_steady_state_error: float
    n_rose: int
    n_settled: int


def _segments(reference: np.ndarray, atol: float) -> list[tuple[int, int]] | None:
    """``[(start, stop), ...]`` of the constant pieces of ``reference``; None if it is not piecewise constant."""
    changes = np.flatnonzero(np.abs(np.diff(reference)) > atol) + 1
    bounds = [0, *changes.tolist(), reference.size]
    pieces = list(zip(bounds[:-1], bounds[1:]))
    if any(stop - start < 2 for start, stop in pieces):  # a change every sample or two: a smooth signal
        return None
    return pieces


def classify_reference(reference, *, atol: float = 1e-9) -> str:
    """The family of a reference: ``"step"`` (constant), ``"double_step"`` (two constant pieces),
    ``"steps"`` (more) or ``"spline"`` (not piecewise constant, e.g. :func:`~anodec.signals.spline_reference`).

    A piece must last at least 2 samples; values closer than ``atol`` count as equal.

    Examples
    --------
    >>> classify_reference([0.2, 0.2, 0.5, 0.5])
    'double_step'
    """
    ref = np.asarray(reference, float)
    if ref.ndim != 1 or ref.size < 2:
        raise ValueError(f"reference must be a 1-D array of at least 2 samples, got shape {ref.shape}")
    pieces = _segments(ref, atol)
    if pieces is None:
        return "spline"
    return {1: "step", 2: "double_step"}.get(len(pieces), "steps")


def _step(t: np.ndarray, y: np.ndarray, level: float, dt: float, band: float, tail: float) -> StepMetrics:
    size = level - float(y[0])
    err = level - y
    iae = float(np.sum(np.abs(err)) * dt)
    ess = float(np.mean(err[-max(1, int(math.ceil(tail * y.size))):]))
    if abs(size) <= 1e-12 * max(1.0, abs(level)):  # no step: only the errors apply
        return StepMetrics(float(t[0]), level, size, math.nan, math.nan, math.nan, ess, iae)
    s, mag = math.copysign(1.0, size), abs(size)
    progress = s * (y - y[0])
    overshoot = 100.0 * max(0.0, float(np.max(s * (y - level)))) / mag
    hit10, hit90 = np.flatnonzero(progress >= 0.1 * mag), np.flatnonzero(progress >= 0.9 * mag)
    rise = float(t[hit90[0]] - t[hit10[0]]) if hit90.size else math.nan
    outside = np.flatnonzero(np.abs(err) > band * mag)
    if not outside.size:
        settle = 0.0
    elif outside[-1] == y.size - 1:
        settle = math.nan
    else:
        settle = float(t[outside[-1] + 1] - t[0])
    return StepMetrics(float(t[0]), level, size, overshoot, rise, settle, ess, iae)


def step_metrics(t, y, reference, *, band: float = 0.02, tail: float = 0.1, family: str | None = None,
                 atol: float = 1e-9) -> TrialMetrics:
    """Tracking metrics of a response ``y`` to ``reference`` sampled at times ``t``.

    Parameters
    ----------
    t, y, reference : array_like
        Sample times (s, uniformly spaced), the measured output and the reference,
        1-D and of one length (at least 2 samples).
    band : float
        Settling band as a fraction of each step's size (default 2 %).
    tail : float
        Fraction of each segment, at its end, over which the steady-state error is averaged (default 10 %).
    family : str, optional
        Force a family (one of :data:`FAMILIES`); default :func:`classify_reference`.
        ``"spline"`` gives NaN step metrics even for a piecewise-constant reference.
    atol : float
        Reference changes up to ``atol`` do not start a new segment.

    Returns
    -------
    TrialMetrics

    Examples
    --------
    A first-order response ``1 - exp(-t / tau)`` rises (10-90 %) in ``ln(9) tau``:

    >>> t = np.arange(0, 5, 1e-4)
    >>> m = step_metrics(t, 1 - np.exp(-t / 0.5), np.ones_like(t))
    >>> round(m.rise_time_s / (np.log(9) * 0.5), 3)
    1.0
    """
    t, y, ref = (np.asarray(a, float) for a in (t, y, reference))
    if not (t.ndim == y.ndim == ref.ndim == 1) or not (t.shape == y.shape == ref.shape) or t.size < 2:
        raise ValueError(f"t, y and reference must be 1-D arrays of one length >= 2, got shapes {t.shape}, {y.shape}, {ref.shape}")
    for name, a in (("t", t), ("y", y), ("reference", ref)):
        if not np.isfinite(a).all():
            raise ValueError(f"{name} contains NaN or inf (first at sample {int(np.argmax(~np.isfinite(a)))})")
    dt = float(t[1] - t[0])
    if not dt > 0 or not np.allclose(np.diff(t), dt, rtol=1e-6, atol=1e-12):
        raise ValueError("t must be uniformly spaced and increasing")
    if not (math.isfinite(band) and 0 < band < 1) or not (math.isfinite(tail) and 0 < tail <= 1):
        raise ValueError(f"band must be in (0, 1) and tail in (0, 1], got band={band!r}, tail={tail!r}")
    if family is not None and family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    err = ref - y
    rmse, iae = float(np.sqrt(np.mean(err**2))), float(np.sum(np.abs(err)) * dt)
    pieces = None if family == "spline" else _segments(ref, atol)
    if pieces is None:
        return TrialMetrics("spline", rmse, iae, math.nan, math.nan, math.nan, math.nan, band)
    steps = tuple(_step(t[a:b], y[a:b], float(ref[a]), dt, band, tail) for a, b in pieces)
    sized = [s for s in steps if not math.isnan(s.overshoot_pct)]

    def worst(name: str) -> float:
        values = [getattr(s, name) for s in sized]
        return max(values) if values and not any(math.isnan(v) for v in values) else math.nan

    return TrialMetrics(family or classify_reference(ref, atol=atol), rmse, iae, worst("overshoot_pct"),
                        worst("rise_time_s"), worst("settling_time_s"), steps[-1].steady_state_error, band, steps)


def trial_metrics(trial, **kwargs) -> TrialMetrics:
    """:func:`step_metrics` of a closed-loop :class:`~anodec.Trial` (its ``t``, ``phi``, ``reference``).

    ``kwargs`` go to :func:`step_metrics` (``band``, ``tail``, ``family``, ``atol``).
    """
    if getattr(trial, "reference", None) is None:
        raise ValueError("this trial has no reference (an open-loop probing trial); metrics need a closed-loop trial")
    return step_metrics(trial.t, trial.phi, trial.reference, **kwargs)


def family_metrics(metrics) -> dict[str, FamilyMetrics]:
    """Group :class:`TrialMetrics` by family and average them (see :class:`FamilyMetrics`).

    Parameters
    ----------
    metrics : iterable of TrialMetrics

    Returns
    -------
    dict of str to FamilyMetrics
        In the order families first appear.
    """
    groups: dict[str, list[TrialMetrics]] = {}
    for m in metrics:
        if not isinstance(m, TrialMetrics):
            raise TypeError(f"family_metrics takes TrialMetrics (from trial_metrics), got {type(m).__name__}")
        groups.setdefault(m.family, []).append(m)
    if not groups:
        raise ValueError("family_metrics needs at least one TrialMetrics")

    def mean(values) -> float:
        values = [v for v in values if not math.isnan(v)]
        return float(np.mean(values)) if values else math.nan

    out = {}
    for family, ms in groups.items():
        out[family] = FamilyMetrics(
            family, len(ms), mean(m.rmse for m in ms), mean(m.iae for m in ms), mean(m.overshoot_pct for m in ms),
            mean(m.rise_time_s for m in ms), mean(m.settling_time_s for m in ms),
            mean(abs(m.steady_state_error) for m in ms),
            sum(not math.isnan(m.rise_time_s) for m in ms), sum(not math.isnan(m.settling_time_s) for m in ms))
    return out

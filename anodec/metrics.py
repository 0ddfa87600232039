"""Tracking metrics."""

from __future__ import annotations

import numpy as np

__all__ = ["rmse_deg", "rmse_in_unit", "format_rmse", "mean_std"]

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

"""Tracking metrics."""

from __future__ import annotations

import numpy as np

__all__ = ["rmse_deg", "mean_std"]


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

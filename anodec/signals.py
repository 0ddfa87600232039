"""Input and reference signals.

Probing inputs follow Algorithm 1 of the paper (``generateSinusoidal`` and
``drawSpline``). Evaluation references are constant steps, double steps and
cubic splines (the building blocks; the paper's seeded draws of them are
:func:`anodec.paper.datasets.reference_signal`). Every random draw takes an explicit ``seed`` (or a
:class:`numpy.random.Generator`); nothing touches a global RNG.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.interpolate import CubicSpline

__all__ = [
    "time_grid",
    "sinusoid",
    "draw_spline",
    "probing_inputs",
    "step_reference",
    "double_step_reference",
    "spline_reference",
    "evaluation_references",
]

SeedLike = int | np.random.Generator


def _rng(seed: SeedLike) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(np.random.SeedSequence(int(seed)))


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _check_range(lo_name: str, lo: float, hi_name: str, hi: float) -> tuple[float, float]:
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo >= hi:
        raise ValueError(f"{lo_name} must be < {hi_name} (both finite), got {lo_name}={lo!r}, {hi_name}={hi!r}")
    return lo, hi


def time_grid(duration: float, dt: float = 0.01) -> np.ndarray:
    """Sample times ``range(0, duration, dt)`` as in Algorithm 1.

    Parameters
    ----------
    duration : float
        Trial length ``T`` in seconds.
    dt : float
        Sample period in seconds.

    Returns
    -------
    numpy.ndarray
        ``N = round(duration / dt)`` times ``k * dt``.
    """
    duration = _check_positive("duration", duration)
    dt = _check_positive("dt", dt)
    n = int(round(duration / dt))
    if n < 2:
        raise ValueError(f"duration/dt must give at least 2 samples, got duration={duration}, dt={dt}")
    return np.arange(n) * dt


def sinusoid(duration: float, frequency: int, dt: float = 0.01) -> np.ndarray:
    """``generateSinusoidal`` of Algorithm 1: ``sin(w t) * sqrt(w) / 2`` with ``w = 2 pi f``.

    Parameters
    ----------
    duration : float
        Trial length in seconds.
    frequency : int
        Frequency ``f`` in Hz, a positive integer as in the paper.
    dt : float
        Sample period in seconds.

    Returns
    -------
    numpy.ndarray
        The input samples (bar).
    """
    if int(frequency) != frequency or frequency <= 0:
        raise ValueError(f"frequency must be a positive integer (Hz), got {frequency!r}")
    t = time_grid(duration, dt)
    omega = 2.0 * np.pi * frequency
    return np.sin(omega * t) * np.sqrt(omega) / 2.0


def draw_spline(
    duration: float,
    seed: SeedLike,
    *,
    dt: float = 0.01,
    knot_dt_min: float = 0.2,
    knot_dt_max: float = 1.0,
    u_min: float = -6.0,
    u_max: float = 6.0,
) -> np.ndarray:
    """``drawSpline`` of Algorithm 1: a random cubic spline through random knots.

    Knots start at ``(0, 0)``. Each next knot lies ``U(knot_dt_min, knot_dt_max)``
    later; by a coin flip it repeats the last value or draws ``U(u_min, u_max)``.
    The knots are interpolated by a not-a-knot cubic spline and clipped to
    ``[u_min, u_max]`` (a cubic can overshoot between knots).

    Parameters
    ----------
    duration : float
        Trial length ``T`` in seconds.
    seed : int or numpy.random.Generator
        Seed of the draw.
    dt : float
        Sample period in seconds.
    knot_dt_min, knot_dt_max : float
        Range of the knot spacing ``Delta t`` in seconds.
    u_min, u_max : float
        Range of the knot values.

    Returns
    -------
    numpy.ndarray
        The input samples on ``time_grid(duration, dt)``.
    """
    knot_dt_min, knot_dt_max = _check_range("knot_dt_min", knot_dt_min, "knot_dt_max", knot_dt_max)
    _check_positive("knot_dt_min", knot_dt_min)
    u_min, u_max = _check_range("u_min", u_min, "u_max", u_max)
    rng = _rng(seed)
    t = time_grid(duration, dt)
    ts, us = [0.0], [0.0]
    while ts[-1] < duration:
        ts.append(ts[-1] + rng.uniform(knot_dt_min, knot_dt_max))
        new_value = rng.uniform(u_min, u_max)
        us.append(us[-1] if rng.random() < 0.5 else new_value)
    return np.clip(CubicSpline(ts, us)(t), u_min, u_max)


def probing_inputs(
    n_trials: int = 6,
    duration: float = 5.0,
    dt: float = 0.01,
    u_min: float = -6.0,
    u_max: float = 6.0,
    seed: SeedLike = 0,
    *,
    frequencies: Sequence[int] = (1, 2),
    knot_dt_min: float = 0.2,
    knot_dt_max: float = 1.0,
) -> np.ndarray:
    """The probing inputs of the paper's data collection.

    The first ``len(frequencies)`` trials are sinusoids of Algorithm 1, the
    rest random splines; the last trial is the validation trial.

    Parameters
    ----------
    n_trials : int
        Number of trials (6 in the paper: 5 for training, 1 for validation).
    duration : float
        Length of each trial in seconds (5 s for Setup 1, 8 s for Setup 2).
    dt : float
        Sample period in seconds.
    u_min, u_max : float
        Feasible input range.
    seed : int or numpy.random.Generator
        Seed of the spline draws.
    frequencies : sequence of int
        Frequencies (Hz) of the sinusoid trials, at most ``n_trials - 1``.
    knot_dt_min, knot_dt_max : float
        Knot spacing of the spline trials.

    Returns
    -------
    numpy.ndarray
        Array ``(n_trials, N)`` of inputs, clipped to ``[u_min, u_max]``.
    """
    if int(n_trials) != n_trials or n_trials < 2:
        raise ValueError(f"n_trials must be an integer >= 2 (training + validation), got {n_trials!r}")
    if len(frequencies) > n_trials - 1:
        raise ValueError(f"at most n_trials-1={n_trials - 1} sinusoid frequencies, got {list(frequencies)}")
    u_min, u_max = _check_range("u_min", u_min, "u_max", u_max)
    rng = _rng(seed)
    trials = [np.clip(sinusoid(duration, f, dt), u_min, u_max) for f in frequencies]
    while len(trials) < n_trials:
        trials.append(
            draw_spline(duration, rng, dt=dt, knot_dt_min=knot_dt_min, knot_dt_max=knot_dt_max, u_min=u_min, u_max=u_max)
        )
    return np.stack(trials)


def step_reference(n_samples: int, level: float) -> np.ndarray:
    """A constant reference (the "step" from the saturated start state).

    Parameters
    ----------
    n_samples : int
        Number of samples.
    level : float
        Reference angle (rad).

    Returns
    -------
    numpy.ndarray
    """
    return np.full(int(n_samples), float(level))


def double_step_reference(n_samples: int, first: float, second: float, switch_index: int) -> np.ndarray:
    """A reference that holds ``first`` and switches to ``second`` at ``switch_index``.

    Parameters
    ----------
    n_samples : int
        Number of samples.
    first, second : float
        The two levels (rad).
    switch_index : int
        First sample of the second level, ``0 < switch_index < n_samples``.

    Returns
    -------
    numpy.ndarray
    """
    if not 0 < switch_index < n_samples:
        raise ValueError(f"switch_index must be in (0, {n_samples}), got {switch_index!r}")
    ref = np.full(int(n_samples), float(first))
    ref[int(switch_index) :] = float(second)
    return ref


def spline_reference(t: np.ndarray, knot_times: Sequence[float], knot_values: Sequence[float]) -> np.ndarray:
    """A clamped cubic spline through knots (zero slope at both ends).

    Parameters
    ----------
    t : numpy.ndarray
        Sample times (s).
    knot_times, knot_values : sequence of float
        Strictly increasing knot times covering ``t`` and the values there.

    Returns
    -------
    numpy.ndarray
    """
    return CubicSpline(np.asarray(knot_times, float), np.asarray(knot_values, float), bc_type="clamped")(t)


def evaluation_references(n: int, duration: float, dt: float, phi_min: float, phi_max: float,
                          seed: int) -> list[tuple[str, np.ndarray]]:
    """``n`` seeded references inside the middle 80 % of ``[phi_min, phi_max]``: steps, double steps and splines in turn.

    The references of ``anodec design`` / ``anodec evaluate`` and of :func:`anodec.report`.

    Parameters
    ----------
    n : int
        Number of references.
    duration, dt : float
        Length and sample period (s).
    phi_min, phi_max : float
        The rig's angle range.
    seed : int
        Seed of the draw (``numpy.random.default_rng([seed, 1013])``).

    Returns
    -------
    list of (str, numpy.ndarray)
        ``("step_00", ref), ("double_step_01", ref), ("spline_02", ref), ...``; a
        double step switches at its middle sample, a spline runs through 5 evenly spaced knots.
    """
    rng = np.random.default_rng([seed, 1013])
    span = phi_max - phi_min
    lo, hi = phi_min + 0.1 * span, phi_max - 0.1 * span
    samples = int(round(duration / dt))
    t = np.arange(samples) * dt
    out = []
    for i in range(n):
        kind = ("step", "double_step", "spline")[i % 3]
        if kind == "step":
            ref = step_reference(samples, rng.uniform(lo, hi))
        elif kind == "double_step":
            ref = double_step_reference(samples, rng.uniform(lo, hi), rng.uniform(lo, hi), samples // 2)
        else:
            knots = np.linspace(0.0, t[-1], 5)
            ref = spline_reference(t, knots, rng.uniform(lo, hi, size=knots.size))
        out.append((f"{kind}_{i:02d}", ref))
    return out

"""The paper's two setups: every per-setup constant of the reproduction, in one table.

Setup 1 is the horizontal arm, Setup 2 the vertical arm with 0.6 kg at 0.25 m
(Bachhuber et al., Sec. V). Everything here is specific to the paper; the
library proper (:mod:`anodec` core, :mod:`anodec.plants`, :mod:`anodec.rig`)
does not import it.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from ..controllers import PID

__all__ = [
    "SETUPS",
    "SETUP_NAMES",
    "DT",
    "TRIAL_DURATION",
    "N_PROBING_TRIALS",
    "TWIN_SEED",
    "PROBE_SEED",
    "SIM_EPOCH",
    "EVAL_TRIAL_BASE",
    "RIG_LIMITS",
    "BASELINE_PI",
    "RefFamily",
    "REFERENCE_FAMILIES",
    "FAMILY_NAMES",
    "PAPER_TABLE1",
    "PAPER",
    "check_setup",
    "baseline_pid",
    "rig_limits",
]

#: the paper's setups
SETUPS = (1, 2)
SETUP_NAMES = {1: "Setup 1 (horizontal)", 2: "Setup 2 (vertical, 0.6 kg at 0.25 m)"}
#: sample period (s): the paper's 100 Hz loop
DT = 0.01
#: trial length per setup in seconds (paper: 5 s; Setup 2 8 s, Sec. V-E)
TRIAL_DURATION = {1: 5.0, 2: 8.0}
#: probing trials per setup (paper Algorithm 1: 2 sinusoids + 4 splines; the last validates)
N_PROBING_TRIALS = 6
#: seed of the twin that produced the probing data
TWIN_SEED = 0
#: seed of ``signals.probing_inputs`` per setup: 0, the seed ``design(twin, recipe="paper", seed=0)`` probes with
PROBE_SEED = {1: 0, 2: 0}
#: fixed, documented start time of simulated recordings (bit-for-bit regeneration)
SIM_EPOCH = "2025-01-01T00:00:00Z"
#: noise-stream index of the first evaluation trial (probing trials use 0-5)
EVAL_TRIAL_BASE = 1000
#: rig attributes per setup (100 Hz, u in [-6, 6] bar, phi in [-1, 1] rad), e.g. ``UdpRig(**RIG_LIMITS[1])``
RIG_LIMITS: dict[int, dict[str, float]] = {
    1: dict(dt=0.01, u_min=-6.0, u_max=6.0, phi_min=-1.0, phi_max=1.0),
    2: dict(dt=0.01, u_min=-6.0, u_max=6.0, phi_min=-1.0, phi_max=1.0),
}
#: the paper's PI baseline gains (output clipped to the rig's [-6, 6] bar)
BASELINE_PI = dict(kp=2.0, ki=30.0, kd=0.0)


@dataclass(frozen=True)
class RefFamily:
    """Definition of one evaluation-reference family of one setup.

    Attributes
    ----------
    name : {"step", "double_step", "spline"}
    count : int
        Number of references (paper Table I, N).
    first : tuple of float
        ``U(lo, hi)`` of the (first) level, rad; for splines the value of the
        first knot at t = 0 as ``(v, v)``.
    second : tuple of float
        ``U(lo, hi)`` of the second level (double step) or of the later knots (spline).
    switch : tuple of float
        Double step: switch time as ``U(lo, hi)`` fraction of the trial.
        Spline: knot spacing ``U(lo, hi)`` in seconds.
    clip : tuple of float
        The reference is clipped to this range (rad).
    strata : tuple of (lo, hi), optional
        Stratified levels: reference ``i`` draws its (first) level from
        ``strata[i % len(strata)]`` instead of ``first`` (variance reduction
        for N = 2: one step into each half of the range).
    """

    name: str
    count: int
    first: tuple[float, float]
    second: tuple[float, float] = (0.0, 0.0)
    switch: tuple[float, float] = (0.3, 0.7)
    clip: tuple[float, float] = (-0.9, 0.9)
    strata: tuple[tuple[float, float], ...] | None = None


#: evaluation-reference definitions per setup (see docs/twin.md for the reasoning)
REFERENCE_FAMILIES: dict[int, tuple[RefFamily, ...]] = {
    1: (
        RefFamily("step", 2, first=(-0.9, 0.9), strata=((-0.9, 0.0), (0.0, 0.9))),
        RefFamily("double_step", 2, first=(-0.9, 0.9), second=(-0.9, 0.9), switch=(0.3, 0.7)),
        RefFamily("spline", 12, first=(0.9, 0.9), second=(-0.75, 0.75), switch=(0.5, 1.5)),
    ),
    2: (
        RefFamily("step", 2, first=(0.25, 0.75), clip=(-0.9, 0.85), strata=((0.25, 0.5), (0.5, 0.75))),
        RefFamily("double_step", 2, first=(0.25, 0.75), second=(-0.75, 0.75), switch=(0.3, 0.7), clip=(-0.9, 0.85)),
        RefFamily("spline", 4, first=(0.8, 0.8), second=(0.25, 0.75), switch=(0.5, 1.5), clip=(-0.9, 0.85)),
    ),
}
FAMILY_NAMES = {"step": "Steps", "double_step": "Double Steps", "spline": "Cubic Splines"}

#: Table I of the paper (RMSE in degrees, mean and std), for side-by-side comparison.
PAPER_TABLE1 = pd.DataFrame(
    [
        (1, "step", 2, 12.89, 6.14, 10.03, 4.93),
        (1, "double_step", 2, 12.86, 2.66, 11.08, 1.37),
        (1, "spline", 12, 10.01, 1.44, 4.48, 1.11),
        (2, "step", 2, 4.00, 0.45, 5.54, 0.53),
        (2, "double_step", 2, 9.50, 4.03, 6.81, 0.75),
        (2, "spline", 4, 4.56, 0.81, 5.01, 0.79),
    ],
    columns=["setup", "references", "n", "pid_mean", "pid_std", "anodec_mean", "anodec_std"],
)

#: the paper's other numbers that the notebooks show beside ours (section of the paper in the comment)
PAPER = {
    "probing_time_s": 30.0,  # Sec. III-A / V-C: 6 trials of 5 s of interaction with the PSA (Setup 1)
    "pid_tuning_time_s": 55.0,  # Sec. V-D: eleven manual-tuning trials of the PID
    "model_latent": 9, "model_parameters": 109, "model_steps": 50_000,  # Sec. III-B, IV
    "controller_latent": 5, "controller_parameters": 46, "controller_steps": 12_000,  # Sec. III-C, IV
    "setup1_references": 16, "setup1_anodec_wins": 16, "setup1_mean_reduction_pct": 45.9,  # Sec. V-E (Setup 1)
}


def check_setup(setup: int) -> int:
    """Return ``setup`` as an int; raise a clear ``ValueError`` unless it is 1 or 2."""
    if setup not in SETUPS:
        raise ValueError(f"setup must be 1 (horizontal) or 2 (vertical with load), got {setup!r}")
    return int(setup)


def baseline_pid() -> PID:
    """The paper's PI baseline: kp=2, ki=30, kd=0, output clipped to [-6, 6] bar."""
    return PID(kp=BASELINE_PI["kp"], ki=BASELINE_PI["ki"], kd=BASELINE_PI["kd"])


def rig_limits(setup: int) -> dict[str, float]:
    """``dt, u_min, u_max, phi_min, phi_max`` of ``setup``, e.g. for ``UdpRig(**rig_limits(1))``."""
    return dict(RIG_LIMITS[check_setup(setup)])

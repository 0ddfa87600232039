"""The plant suite of the control-quality scoreboard: a registry and the evaluation references.

Each entry of :data:`PLANTS` names a factory ``seed -> Rig``, the band of
angles the evaluation references stay in (inside what the plant can reach
and hold), the trial length and the plant class. :func:`evaluation_references`
draws the plant's 16 references (4 steps, 4 double steps, 8 cubic splines)
from a stream that only they use (tag ``"eval"``); the tuner
(:func:`anodec.tune_pid`) and the designs (:func:`anodec.design`) draw their
own signals from other streams.

``docs/plants.md`` is the table of the plants (dynamics, ranges, why hard).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..signals import double_step_reference, spline_reference, step_reference, time_grid

if TYPE_CHECKING:
    from ..protocols import Rig

__all__ = ["PlantSpec", "PLANTS", "plant_names", "make_plant", "evaluation_references", "REFERENCE_COUNTS", "paper_pi_fits"]

#: references per family and plant (16 in all)
REFERENCE_COUNTS = {"step": 4, "double_step": 4, "spline": 8}
_FAMILY_ID = {"step": 1, "double_step": 2, "spline": 3}
_EVAL_TAG = 0x6576_616C  # "eval"


def _plant_classes():
    """The twin and Plant B (imported on first use: they compile numba kernels)."""
    from .plant_b import BendingActuatorTwin
    from .twin import PneumaticArmTwin

    return PneumaticArmTwin, BendingActuatorTwin


def _twin(setup: int) -> Callable[[int], Rig]:
    def make(seed: int):
        return _plant_classes()[0](setup, seed)

    return make


def _plant_b(seed: int):
    return _plant_classes()[1](seed)


def _unstable(seed: int):
    from .unstable import InvertedPendulumRig

    return InvertedPendulumRig(seed)


def _deadtime(seed: int):
    from .deadtime import DeadTimeRig

    return DeadTimeRig(seed)


def _backlash(seed: int):
    from .backlash import BacklashRig

    return BacklashRig(seed)


def _resonant(seed: int):
    from .resonant import ResonantLinkRig

    return ResonantLinkRig(seed)


def _mujoco_elbow(seed: int):
    from .mujoco import tendon_elbow

    return tendon_elbow(seed)


@dataclass(frozen=True)
class PlantSpec:
    """One plant of the suite.

    Attributes
    ----------
    name : str
    factory : callable
        ``factory(seed) -> Rig``; the same seed gives the same plant and sensor noise.
    band : tuple of float
        ``(low, high)`` of the evaluation references (rad).
    duration : float
        Length of an evaluation trial, and of each ANODEC probing trial (s).
    kind : str
        The plant class (``twin``, ``unstable``, ``dead time`` ...).
    requires : str or None
        Optional package the plant needs (``"mujoco"``), else None.
    """

    name: str
    factory: Callable[[int], Rig]
    band: tuple[float, float]
    duration: float
    kind: str
    requires: str | None = None

    def available(self) -> bool:
        """Whether the optional package it needs is installed."""
        if self.requires is None:
            return True
        import importlib.util

        return importlib.util.find_spec(self.requires) is not None


#: the suite, by name
PLANTS: dict[str, PlantSpec] = {
    spec.name: spec
    for spec in (
        PlantSpec("twin_setup1", _twin(1), (-0.8, 0.8), 5.0, "twin (pneumatic, hysteresis)"),
        PlantSpec("twin_setup2", _twin(2), (-0.7, 0.7), 8.0, "twin (pneumatic, gravity load)"),
        PlantSpec("plant_b", _plant_b, (0.25, 1.25), 5.0, "soft bending actuator"),
        PlantSpec("unstable", _unstable, (-0.5, 0.5), 5.0, "open-loop unstable"),
        PlantSpec("dead_time", _deadtime, (-0.7, 0.7), 5.0, "dead time 80 ms"),
        PlantSpec("backlash", _backlash, (-0.7, 0.7), 5.0, "backlash (play hysteresis)"),
        PlantSpec("resonant", _resonant, (-0.7, 0.7), 5.0, "lightly damped 6 Hz resonance"),
        PlantSpec("mujoco_elbow", _mujoco_elbow, (0.2, 1.3), 5.0, "MuJoCo muscle-tendon elbow", requires="mujoco"),
    )
}


def plant_names(*, available_only: bool = False) -> list[str]:
    """Names of the suite's plants (optionally only those whose extras are installed)."""
    return [n for n, s in PLANTS.items() if s.available() or not available_only]


def _spec(name: str) -> PlantSpec:
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; known: {', '.join(PLANTS)}")
    return PLANTS[name]


def make_plant(name: str, seed: int = 0) -> Rig:
    """A fresh instance of plant ``name`` for ``seed``.

    Parameters
    ----------
    name : str
        A key of :data:`PLANTS`.
    seed : int
        Plant seed.

    Returns
    -------
    Rig
    """
    return _spec(name).factory(int(seed))


def evaluation_references(name: str) -> list[tuple[str, int, np.ndarray]]:
    """The 16 evaluation references of plant ``name``: ``(family, index, reference)``.

    Steps hold one level ``U(band)``; double steps switch between two levels
    at ``U(0.3, 0.7)`` of the trial; splines are clamped cubics through knots
    ``U(band)`` every ``U(0.5, 1.5)`` s, clipped to the band. Reference ``i``
    of a family uses ``default_rng([eval tag, crc32(name), family, i])``:
    the same for every seed and method, and no other draw uses that stream.

    Parameters
    ----------
    name : str
        A key of :data:`PLANTS`.

    Returns
    -------
    list of (str, int, numpy.ndarray)
    """
    spec = _spec(name)
    rig_dt = 0.01
    t = time_grid(spec.duration, rig_dt)
    n = t.size
    lo, hi = spec.band
    plant_id = zlib.crc32(name.encode())
    out = []
    for family, count in REFERENCE_COUNTS.items():
        for i in range(count):
            rng = np.random.default_rng([_EVAL_TAG, plant_id, _FAMILY_ID[family], i])
            if family == "step":
                # stratified: one level in each quarter of the band
                q = (hi - lo) / count
                ref = step_reference(n, rng.uniform(lo + i * q, lo + (i + 1) * q))
            elif family == "double_step":
                a, b = rng.uniform(lo, hi, size=2)
                switch = int(round(rng.uniform(0.3, 0.7) * n))
                ref = double_step_reference(n, a, b, switch)
            else:
                times, values = [0.0], [rng.uniform(lo, hi)]
                while times[-1] < t[-1]:
                    times.append(times[-1] + rng.uniform(0.5, 1.5))
                    values.append(rng.uniform(lo, hi))
                ref = np.clip(spline_reference(t, times, values), lo, hi)
            out.append((family, i, ref))
    return out


def paper_pi_fits(rig) -> bool:
    """Whether the paper's PI (kp 2, ki 30, in bar and rad) applies: the twin's ranges (+-6 bar, about +-1 rad)."""
    return float(rig.u_min) == -6.0 and float(rig.u_max) == 6.0 and -1.6 <= float(rig.phi_min) and float(rig.phi_max) <= 1.6

"""Plants: simulated rigs for testing and scoring controllers.

The scoreboard's suite (``anodec.plants.suite``) holds the twin's two setups,
Plant B, four plants of other classes (open-loop unstable, dead time,
backlash, a light resonance) and a MuJoCo model through the generic
:class:`MujocoRig` adapter (optional ``mujoco`` extra). See ``docs/plants.md``.
"""

from .backlash import BacklashRig
from .deadtime import DeadTimeRig
from .mujoco import TENDON_ELBOW_XML, MujocoRig, tendon_elbow
from .resonant import ResonantLinkRig
from .suite import PLANTS, PlantSpec, evaluation_references, make_plant, plant_names
from .unstable import InvertedPendulumRig

__all__ = [
    "InvertedPendulumRig",
    "DeadTimeRig",
    "BacklashRig",
    "ResonantLinkRig",
    "MujocoRig",
    "TENDON_ELBOW_XML",
    "tendon_elbow",
    "PLANTS",
    "PlantSpec",
    "make_plant",
    "plant_names",
    "evaluation_references",
]

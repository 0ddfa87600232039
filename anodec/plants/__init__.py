"""Plants: simulated rigs for testing and scoring controllers; each satisfies :class:`anodec.Rig`.

The digital twin of the paper's arm (its two setups), Plant B, a learned model
used as a plant (:class:`ModelRig`), and the scoreboard's suite
(``anodec.plants.suite``): four plants of other classes (open-loop unstable,
dead time, backlash, a light resonance) and a MuJoCo model through the generic
:class:`MujocoRig` adapter (optional ``mujoco`` extra). See ``docs/plants.md``.
"""

from .backlash import BacklashRig
from .deadtime import DeadTimeRig
from .model_rig import ModelRig
from .mujoco import TENDON_ELBOW_XML, MujocoRig, tendon_elbow
from .plant_b import PLANT_B_AMPLITUDE, PLANT_B_OFFSET, BendingActuatorTwin, PlantBParams, plant_b_checks, plant_b_reference
from .resonant import ResonantLinkRig
from .suite import PLANTS, PlantSpec, evaluation_references, make_plant, plant_names
from .twin import Disturbance, PneumaticArmTwin, TwinParams, param_table_markdown, sarosi_force, setup_params, static_angle
from .unstable import InvertedPendulumRig

__all__ = [
    "ModelRig",
    "PneumaticArmTwin",
    "TwinParams",
    "Disturbance",
    "sarosi_force",
    "setup_params",
    "param_table_markdown",
    "static_angle",
    "BendingActuatorTwin",
    "PlantBParams",
    "plant_b_checks",
    "plant_b_reference",
    "PLANT_B_OFFSET",
    "PLANT_B_AMPLITUDE",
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

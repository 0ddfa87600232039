"""Plants: the digital twin of the paper's arm, Plant B, and a learned model used as a plant.

Every plant here satisfies :class:`anodec.Rig`.
"""

from .model_rig import ModelRig
from .plant_b import PLANT_B_AMPLITUDE, PLANT_B_OFFSET, BendingActuatorTwin, PlantBParams, plant_b_checks, plant_b_reference
from .twin import Disturbance, PneumaticArmTwin, TwinParams, param_table_markdown, sarosi_force, setup_params, static_angle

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
]

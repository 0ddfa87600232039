"""anodec: Automatic Neural ODE Control for soft robots.

Design a feedback controller for an unknown SISO plant from input-output data
(Bachhuber, Pawluchin, Pal, Boblan, Seel).
"""

from . import checkpoint
from .controllers import PID, NeuralODEController
from .design import DesignResult, ModelRig, ProbingData, RigError, Trial, design, evaluate, probe, run_trial
from .metrics import mean_std, rmse_deg
from .models import NeuralODEModel
from .rig.base import Rig, check_rig
from .training import FitResult, fit_controller, fit_model
from .tuning import tune_pid

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "checkpoint",
    "Rig",
    "check_rig",
    "NeuralODEModel",
    "NeuralODEController",
    "PID",
    "ProbingData",
    "Trial",
    "DesignResult",
    "ModelRig",
    "RigError",
    "FitResult",
    "design",
    "evaluate",
    "probe",
    "run_trial",
    "fit_model",
    "fit_controller",
    "rmse_deg",
    "mean_std",
    "tune_pid",
]

"""anodec: Automatic Neural ODE Control for soft robots.

Design a feedback controller for an unknown SISO plant from input-output data
(Bachhuber, Pawluchin, Pal, Boblan, Seel).

The layers (``docs/architecture.md``): the core modules of this package,
:mod:`anodec.plants` (simulated plants), :mod:`anodec.rig` (the real rig's
driver, not imported here) and :mod:`anodec.paper` (the paper's reproduction,
not imported here). The plants are loaded on first use (they compile numba
kernels), so ``import anodec`` stays light.
"""

from typing import TYPE_CHECKING

from . import checkpoint, errors
from ._version import __version__
from .controllers import PID, NeuralODEController
from .design_report import report
from .errors import PoorDesignWarning, PoorTuningError, TuningWarning
from .export import export
from .loop import UnstableControllerWarning
from .metrics import FamilyMetrics, StepMetrics, TrialMetrics, family_metrics, mean_std, rmse_deg, step_metrics, trial_metrics
from .models import NeuralODEModel
from .pipeline import DesignInterrupted, DesignResult, ProbingData, RigError, Trial, evaluate, probe, run_trial
from .protocols import Controller, ControllerRuntime, Rig, RigLimits, check_rig
from .recipes import FeedforwardRecipe, PaperRecipe, RobustRecipe, design
from .training import FitResult, fit_controller, fit_model
from .tuning import tune_pid

if TYPE_CHECKING:  # the lazy names below, for type checkers
    from .plants import BendingActuatorTwin as BendingActuatorTwin
    from .plants import Disturbance as Disturbance
    from .plants import ModelRig as ModelRig
    from .plants import PlantBParams as PlantBParams
    from .plants import PneumaticArmTwin as PneumaticArmTwin
    from .plants import TwinParams as TwinParams

__all__ = [
    "__version__",
    "checkpoint",
    "errors",
    "Rig",
    "check_rig",
    "RigLimits",
    "Controller",
    "ControllerRuntime",
    "NeuralODEModel",
    "NeuralODEController",
    "PID",
    "ProbingData",
    "Trial",
    "DesignResult",
    "RigError",
    "DesignInterrupted",
    "FitResult",
    "design",
    "PaperRecipe",
    "RobustRecipe",
    "FeedforwardRecipe",
    "export",
    "evaluate",
    "probe",
    "run_trial",
    "fit_model",
    "fit_controller",
    "rmse_deg",
    "mean_std",
    "StepMetrics",
    "TrialMetrics",
    "FamilyMetrics",
    "step_metrics",
    "trial_metrics",
    "family_metrics",
    "UnstableControllerWarning",
    "TuningWarning",
    "PoorTuningError",
    "PoorDesignWarning",
    "report",
    "tune_pid",
]

#: loaded on first use (they compile numba kernels); not in ``__all__``, so ``from anodec import *`` stays light
_LAZY_PLANTS = ("ModelRig", "PneumaticArmTwin", "TwinParams", "Disturbance", "BendingActuatorTwin", "PlantBParams")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY_PLANTS))


def __getattr__(name: str):
    """Load :mod:`anodec.plants` on first use of one of its names (PEP 562)."""
    if name in _LAZY_PLANTS:
        from . import plants

        return getattr(plants, name)
    raise AttributeError(f"module 'anodec' has no attribute {name!r}")

"""The robust recipe's old home: it is now :mod:`anodec.recipes.robust` (the options and steps, recipe name
``"pi-loop"``, alias ``"robust"``) and :mod:`anodec.recipes._robust_parts` (its pieces). Every name that was
here is re-exported.
"""

from __future__ import annotations

from .recipes._robust_parts import (
    _CLID_TAG,
    _LAG_SCALE,
    _LOOP_TAG,
    _POOL_TAG,
    _Data,
    _Dithered,
    _fit_ensemble,
    _model_cost,
    _model_pi_gains,
    _Recorder,
    ensemble_prediction,
    lagged_model,
    needs_closed_loop,
    perturbed_models,
    reachable_band,
    reference_pool,
)
from .recipes.robust import ROBUST, RobustRecipe, _check_tuner_pick, _keep_best, _rig_trials

__all__ = ["RobustRecipe", "ROBUST", "reachable_band", "reference_pool", "needs_closed_loop", "ensemble_prediction",
           "lagged_model", "perturbed_models"]

_PRIVATE = (_CLID_TAG, _LAG_SCALE, _LOOP_TAG, _POOL_TAG, _Data, _Dithered, _fit_ensemble, _model_cost, _model_pi_gains, _Recorder,
            _check_tuner_pick, _keep_best, _rig_trials)  # re-exported for scripts that used them from here

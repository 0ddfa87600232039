"""Design recipes as values, and :func:`design`, which runs one on a rig.

========================  ======================================================================
``"paper"``               :class:`PaperRecipe`: the paper's Algorithm (probe, one model, a
                          controller from a random start on constant references).
``"pi-loop"``             :class:`RobustRecipe`: a tuned PI start with integral action, a model
(alias ``"robust"``)      ensemble, references like the tracked ones, rig trials in the loop
                          that pick the controller kept (:mod:`anodec.recipes.robust`).
``"feedforward"``         :class:`FeedforwardRecipe`: the PI-loop recipe, then a feedforward of the
                          reference window trained on its models in closed loop with the tuned PI,
                          kept if the rig says it is better on every family of reference
                          (:mod:`anodec.recipes.feedforward`); what :func:`design` runs by default.
========================  ======================================================================

A recipe is a frozen dataclass of options with one method, ``design(rig, *, seed, trial_duration,
run)`` (:class:`Recipe`); a third recipe implements that and is passed as a value:
``anodec.design(rig, recipe=MyRecipe(...))``.
"""

from __future__ import annotations

import numbers
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ..pipeline import DesignResult, ProbingData
from ..protocols import Rig, check_rig
from ._base import ON_INTERRUPT, DesignRun, Recipe
from .feedforward import FEEDFORWARD, FeedforwardRecipe
from .paper import PAPER, PAPER_TEXT, PaperRecipe, _positive
from .robust import ROBUST, RobustRecipe

__all__ = ["design", "Recipe", "DesignRun", "PaperRecipe", "RobustRecipe", "FeedforwardRecipe", "PAPER", "PAPER_TEXT",
           "ROBUST", "FEEDFORWARD", "RECIPES", "RECOMMENDED", "recipe_named"]

#: the recipes by name (``"robust"`` is the old name of ``"pi-loop"``; ``"paper-text"``: the paper's text read literally)
RECIPES: dict[str, Recipe] = {"paper": PAPER, "paper-text": PAPER_TEXT, "pi-loop": ROBUST, "robust": ROBUST, "feedforward": FEEDFORWARD}

#: the recipe :func:`design` runs when none is named: the one the plant-suite scoreboard recommends for a user's plant
#: (``benchmarks/feedforward/summary.md``, 8 plants x 3 seeds: the feedforward recipe with its ``keep_rule="families"``
#: check has the lower excess ratio over the transient floor, 0.56 against the PI-loop recipe's 0.69, and no plant
#: worse than the PI-loop recipe; against a PI tuned with the same rig time its RMSE ratio is 0.89 +- 0.07, better on 6 of 8)
RECOMMENDED = "feedforward"

#: :func:`design`'s keywords that set a :class:`PaperRecipe` option
_PAPER_OPTIONS = ("model_steps", "controller_steps", "n_trials", "model_lr", "controller_lr", "backend", "dtype", "hold")


def recipe_named(recipe: str | Recipe) -> Recipe:
    """The recipe ``recipe`` names (a key of :data:`RECIPES`), or ``recipe`` itself if it is a :class:`Recipe`.

    Raises
    ------
    ValueError
        An unknown name, or an object that is not a recipe.
    """
    if isinstance(recipe, str):
        if recipe not in RECIPES:
            raise ValueError(f"recipe must be one of {sorted(RECIPES)} or a recipe object, got {recipe!r}")
        return RECIPES[recipe]
    if not isinstance(recipe, Recipe):
        raise ValueError(f"recipe must be one of {sorted(RECIPES)} or a recipe object (with name and design()), got {recipe!r}")
    return recipe


def design(
    rig: Rig,
    *,
    seed: int = 0,
    recipe: str | Recipe | None = None,
    trial_duration: float = 5.0,
    progress: bool = True,
    record_to: str | os.PathLike | None = None,
    on_interrupt: str = "raise",
    dataset: ProbingData | None = None,
    model_steps: int | None = None,
    controller_steps: int | None = None,
    n_trials: int | None = None,
    model_lr: float | None = None,
    controller_lr: float | None = None,
    backend: str | None = None,
    dtype: torch.dtype | None = None,
    hold: str | tuple[str, str] | None = None,
) -> DesignResult:
    """Design a feedback controller for ``rig`` from input-output data alone.

    Parameters
    ----------
    rig : Rig
        The plant.
    seed : int
        Seed of every draw (probing inputs, initialisations, reference draws).
    recipe : str or Recipe
        None (default): :data:`RECOMMENDED` (``"feedforward"``), the recipe the scoreboard recommends for a
        user's plant (``docs/results.md``). ``"paper"``: :data:`PAPER`, the paper's Algorithm as its authors ran it
        (``"paper-text"``: :data:`PAPER_TEXT`, as its text reads). ``"pi-loop"`` (alias
        ``"robust"``): :class:`RobustRecipe`. ``"feedforward"``: :class:`FeedforwardRecipe`. Or a recipe value with its own options, e.g.
        ``RobustRecipe(ensemble=5)`` or ``PaperRecipe(hold="zoh")``.
    trial_duration : float
        Length of each rig trial and the controller-training horizon (s).
    progress : bool
        Show progress bars.
    record_to : str or Path, optional
        Folder (created; must not hold ``probe_NN`` / ``trial_NN`` recordings already) where every rig trial
        is saved as an :mod:`anodec.data` recording as soon as it ends (the paper's probing trials as
        ``probe_NN``, the other recipes' trials as ``trial_NN``).
    on_interrupt : {"raise", "continue"}
        What Ctrl-C or SIGTERM does: ``"raise"`` raises :class:`~anodec.pipeline.DesignInterrupted`, which
        names the stage and carries what was done so far; ``"continue"`` keeps the best so far: the paper
        recipe goes on with the best snapshot of the interrupted training and returns, the PI-loop recipe
        returns the best candidate so far (``config["interrupted"]`` names the stage; it raises if there is
        no model yet).
    dataset : ProbingData, optional
        Recorded data instead of probing (recipes that take it: ``"paper"``).
    model_steps, controller_steps, n_trials, model_lr, controller_lr, backend, dtype, hold : optional
        Options of :class:`PaperRecipe` (see there; the paper's values by default). With another recipe
        they are an error: set that recipe's own options instead.

    Returns
    -------
    DesignResult

    Raises
    ------
    DesignInterrupted
        On Ctrl-C or SIGTERM (SIGTERM is handled while ``design`` runs in the main thread). Interrupted
        during a rig trial, the rig's own safety applies first (:class:`~anodec.rig.UdpRig` stops the plant).
    RigError
        A rig value or controller output that must not be used (see :func:`~anodec.run_trial`).
    ValueError
        A bad option, or an option that does not apply to the chosen recipe.

    Examples
    --------
    >>> import anodec
    >>> result = anodec.design(rig, recipe="pi-loop", seed=1)  # doctest: +SKIP
    >>> result = anodec.design(rig, recipe=anodec.PaperRecipe(model_steps=5_000), seed=1)  # doctest: +SKIP
    """
    check_rig(rig)
    given = {k: v for k, v in (("model_steps", model_steps), ("controller_steps", controller_steps), ("n_trials", n_trials),
                               ("model_lr", model_lr), ("controller_lr", controller_lr), ("backend", backend),
                               ("dtype", dtype), ("hold", hold)) if v is not None}
    if recipe is None and (given or dataset is not None):
        what = ", ".join(sorted(given) + (["dataset"] if dataset is not None else []))
        raise ValueError(f"{what} {'is an option' if ',' not in what else 'are options'} of the paper recipe, but no recipe "
                         f"is named, and design(rig) runs the recommended recipe {RECOMMENDED!r}: name recipe='paper' "
                         "to run the paper's (before this release it was the default)")
    chosen = recipe_named(RECOMMENDED if recipe is None else recipe)
    if isinstance(chosen, PaperRecipe):
        chosen = replace(chosen, **given) if given else chosen
    elif given:
        raise ValueError(f"{', '.join(sorted(given))} {'sets an option' if len(given) == 1 else 'set options'} of the paper recipe; "
                         f"recipe {getattr(chosen, 'name', chosen)!r} does not take {'it' if len(given) == 1 else 'them'}: "
                         f"set its own options instead (e.g. {type(chosen).__name__}(...))")
    if dataset is not None and not isinstance(chosen, PaperRecipe):
        raise ValueError(f"dataset= (recorded data instead of probing) applies to recipe 'paper' only, not {chosen.name!r}")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral) or not 0 <= seed < 2**32:
        raise ValueError(f"seed must be an integer >= 0 and < 2**32, got {seed!r}")
    _positive("trial_duration", trial_duration)
    if on_interrupt not in ON_INTERRUPT:
        raise ValueError(f"on_interrupt must be 'raise' or 'continue', got {on_interrupt!r}")
    run = DesignRun(progress=progress, on_interrupt=on_interrupt,
                    record_to=None if record_to is None or dataset is not None else Path(record_to))
    with run.signals():
        if isinstance(chosen, PaperRecipe):
            return chosen.design(rig, seed=int(seed), trial_duration=trial_duration, run=run, dataset=dataset)
        return chosen.design(rig, seed=int(seed), trial_duration=float(trial_duration), run=run)


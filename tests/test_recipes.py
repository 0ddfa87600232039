"""The recipes layout (anodec.recipes): the dispatcher, recipe values, and what every recipe honours in one place
(on_interrupt, record_to, the stage named in an interruption)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import anodec
import anodec.pipeline
import anodec.robust
from anodec.data import load_recording
from anodec.feedforward import PreviewOptions
from anodec.pipeline import DesignInterrupted
from anodec.recipes import RECIPES, FeedforwardRecipe, PaperRecipe, Recipe, RobustRecipe, design, recipe_named

TINY = RobustRecipe(ensemble=2, n_trials=3, model_steps=15, refit_steps=5, controller_steps=6, retrain_steps=3, pool_size=32,
                    tune_trials=2.0)


class Tank:
    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0

    def __init__(self, interrupt_at: int | None = None) -> None:
        self.steps, self.interrupt_at = 0, interrupt_at

    def reset(self) -> float:
        self.phi = 0.9
        return self.phi

    def step(self, u: float) -> float:
        self.steps += 1
        if self.steps == self.interrupt_at:
            raise KeyboardInterrupt  # Ctrl-C in the middle of a rig trial
        self.phi += self.dt * (math.tanh(u / 3) - self.phi) / 0.3
        return self.phi


def test_recipes_are_values_with_names():
    assert recipe_named("paper") is RECIPES["paper"] and isinstance(RECIPES["paper"], PaperRecipe)
    assert recipe_named("robust") is recipe_named("pi-loop") and isinstance(recipe_named("robust"), RobustRecipe)
    for recipe in RECIPES.values():
        assert isinstance(recipe, Recipe)
    assert anodec.robust.RobustRecipe is RobustRecipe and anodec.pipeline.design is anodec.design is design
    with pytest.raises(ValueError, match="model_steps must be an integer >= 1, got -5"):
        PaperRecipe(model_steps=-5)
    with pytest.raises(ValueError, match="recipe must be one of"):
        design(Tank(), recipe=object())  # type: ignore[arg-type]


def test_paper_keywords_and_recipe_value_give_the_same_design():
    a = design(Tank(), seed=3, recipe="paper", model_steps=20, controller_steps=4, n_trials=3, trial_duration=0.5, progress=False)
    b = design(Tank(), seed=3, recipe=PaperRecipe(model_steps=20, controller_steps=4, n_trials=3), trial_duration=0.5, progress=False)
    for p, q in zip(a.controller.parameters(), b.controller.parameters()):
        assert np.array_equal(p.detach().numpy(), q.detach().numpy())


def _steps_until_loop(recipe: RobustRecipe) -> int:
    """The rig steps a design takes before its loop stage (tuner and probing), from an uninterrupted run."""
    rig = Tank()
    result = design(rig, seed=0, recipe=recipe, trial_duration=0.5, progress=False)
    n = int(round(0.5 / rig.dt))
    loop_trials = sum(len(h.get("rig_rmse_per_reference_deg", [])) for h in result.config["history"])
    return rig.steps - loop_trials * (n - 1) + 5  # a few steps into the first loop trial


def test_ctrl_c_stops_the_pi_loop_recipe_and_names_the_stage():
    at = _steps_until_loop(TINY)
    with pytest.raises(DesignInterrupted) as info:
        design(Tank(interrupt_at=at), seed=0, recipe=TINY, trial_duration=0.5, progress=False)
    exc = info.value
    assert exc.stage == "loop" and "during loop" in str(exc)
    assert exc.dataset is not None and exc.model is not None and exc.controller is not None
    with pytest.raises(DesignInterrupted) as info:
        design(Tank(interrupt_at=3), seed=0, recipe=TINY, trial_duration=0.5, progress=False)
    assert info.value.stage == "tuning" and info.value.dataset is None


def test_ctrl_c_with_continue_returns_the_best_so_far():
    at = _steps_until_loop(TINY)
    with pytest.warns(RuntimeWarning, match="never run on the rig"):  # interrupted before any candidate was scored
        result = design(Tank(interrupt_at=at), seed=0, recipe=TINY, trial_duration=0.5, progress=False, on_interrupt="continue")
    assert result.config["interrupted"] == "loop" and result.controller is not None and "kept" in result.config
    # before there is a model there is nothing to return: it raises even with "continue"
    with pytest.raises(DesignInterrupted, match="during tuning"):
        design(Tank(interrupt_at=3), seed=0, recipe=TINY, trial_duration=0.5, progress=False, on_interrupt="continue")


def test_record_to_keeps_every_trial_of_the_pi_loop_recipe(tmp_path):
    result = design(Tank(), seed=0, recipe=TINY, trial_duration=0.5, progress=False, record_to=tmp_path / "rec")
    recs = sorted((tmp_path / "rec").glob("trial_*.csv"))
    loop_trials = sum(len(h.get("rig_rmse_per_reference_deg", [])) for h in result.config["history"])
    assert len(recs) == TINY.n_trials + loop_trials
    stages = [load_recording(p).meta["stage"] for p in recs]
    assert stages[:TINY.n_trials] == ["probing"] * TINY.n_trials and set(stages[TINY.n_trials:]) == {"loop"}
    with pytest.raises(FileExistsError, match="already holds recordings"):
        design(Tank(), seed=0, recipe=TINY, trial_duration=0.5, progress=False, record_to=tmp_path / "rec")


def test_design_without_a_recipe_runs_the_recommended_one(monkeypatch):
    from anodec.recipes import RECOMMENDED

    assert RECOMMENDED == "feedforward" and RECIPES[RECOMMENDED].keep_rule == "families"
    seen = []

    class Spy(FeedforwardRecipe):
        def design(self, rig, **kw):
            seen.append(self)
            return super().design(rig, **kw)

    spy = Spy(base=TINY, preview=PreviewOptions(iterations=5, batch_size=2), pool_size=4)
    monkeypatch.setitem(RECIPES, RECOMMENDED, spy)
    result = design(Tank(), seed=0, trial_duration=0.5, progress=False)
    assert seen == [spy] and "history" in result.config
    # a paper-recipe keyword or recorded data without a named recipe is an error that says what to do
    for kw in ({"model_steps": 10}, {"dataset": result.dataset}):
        with pytest.raises(ValueError, match="name recipe='paper'"):
            design(Tank(), progress=False, **kw)  # pyright: ignore[reportArgumentType]

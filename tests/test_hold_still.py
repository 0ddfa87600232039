"""A design never returns a controller worse than holding still without saying so (anodec.errors.PoorDesignWarning)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from anodec import PID, evaluate
from anodec.errors import PoorDesignWarning
from anodec.feedforward import PreviewOptions
from anodec.recipes import FeedforwardRecipe, PaperRecipe, design
from anodec.recipes._base import check_hold_still, hold_still_rmse_deg

from .test_recipes import TINY, Tank


def test_hold_still_is_the_error_of_keeping_the_start_angle():
    ref = np.linspace(0.0, 0.5, 100)
    trial = evaluate(Tank(), PID(kp=0.0, ki=0.0, u_min=-6.0, u_max=6.0), ref)
    assert hold_still_rmse_deg(trial) == pytest.approx(float(np.degrees(np.sqrt(np.mean((ref - 0.9) ** 2)))))


def test_check_records_both_numbers_and_warns_only_when_not_better():
    config: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error", PoorDesignWarning)
        check_hold_still(config, [1.0, 2.0], [3.0, 4.0], "on a test")
    assert config["hold_still"] == {"controller_rmse_deg": 1.5, "hold_still_rmse_deg": 3.5, "where": "on a test", "better": True}
    with pytest.warns(PoorDesignWarning, match=r"on a test: RMSE 3.5 deg against 1.5 deg"):
        check_hold_still(config, [3.0, 4.0], [1.0, 2.0], "on a test")
    assert config["hold_still"]["better"] is False


def test_every_recipe_checks_what_it_returns():
    # a paper design of 2 controller steps: checked on its model, and no better than holding still there
    with pytest.warns(PoorDesignWarning, match="on the learned model"):
        paper = design(Tank(), seed=0, recipe=PaperRecipe(model_steps=20, controller_steps=2, n_trials=3), trial_duration=0.5,
                       progress=False)
    h = paper.config["hold_still"]
    assert h["where"].startswith("on the learned model") and not h["better"]
    # the PI-loop recipe: its kept candidate's rig trials against holding the angle they started at
    robust = design(Tank(), seed=0, recipe=TINY, trial_duration=0.5, progress=False)
    h = robust.config["hold_still"]
    chosen = next(e["chosen"] for e in robust.config["history"] if "chosen" in e)
    entry = next(e for e in reversed(robust.config["history"]) if e.get("candidate") == chosen)
    assert h["controller_rmse_deg"] == pytest.approx(np.mean(entry["rig_rmse_per_reference_deg"]))
    assert h["hold_still_rmse_deg"] == pytest.approx(np.mean(entry["hold_still_rmse_per_reference_deg"]))
    assert h["better"] == (h["controller_rmse_deg"] < h["hold_still_rmse_deg"])
    t = robust.config["pi_tuning"]  # the tuner's own verdict, recorded (it warned with TuningWarning if poor)
    assert set(t) >= {"best_cost_deg", "hold_still_cost_deg", "poor"} and t["poor"] is False
    # the feedforward recipe: a kept feedforward is checked on its own trials
    ff = design(Tank(), seed=0, recipe=FeedforwardRecipe(base=TINY, preview=PreviewOptions(iterations=5, batch_size=2),
                                                         pool_size=4, keep_rule="always"), trial_duration=0.5, progress=False)
    h = ff.config["hold_still"]
    assert h["where"] == "on the rig, on the feedforward's check references"
    assert h["controller_rmse_deg"] == pytest.approx(np.mean(ff.config["feedforward"]["feedforward_rig_rmse_per_reference_deg"]))


def test_a_paper_design_whose_model_loop_blows_up_still_returns_and_says_so(monkeypatch):
    import anodec.pipeline

    def blows_up(*a, **k):
        raise anodec.pipeline.RigError("angle nan at sample 3")

    monkeypatch.setattr(anodec.pipeline, "evaluate", blows_up)
    with pytest.warns(PoorDesignWarning, match="could not be checked against holding still on its learned model: angle nan"):
        result = design(Tank(), seed=0, recipe=PaperRecipe(model_steps=5, controller_steps=2, n_trials=3), trial_duration=0.5,
                        progress=False)
    assert result.config["hold_still"]["better"] is False and "angle nan" in result.config["hold_still"]["error"]

"""design(), evaluate() and the training loops on small plants."""

import numpy as np
import pytest
import torch

import anodec
from anodec import PID, NeuralODEController, ProbingData, RigError, design, evaluate, fit_model
from anodec.signals import probing_inputs

from .conftest import BACKEND, FirstOrderPlant, NaNPlant, NonlinearPlant


def _dataset(plant, seed=0, duration=2.0):
    return anodec.probe(plant, probing_inputs(6, duration, plant.dt, plant.u_min, plant.u_max, seed=seed))


def test_model_learning_cuts_validation_error_on_a_nonlinear_plant():
    data = _dataset(NonlinearPlant(), duration=2.0)
    (u_tr, y_tr), (u_va, y_va) = data.train, data.val
    _, result = fit_model(u_tr, y_tr, u_va, y_va, steps=1500, backend=BACKEND, progress=False, val_every=25)
    initial = result.history["val_loss"][0]
    assert result.stopped == "completed"
    assert result.best_val_loss < initial / 20, (initial, result.best_val_loss)


@pytest.fixture(scope="module")
def toy_design():
    # A short budget: a larger learning rate than the paper's 1e-3 makes 1,000 + 1,000 steps enough.
    return design(
        FirstOrderPlant(), seed=0, recipe="paper", model_steps=1000, controller_steps=1000, trial_duration=2.0,
        model_lr=1e-2, controller_lr=1e-2, backend=BACKEND, progress=False,
    )


def test_design_beats_zero_input_and_untrained_controller(toy_design):
    plant = FirstOrderPlant()
    ref = np.concatenate([np.full(100, 0.3), np.full(100, -0.4)])
    designed = evaluate(plant, toy_design.controller, ref).rmse_deg
    zero = anodec.run_trial(plant, np.zeros_like(ref))
    zero_rmse = anodec.rmse_deg(zero.phi, ref)
    untrained = evaluate(plant, NeuralODEController(seed=0), ref).rmse_deg
    assert designed < 0.85 * zero_rmse, (designed, zero_rmse)
    assert designed < 0.9 * untrained, (designed, untrained)
    assert toy_design.controller_fit.best_val_loss < toy_design.controller_fit.history["val_loss"][0]


def test_design_result_has_model_controller_dataset(toy_design):
    assert isinstance(toy_design.dataset, ProbingData)
    assert toy_design.dataset.u.shape == (6, 200)
    assert toy_design.config["model_steps"] == 1000
    assert not any(p.requires_grad for p in toy_design.controller.parameters())


def test_same_seed_gives_identical_parameters():
    kwargs = dict(seed=5, recipe="paper", model_steps=30, controller_steps=5, trial_duration=1.0, backend=BACKEND, progress=False)
    a, b = design(FirstOrderPlant(), **kwargs), design(FirstOrderPlant(), **kwargs)
    for pa, pb in zip([*a.model.parameters(), *a.controller.parameters()], [*b.model.parameters(), *b.controller.parameters()]):
        assert torch.equal(pa, pb)


def test_pid_is_a_controller_too():
    trial = evaluate(FirstOrderPlant(), PID(), np.full(300, 0.2))
    assert trial.u.shape == trial.phi.shape == trial.reference.shape == (300,)
    assert np.all(np.abs(trial.u) <= 6.0)
    assert abs(trial.phi[-1] - 0.2) < 0.02  # integral action removes the offset


def test_rig_returning_nan_is_a_clear_error():
    with pytest.raises(RigError, match=r"NaNPlant returned nan at sample 4"):
        evaluate(NaNPlant(), PID(), np.zeros(20))


def test_rig_with_empty_range_is_rejected():
    plant = FirstOrderPlant()
    plant.u_min = 6.0
    with pytest.raises(ValueError, match="u_min must be < u_max"):
        evaluate(plant, PID(), np.zeros(20))


def test_object_that_is_not_a_rig_is_rejected():
    class NoStep:
        dt, u_min, u_max, phi_min, phi_max = 0.01, -1, 1, -1, 1

        def reset(self):
            return 0.0

    with pytest.raises(TypeError, match="no method step"):
        evaluate(NoStep(), PID(), np.zeros(5))


@pytest.mark.parametrize(
    "reference, match",
    [(np.zeros((2, 5)), "1-D array"), (np.array([0.0, np.nan, 0.0]), "NaN or inf")],
)
def test_bad_reference_is_rejected(reference, match):
    with pytest.raises(ValueError, match=match):
        evaluate(FirstOrderPlant(), PID(), reference)


def test_bad_training_data_is_rejected():
    u = np.zeros((5, 50))
    with pytest.raises(ValueError, match="phi_train .* same shape"):
        fit_model(u, np.zeros((5, 40)), u[:1], u[:1], steps=1, progress=False, backend=BACKEND)
    bad = u.copy()
    bad[2, 7] = np.nan
    with pytest.raises(ValueError, match=r"u_train contains NaN or inf \(trial 2, sample 7\)"):
        fit_model(bad, u, u[:1], u[:1], steps=1, progress=False, backend=BACKEND)
    with pytest.raises(ValueError, match="u and phi must both have shape"):
        ProbingData(u=np.zeros((6, 10)), phi=np.zeros((6, 9)), dt=0.01, u_min=-1, u_max=1, phi_min=-1, phi_max=1)


def test_training_stops_cleanly_on_nan():
    u = np.zeros((2, 20))
    y = np.full((2, 20), 1e30)  # finite in float32, but its square overflows to inf
    model, result = fit_model(u[:1], y[:1], u[1:], y[1:], steps=50, progress=False, backend=BACKEND)
    assert result.stopped == "nan" and result.steps_done == 1
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_training_returns_best_so_far_on_ctrl_c(monkeypatch):
    import anodec.training as training

    calls = {"n": 0}
    original = training.model_loss

    def interrupting_loss(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 8:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(training, "model_loss", interrupting_loss)
    data = _dataset(FirstOrderPlant(), duration=0.5)
    (u_tr, y_tr), (u_va, y_va) = data.train, data.val
    _, result = fit_model(u_tr, y_tr, u_va, y_va, steps=100, val_every=2, progress=False, backend=BACKEND)
    assert result.stopped == "interrupted"
    assert 0 < result.steps_done < 100

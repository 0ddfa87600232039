"""The input hold between samples (``hold="linear"`` / ``"zoh"``): parity, the deployed loop, bad values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from anodec import kernels as K
from anodec.controllers import NeuralODEController
from anodec.integration import (
    closed_loop_rollout_torchdiffeq,
    model_rollout_torchdiffeq,
    simulate_closed_loop,
    simulate_model,
)
from anodec.models import NeuralODEModel
from anodec.pipeline import evaluate, run_trial
from anodec.plants.model_rig import ModelRig
from anodec.training import fit_controller, fit_model

from .test_kernels import TOL, _ctrl_params, _model_params, _rel, _smooth, assert_grads_close

DT = 0.01
BAD_HOLD = r"hold must be one of \('linear', 'zoh'\), got 'cubic'"


def _model_case(dtype, hold, B=5, N=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    ps = _model_params(9, dtype, g)
    u = _smooth(B, N, dtype, g).requires_grad_()
    y = _smooth(B, N, dtype, g, 0.3)
    out = []
    for f in (K.model_rollout, model_rollout_torchdiffeq):
        phi = f(*ps, u, DT, hold=hold)
        loss = ((phi - y) ** 2).mean()
        out.append((phi.detach(), torch.autograd.grad(loss, [*ps, u])))
    return out


def _cl_case(dtype, hold, B=11, N=60, seed=1, model_grad=True):
    g = torch.Generator().manual_seed(seed)
    mp = _model_params(9, dtype, g)
    if not model_grad:
        mp = [p.detach() for p in mp]
    cp = _ctrl_params(5, dtype, g)
    ref = (torch.rand(B, 1, generator=g, dtype=dtype) - 0.5).expand(B, N).contiguous() + 0.2 * _smooth(B, N, dtype, g, 0.5)
    ref.requires_grad_()
    wrt = ([*mp] if model_grad else []) + [*cp, ref]
    out = []
    for f in (K.closed_loop_rollout, closed_loop_rollout_torchdiffeq):
        phi, u = f(*mp, *cp, ref, DT, -6.0, 6.0, hold=hold)
        loss = ((phi - ref) ** 2).mean() + 1e-3 * (u**2).mean()
        out.append((phi.detach(), u.detach(), torch.autograd.grad(loss, wrt)))
    return out


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_zoh_model_parity(dtype):
    (pf, gf), (pr, gr) = _model_case(dtype, "zoh")
    assert _rel(pf, pr) <= TOL[dtype]
    assert_grads_close(gf, gr, dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("model_grad", [True, False])
def test_sampled_closed_loop_parity(dtype, model_grad):
    (pf, uf, gf), (pr, ur, gr) = _cl_case(dtype, "zoh", model_grad=model_grad)
    assert _rel(pf, pr) <= TOL[dtype] and _rel(uf, ur) <= TOL[dtype]
    assert_grads_close(gf, gr, dtype)


def test_sampled_closed_loop_parity_wide_chunk_f64():
    """50 constant references (one 64-lane chunk, as in controller training)."""
    (pf, uf, gf), (pr, ur, gr) = _cl_case(torch.float64, "zoh", B=50, N=150, seed=4, model_grad=False)
    assert _rel(pf, pr) <= 1e-10 and _rel(uf, ur) <= 1e-10
    assert max(_rel(a, b) for a, b in zip(gf, gr)) <= 1e-10


def test_zoh_is_not_linear_and_ignores_the_last_sample():
    (pl, gl), _ = _model_case(torch.float64, "linear")
    (pz, gz), _ = _model_case(torch.float64, "zoh")
    assert _rel(pl, pz) > 1e-4  # a real difference, not rounding
    assert torch.all(gz[-1][:, -1] == 0) and torch.any(gl[-1][:, -1] != 0)  # d loss / d u_{N-1}


def _model_and_controller(seed=2):
    model = NeuralODEModel(9, seed=seed, dtype=torch.float64)
    controller = NeuralODEController(5, -6.0, 6.0, seed=seed, dtype=torch.float64)
    with torch.no_grad():  # a controller that acts: scale up the default initialisation
        controller.A2.mul_(8.0)
        controller.A1[:, -2:].mul_(5.0)
    return model, controller


def test_zoh_model_is_the_model_driven_by_a_held_input():
    """The open-loop ZOH rollout equals the model as a plant (ModelRig holds each input for one RK4 step)."""
    model, _ = _model_and_controller()
    g = torch.Generator().manual_seed(3)
    u = _smooth(1, 80, torch.float64, g)
    rig = ModelRig(model, DT, -6.0, 6.0, -3.0, 3.0)
    trial = run_trial(rig, u[0].numpy())
    for backend in ("fast", "torch", "torchdiffeq"):
        with torch.no_grad():
            phi = simulate_model(model, u, dt=DT, backend=backend, hold="zoh")[0].numpy()
        assert np.max(np.abs(phi - trial.phi)) <= 1e-12, backend


def assert_sampled_loop_is(trial, model, controller, ref: np.ndarray) -> None:
    """simulate_closed_loop(hold="zoh") on every backend gives the trial's phi and u (to 1e-10)."""
    r = torch.as_tensor(ref)[None]
    for backend in ("fast", "torch", "torchdiffeq"):
        with torch.no_grad():
            phi, u = simulate_closed_loop(model, controller, r, dt=DT, backend=backend, hold="zoh")
        assert np.max(np.abs(phi[0].numpy() - trial.phi)) <= 1e-10, backend
        assert np.max(np.abs(u[0].numpy() - trial.u)) <= 1e-10, backend


def test_sampled_closed_loop_is_the_deployed_loop():
    """hold="zoh" is NeuralControllerRuntime on the model as a plant, as deployed, for every backend."""
    model, controller = _model_and_controller()
    ref = np.concatenate([np.full(40, 0.3), np.linspace(0.3, -0.4, 60)])
    rig = ModelRig(model, DT, -6.0, 6.0, -3.0, 3.0)
    trial = evaluate(rig, controller, ref)
    assert np.ptp(trial.u) > 0.5  # the controller is doing something
    assert_sampled_loop_is(trial, model, controller, ref)
    r = torch.as_tensor(ref)[None]
    with torch.no_grad():
        phi_lin, _ = simulate_closed_loop(model, controller, r, dt=DT, hold="linear")
    assert np.max(np.abs(phi_lin[0].numpy() - trial.phi)) > 1e-6  # the continuous loop is not the deployed one


def test_bad_hold_is_rejected_everywhere():
    model, controller = _model_and_controller()
    u = torch.zeros(2, 5, dtype=torch.float64)
    calls = [
        lambda: simulate_model(model, u, hold="cubic"),
        lambda: simulate_model(model, u, backend="torch", hold="cubic"),
        lambda: simulate_closed_loop(model, controller, u, hold="cubic"),
        lambda: model_rollout_torchdiffeq(model.A1, model.b1, model.A2, model.b2, u, DT, hold="cubic"),
        lambda: K.model_rollout(model.A1, model.b1, model.A2, model.b2, u, DT, hold="cubic"),
        lambda: fit_model(u, u, u, u, steps=1, hold="cubic", progress=False),
        lambda: fit_controller(model, phi_min=-1, phi_max=1, u_min=-6, u_max=6, steps=1, hold="cubic", progress=False),
    ]
    for call in calls:
        with pytest.raises(ValueError, match=BAD_HOLD):
            call()
    with pytest.raises(ValueError, match=r"hold must be one of .*got None"):
        simulate_model(model, u, hold=None)  # pyright: ignore[reportArgumentType]


def test_fit_with_zoh_trains_and_differs_from_linear():
    """A few steps of each fit with hold="zoh": it trains (loss falls) and is not the linear fit."""
    g = torch.Generator().manual_seed(5)
    u = _smooth(3, 60, torch.float32, g)
    y = 0.3 * torch.tanh(torch.cumsum(u, 1) * DT)
    fits = {h: fit_model(u[:2], y[:2], u[2:], y[2:], steps=20, val_every=5, hold=h, progress=False, latent_size=4)
            for h in ("linear", "zoh")}
    (mz, rz), (ml, _) = fits["zoh"], fits["linear"]
    assert rz.history["train_loss"][-1] < rz.history["train_loss"][0]
    assert not torch.equal(mz.A1, ml.A1)
    cz, fz = fit_controller(mz, phi_min=-0.2, phi_max=0.2, u_min=-6, u_max=6, duration=0.5, steps=5, batch_size=4,
                            n_val=3, val_every=5, hold="zoh", progress=False, latent_size=3)
    cl, _ = fit_controller(mz, phi_min=-0.2, phi_max=0.2, u_min=-6, u_max=6, duration=0.5, steps=5, batch_size=4,
                           n_val=3, val_every=5, progress=False, latent_size=3)
    assert fz.steps_done == 5 and not torch.equal(cz.A1, cl.A1)


def _toy_design(hold, **kw):
    from anodec.pipeline import ProbingData, design

    model, _ = _model_and_controller()
    rig = ModelRig(model, DT, -6.0, 6.0, -0.5, 0.5)
    g = torch.Generator().manual_seed(7)
    u = _smooth(3, 40, torch.float64, g).numpy()
    phi = np.stack([run_trial(rig, row).phi for row in u])
    data = ProbingData(u=u, phi=phi, dt=DT, u_min=-6.0, u_max=6.0, phi_min=-0.5, phi_max=0.5)
    return design(rig, recipe="paper", dataset=data, model_steps=3, controller_steps=2, progress=False, hold=hold, **kw)


def test_design_threads_hold_through(monkeypatch):
    import anodec.recipes.paper as P

    seen = []
    for name in ("fit_model", "fit_controller"):
        real = getattr(P, name)

        def spy(*a, _real=real, _name=name, **k):
            seen.append((_name, k.get("hold")))
            return _real(*a, **k)

        monkeypatch.setattr(P, name, spy)
    assert _toy_design("linear").config["hold"] == "linear"
    assert _toy_design("zoh").config["hold"] == "zoh"
    assert _toy_design(("zoh", "linear")).config["hold"] == ["zoh", "linear"]
    assert seen == [("fit_model", "linear"), ("fit_controller", "linear"), ("fit_model", "zoh"), ("fit_controller", "zoh"),
                    ("fit_model", "zoh"), ("fit_controller", "linear")]


@pytest.mark.parametrize("hold", ["cubic", ("zoh",), ("zoh", "cubic"), 3])
def test_design_rejects_a_bad_hold(hold):
    with pytest.raises(ValueError, match=r"hold must be one of \('linear', 'zoh'\)"):
        _toy_design(hold)

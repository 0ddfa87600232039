"""The authors' conventions of the paper recipe: same-sample controller output, epochs of minibatches, the loss norm."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import torch

import anodec.training as training
from anodec import checkpoint
from anodec.controllers import NeuralODEController
from anodec.export import export
from anodec.integration import simulate_closed_loop
from anodec.models import NeuralODEModel
from anodec.paper import reproduce as rp
from anodec.recipes import PAPER, PAPER_TEXT, RECIPES, PaperRecipe
from anodec.training import LOSSES, controller_loss, fit_controller, model_loss

DT = 0.01


def lively(seed: int = 2, dtype=torch.float64) -> NeuralODEController:
    c = NeuralODEController(5, -6.0, 6.0, seed=seed, dtype=dtype, same_sample=True, dt=DT)
    with torch.no_grad():
        c.A1.mul_(4.0)
        c.A1[:, :5] -= 2.5 * torch.eye(5, dtype=dtype)
        c.A2.mul_(20.0)
    return c


def literal_run(c: NeuralODEController, phi: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The authors' step written out: one 3/8-rule RK4 step of the controller ODE with [phi_k, ref_k] held, then u from the new state."""
    n = c.latent_size
    A1, b1 = c.A1.detach().double().numpy(), c.b1.detach().double().numpy()
    a2, b2 = c.A2.detach().double().numpy()[0], float(c.b2.detach()[0])
    xi, out = np.zeros(n), []
    for p, r in zip(phi, ref):
        def f(x, p=p, r=r):
            return A1 @ np.concatenate([x, [p, r]]) + b1
        k1 = f(xi)
        k2 = f(xi + DT * k1 / 3)
        k3 = f(xi + DT * (k2 - k1 / 3))
        k4 = f(xi + DT * (k1 - k2 + k3))
        xi = xi + DT * (k1 + 3 * k2 + 3 * k3 + k4) / 8
        out.append(c.u_min + (c.u_max - c.u_min) * (0.5 * math.tanh(a2 @ xi + b2) + 0.5))
    return np.array(out)


def signals(n: int = 600, seed: int = 0):
    rng = np.random.default_rng(seed)
    return 0.8 * np.sin(np.arange(n) * DT * 1.7) + 0.02 * rng.standard_normal(n), np.repeat(rng.uniform(-0.8, 0.8, n // 100 + 1), 100)[:n]


def test_same_sample_runtime_is_the_authors_step():
    c = lively()
    phi, ref = signals()
    rt = c.runtime(DT)
    rt.reset()
    u = np.array([rt.step(float(p), float(r)) for p, r in zip(phi, ref)])
    np.testing.assert_allclose(u, literal_run(c, phi, ref), atol=1e-10, rtol=0)
    assert np.ptp(u) > 2.0  # not a constant output
    # the paper-literal class reads u_k before the step: a different controller with the same parameters
    plain = NeuralODEController(5, -6.0, 6.0, seed=2, dtype=torch.float64)
    plain.load_state_dict(c.state_dict())
    rt2 = plain.runtime(DT)
    rt2.reset()
    assert np.abs(np.array([rt2.step(float(p), float(r)) for p, r in zip(phi, ref)]) - u).max() > 1e-3


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-5)])
def test_same_sample_training_loop_matches_the_runtime_and_torch(dtype, tol):
    m = NeuralODEModel(9, seed=1, dtype=dtype)
    c = lively(dtype=dtype)
    ref = torch.linspace(-0.6, 0.6, 5, dtype=dtype)[:, None].expand(5, 300).contiguous()
    grads, phis = {}, {}
    for backend in ("fast", "torch", "torchdiffeq"):
        c.zero_grad()
        phi, u = simulate_closed_loop(m, c, ref, dt=DT, backend=backend, hold="zoh")
        controller_loss(m, c, ref, DT, backend, 4e-4, "zoh").backward()
        grads[backend] = [p.grad.clone() for p in c.parameters()]
        phis[backend] = (phi.detach(), u.detach())
    for other in ("torch", "torchdiffeq"):
        for a, b in zip(grads["fast"], grads[other]):
            assert float((a - b).abs().max() / b.abs().max()) <= tol
    # the deployed runtime on the loop's own angles gives the loop's commands
    phi, u = phis["torch"]
    rt = c.runtime(DT)
    rt.reset()
    u_rt = [rt.step(float(phi[2, k]), float(ref[2, k])) for k in range(300)]
    assert np.abs(np.array(u_rt) - u[2].double().numpy()).max() <= (1e-10 if dtype is torch.float64 else 1e-3)


def test_same_sample_options_are_checked():
    with pytest.raises(ValueError, match="dt"):
        NeuralODEController(5, same_sample=True)
    with pytest.raises(ValueError, match="feedthrough"):
        NeuralODEController(5, same_sample=True, dt=DT, feedthrough=True)
    with pytest.raises(ValueError, match="same_sample=True"):
        NeuralODEController(5, dt=DT)
    with pytest.raises(ValueError, match="period 0.02"):
        lively().runtime(0.02)


def test_same_sample_checkpoint_and_c_export(tmp_path):
    c = lively().requires_grad_(False)
    checkpoint.save(c, tmp_path / "ctrl", seed=0)
    back = checkpoint.load(tmp_path / "ctrl")
    assert isinstance(back, NeuralODEController) and back.same_sample and back.dt == DT
    phi, ref = signals(300)
    a, b = back.runtime(DT), c.runtime(DT)
    a.reset()
    b.reset()
    assert [a.step(p, r) for p, r in zip(phi, ref)] == [b.step(p, r) for p, r in zip(phi, ref)]
    paths = export(c, tmp_path / "out", dt=DT)
    assert "anodec_d[2]" in paths["c"].read_text()  # the same-sample read is a feedthrough of the folded step
    if shutil.which("cc") is not None:
        from .test_export import compile_driver, python_run, run_c_with_reset

        exe = compile_driver(tmp_path / "out", tmp_path)
        phi, ref = signals(4000, seed=3)
        u_c, half = run_c_with_reset(exe, phi, ref)
        u_py = np.concatenate([python_run(c, phi[:half], ref[:half]), python_run(c, phi[half:], ref[half:])])
        assert np.abs(u_c - u_py).max() <= 1e-9


@pytest.mark.parametrize("loss", LOSSES)
def test_loss_norms_fast_equals_torch(loss):
    m = NeuralODEModel(9, seed=1, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    u = torch.rand(5, 200, generator=g, dtype=torch.float64) * 12 - 6
    phi = torch.rand(5, 200, generator=g, dtype=torch.float64)
    out = {}
    for backend in ("fast", "torch"):
        m.zero_grad()
        m.requires_grad_(True)
        value = model_loss(m, u, phi, DT, backend, "zoh", loss=loss)
        value.backward()
        out[backend] = (float(value.detach()), [p.grad.clone() for p in m.parameters()])
    assert out["fast"][0] == pytest.approx(out["torch"][0], rel=1e-12)
    for a, b in zip(out["fast"][1], out["torch"][1]):
        assert float((a - b).abs().max() / b.abs().max()) <= 1e-10
    # the kernel objective fit_model uses (no autograd) gives the same loss and gradient
    from anodec.kernels import _ModelObjective

    value, grads = _ModelObjective(u, phi, DT, "zoh", None, loss=loss)(*m.parameters())
    assert value == pytest.approx(out["torch"][0], rel=1e-12)
    for a, b in zip(grads, out["torch"][1]):
        assert float((a - b).abs().max() / b.abs().max()) <= 1e-10
    with pytest.raises(ValueError, match="loss must be one of"):
        model_loss(m, u, phi, DT, "fast", loss="huber")


def test_minibatches_make_that_many_updates_per_step(monkeypatch):
    m = NeuralODEModel(9, seed=1, dtype=torch.float32).requires_grad_(False)
    calls = []
    real = training._adam_step
    monkeypatch.setattr(training, "_adam_step", lambda *a: calls.append(1) or real(*a))
    c, fit = fit_controller(m, phi_min=-0.5, phi_max=0.5, u_min=-6, u_max=6, duration=0.5, steps=3, batch_size=6,
                            minibatches=5, progress=False, hold="zoh", same_sample=True)
    assert len(calls) == 15 and len(fit.history["train_loss"]) == 3
    assert c.same_sample and c.dt == DT
    with pytest.raises(ValueError, match="minibatches"):
        fit_controller(m, phi_min=-0.5, phi_max=0.5, u_min=-6, u_max=6, steps=1, minibatches=0, progress=False)


def test_paper_is_what_the_authors_ran_and_text_is_the_old_recipe():
    assert RECIPES["paper"] is PAPER and RECIPES["paper-text"] is PAPER_TEXT
    assert (PAPER.hold, PAPER.same_sample, PAPER.controller_batch_size, PAPER.controller_minibatches, PAPER.loss) == \
        ("zoh", True, 6, 5, "squared")
    assert (PAPER_TEXT.hold, PAPER_TEXT.same_sample, PAPER_TEXT.controller_batch_size,
            PAPER_TEXT.controller_minibatches) == ("linear", False, 50, 1)
    # the reproduction's training configuration is recipe="paper" (it cannot drift from it)
    assert rp.TrainConfig(setup=1) == rp.TrainConfig.of(PAPER, 1)
    for bad in ({"loss": "l1"}, {"same_sample": 1}, {"controller_minibatches": 0}, {"controller_batch_size": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PaperRecipe(**bad)  # pyright: ignore[reportArgumentType]

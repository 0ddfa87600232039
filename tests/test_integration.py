import math

import numpy as np
import pytest
import torch

from anodec import NeuralODEController, NeuralODEModel
from anodec.integration import linear_interpolant, rk4_solve, simulate_closed_loop, simulate_model


def _rk4_error(dt: float) -> float:
    # dx/dt = A x with a damped oscillator; the exact solution is expm(A t) x0.
    A = torch.tensor([[0.0, 1.0], [-4.0, -0.4]], dtype=torch.float64)
    x0 = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    T = 2.0
    n = int(round(T / dt))
    xs = rk4_solve(lambda t, x: x @ A.T, x0, n, dt)
    exact = torch.linalg.matrix_exp(A * T) @ x0[0]
    return float(torch.linalg.norm(xs[-1, 0] - exact))


def test_rk4_is_fourth_order():
    ratio = _rk4_error(0.02) / _rk4_error(0.01)
    assert 14.0 < ratio < 18.0, ratio


def test_linear_interpolant_hits_samples_and_midpoints():
    s = torch.tensor([[0.0, 1.0, 3.0]], dtype=torch.float64)
    g = linear_interpolant(s, 0.5)
    assert float(g(0.0)) == 0.0 and float(g(0.5)) == 1.0 and float(g(0.75)) == 2.0 and float(g(1.0)) == 3.0


def test_torch_and_torchdiffeq_backends_agree():
    model = NeuralODEModel(seed=1)
    ctl = NeuralODEController(seed=2)
    u = torch.randn(3, 60, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = simulate_model(model, u, backend="torch")
    b = simulate_model(model, u, backend="torchdiffeq", method="rk4")
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    ref = torch.rand(4, 60, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    pa, ua = simulate_closed_loop(model, ctl, ref, backend="torch")
    pb, ub = simulate_closed_loop(model, ctl, ref, backend="torchdiffeq", method="rk4")
    torch.testing.assert_close(pa, pb, rtol=0, atol=1e-12)
    torch.testing.assert_close(ua, ub, rtol=0, atol=1e-12)


def test_adaptive_torchdiffeq_solver_is_close_to_rk4():
    model = NeuralODEModel(seed=3)
    u = torch.sin(torch.linspace(0, 6, 100, dtype=torch.float64))[None]
    a = simulate_model(model, u, backend="torch")
    b = simulate_model(model, u, backend="torchdiffeq", method="dopri5", rtol=1e-9, atol=1e-9)
    assert float((a - b).abs().max().detach()) < 1e-6


def test_model_starts_at_its_output_bias():
    model = NeuralODEModel(seed=0)
    with torch.no_grad():
        model.b2.fill_(0.7)
    phi = simulate_model(model, torch.zeros(2, 10, dtype=torch.float64), backend="torch")
    assert torch.allclose(phi[:, 0], torch.full((2,), 0.7, dtype=torch.float64))


@pytest.mark.parametrize(
    "u, match",
    [
        (torch.zeros(10, dtype=torch.float64), r"shape \(B, N\)"),
        (torch.zeros(2, 1, dtype=torch.float64), "N >= 2"),
        (torch.tensor([[0.0, math.nan, 0.0]], dtype=torch.float64), "NaN or inf"),
        (np.zeros((2, 5)), "torch.Tensor"),
    ],
)
def test_bad_signals_raise_clear_errors(u, match):
    with pytest.raises((ValueError, TypeError), match=match):
        simulate_model(NeuralODEModel(), u, backend="torch")


def test_unknown_backend_is_rejected():
    with pytest.raises(ValueError, match="backend must be one of"):
        simulate_model(NeuralODEModel(), torch.zeros(1, 5, dtype=torch.float64), backend="jax")

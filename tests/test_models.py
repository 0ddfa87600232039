import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from anodec import PID, NeuralODEController, NeuralODEModel
from anodec.controllers import fold_linear_rk4
from anodec.integration import rk4_step


def n_params(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_paper_parameter_counts():
    assert n_params(NeuralODEModel()) == 109
    assert n_params(NeuralODEController()) == 46


def test_latent_sizes_are_arguments():
    assert n_params(NeuralODEModel(latent_size=4)) == 4 * 5 + 4 + 4 + 1
    assert n_params(NeuralODEController(latent_size=3)) == 3 * 5 + 3 + 3 + 1


def test_same_seed_same_parameters_other_seed_other_parameters():
    a, b, c = NeuralODEModel(seed=7), NeuralODEModel(seed=7), NeuralODEModel(seed=8)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    assert not torch.equal(a.A1, c.A1)


@settings(max_examples=200, deadline=None)
@given(
    xi=st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=5, max_size=5),
    seed=st.integers(0, 10_000),
    bounds=st.tuples(st.floats(-10, 0, exclude_max=True), st.floats(0.01, 10)),
)
def test_controller_output_stays_in_bounds(xi, seed, bounds):
    u_min, u_max = bounds
    ctl = NeuralODEController(u_min=u_min, u_max=u_max, seed=seed)
    u = float(ctl.output(torch.tensor([xi], dtype=torch.float64))[0].detach())
    assert u_min <= u <= u_max


@settings(max_examples=50, deadline=None)
@given(phi=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=20, max_size=20), seed=st.integers(0, 1000))
def test_deployed_controller_output_stays_in_bounds(phi, seed):
    rt = NeuralODEController(seed=seed).runtime(0.01)
    rt.reset()
    for p in phi:
        assert -6.0 <= rt.step(p, 0.0) <= 6.0


def test_folded_rk4_equals_rk4_step():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(5, 5)), rng.normal(size=(5, 3))
    x, w = rng.normal(size=5), rng.normal(size=3)
    M, N = fold_linear_rk4(A, B, 0.01)
    At, Bt, wt = (torch.tensor(v) for v in (A, B, w))
    expected = rk4_step(lambda t, z: At @ z + Bt @ wt, 0.0, torch.tensor(x), 0.01)
    np.testing.assert_allclose(M @ x + N @ w, expected.numpy(), rtol=1e-13, atol=1e-14)


def test_pid_clips_and_integrates():
    rt = PID(kp=2, ki=30).runtime(0.01)
    rt.reset()
    assert rt.step(0.0, 10.0) == 6.0  # clipped
    rt2 = PID(kp=0, ki=10).runtime(0.01)
    rt2.reset()
    rt2.step(0.0, 1.0)
    assert np.isclose(rt2.step(0.0, 1.0), 0.1)


def test_pid_anti_windup_stops_integration_in_saturation():
    rt = PID(kp=2, ki=30).runtime(0.01)
    rt.reset()
    for _ in range(100):
        rt.step(0.0, 5.0)  # saturated the whole time
    assert rt.integral == 0.0
    plain = PID(kp=2, ki=30, anti_windup=False).runtime(0.01)
    plain.reset()
    for _ in range(100):
        plain.step(0.0, 5.0)
    assert plain.integral > 4.0


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: NeuralODEController(u_min=1.0, u_max=1.0), "u_min must be < u_max"),
        (lambda: PID(u_min=2.0, u_max=-2.0), "u_min must be < u_max"),
        (lambda: NeuralODEModel(latent_size=0), "latent_size"),
        (lambda: PID(kp=float("nan")), "PID.kp"),
    ],
)
def test_bad_hyperparameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()

"""The training loops' fast paths give torch's own bits.

``anodec.training._Adam`` (clip and Adam without the ``Optimizer`` machinery)
against ``clip_grad_norm_`` + ``torch.optim.Adam``, and
``anodec.kernels._ModelObjective`` (the model loss and its gradients without
autograd) against ``model_loss(...).backward()``: equal bit for bit.
"""

import math

import numpy as np
import pytest
import torch

from anodec import kernels
from anodec.models import NeuralODEModel
from anodec.training import _Adam, _adam_step, _model_step_fn, fit_model, model_loss

DT = 0.01


def _data(B: int, n: int = 160, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    u = np.stack([2.0 * np.sin(2 * np.pi * rng.uniform(0.3, 2.0) * t + rng.uniform(0, 6)) + rng.normal(0, 0.3, n)
                  for _ in range(B)])
    phi = 0.3 * np.tanh(np.cumsum(u, axis=1) * DT) + rng.normal(0, 0.01, (B, n))
    return u, phi


def _equal(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and bool(torch.equal(a, b))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_adam_gives_torch_adams_bits(dtype):
    gen = torch.Generator().manual_seed(3)
    shapes = [(9, 10), (9,), (1, 9), (1,), (37,)]
    ours = [torch.randn(s, generator=gen, dtype=dtype) for s in shapes]
    theirs = [p.clone().requires_grad_() for p in ours]
    opt = torch.optim.Adam(theirs, lr=3e-3)
    adam = _Adam(ours, 3e-3, 0.7)
    for k in range(60):
        # large gradients (clipped) and small ones (not), and a parameter that has none for a while
        scale = 5.0 if k % 3 == 0 else 0.01
        grads = [scale * torch.randn(s, generator=gen, dtype=dtype) for s in shapes]
        if k < 20:
            grads[4] = None
        opt.zero_grad(set_to_none=True)
        for p, g in zip(theirs, grads):
            p.grad = None if g is None else g.clone()
        torch.nn.utils.clip_grad_norm_(theirs, 0.7)
        opt.step()
        adam.step([None if g is None else g.clone() for g in grads])
        for a, b in zip(ours, theirs):
            assert _equal(a, b.detach()), f"step {k}: parameter of shape {tuple(a.shape)} differs"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("B", [5, 13])
def test_model_objective_gives_autograds_bits(dtype, hold, weighted, B):
    u, phi = _data(B)
    ut, pt = torch.tensor(u, dtype=dtype), torch.tensor(phi, dtype=dtype)
    w = None
    if weighted:
        m = np.ones_like(u)
        m[1, 100:] = 0.0
        m[B - 1, 60:] = 0.0
        w = torch.tensor(m, dtype=dtype)
    model = NeuralODEModel(9, seed=4, dtype=dtype)
    loss = model_loss(model, ut, pt, DT, "fast", hold, weights=w)
    loss.backward()
    value, grads = kernels._ModelObjective(ut, pt, DT, hold, w)(*model.parameters())
    assert value == float(loss.detach())
    assert grads is not None
    for (name, p), g in zip(model.named_parameters(), grads):
        assert p.grad is not None
        assert _equal(g, p.grad), f"gradient of {name} differs"


def test_model_objective_reports_a_nonfinite_loss_without_gradients():
    u, phi = _data(5)
    ut, pt = torch.tensor(u, dtype=torch.float32), torch.tensor(phi, dtype=torch.float32)
    model = NeuralODEModel(9, seed=0, dtype=torch.float32)
    with torch.no_grad():
        model.A2.fill_(math.inf)
    value, grads = kernels._ModelObjective(ut, pt, DT)(*model.parameters())
    assert not math.isfinite(value) and grads is None


def test_model_objective_rejects_mismatched_shapes():
    u, phi = _data(5)
    with pytest.raises(ValueError, match="share one"):
        kernels._ModelObjective(torch.tensor(u), torch.tensor(phi[:4]), DT)


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_fast_model_step_trains_as_the_autograd_step(hold):
    """Whole optimizer steps: the fast path and autograd + torch's Adam end at the same parameters and losses."""
    u, phi = _data(5, seed=2)
    ut, pt = torch.tensor(u, dtype=torch.float32), torch.tensor(phi, dtype=torch.float32)
    fast, ref = NeuralODEModel(9, seed=1), NeuralODEModel(9, seed=1)
    fast, ref = fast.to(torch.float32), ref.to(torch.float32)
    step = _model_step_fn(fast, ut, pt, DT, "fast", hold, None, 1e-2, 1.0)
    params = list(ref.parameters())
    opt = torch.optim.Adam(params, lr=1e-2)
    for k in range(40):
        opt.zero_grad(set_to_none=True)
        loss = model_loss(ref, ut, pt, DT, "fast", hold)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        assert step() == float(loss.detach()), f"loss differs at step {k}"
    for (name, a), b in zip(fast.named_parameters(), params):
        assert _equal(a.detach(), b.detach()), f"{name} differs after 40 steps"


def test_fit_model_gives_the_same_model_on_the_fast_and_the_autograd_path(monkeypatch):
    u, phi = _data(6, seed=5)
    kw = dict(steps=30, val_every=5, progress=False, seed=3)
    fast, r_fast = fit_model(u[:5], phi[:5], u[5:], phi[5:], **kw)

    def autograd_step(model, u, phi, dt, backend, hold, weights, lr, clip, loss):
        params = list(model.parameters())
        opt = _Adam(params, lr, clip)
        return lambda: _adam_step(opt, params, lambda: model_loss(model, u, phi, dt, backend, hold, weights=weights,
                                                                  loss=loss))

    monkeypatch.setattr("anodec.training._model_step_fn", autograd_step)
    slow, r_slow = fit_model(u[:5], phi[:5], u[5:], phi[5:], **kw)
    assert r_fast.history == r_slow.history and r_fast.best_step == r_slow.best_step
    for (name, a), b in zip(fast.state_dict().items(), slow.state_dict().values()):
        assert _equal(a, b), f"{name} differs"


@pytest.mark.parametrize("kw, match", [(dict(lr=-1e-3), "lr must be"), (dict(lr=math.nan), "lr must be"),
                                       (dict(clip=0.0), "clip must be"), (dict(clip=-1.0), "clip must be")])
def test_fit_model_rejects_a_bad_learning_rate_or_clip(kw, match):
    u, phi = _data(2, n=20)
    with pytest.raises(ValueError, match=match):
        fit_model(u[:1], phi[:1], u[1:], phi[1:], steps=1, progress=False, **kw)

"""Back-calculation anti-windup in the controller class: kernels against references, runtime, PI start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from anodec import kernels as K
from anodec.controllers import NeuralODEController, pi_controller
from anodec.integration import closed_loop_rollout_torchdiffeq
from anodec.models import NeuralODEModel
from anodec.pipeline import evaluate
from anodec.plants.model_rig import ModelRig

from .test_hold import assert_sampled_loop_is
from .test_kernels import TOL, _ctrl_params, _model_params, _rel, _smooth, assert_grads_close

DT = 0.01
AW = 3.0


def _cl_case(dtype, hold, aw, B=11, N=80, seed=1, feedthrough=False, zone=0.0):
    """Fused kernel and torchdiffeq reference on one random closed loop: (phi, u, gradients) of each."""
    g = torch.Generator().manual_seed(seed)
    mp = _model_params(9, dtype, g)
    cp = _ctrl_params(5, dtype, g)
    cD = (torch.randn(1, 2, generator=g, dtype=dtype) * 2.0).requires_grad_() if feedthrough else None
    if not feedthrough:
        with torch.no_grad():
            cp[2].mul_(4.0)  # drive the output into saturation, where the anti-windup term acts
    ref = (torch.rand(B, 1, generator=g, dtype=dtype) - 0.5).expand(B, N).contiguous() + 0.2 * _smooth(B, N, dtype, g, 0.5)
    ref.requires_grad_()
    wrt = [*mp, *cp] + ([cD] if feedthrough else []) + [ref]
    out = []
    for f in (K.closed_loop_rollout, closed_loop_rollout_torchdiffeq):
        phi, u = f(*mp, *cp, ref, DT, -6.0, 6.0, hold=hold, anti_windup=aw, cD=cD, anti_windup_zone=zone)
        loss = ((phi - ref) ** 2).mean() + 1e-3 * (u**2).mean()
        out.append((phi.detach(), u.detach(), torch.autograd.grad(loss, wrt)))
    return out


def _assert_parity(case, dtype, tol=None) -> None:
    (pf, uf, gf), (pr, ur, gr) = case
    tol = TOL[dtype] if tol is None else tol
    assert _rel(pf, pr) <= tol and _rel(uf, ur) <= tol
    assert_grads_close(gf, gr, dtype, tol)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_anti_windup_kernel_parity(dtype, hold):
    _assert_parity(_cl_case(dtype, hold, AW), dtype)


def test_anti_windup_changes_the_loop_and_zero_is_the_paper_class():
    (p0, u0, g0), _ = _cl_case(torch.float64, "linear", 0.0)
    (pa, ua, ga), _ = _cl_case(torch.float64, "linear", AW)
    assert _rel(pa, p0) > 1e-4  # a real effect in saturation
    g = torch.Generator().manual_seed(1)
    mp, cp = _model_params(9, torch.float64, g), _ctrl_params(5, torch.float64, g)
    ref = torch.zeros(3, 40, dtype=torch.float64) + 0.2
    a = K.closed_loop_rollout(*mp, *cp, ref, DT, -6.0, 6.0)
    b = K.closed_loop_rollout(*mp, *cp, ref, DT, -6.0, 6.0, anti_windup=0.0)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_anti_windup_is_rejected(bad):
    with pytest.raises(ValueError, match="anti_windup must be a finite gain >= 0"):
        NeuralODEController(5, anti_windup=bad)
    g = torch.Generator().manual_seed(0)
    mp, cp = _model_params(9, torch.float64, g), _ctrl_params(5, torch.float64, g)
    with pytest.raises(ValueError, match="anti_windup must be a finite gain >= 0"):
        K.closed_loop_rollout(*mp, *cp, torch.zeros(2, 10, dtype=torch.float64), DT, -6.0, 6.0, anti_windup=bad)


def test_sampled_loop_with_anti_windup_is_the_deployed_loop():
    """hold="zoh" with anti-windup is NeuralControllerRuntime on the model as a plant, for every backend."""
    model = NeuralODEModel(9, seed=2, dtype=torch.float64)
    controller = pi_controller(8.0, 60.0, -6.0, 6.0, anti_windup=True)
    assert controller.anti_windup > 0
    ref = np.concatenate([np.full(60, 1.5), np.linspace(1.5, -1.0, 60)])  # far: the output saturates
    rig = ModelRig(model, DT, -6.0, 6.0, -30.0, 30.0)
    trial = evaluate(rig, controller, ref)
    assert np.mean(np.abs(trial.u) > 5.9) > 0.2
    assert_sampled_loop_is(trial, model, controller, ref)


def test_anti_windup_stops_the_integrator_winding_up():
    """On a saturating reference, the integrator of the anti-windup PI stays bounded; without it, it grows."""
    model = NeuralODEModel(9, seed=2, dtype=torch.float64)
    ref = np.full(300, 50.0)  # unreachable: the output saturates throughout
    states = {}
    for aw in (False, True):
        rt = pi_controller(8.0, 60.0, -6.0, 6.0, anti_windup=aw).runtime(DT)
        rt.reset()
        rig = ModelRig(model, DT, -6.0, 6.0, -1e6, 1e6)
        phi = rig.reset()
        for r in ref:
            phi = rig.step(rt.step(phi, float(r)))
        states[aw] = abs(rt.xi[0])
    assert states[False] > 10 * states[True]


def test_anti_windup_survives_the_checkpoint(tmp_path):
    from anodec.checkpoint import load, save

    c = pi_controller(2.0, 30.0, -6.0, 6.0, anti_windup=True)
    save(c, tmp_path / "c", seed=0)
    back = load(tmp_path / "c")
    assert back.anti_windup == c.anti_windup
    assert "anti_windup" not in NeuralODEController(5).hyperparameters()


# ---------------------------------------------------------------------------
# direct feedthrough


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("aw", [0.0, AW])
def test_feedthrough_kernel_parity(dtype, hold, aw):
    _assert_parity(_cl_case(dtype, hold, aw, seed=3, feedthrough=True), dtype)


def test_feedthrough_parity_wide_chunk_f64():
    """50 references: one 64-lane chunk, as in controller training."""
    _assert_parity(_cl_case(torch.float64, "linear", AW, B=50, N=120, seed=5, feedthrough=True), torch.float64, 1e-10)


def test_zero_feedthrough_is_the_class_without_it():
    g = torch.Generator().manual_seed(1)
    mp, cp = _model_params(9, torch.float64, g), _ctrl_params(5, torch.float64, g)
    ref = torch.zeros(3, 40, dtype=torch.float64) + 0.2
    a = K.closed_loop_rollout(*mp, *cp, ref, DT, -6.0, 6.0)
    b = K.closed_loop_rollout(*mp, *cp, ref, DT, -6.0, 6.0, cD=torch.zeros(1, 2, dtype=torch.float64))
    assert all(torch.allclose(x, y, rtol=0, atol=1e-14) for x, y in zip(a, b))
    with pytest.raises(ValueError, match="feedthrough cD must have 2 entries"):
        K.closed_loop_rollout(*mp, *cp, ref, DT, -6.0, 6.0, cD=torch.zeros(3, dtype=torch.float64))


@pytest.mark.parametrize("aw", [False, True])
def test_sampled_loop_with_feedthrough_is_the_deployed_loop(aw):
    model = NeuralODEModel(9, seed=2, dtype=torch.float64)
    controller = pi_controller(8.0, 60.0, -6.0, 6.0, anti_windup=aw, feedthrough=True)
    assert controller.feedthrough and sum(p.numel() for p in controller.parameters()) == 48
    ref = np.concatenate([np.full(60, 1.5), np.linspace(1.5, -1.0, 60)])
    rig = ModelRig(model, DT, -6.0, 6.0, -30.0, 30.0)
    trial = evaluate(rig, controller, ref)
    assert trial.u[0] > 5.0  # the proportional path acts at once: u_0 = tanh(kp (r_0 - phi_0) / half)
    assert_sampled_loop_is(trial, model, controller, ref)


def test_feedthrough_trains_and_survives_checkpoint_and_export(tmp_path):
    from anodec.checkpoint import load, save
    from anodec.training import controller_loss

    model = NeuralODEModel(9, seed=2, dtype=torch.float64).requires_grad_(False)
    c = pi_controller(2.0, 30.0, -6.0, 6.0, anti_windup=True, feedthrough=True)
    ref = torch.full((4, 50), 0.3, dtype=torch.float64)
    loss = controller_loss(model, c, ref, DT, "fast", 1e-3)
    loss.backward()
    assert c.D.grad is not None and torch.all(torch.isfinite(c.D.grad)) and c.D.grad.abs().sum() > 0
    save(c, tmp_path / "c", seed=0)
    back = load(tmp_path / "c")
    assert back.feedthrough and torch.equal(back.D, c.D)
    with pytest.raises(ValueError, match="feedthrough must be True or False"):
        NeuralODEController(5, feedthrough="yes")


# ---------------------------------------------------------------------------
# the leak-free form: anti_windup (clip(v, -c, c) - v)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("feedthrough", [False, True])
def test_anti_windup_zone_kernel_parity(dtype, hold, feedthrough):
    _assert_parity(_cl_case(dtype, hold, AW, seed=4, feedthrough=feedthrough, zone=1.0), dtype)


def test_anti_windup_zone_acts_only_beyond_it():
    """The zone's term changes a saturating loop, and a zone wider than every |v| is no anti-windup at all."""
    (p0, _, _), _ = _cl_case(torch.float64, "linear", 0.0, seed=4)
    (pz, _, _), _ = _cl_case(torch.float64, "linear", AW, seed=4, zone=1.0)
    (pw, _, gw), _ = _cl_case(torch.float64, "linear", AW, seed=4, zone=1e6)
    (_, _, g0), _ = _cl_case(torch.float64, "linear", 0.0, seed=4)
    assert _rel(pz, p0) > 1e-4
    assert torch.equal(pw, p0)  # the reverse pass compiles to other instructions: equal to rounding
    assert all(torch.allclose(a, b, rtol=1e-12, atol=1e-17) for a, b in zip(gw, g0))


class _Lever:
    """A first-order plant, phi' = (0.1 u - phi) / 0.2: holding phi = 0.3 rad needs u = 3 (half the range)."""

    dt, u_min, u_max, phi_min, phi_max = DT, -6.0, 6.0, -1.0, 1.0

    def reset(self) -> float:
        self.phi = 0.0
        return self.phi

    def step(self, u: float) -> float:
        self.phi += DT * (0.1 * u - self.phi) / 0.2
        return self.phi


@pytest.mark.parametrize("zone", [0.0, 2.0])
def test_anti_windup_zone_removes_the_steady_offset(zone):
    """The tanh form leaks the integrator where the held command is away from mid-range; the zone does not."""
    c = pi_controller(5.0, 20.0, -6.0, 6.0, anti_windup=True, feedthrough=True, anti_windup_zone=zone)
    trial = evaluate(_Lever(), c, np.full(800, 0.3))
    err, u = float(np.mean(0.3 - trial.phi[-100:])), float(np.mean(trial.u[-100:]))
    if zone:
        assert abs(err) < 1e-4 and abs(u - 3.0) < 1e-3
    else:  # about atanh(aw (v - tanh v)) / ki-scaled: 2 degrees here
        assert err > 0.02 and u < 2.8


def test_sampled_loop_with_anti_windup_zone_is_the_deployed_loop():
    model = NeuralODEModel(9, seed=2, dtype=torch.float64)
    controller = pi_controller(8.0, 60.0, -6.0, 6.0, anti_windup=True, feedthrough=True, anti_windup_zone=1.5)
    ref = np.concatenate([np.full(60, 1.5), np.linspace(1.5, -1.0, 60)])
    rig = ModelRig(model, DT, -6.0, 6.0, -30.0, 30.0)
    trial = evaluate(rig, controller, ref)
    assert np.mean(np.abs(trial.u) > 5.9) > 0.2
    assert_sampled_loop_is(trial, model, controller, ref)


def test_anti_windup_zone_survives_the_checkpoint_and_is_validated(tmp_path):
    from anodec.checkpoint import load, save

    c = pi_controller(2.0, 30.0, -6.0, 6.0, anti_windup=True, anti_windup_zone=2.0)
    assert c.anti_windup_zone == 2.0
    save(c, tmp_path / "c", seed=0)
    assert load(tmp_path / "c").anti_windup_zone == 2.0
    assert "anti_windup_zone" not in pi_controller(2.0, 30.0, -6.0, 6.0, anti_windup=True).hyperparameters()
    assert pi_controller(2.0, 30.0, -6.0, 6.0, anti_windup_zone=2.0).anti_windup_zone == 0.0  # no anti-windup
    for bad in (-1.0, float("nan"), True):
        with pytest.raises(ValueError, match="anti_windup_zone must be a finite pre-activation >= 0"):
            NeuralODEController(5, anti_windup=1.0, anti_windup_zone=bad)
    mp = _model_params(9, torch.float64, torch.Generator().manual_seed(0))
    cp = _ctrl_params(5, torch.float64, torch.Generator().manual_seed(1))
    with pytest.raises(ValueError, match="anti_windup_zone must be a finite pre-activation >= 0"):
        K.closed_loop_rollout(*mp, *cp, torch.zeros(2, 10, dtype=torch.float64), DT, -6.0, 6.0, anti_windup=1.0,
                              anti_windup_zone=-1.0)

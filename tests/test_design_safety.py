"""run_trial / evaluate / design against careless rigs, controllers and callers (issue 12); no training."""

from __future__ import annotations

import importlib
import math
import os
import signal

import numpy as np
import pytest
import torch

from anodec.data import load_recording
from anodec.training import FitResult

D = importlib.import_module("anodec.pipeline")  # the module of design(), run_trial(), evaluate()


class FakeRig:
    """A first-order plant that records every command it is given."""

    dt, u_min, u_max, phi_min, phi_max = 0.01, -6.0, 6.0, -1.0, 1.0

    def __init__(self, reset_value=0.9, step_value=None, interrupt_at=None, sig=None) -> None:
        self.reset_value, self.step_value = reset_value, step_value
        self.sent: list[float] = []
        self.stops: list[tuple] = []
        self.resets = 0
        self.interrupt_at, self.sig = interrupt_at, sig
        self.phi = 0.0

    def reset(self):
        self.resets += 1
        if self.interrupt_at is not None and self.resets == self.interrupt_at:
            if self.sig is None:
                raise KeyboardInterrupt
            os.kill(os.getpid(), self.sig)
        self.phi = 0.9
        return self.reset_value

    def step(self, u):
        self.sent.append(u)
        self.phi = 0.9 * self.phi + 0.01 * u
        return self.phi if self.step_value is None else self.step_value


class StoppableRig(FakeRig):
    def safe_stop(self, reason, detail):
        self.stops.append((reason, detail))


class Const:
    def __init__(self, values):
        self.values = list(values)

    def reset(self):
        pass

    def step(self, phi, ref):
        return self.values.pop(0) if self.values else 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "0.5", True, None, np.array([1.0, 2.0])],
                         ids=["nan", "inf", "-inf", "str", "bool", "none", "vector"])
def test_invalid_controller_output_never_reaches_the_plant(bad):
    rig = StoppableRig()
    with pytest.raises(D.RigError, match="not a finite number.*not sent"):
        D.evaluate(rig, Const([1.0, 2.0, bad]), np.full(10, 0.3))
    assert rig.sent == [1.0, 2.0] and all(math.isfinite(u) for u in rig.sent)
    assert len(rig.stops) == 1  # a rig that can be stopped is stopped first
    plain = FakeRig()  # a plain Rig (no safe_stop): the error alone
    with pytest.raises(D.RigError):
        D.run_trial(plain, controller=Const([bad]), reference=np.full(10, 0.3))
    assert plain.sent == []


class UnackedStop:
    acknowledged = False

    def __init__(self, detail):
        self.detail = detail + "; the SAFE_STOP was NOT acknowledged by the embedded side after 3 tries: check the rig"


class UnansweredRig(FakeRig):
    """safe_stop() reports that the embedded side did not acknowledge (as UdpRig's SafeStop does)."""

    def safe_stop(self, reason, detail):
        self.stops.append((reason, detail))
        return UnackedStop(detail)


def test_an_unacknowledged_stop_is_in_the_error():
    rig = UnansweredRig()
    with pytest.raises(D.RigError, match=r"controller output nan at sample 2 is not a finite number .*not sent to the "
                                         r"plant; the SAFE_STOP was NOT acknowledged .*check the rig$"):
        D.evaluate(rig, Const([1.0, 2.0, math.nan]), np.full(10, 0.3))
    with pytest.raises(D.RigError, match="returned phi=50.0 .*NOT acknowledged"):
        D.run_trial(UnansweredRig(step_value=50.0), np.zeros(5))
    with pytest.raises(D.RigError) as info:  # an acknowledged stop adds nothing
        D.evaluate(StoppableRig(), Const([math.nan]), np.full(10, 0.3))
    assert "acknowledged" not in str(info.value)


def test_numpy_and_torch_scalars_are_fine():
    rig = FakeRig()
    trial = D.evaluate(rig, Const([np.float32(1.0), torch.tensor(2.0), np.array([3.0]), 4]), np.full(6, 0.3))
    assert rig.sent[:4] == [1.0, 2.0, 3.0, 4.0] and np.isfinite(trial.rmse_deg)


@pytest.mark.parametrize("value, match", [("0.5", "expected a float"), (True, "expected a float"),
                                          (50.0, "far outside"), (-3.5, "far outside"), (math.nan, "finite")],
                         ids=["str", "bool", "50rad", "-3.5rad", "nan"])
def test_implausible_rig_values_are_rejected(value, match):
    with pytest.raises(D.RigError, match=match):
        D.run_trial(FakeRig(reset_value=value), np.zeros(5))
    rig = StoppableRig(step_value=value)
    with pytest.raises(D.RigError, match=match):
        D.run_trial(rig, np.zeros(5))
    assert len(rig.stops) == 1
    D.run_trial(FakeRig(reset_value=2.5), np.zeros(5))  # beyond phi_max but within one range width: accepted


def test_reference_outside_the_range_is_an_error():
    with pytest.raises(ValueError, match=r"reference\[3\]=1.5 rad is outside"):
        D.evaluate(FakeRig(), Const([]), np.r_[np.zeros(3), 1.5, np.zeros(3)])


@pytest.mark.parametrize("kw, match", [(dict(seed=1.5), "seed"), (dict(seed=-1), "seed"), (dict(seed=True), "seed"),
                                      (dict(seed=2**32), "seed"), (dict(model_steps=0), "model_steps"),
                                      (dict(controller_steps=-3), "controller_steps"), (dict(n_trials=1), "n_trials"),
                                      (dict(trial_duration=math.nan), "trial_duration"),
                                      (dict(trial_duration=0.005), "shorter than two samples"),
                                      (dict(model_lr=0.0), "model_lr"), (dict(on_interrupt="ignore"), "on_interrupt")],
                         ids=lambda v: str(v) if isinstance(v, str) else None)
def test_design_validates_arguments_before_touching_the_rig(kw, match):
    rig = FakeRig()
    with pytest.raises(ValueError, match=match):
        D.design(rig, recipe="paper", **kw)
    assert rig.resets == 0


def _no_training(monkeypatch, model_result=None, model_exc=None, controller_result=None):
    calls = {"model": 0, "controller": 0}

    def fit_model(*a, **k):
        calls["model"] += 1
        if model_exc is not None:
            raise model_exc
        return object(), model_result or FitResult()

    def fit_controller(*a, **k):
        calls["controller"] += 1
        return object(), controller_result or FitResult()

    paper = importlib.import_module("anodec.recipes.paper")  # the module of the paper recipe's steps
    monkeypatch.setattr(paper, "fit_model", fit_model)
    monkeypatch.setattr(paper, "fit_controller", fit_controller)
    return calls


def test_ctrl_c_during_probing_keeps_the_trials_and_recordings(tmp_path, monkeypatch):
    calls = _no_training(monkeypatch)
    rig = FakeRig(interrupt_at=4)
    with pytest.raises(D.DesignInterrupted) as info:
        D.design(rig, recipe="paper", trial_duration=0.2, record_to=tmp_path / "probes", progress=False)
    err = info.value
    assert isinstance(err, KeyboardInterrupt) and err.stage == "probing" and err.signal_name == "SIGINT"
    assert len(err.trials) == 3 and len(err.recordings) == 3 and calls["model"] == 0
    for i, path in enumerate(err.recordings):
        rec = load_recording(path)
        np.testing.assert_allclose(rec.u, err.trials[i].u, atol=1e-6)
        assert rec.meta["probe_index"] == i
    with pytest.raises(FileExistsError, match="already holds"):  # nothing is overwritten by a second run
        D.design(FakeRig(), recipe="paper", trial_duration=0.2, record_to=tmp_path / "probes", progress=False)


def test_sigterm_during_probing_is_handled_and_the_handler_restored(monkeypatch):
    _no_training(monkeypatch)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(D.DesignInterrupted) as info:
        D.design(FakeRig(interrupt_at=2, sig=signal.SIGTERM), recipe="paper", trial_duration=0.2, progress=False)
    assert info.value.signal_name == "SIGTERM" and len(info.value.trials) == 1
    assert signal.getsignal(signal.SIGTERM) is before


def test_interrupted_model_learning_trains_no_controller(monkeypatch):
    calls = _no_training(monkeypatch, model_exc=KeyboardInterrupt())  # e.g. during the first validation
    with pytest.raises(D.DesignInterrupted) as info:
        D.design(FakeRig(), recipe="paper", trial_duration=0.2, progress=False)
    assert info.value.stage == "model" and info.value.dataset.u.shape == (6, 20) and calls["controller"] == 0
    calls = _no_training(monkeypatch, model_result=FitResult(stopped="interrupted"))  # later in the loop
    with pytest.raises(D.DesignInterrupted, match="no controller was trained") as info:
        D.design(FakeRig(), recipe="paper", trial_duration=0.2, progress=False)
    assert info.value.model_fit.stopped == "interrupted" and calls["controller"] == 0
    calls = _no_training(monkeypatch, model_result=FitResult(stopped="interrupted"))
    result = D.design(FakeRig(), recipe="paper", trial_duration=0.2, progress=False, on_interrupt="continue")  # only when asked
    assert calls["controller"] == 1 and result.model_fit.stopped == "interrupted"


def test_interrupted_controller_learning_raises_with_the_model(monkeypatch):
    _no_training(monkeypatch, controller_result=FitResult(stopped="interrupted"))
    with pytest.raises(D.DesignInterrupted) as info:
        D.design(FakeRig(), recipe="paper", trial_duration=0.2, progress=False)
    assert info.value.stage == "controller" and info.value.model is not None and info.value.controller is not None

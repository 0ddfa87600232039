"""The loop view (anodec.loop): linear parts, poles and the stability warning, loop gain and margins."""

from __future__ import annotations

import math
import sys
import warnings

import numpy as np
import pytest
import torch

import anodec
from anodec import PID, NeuralODEController, UnstableControllerWarning
from anodec.controllers import pi_controller
from anodec.loop import check_stability, controller_poles, linear_part, loop_gain, margins, plant_linearisation

DT, TAU, GAIN = 0.01, 0.2, 0.15


def linear_model(tau: float = TAU, gain: float = GAIN) -> anodec.NeuralODEModel:
    """``dxi/dt = tanh((-xi + gain u) / tau)``, ``phi = xi``: linearised, the first-order plant of the tests."""
    m = anodec.NeuralODEModel(1)
    with torch.no_grad():
        m.A1.copy_(torch.tensor([[-1.0 / tau, gain / tau]], dtype=m.A1.dtype))
        m.b1.zero_()
        m.A2.fill_(1.0)
        m.b2.zero_()
    return m


def transfer(part, z: complex, column: int = 0) -> complex:
    n = part.A.shape[0]
    return complex(part.C @ np.linalg.solve(z * np.eye(n) - part.A, part.B[:, column]) + part.D[column])


def test_pid_linear_part_is_the_sampled_pi():
    part = linear_part(PID(kp=2.0, ki=30.0), DT)
    for w in (0.3, 3.0, 30.0):
        z = np.exp(1j * w * DT)
        assert transfer(part, z) == pytest.approx(-2.0 - 30.0 * DT / (z - 1))
    assert controller_poles(PID(kp=2.0, ki=30.0), DT).tolist() == [1.0]
    a = DT / (0.02 + DT)
    assert controller_poles(PID(kd=0.1), DT) == pytest.approx([1.0, 1 - a, 0.0])


def test_pi_start_controller_is_the_pi_at_low_frequency_and_an_integrator():
    c = pi_controller(2.0, 30.0, -6.0, 6.0)
    part = linear_part(c, DT)
    assert part.output_gain == 6.0  # half the range: tanh has slope 1 at the middle
    z = np.exp(1j * 1.0 * DT)
    assert transfer(part, z) == pytest.approx(-2.0 - 30.0 * DT / (z - 1), rel=0.02)
    assert check_stability(c, DT) == pytest.approx(1.0, abs=1e-12)  # the integrator: no warning (filterwarnings=error)
    with pytest.raises(ValueError, match="strictly inside"):
        linear_part(c, DT, u=6.0)


def test_untrained_controller_is_unstable_on_its_own_and_warns():
    c = NeuralODEController(seed=0)
    radius = float(np.max(np.abs(controller_poles(c, DT))))
    assert radius > 1.0
    with pytest.warns(UnstableControllerWarning, match=r"\|z\| = 1\.00"):
        assert check_stability(c, DT) == pytest.approx(radius)


def test_export_warns_for_an_unstable_controller_and_still_writes(tmp_path):
    with pytest.warns(UnstableControllerWarning):
        paths = anodec.export(NeuralODEController(seed=0), tmp_path, dt=DT, formats=("json",))
    assert paths["json"].is_file()


def test_cli_export_prints_the_warning_as_one_line(tmp_path, capsys):
    from anodec import checkpoint, cli

    checkpoint.save(NeuralODEController(seed=0), tmp_path / "ctl", seed=0, dt=DT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no Python warning escapes the command
        assert cli.main(["export", str(tmp_path / "ctl.pt"), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert err.count("anodec export: warning: the controller's linear part is unstable") == 1


def test_loop_gain_of_the_pi_on_a_first_order_model_is_analytic():
    model = linear_model()
    Ad, Bd, Cd, u = plant_linearisation(model, DT, 0.3)
    assert u == pytest.approx(0.3 / GAIN)
    a = math.exp(-DT / TAU)
    assert Ad[0, 0] == pytest.approx(a) and Bd[0, 0] == pytest.approx(GAIN * (1 - a))
    L = loop_gain(PID(kp=2.0, ki=30.0), model, DT, 0.3)
    for w in (0.5, 5.0, 50.0):
        z = np.exp(1j * w * DT)
        expected = (2.0 + 30.0 * DT / (z - 1)) * GAIN * (1 - a) / (z - a)
        assert complex(L(z)) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("kp", [2.0, 150.0, 300.0])
def test_margins_closed_loop_stability_matches_the_characteristic_polynomial(kp):
    model = linear_model()
    a, ki, b = math.exp(-DT / TAU), 30.0, GAIN * (1 - math.exp(-DT / TAU))
    # (z - a)(z - 1) + b (kp (z - 1) + ki dt) = 0
    roots = np.roots([1.0, -(1 + a) + b * kp, a - b * kp + b * ki * DT])
    m = margins(PID(kp=kp, ki=ki), model, DT, 0.0)
    assert m.stable == bool(np.all(np.abs(roots) < 1)) == (kp < 300.0)
    if m.stable:
        assert m.phase_margin_deg > 0 and m.gain_margin > 1
    else:
        assert m.gain_margin < 1


def test_no_equilibrium_is_a_clear_error():
    model = linear_model()
    with torch.no_grad():
        model.A2.zero_()
    with pytest.raises(ValueError, match="no unique equilibrium at phi=0.1"):
        plant_linearisation(model, DT, 0.1)


def test_without_python_control_the_error_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(ImportError, match=r"pip install 'anodec\[control\]'"):
        loop_gain(PID(), linear_model(), DT, 0.0)


def test_other_controllers_are_rejected():
    with pytest.raises(TypeError, match="NeuralODEController or a PID"):
        linear_part(object(), DT)
    with pytest.raises(ValueError, match="dt must be"):
        linear_part(PID(), 0.0)

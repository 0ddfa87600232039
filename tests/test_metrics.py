"""Step-response metrics on analytic responses (anodec.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import anodec
from anodec.metrics import classify_reference, family_metrics, step_metrics, trial_metrics
from anodec.signals import evaluation_references

DT = 1e-4
T = np.arange(0.0, 6.0, DT)


def first_order(y0: float, level: float, tau: float, t: np.ndarray = T) -> np.ndarray:
    return level + (y0 - level) * np.exp(-t / tau)


def second_order(zeta: float, wn: float, t: np.ndarray = T) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))


@settings(max_examples=25, deadline=None)
@given(tau=st.floats(0.05, 0.6), y0=st.floats(-1.0, 1.0), level=st.floats(-1.0, 1.0))
def test_first_order_step_has_the_textbook_times(tau, y0, level):
    if abs(level - y0) < 1e-3:
        level = y0 + 0.5
    m = step_metrics(T, first_order(y0, level, tau), np.full(T.size, level))
    assert m.family == "step" and len(m.steps) == 1
    assert m.rise_time_s == pytest.approx(math.log(9) * tau, abs=2 * DT)
    assert m.settling_time_s == pytest.approx(math.log(50) * tau, abs=2 * DT)  # 2 % band: exp(-t/tau) = 0.02
    assert m.overshoot_pct == 0.0
    assert m.steps[0].size == pytest.approx(level - y0)
    # IAE of |level - y0| exp(-t/tau) over 6 s (>= 10 tau): |size| tau
    assert m.iae == pytest.approx(abs(level - y0) * tau, rel=2e-3)
    # the mean of |size| exp(-t/tau) over the last 10 %: at most its value where that tail starts
    assert 0 <= (level - y0) * m.steady_state_error <= (level - y0) ** 2 * math.exp(-T[int(0.9 * T.size)] / tau)


def test_settling_band_is_a_parameter():
    tau = 0.3
    m = step_metrics(T, first_order(0.0, 1.0, tau), np.ones(T.size), band=0.05)
    assert m.settling_time_s == pytest.approx(math.log(20) * tau, abs=2 * DT) and m.band == 0.05


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot_is_the_analytic_one(zeta):
    m = step_metrics(T, second_order(zeta, 6.0), np.ones(T.size))
    assert m.overshoot_pct == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-4)


def test_an_offset_is_the_steady_state_error_and_never_settles_within_a_tight_band():
    y = first_order(0.0, 0.9, 0.2)  # settles 10 % short of the reference 1
    m = step_metrics(T, y, np.ones(T.size))
    assert m.steady_state_error == pytest.approx(0.1, rel=1e-6)
    assert math.isnan(m.settling_time_s)  # outside the 2 % band until the end
    assert math.isnan(m.rise_time_s)  # 90 % of the step (0.9) is the asymptote, never reached
    loose = step_metrics(T, y, np.ones(T.size), band=0.15)  # within 15 %: settled where 0.9 (1 - e) >= 0.85
    assert loose.settling_time_s == pytest.approx(-0.2 * math.log(1 - 0.85 / 0.9), abs=2 * DT)


def test_a_response_that_never_reaches_90_percent_has_no_rise_time():
    y = first_order(0.0, 0.5, 0.2)  # half way to 1
    m = step_metrics(T, y, np.ones(T.size))
    assert math.isnan(m.rise_time_s) and math.isnan(m.settling_time_s)
    assert m.steady_state_error == pytest.approx(0.5, rel=1e-6)


def test_double_step_gives_one_metric_set_per_segment_and_the_worst_of_them():
    half = T.size // 2
    ref = np.concatenate([np.full(half, 0.4), np.full(T.size - half, -0.2)])
    t2 = T[half:] - T[half]
    y1 = first_order(0.0, 0.4, 0.1, T[:half])
    y2 = first_order(float(y1[-1]), -0.2, 0.3, t2)
    m = step_metrics(T, np.concatenate([y1, y2]), ref)
    assert m.family == "double_step" and len(m.steps) == 2
    assert m.steps[1].start == pytest.approx(T[half])
    assert m.steps[1].size == pytest.approx(-0.2 - float(y1[-1]))
    assert m.steps[0].rise_time_s == pytest.approx(math.log(9) * 0.1, abs=2 * DT)
    assert m.steps[1].rise_time_s == pytest.approx(math.log(9) * 0.3, abs=2 * DT)
    assert m.rise_time_s == m.steps[1].rise_time_s and m.settling_time_s == m.steps[1].settling_time_s
    assert m.iae == pytest.approx(m.steps[0].iae + m.steps[1].iae)


def test_spline_reports_rmse_and_iae_only():
    refs = dict(evaluation_references(3, 5.0, 0.01, -1.0, 1.0, seed=0))
    ref = refs["spline_02"]
    t = np.arange(ref.size) * 0.01
    m = step_metrics(t, ref + 0.1, ref)
    assert m.family == "spline" and m.steps == ()
    assert m.rmse == pytest.approx(0.1) and m.iae == pytest.approx(0.1 * ref.size * 0.01)
    assert all(math.isnan(v) for v in (m.overshoot_pct, m.rise_time_s, m.settling_time_s, m.steady_state_error))


def test_families_of_the_evaluation_references():
    refs = evaluation_references(6, 5.0, 0.01, -1.0, 1.0, seed=3)
    assert [classify_reference(r) for _, r in refs] == ["step", "double_step", "spline"] * 2
    assert classify_reference(np.repeat([0.1, 0.3, -0.2], 50)) == "steps"


def test_trial_metrics_and_family_means_on_a_real_loop(first_order):
    trials = {name: anodec.evaluate(first_order, anodec.PID(), ref)
              for name, ref in evaluation_references(6, 3.0, 0.01, -1.0, 1.0, seed=0)}
    ms = [trial_metrics(t) for t in trials.values()]
    assert ms[0].rmse == pytest.approx(math.radians(trials["step_00"].rmse_deg))
    fams = family_metrics(ms)
    assert list(fams) == ["step", "double_step", "spline"]
    assert fams["step"].n_trials == 2 and fams["step"].rmse == pytest.approx((ms[0].rmse + ms[3].rmse) / 2)
    assert math.isnan(fams["spline"].settling_time_s) and fams["spline"].n_settled == 0
    assert fams["step"].n_settled == 2  # the PI settles a 3 s step


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="same|one length"):
        step_metrics(T, T[:-1], T)
    with pytest.raises(ValueError, match="y contains NaN"):
        step_metrics(T[:3], [0.0, np.nan, 1.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="band must be in"):
        step_metrics(T, T, T, band=2.0)
    with pytest.raises(ValueError, match="no reference"):
        trial_metrics(anodec.Trial(t=T[:3], u=T[:3], phi=T[:3]))
    with pytest.raises(ValueError, match="family must be one of"):
        step_metrics(T, T, T, family="ramp")

"""Figures for a user's own plant: Trial.plot(), plot_comparison, plot_bode."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import anodec  # noqa: E402
from anodec import plots  # noqa: E402
from anodec.loop import loop_gain  # noqa: E402

from .conftest import FirstOrderPlant  # noqa: E402
from .test_loop import DT, linear_model  # noqa: E402

REF = np.concatenate([np.full(150, 0.3), np.full(150, -0.2)])


def test_trial_plot_shows_reference_phi_u_and_the_rigs_limits():
    rig = FirstOrderPlant()
    trial = anodec.evaluate(rig, anodec.PID(), REF)
    fig = trial.plot(rig, title="PI")
    ax, ax_u = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels[0] == "reference" and labels[1].startswith("measured: RMSE ") and "OS " in labels[1]
    np.testing.assert_array_equal(ax.get_lines()[1].get_ydata(), trial.phi)
    np.testing.assert_array_equal(ax_u.get_lines()[0].get_ydata(), trial.u)
    limits = sorted(float(line.get_ydata()[0]) for line in ax_u.get_lines()[1:])
    assert limits == [rig.u_min, rig.u_max]
    assert sorted(float(line.get_ydata()[0]) for line in ax.get_lines()[2:]) == [rig.phi_min, rig.phi_max]
    plt.close(fig)


def test_open_loop_trial_plots_without_reference():
    trial = anodec.run_trial(FirstOrderPlant(), np.zeros(50))
    fig = trial.plot()
    assert [line.get_label() for line in fig.axes[0].get_lines()] == ["measured"]
    plt.close(fig)


def test_comparison_has_one_curve_per_controller_with_its_metrics():
    rig = FirstOrderPlant()
    trials = {"PI": anodec.evaluate(rig, anodec.PID(), REF), "P": anodec.evaluate(rig, anodec.PID(ki=0.0), REF)}
    fig = plots.plot_comparison(trials, u_range=(rig.u_min, rig.u_max), unit="rad")
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert labels[0] == "reference"
    rmse = anodec.trial_metrics(trials["P"]).rmse
    assert labels[2].startswith(f"P: RMSE {np.degrees(rmse):.2f}°")
    plt.close(fig)
    with pytest.raises(ValueError, match="another reference"):
        plots.plot_comparison({"a": trials["PI"], "b": anodec.evaluate(rig, anodec.PID(), -REF)})
    with pytest.raises(ValueError, match="at least one trial"):
        plots.plot_comparison({})


def test_bode_plot_up_to_nyquist_with_margins_in_the_legend():
    L = loop_gain(anodec.PID(), linear_model(), DT, 0.0)
    fig = plots.plot_bode({"PI": L})
    ax_m, ax_p = fig.axes
    w = ax_m.get_lines()[0].get_xdata()
    assert w[-1] < np.pi / DT and w[-1] > 0.99 * np.pi / DT
    assert ax_m.get_lines()[0].get_label().startswith("PI: GM ")
    plt.close(fig)

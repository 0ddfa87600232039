import numpy as np
import pytest

from anodec import signals


def test_time_grid_matches_algorithm_1():
    t = signals.time_grid(5.0, 0.01)
    assert t.shape == (500,) and t[0] == 0.0 and np.isclose(t[-1], 4.99)


def test_sinusoid_amplitude_is_sqrt_omega_over_two():
    u = signals.sinusoid(5.0, 2)
    assert np.isclose(np.abs(u).max(), np.sqrt(2 * np.pi * 2) / 2, rtol=1e-2)


def test_probing_inputs_seeded_and_bounded():
    a = signals.probing_inputs(seed=3)
    b = signals.probing_inputs(seed=3)
    c = signals.probing_inputs(seed=4)
    assert a.shape == (6, 500)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.min() >= -6 and a.max() <= 6
    assert np.ptp(a[-1]) > 1.0  # the validation spline actually moves


def test_references_have_the_right_shapes():
    from anodec.paper.datasets import reference_signal

    t = signals.time_grid(5.0)
    st = reference_signal(1, "step", 0)
    assert st.shape == t.shape and np.all(st == st[0])
    assert np.array_equal(st, reference_signal(1, "step", 0)), "seeded"
    ds = reference_signal(1, "double_step", 1)
    assert len(np.unique(ds)) == 2
    sp = reference_signal(1, "spline", 2)
    assert sp.shape == t.shape and sp.min() >= -0.9 and sp.max() <= 0.9 and len(np.unique(sp)) > 100
    assert np.array_equal(signals.double_step_reference(4, 1.0, 2.0, 2), [1.0, 1.0, 2.0, 2.0])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: signals.sinusoid(5.0, 0.5), "positive integer"),
        (lambda: signals.time_grid(-1.0), "duration"),
        (lambda: signals.draw_spline(5.0, 0, u_min=1.0, u_max=1.0), "u_min must be < u_max"),
        (lambda: signals.probing_inputs(n_trials=1), "n_trials"),
        (lambda: signals.double_step_reference(10, 0, 1, 10), "switch_index"),
    ],
)
def test_bad_signal_arguments_are_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()

"""Feedforward calibration: the line fit, its R^2, steady values from a recorded sweep."""

import math

import numpy as np
import pytest

from tendon_actuator_driver.core.calibration import (fit_feedforward, PAPER_DUTIES,
                                                     steady_state_value,
                                                     sweep_steady_tensions)


@pytest.mark.parametrize('slope, intercept', [(465.0, 0.0), (526.0, -4.6), (300.0, 12.0)])
def test_exact_line_is_recovered(slope, intercept):
    d = np.array(PAPER_DUTIES)
    fit = fit_feedforward(d, slope * d + intercept)
    np.testing.assert_allclose([fit.slope, fit.intercept, fit.kff, fit.r_squared],
                               [slope, intercept, 1.0 / slope, 1.0], rtol=1e-9, atol=1e-9)
    assert fit.good()
    assert fit.duties == tuple(d)


def test_r_squared_of_a_noisy_line_is_the_squared_correlation():
    rng = np.random.default_rng(4)
    d = np.linspace(0.08, 0.48, 6)
    f = 465.0 * d + 15.0 * rng.standard_normal(d.size)
    fit = fit_feedforward(d, f)
    np.testing.assert_allclose(fit.r_squared, np.corrcoef(d, f)[0, 1] ** 2, rtol=1e-9)
    assert fit.good(min_r_squared=fit.r_squared - 1e-9)
    assert not fit.good(min_r_squared=fit.r_squared + 1e-6)


def test_a_curve_fits_worse_than_a_line():
    d = np.array(PAPER_DUTIES)
    fit = fit_feedforward(d, 2000.0 * d ** 3)
    assert fit.r_squared < 0.99 and not fit.good()


def test_falling_tension_gives_no_kff():
    fit = fit_feedforward([0.1, 0.2, 0.3], [30.0, 20.0, 10.0])
    assert math.isnan(fit.kff) and not fit.good(min_r_squared=0.0)


def test_fit_refuses_degenerate_input():
    with pytest.raises(ValueError):
        fit_feedforward([0.2, 0.2], [10.0, 11.0])
    with pytest.raises(ValueError):
        fit_feedforward([0.1, 0.2], [10.0])


def test_steady_state_value_is_the_window_mean():
    t = np.arange(0.0, 5.0, 1e-3)
    y = np.where(t < 2.0, 0.0, 100.0 + 10.0 * (t - 4.75))
    np.testing.assert_allclose(steady_state_value(t, y, (4.5, 5.0)), 100.0, atol=0.01)
    with pytest.raises(ValueError):
        steady_state_value(t, y, (6.0, 7.0))


def test_sweep_steady_tensions_from_a_staircase():
    dt, hold = 1e-3, 2.5
    duties = np.array(PAPER_DUTIES)
    t = np.arange(0.0, hold * (duties.size + 1), dt)
    k = np.minimum((t // hold).astype(int), duties.size)
    duty = np.concatenate(([0.0], duties))[k]
    # First-order response to each level: settled well before the last 20 % of a step.
    level = 465.0 * duty
    tension = np.zeros_like(t)
    for i in range(1, t.size):
        tension[i] = tension[i - 1] + dt / 0.1 * (level[i] - tension[i - 1])
    got_d, got_f = sweep_steady_tensions(t, duty, tension)
    np.testing.assert_allclose(got_d, duties)
    np.testing.assert_allclose(got_f, 465.0 * duties, rtol=1e-3)
    fit = fit_feedforward(got_d, got_f)
    np.testing.assert_allclose(fit.kff, 1 / 465.0, rtol=1e-3)

"""Feedforward calibration: the line fit, its R^2, steady values from a recorded sweep."""

import math

import numpy as np
import pytest

from tendon_actuator_driver.core.calibration import (
    fit_feedforward, PAPER_DUTIES, steady_state_value, SWEEP_CUT, SWEEP_PEAK_MARGIN,
    SWEEP_RAMP_RATE, sweep_steady_tensions, sweep_time, SweepGuard, take_up_duty,
    TAKE_UP_DUTY, TAKE_UP_TIME)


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


# ------------------------------------------------------------------ the sweep's guard

def test_guard_predicts_from_the_prior_before_any_step():
    g = SweepGuard(300.0, prior_slope=500.0)
    g.take_up(0.03, 10.0)
    np.testing.assert_allclose(g.predicted_steady(0.08), 10.0 + 500.0 * 0.05)
    np.testing.assert_allclose(g.predicted_peak(0.08), (10.0 + 25.0) * SWEEP_PEAK_MARGIN)
    assert g.refusal(0.08) is None
    assert 'above max_tension' in g.refusal(0.6)


def test_guard_extrapolates_the_steeper_slope_and_the_worst_ringing():
    g = SweepGuard(300.0, prior_slope=100.0)
    g.take_up(0.03, 10.0)
    # A curve bending up: the last segment is steeper than the least-squares line.
    for d, f in [(0.1, 40.0), (0.2, 80.0), (0.3, 140.0)]:
        g.add(d, f, f * 1.05)
    np.testing.assert_allclose(g.predicted_steady(0.4), 140.0 + 600.0 * 0.1)
    g.add(0.4, 200.0, 300.0)  # rang to 1.5 times its steady tension
    np.testing.assert_allclose(g.ringing(), 1.6)
    assert g.refusal(0.45) is not None
    # The refusal says what it rests on: an operator can tell a ringing step from a slope.
    assert 'x ringing 1.60, from the peak 300.0 N over steady 200.0 N at duty 0.4' \
        in g.refusal(0.45)
    np.testing.assert_allclose(g.cut_level, SWEEP_CUT * 300.0)


def test_guard_refuses_nonsense_limits():
    with pytest.raises(ValueError):
        SweepGuard(0.0, 465.0)
    with pytest.raises(ValueError):
        SweepGuard(300.0, math.nan)


def test_sweep_time_bounds_the_take_up_and_every_step():
    np.testing.assert_allclose(sweep_time([0.2, 0.4], 2.0),
                               TAKE_UP_TIME[1] + 2 * 3.0 + 2 * 0.6 / SWEEP_RAMP_RATE)
    assert take_up_duty([0.02, 0.3]) == 0.01 and take_up_duty(PAPER_DUTIES) == TAKE_UP_DUTY


# ------------------------------------------------------------- what a fit refuses

def test_a_dead_band_is_refused_though_the_line_is_perfect():
    # Reproduction: a 60 N dead band passed with R^2 = 1.
    d = np.array(PAPER_DUTIES)
    fit = fit_feedforward(d, 465.0 * d - 60.0)
    assert fit.r_squared == pytest.approx(1.0)
    assert not fit.good() and 'intercept -60.0 N' in fit.refusal()
    # The default plant's few newtons of friction pass.
    assert fit_feedforward(d, 465.0 * d - 4.6).good()


def test_two_points_are_refused():
    fit = fit_feedforward([0.1, 0.4], [46.5, 186.0])
    assert fit.r_squared == pytest.approx(1.0)
    assert 'at least 3' in fit.refusal()


def test_flat_data_is_refused():
    # Reproduction: tensions equal to 1e-11 N gave kff = 1e14 and R^2 = 1.
    d = np.array(PAPER_DUTIES)
    fit = fit_feedforward(d, 20.0 + 1e-11 * d)
    assert 'span' in fit.refusal() and not fit.good(min_r_squared=0.0)


def test_the_fit_reports_its_residuals():
    d = np.array(PAPER_DUTIES)
    bump = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    fit = fit_feedforward(d, 465.0 * d + bump)
    np.testing.assert_allclose(np.array(fit.tensions) - fit.slope * d - fit.intercept,
                               fit.residuals, atol=1e-9)
    assert np.argmax(np.abs(fit.residuals)) == 2
    np.testing.assert_allclose(fit.rms_residual, np.sqrt(np.mean(np.square(fit.residuals))))
    assert 'intercept' in fit.summary() and 'residuals RMS' in fit.summary()


def test_fit_refuses_values_that_are_not_finite():
    with pytest.raises(ValueError, match='finite'):
        fit_feedforward([0.1, 0.2, 0.3], [10.0, math.nan, 30.0])

"""Step metrics against closed-form responses; step finding on recorded setpoints."""

import math

import numpy as np
import pytest

from tendon_actuator_driver.core.metrics import find_steps, step_metrics

DT = 1e-3


def first_order(t, t0, amp, tau, y0=0.0):
    return np.where(t < t0, y0, y0 + (amp - y0) * (1.0 - np.exp(-(t - t0) / tau)))


def second_order(t, t0, amp, zeta, wn):
    s = np.clip(t - t0, 0.0, None)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta ** 2)
                                      * np.sin(wd * s))
    return np.where(t < t0, 0.0, amp * y)


@pytest.mark.parametrize('tau, amp', [(0.05, 50.0), (0.1, 200.0), (0.25, 300.0)])
def test_first_order_rise_settling_and_error(tau, amp):
    t = np.arange(0.0, 5.0, DT)
    y = first_order(t, 2.0, amp, tau)
    m = step_metrics(t, y, setpoint=amp * 1.02, t_step=2.0)
    np.testing.assert_allclose(m.rise_time, tau * math.log(9.0), rtol=2e-3)
    np.testing.assert_allclose(m.delay, tau * math.log(1 / 0.9), rtol=1e-2, atol=DT)
    np.testing.assert_allclose(m.settling_time, tau * math.log(1 / 0.05), rtol=1e-2, atol=DT)
    mean_decay = tau / 0.5 * (math.exp(-2.5 / tau) - math.exp(-3.0 / tau))
    steady = amp * (1 - mean_decay)
    np.testing.assert_allclose(m.steady_state, steady, rtol=1e-6)
    np.testing.assert_allclose(m.steady_state_error, 1 - steady / (1.02 * amp), rtol=1e-5)
    assert m.overshoot < 1e-4                  # still creeping up after the window


@pytest.mark.parametrize('zeta', [0.2, 0.5, 0.7])
def test_second_order_overshoot(zeta):
    t = np.arange(0.0, 10.0, DT)
    y = second_order(t, 2.0, 100.0, zeta, wn=12.0)
    m = step_metrics(t, y, setpoint=100.0, t_step=2.0, steady_window=(6.0, 8.0))
    expected = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    np.testing.assert_allclose(m.overshoot, expected, rtol=1e-3)
    np.testing.assert_allclose(m.peak, 100.0 * (1 + expected), rtol=1e-3)


def test_step_down_from_a_nonzero_level():
    t = np.arange(0.0, 6.0, DT)
    y = first_order(t, 2.0, 50.0, 0.1, y0=200.0)
    m = step_metrics(t, y, setpoint=50.0, t_step=2.0)
    np.testing.assert_allclose(m.initial, 200.0)
    np.testing.assert_allclose(m.rise_time, 0.1 * math.log(9.0), rtol=2e-3)
    assert m.overshoot < 1e-9


def test_crossings_do_not_depend_on_the_sample_grid():
    tau = 0.15
    rises = []
    for dt in (1e-3, 7e-3):
        t = np.arange(0.0, 5.0, dt)
        rises.append(step_metrics(t, first_order(t, 2.0, 100.0, tau), 100.0, 2.0).rise_time)
    np.testing.assert_allclose(rises, tau * math.log(9.0), rtol=3e-3)


def test_smoothing_recovers_the_rise_of_a_noisy_record():
    t = np.arange(0.0, 5.0, DT)
    clean = first_order(t, 2.0, 50.0, 0.1)
    noisy = clean + 0.5 * np.random.default_rng(0).standard_normal(t.size)
    m = step_metrics(t, noisy, 50.0, 2.0, smooth=0.01)
    np.testing.assert_allclose(m.rise_time, 0.1 * math.log(9.0), rtol=0.05)
    assert m.overshoot < 0.02


def test_no_response_gives_nan_times_and_full_error():
    t = np.arange(0.0, 5.0, DT)
    m = step_metrics(t, np.zeros_like(t), 100.0, 2.0)
    np.testing.assert_allclose(m.steady_state_error, 1.0)
    assert math.isnan(m.rise_time) and math.isnan(m.settling_time)
    with pytest.raises(ValueError):
        step_metrics(t, t, 1.0, 4.9, steady_window=(2.5, 3.0))


def test_find_steps_in_a_staircase_with_a_ramp_and_jitter():
    t = np.arange(0.0, 12.0, DT)
    r = np.zeros_like(t)
    r[t >= 2.0] = 50.0
    r[t >= 5.0] = 100.0
    ramp = (t >= 8.0) & (t < 8.02)                     # rate-limited: 20 ms ramp
    r[ramp] = 100.0 + 100.0 * (t[ramp] - 8.0) / 0.02
    r[t >= 8.02] = 200.0
    r[(t > 10.0) & (t < 10.001)] += 0.2                 # jitter below min_change
    steps = find_steps(t, r, min_change=1.0)
    assert len(steps) == 3
    np.testing.assert_allclose([s[0] for s in steps], [2.0, 5.0, 8.001], atol=1.5 * DT)
    np.testing.assert_allclose([s[1] for s in steps], [50.0, 100.0, 200.0])
    np.testing.assert_allclose([s[2] for s in steps], [5.0, 8.001, t[-1]], atol=1.5 * DT)


def test_metrics_over_found_steps_of_a_record():
    t = np.arange(0.0, 10.0, DT)
    r = np.where(t < 2.0, 0.0, np.where(t < 6.0, 100.0, 40.0))
    y = np.where(t < 6.0, first_order(t, 2.0, 100.0, 0.1),
                 first_order(t, 6.0, 40.0, 0.1, y0=100.0))
    results = [step_metrics(t, y, v, ts, t_end=te) for ts, v, te in find_steps(t, r)]
    np.testing.assert_allclose([m.rise_time for m in results], 0.1 * math.log(9.0), rtol=3e-3)
    np.testing.assert_allclose([m.steady_state for m in results], [100.0, 40.0], rtol=1e-4)

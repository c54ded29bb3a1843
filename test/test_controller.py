"""Feedforward PID: each term against its formula, saturation, anti-windup, bumpless."""

import math

import numpy as np
import pytest

from tendon_actuator_driver.core.controller import (ControllerGains, PAPER_FF_PID, PAPER_PID,
                                                    TensionController, TUNED)

DT = 1e-3


def ctl(n=1, duty_limit=1.0, **gains):
    return TensionController(n, ControllerGains(**gains), duty_limit=duty_limit)


def step(c, r, y, v=0.0, enabled=True, dt=DT, track=None):
    n = c.n
    full = [np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in (r, y, v)]
    return c.update(*full, np.broadcast_to(np.asarray(enabled), (n,)), dt, track=track)


@pytest.mark.parametrize('r, y', [(100.0, 40.0), (250.0, 260.0), (50.0, 0.0)])
def test_proportional_feedforward_and_damping_terms(r, y):
    c = ctl(kp=0.004, kff=1 / 465, kv=12.0)
    u = step(c, r, y, v=0.01)
    expected = 0.004 * (r - y) + r / 465 - 12.0 * 0.01
    np.testing.assert_allclose(u, expected, rtol=1e-12)
    np.testing.assert_allclose(c.p_term + c.ff_term + c.damping_term + c.i_term + c.d_term,
                               u, rtol=1e-12)


def test_output_saturates_per_actuator_limit():
    c = TensionController(2, ControllerGains(kp=0.01), duty_limit=np.array([0.5, 0.8]))
    np.testing.assert_allclose(step(c, 300.0, 0.0), [0.5, 0.8])
    np.testing.assert_allclose(step(c, -300.0, 0.0), [-0.5, -0.8])


@pytest.mark.parametrize('dt', [5e-4, 1e-3, 4e-3])
def test_integral_of_a_constant_error_is_ki_e_t(dt):
    c = ctl(ki=0.02, i_limit=1.0)
    steps = int(round(0.2 / dt))
    for _ in range(steps):
        step(c, 60.0, 50.0, dt=dt)
    np.testing.assert_allclose(c.i_term, 0.02 * 10.0 * 0.2, rtol=1e-9)


def test_integral_is_clamped_to_i_limit():
    c = ctl(ki=0.1, i_limit=0.15)
    for _ in range(1000):
        u = step(c, 60.0, 50.0)
    np.testing.assert_allclose(c.i_term, 0.15)
    np.testing.assert_allclose(u, 0.15)


@pytest.mark.parametrize('e', [1.0, 3.0, 10.0, 40.0])
def test_soft_integral_separation_rate(e):
    c = ctl(ki=0.03, i_band=3.0, i_limit=1.0)
    step(c, 100.0, 100.0 - e)
    np.testing.assert_allclose(c.i_term, 0.03 * DT * e / (1.0 + (e / 3.0) ** 2), rtol=1e-12)


@pytest.mark.parametrize('r', [50.0, 300.0])
def test_separation_band_scales_with_the_setpoint(r):
    # The band is i_band + i_band_rel * |r|: 3 N + 5 % of the setpoint.
    e = 10.0
    c = ctl(ki=0.1, i_band=3.0, i_band_rel=0.05, i_limit=1.0)
    step(c, r, r - e)
    band = 3.0 + 0.05 * r
    np.testing.assert_allclose(c.i_term, 0.1 * DT * e / (1.0 + (e / band) ** 2), rtol=1e-12)
    # 0 leaves the band as it was.
    assert ControllerGains().i_band_rel == 0.0 and TUNED.i_band_rel == 0.0


def test_anti_windup_freezes_the_integral_while_saturated():
    c = ctl(kp=0.01, ki=0.05, i_limit=1.0, duty_limit=0.5)
    for _ in range(2000):                      # 2 s saturated: error 200 N
        u = step(c, 200.0, 0.0)
    assert u[0] == 0.5
    assert c.i_term[0] == 0.0
    # Without anti-windup it would hold 0.05*200*2 = 20 duty; now the error reversing
    # brings the output off the limit at once.
    u = step(c, 200.0, 230.0)
    np.testing.assert_allclose(u, 0.01 * -30.0 + 0.05 * -30.0 * DT, rtol=1e-9)


def test_anti_windup_still_integrates_out_of_saturation():
    c = ctl(kp=0.01, ki=0.05, i_limit=1.0, duty_limit=0.5)
    for _ in range(100):
        step(c, 200.0, 0.0)
    step(c, 60.0, 20.0)                        # 0.4 duty: not saturated
    np.testing.assert_allclose(c.i_term, 0.05 * 40.0 * DT, rtol=1e-12)


@pytest.mark.parametrize('tau', [0.0, 0.005, 0.02])
def test_filtered_derivative_of_a_ramp(tau):
    c = ctl(kd=0.001, d_filter=tau)
    rate = 500.0                               # N/s
    d = []
    for k in range(60):
        step(c, 100.0, rate * k * DT)
        d.append(c.d_term[0])
    k = np.arange(60)
    # Backward Euler of kd s / (1 + tau s) on -y: geometric approach to -kd * rate.
    a = tau / (tau + DT)
    expected = np.where(k == 0, 0.0, -0.001 * rate * (1.0 - a ** np.maximum(k, 0)))
    np.testing.assert_allclose(d, expected, rtol=1e-9, atol=1e-15)


def test_setpoint_step_causes_no_derivative_kick():
    c = ctl(kp=0.002, kd=0.002, d_filter=0.01)
    step(c, 0.0, 10.0)
    step(c, 0.0, 10.0)
    step(c, 300.0, 10.0)
    assert c.d_term[0] == 0.0
    np.testing.assert_allclose(c.output, 0.002 * 290.0, rtol=1e-12)


def test_disabled_output_is_exactly_zero_and_state_cleared():
    c = TensionController(3, ControllerGains(kp=0.004, ki=0.02, kff=0.002, i_limit=1.0))
    en = np.array([True, False, True])
    for _ in range(100):
        u = c.update(np.full(3, 100.0), np.full(3, 50.0), np.zeros(3), en, DT)
    assert u[1] == 0.0 and u[0] > 0.0
    assert c.i_term[1] == 0.0
    u = c.update(np.full(3, 100.0), np.full(3, 50.0), np.zeros(3), np.zeros(3, bool), DT)
    assert np.all(u == 0.0) and np.all(c.i_term == 0.0)
    assert np.all(c.p_term == 0.0) and np.all(c.ff_term == 0.0)


def test_enable_edge_starts_clean_and_track_is_bumpless():
    c = ctl(kp=0.004, ki=0.02, kd=0.002, kff=0.002, d_filter=0.01, i_limit=1.0)
    for y in (0.0, 5.0, 80.0):                 # measurement moves while disabled
        step(c, 100.0, y, enabled=False)
    u = step(c, 100.0, 90.0)                    # enable edge: no stale derivative
    assert c.d_term[0] == 0.0
    np.testing.assert_allclose(u, 0.004 * 10 + 0.2 + 0.02 * 10 * DT, rtol=1e-12)
    step(c, 100.0, 90.0, enabled=False)
    u = step(c, 100.0, 90.0, track=np.array([0.1]))
    np.testing.assert_allclose(u, 0.1 + 0.02 * 10 * DT, rtol=1e-9)


@pytest.mark.parametrize('change', [{'kp': 0.01}, {'kff': 0.001}, {'kv': 30.0},
                                    {'ki': 0.5}, {'kd': 0.004}])
def test_set_gains_is_bumpless(change):
    c = TensionController(2, ControllerGains(kp=0.004, ki=0.02, kd=0.001, kff=0.002, kv=10.0,
                                             i_limit=1.0))
    r, y, v = np.array([150.0, 150.0]), np.array([140.0, 140.0]), np.array([0.002, 0.002])
    en = np.ones(2, bool)
    for _ in range(50):
        before = c.update(r, y, v, en, DT)
    c.set_gains(0, **change)
    after = c.update(r, y, v, en, DT)
    # The only change is the integral's own step, at the (new) Ki.
    np.testing.assert_allclose(after - before, c.ki * (r - y) * DT, rtol=1e-9, atol=1e-15)
    assert c.gains(0).__dict__[next(iter(change))] == next(iter(change.values()))


def test_bad_gains_are_refused():
    with pytest.raises(ValueError):
        ctl(kp=-1.0)
    c = ctl()
    with pytest.raises(ValueError):
        c.set_gains(0, i_band=0.0)
    with pytest.raises(ValueError):
        c.set_gains(0, nonsense=1.0)


def test_reset_clears_state_of_masked_actuators_only():
    c = TensionController(2, ControllerGains(ki=0.02, i_limit=1.0))
    for _ in range(10):
        c.update(np.full(2, 10.0), np.zeros(2), np.zeros(2), np.ones(2, bool), DT)
    c.reset(np.array([True, False]))
    assert c.i_term[0] == 0.0 and c.i_term[1] > 0.0


def test_named_gain_sets():
    # FF-PID is the paper's PID plus feedforward: the same feedback coefficients.
    for name in ('kp', 'ki', 'kd', 'kv', 'd_filter'):
        assert getattr(PAPER_PID, name) == getattr(PAPER_FF_PID, name)
    assert PAPER_PID.kff == 0.0 and PAPER_FF_PID.kff > 0.0
    assert TUNED.kv > 0.0 and math.isfinite(TUNED.i_band)

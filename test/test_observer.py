"""Length observer: unwrapping both ways, noise at the boundary, Ks, calibrations."""

import dataclasses
import math

import numpy as np
import pytest

from tendon_actuator_driver.core.observer import (calibrate_initial_length, calibrate_ks,
                                                  LengthObserver, unwrap_angle)
from tendon_actuator_driver.core.plant import Plant, PlantParams

TWO_PI = 2 * math.pi
DT = 1e-3


def feed(obs, angles, valid=None):
    angles = np.atleast_2d(np.asarray(angles, dtype=float).T).T
    out = []
    for k, a in enumerate(angles):
        ok = np.ones(a.size, bool) if valid is None else valid[k]
        obs.update(np.mod(a, TWO_PI), ok, DT)
        out.append(obs.cumulative_angle.copy())
    return np.array(out)


@pytest.mark.parametrize('speed', [40.0, -40.0, 250.0, -250.0])
def test_unwraps_many_turns_in_either_direction(speed):
    t = np.arange(3000) * DT
    truth = 1.0 + speed * t + 3.0 * np.sin(7.0 * t)
    phi = feed(LengthObserver(1), truth[:, None])
    np.testing.assert_allclose(phi[:, 0], truth - truth[0], atol=1e-9)
    assert abs(truth[-1] - truth[0]) > 3 * TWO_PI


def test_reversing_on_the_discontinuity_point():
    t = np.arange(2000) * DT
    truth = TWO_PI * 5 + 0.5 * np.sin(TWO_PI * 2 * t)      # swings across 0/2pi
    phi = feed(LengthObserver(1), truth[:, None])
    np.testing.assert_allclose(phi[:, 0], truth - truth[0], atol=1e-9)


@pytest.mark.parametrize('center', [0.0, TWO_PI - 1e-4, 1e-4])
def test_noise_at_the_boundary_fakes_no_turn(center):
    rng = np.random.default_rng(0)
    noise = 0.005 * rng.standard_normal(20000)             # 2.5x the Hall noise we assume
    phi = feed(LengthObserver(1), (center + noise)[:, None])
    np.testing.assert_allclose(phi[:, 0], noise - noise[0], atol=1e-9)


def test_invalid_readings_are_held_and_a_gap_is_bridged_by_the_velocity():
    obs = LengthObserver(1, velocity_filter=0.002)
    speed = 300.0                                          # rad/s: 4.5 rad in 15 ms
    t = np.arange(400) * DT
    truth = speed * t
    valid = np.ones((400, 1), bool)
    valid[200:215] = False
    phi = feed(obs, truth[:, None], valid)
    np.testing.assert_allclose(phi[199:215, 0], truth[199], atol=1e-9)
    np.testing.assert_allclose(phi[215:, 0], truth[215:], atol=1e-9)


def test_first_valid_reading_initialises_at_zero():
    obs = LengthObserver(2, initial_length=0.1)
    obs.update(np.array([1.0, 2.0]), np.array([False, True]), DT)
    assert list(obs.initialised) == [False, True]
    obs.update(np.array([4.0, 2.5]), np.array([True, True]), DT)
    np.testing.assert_allclose(obs.cumulative_angle, [0.0, 0.5])
    np.testing.assert_allclose(obs.length[0], 0.1)
    obs.reset(np.array([False, True]))
    obs.update(np.array([4.0, 6.0]), np.array([True, True]), DT)
    np.testing.assert_allclose(obs.cumulative_angle, [0.0, 0.0])


@pytest.mark.parametrize('rs, ks, lt0', [(0.004, 0.0, 0.0), (0.004, 6e-3, 0.02),
                                         (0.0035, -2e-3, -0.01)])
def test_length_and_velocity_formulas(rs, ks, lt0):
    obs = LengthObserver(1, spool_radius=rs, ks_slope=ks, initial_length=lt0,
                         velocity_filter=0.005)
    speed = 20.0
    truth = speed * np.arange(1000) * DT
    feed(obs, truth[:, None])
    phi = truth[-1]
    np.testing.assert_allclose(obs.length, lt0 + rs * phi * (1 + ks * phi), rtol=1e-12)
    np.testing.assert_allclose(obs.velocity, rs * (1 + 2 * ks * phi) * speed, rtol=1e-9)


def test_set_reference_keeps_the_angle():
    obs = LengthObserver(1, ks_slope=5e-3)
    feed(obs, np.linspace(0.0, 12.0, 500)[:, None])
    angle = obs.cumulative_angle.copy()
    obs.set_reference(0, 0.05)
    np.testing.assert_allclose(obs.length, 0.05, rtol=1e-12)
    np.testing.assert_allclose(obs.cumulative_angle, angle)


def test_tracks_the_plants_reeled_length_with_the_exact_ks():
    params = dataclasses.replace(PlantParams(), latency=0.0, hall_noise=0.0)
    plant = Plant(1, params, seed=1, slack=0.05)
    ks = params.radius_growth / (2 * params.spool_radius)      # exact for linear growth
    obs = LengthObserver(1, spool_radius=params.spool_radius, ks_slope=ks)
    err = []
    for _ in range(1500):
        obs.update(plant.sensors().hall_angle, np.ones(1, bool), DT)
        err.append(obs.length[0] - plant.tendon_length[0])
        plant.step(np.array([0.15]))
    assert plant.spool_angle[0] > 2 * TWO_PI
    lsb = TWO_PI / 2 ** params.hall_bits * params.spool_radius * 1.2
    assert np.max(np.abs(err)) < lsb


@pytest.mark.parametrize('fit_radius, given_lt0',
                         [(False, True), (True, True), (True, False), (False, False)])
def test_calibrate_ks_recovers_the_model(fit_radius, given_lt0):
    rs, ks, lt0 = 0.0041, 5e-3, 0.012
    phi = np.linspace(0.0, 8.0, 400)
    rng = np.random.default_rng(2)
    ref = lt0 + rs * phi * (1 + ks * phi) + 2e-6 * rng.standard_normal(phi.size)
    fit = calibrate_ks(phi, ref, spool_radius=rs if not fit_radius else 0.004,
                       initial_length=lt0 if given_lt0 else None, fit_radius=fit_radius)
    np.testing.assert_allclose(fit.ks_slope, ks, rtol=0.02)
    np.testing.assert_allclose(fit.spool_radius, rs, rtol=2e-3)
    np.testing.assert_allclose(fit.initial_length, lt0, atol=5e-6)
    assert fit.rms_residual < 3e-6


def test_calibrate_initial_length():
    phi = np.linspace(1.0, 5.0, 50)
    ref = 0.3 + 0.004 * phi * (1 + 2e-3 * phi)
    np.testing.assert_allclose(calibrate_initial_length(phi, ref, 0.004, 2e-3), 0.3,
                               rtol=1e-12)
    np.testing.assert_allclose(calibrate_initial_length([2.0], [0.25], 0.004, 0.0),
                               0.25 - 0.008, rtol=1e-12)


def test_calibrations_refuse_degenerate_input():
    with pytest.raises(ValueError):
        calibrate_ks(np.ones(10), np.ones(10))
    with pytest.raises(ValueError):
        calibrate_ks(np.arange(5.0), np.arange(4.0))
    with pytest.raises(ValueError):
        calibrate_initial_length([], [])


def test_unwrap_angle_matches_numpy():
    t = np.linspace(0, 3, 3001)
    truth = 30.0 * t - 4.0 * np.sin(5 * t)
    np.testing.assert_allclose(unwrap_angle(np.mod(truth, TWO_PI)), truth - truth[0],
                               atol=1e-9)

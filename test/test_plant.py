"""Plant model against analytic references: statics, the taut mode, slack, sensors."""

import dataclasses
import math

import numpy as np
import pytest

from tendon_actuator_driver.core.plant import Plant, PlantParams

#: No sensor noise or offset drift, magnet at zero: readings are deterministic.
QUIET = PlantParams(load_cell_noise=0.0, hall_noise=0.0, current_noise=0.0,
                    load_cell_offset_sigma=0.0, hall_zero=0.0)
#: Quiet, and none of the departures that make the statics inexact.
IDEAL = dataclasses.replace(QUIET, coulomb_friction=0.0, routing_friction=0.0,
                            radius_growth=0.0, creep_compliance=0.0)


def tension_per_ampere(p: PlantParams, radius: float = None) -> float:
    r = p.spool_radius if radius is None else radius
    return p.kt * p.gear_ratio * p.gear_efficiency / r


def run(plant: Plant, duty, seconds: float) -> None:
    u = np.broadcast_to(np.asarray(duty, dtype=float), (plant.n,))
    for _ in range(int(round(seconds / plant.dt))):
        plant.step(u)


def test_tension_per_ampere_is_the_specs_105_n_per_a():
    np.testing.assert_allclose(tension_per_ampere(PlantParams()), 105.2, rtol=1e-3)


def test_static_tension_is_proportional_to_duty_for_a_batch():
    duties = np.array([0.08, 0.2, 0.35, 0.48])
    p = Plant(duties.size, IDEAL, slack=0.0)
    run(p, duties, 8.0)
    expected = tension_per_ampere(IDEAL) * IDEAL.current_gain * duties
    np.testing.assert_allclose(p.tension, expected, rtol=1e-3)
    np.testing.assert_allclose(p.spool_velocity, 0.0, atol=1e-3)


def test_max_tension_is_reachable_below_full_duty():
    p = PlantParams()
    duty_350 = 350.0 / (tension_per_ampere(p) * p.current_gain)
    assert 0.5 < duty_350 < 0.8


def test_taut_mode_frequency_and_step_peak_match_the_undamped_oscillator():
    params = dataclasses.replace(IDEAL, viscous_friction=0.0, tendon_damping=0.0)
    p = Plant(1, params, slack=0.0)
    k = 1.0 / (1.0 / params.spring_stiffness + 1.0 / params.tendon_stiffness)
    inertia = params.rotor_inertia + params.gear_inertia
    r = params.spool_radius
    omega = math.sqrt(k * r * r / (params.gear_efficiency * params.gear_ratio ** 2 * inertia))
    assert 1.2 < omega / (2 * math.pi) < 1.4          # SPEC: a ~1.3 Hz mode
    duty = 0.2
    f_ss = tension_per_ampere(params) * params.current_gain * duty
    f = []
    for _ in range(1200):
        p.step(np.array([duty]))
        f.append(p.tension[0])
    f = np.array(f)
    t_peak = (np.argmax(f) + 1) * p.dt
    np.testing.assert_allclose(t_peak, math.pi / omega, rtol=5e-3)
    np.testing.assert_allclose(f.max(), 2.0 * f_ss, rtol=3e-3)


def test_current_follows_the_first_order_lag_exactly():
    p = Plant(1, QUIET, slack=0.01)
    duty = 0.3
    i = []
    for _ in range(20):
        p.step(np.array([duty]))
        i.append(p.motor_current[0])
    t = p.dt * np.arange(1, 21)
    expected = QUIET.current_gain * duty * (1.0 - np.exp(-t / QUIET.current_lag))
    np.testing.assert_allclose(i, expected, rtol=1e-12)


@pytest.mark.parametrize('slack', [0.004, 0.01])
def test_slack_takes_the_time_of_free_acceleration(slack):
    params = dataclasses.replace(IDEAL, viscous_friction=0.0)
    p = Plant(1, params, slack=slack)
    duty = 0.2
    f, disp = [], []
    for _ in range(600):
        p.step(np.array([duty]))
        f.append(p.tension[0])
        disp.append(p.load_displacement[0])
    f, disp = np.array(f), np.array(disp)
    taut_at = (np.flatnonzero(f > 0.0)[0] + 1) * p.dt
    # Free spin: theta_m(t) = (Kt I / J)(t^2/2 - tau t + tau^2 (1 - exp(-t/tau))).
    inertia = params.rotor_inertia + params.gear_inertia
    accel = params.kt * params.current_gain * duty / inertia
    tau = params.current_lag
    t = np.linspace(0.0, 1.0, 200001)
    reeled = params.spool_radius / params.gear_ratio * accel * (
        t * t / 2 - tau * t + tau * tau * (1.0 - np.exp(-t / tau)))
    expected = t[np.searchsorted(reeled, slack)]
    np.testing.assert_allclose(taut_at, expected, atol=2e-3)
    assert np.all(disp[f == 0.0] == 0.0)


@pytest.mark.parametrize('duty', [0.1, 0.4])
def test_coulomb_and_routing_friction_bound_the_static_tension(duty):
    p = Plant(1, QUIET, slack=0.0)
    run(p, duty, 6.0)
    r = QUIET.spool_radius + QUIET.radius_growth * p.spool_angle[0]
    lever = r / (QUIET.gear_efficiency * QUIET.gear_ratio)
    torque = QUIET.kt * QUIET.current_gain * duty
    low = (torque - QUIET.coulomb_friction) / ((1 + QUIET.routing_friction) * lever)
    high = (torque + QUIET.coulomb_friction) / ((1 - QUIET.routing_friction) * lever)
    assert low <= p.tension[0] <= high
    assert p.spool_velocity[0] == 0.0          # stuck, not creeping through friction


def test_radius_growth_lowers_tension_per_ampere_and_bends_the_length():
    params = dataclasses.replace(IDEAL, radius_growth=0.5e-3 / (2 * math.pi))
    p = Plant(1, params, slack=0.02)            # wind ~0.8 turn before taut
    duty = 0.3
    run(p, duty, 8.0)
    phi = p.spool_angle[0]
    r = params.spool_radius + params.radius_growth * phi
    np.testing.assert_allclose(p.tension[0],
                               tension_per_ampere(params, r) * params.current_gain * duty,
                               rtol=1e-3)
    np.testing.assert_allclose(
        p.tendon_length[0], params.spool_radius * phi + params.radius_growth * phi ** 2 / 2,
        rtol=1e-12)


def test_creep_above_threshold_follows_its_first_order_law():
    params = dataclasses.replace(IDEAL, creep_compliance=3e-6)
    duty = 0.55
    f_ss = tension_per_ampere(params) * params.current_gain * duty   # ~290 N
    k = 1.0 / (1.0 / params.spring_stiffness + 1.0 / params.tendon_stiffness)
    p = Plant(1, params, slack=-f_ss / k)       # pre-tensioned at the equilibrium
    run(p, duty, 2.0)
    expected = params.creep_compliance * (f_ss - params.creep_threshold) * (
        1.0 - math.exp(-2.0 / params.creep_time))
    np.testing.assert_allclose(p.creep[0], expected, rtol=1e-2)
    np.testing.assert_allclose(p.tension[0], f_ss, rtol=2e-3)
    # The draw-wire sees only the spring's share of the elastic stretch.
    np.testing.assert_allclose(p.load_displacement[0],
                               p.tension[0] / params.spring_stiffness, rtol=2e-3)


@pytest.mark.parametrize('latency', [0.0, 0.002, 0.005])
def test_load_cell_reading_is_the_delayed_tension_through_gain_and_offset(latency):
    params = dataclasses.replace(QUIET, latency=latency)
    p = Plant(1, params, slack=0.0)
    lag = int(round(latency / p.dt))
    true, volts = [], []
    for _ in range(300):
        true.append(p.tension[0])
        volts.append(p.sensors().load_cell_v[0])
        p.step(np.array([0.3]))
    true, volts = np.array(true), np.array(volts)
    delayed = np.concatenate((np.full(lag, true[0]), true[:true.size - lag]))
    np.testing.assert_allclose(volts, params.load_cell_offset + delayed / params.load_cell_gain,
                               rtol=0, atol=1e-12)


def test_load_cell_noise_and_offset_drift_have_their_stated_size():
    params = PlantParams(load_cell_offset_sigma=0.0)
    p = Plant(4, params, seed=3, slack=0.01)
    v = []
    for _ in range(4000):
        p.step(np.zeros(4))
        v.append(p.sensors().load_cell_v)
    v = np.array(v)
    np.testing.assert_allclose(v.std(axis=0), params.load_cell_noise, rtol=0.06)
    np.testing.assert_allclose(v.mean(axis=0), params.load_cell_offset,
                               atol=4 * params.load_cell_noise / math.sqrt(4000))
    drifting = Plant(2000, PlantParams(), seed=4)
    np.testing.assert_allclose(drifting.load_cell_offset.std(),
                               PlantParams().load_cell_offset_sigma, rtol=0.1)


@pytest.mark.parametrize('bits', [8, 12, 14])
def test_hall_reading_is_single_turn_and_quantised(bits):
    params = dataclasses.replace(QUIET, hall_bits=bits, latency=0.0, hall_zero=5.0)
    p = Plant(1, params, slack=0.5)             # free spin through many turns
    lsb = 2 * math.pi / 2 ** bits
    angles, truth = [], []
    for _ in range(800):
        p.step(np.array([0.3]))
        angles.append(p.sensors().hall_angle[0])
        truth.append(p.spool_angle[0])
    angles, truth = np.array(angles), np.array(truth)
    assert truth[-1] > 4 * math.pi
    assert np.all((angles >= 0.0) & (angles < 2 * math.pi))
    np.testing.assert_allclose(angles / lsb, np.round(angles / lsb), atol=1e-9)
    wrapped = np.mod(5.0 + truth, 2 * math.pi)
    diff = np.mod(wrapped - angles + math.pi, 2 * math.pi) - math.pi
    assert np.all((diff >= -1e-12) & (diff < lsb + 1e-12))   # floor quantisation


def test_batch_steps_each_actuator_with_its_own_params():
    plist = [IDEAL, dataclasses.replace(QUIET, spring_stiffness=8e3),
             dataclasses.replace(QUIET, gear_ratio=15.0, latency=0.004)]
    duty = np.array([0.1, 0.25, 0.4])
    batch = Plant(3, plist, slack=np.array([0.0, 0.005, 0.01]))
    singles = [Plant(1, q, slack=s) for q, s in zip(plist, (0.0, 0.005, 0.01))]
    for _ in range(700):
        batch.step(duty)
        for j, s in enumerate(singles):
            s.step(duty[j:j + 1])
    np.testing.assert_allclose(batch.tension, [s.tension[0] for s in singles], rtol=1e-12)
    np.testing.assert_allclose(batch.sensors().hall_angle,
                               [s.sensors().hall_angle[0] for s in singles], rtol=1e-12)


def test_integration_at_1_ms_agrees_with_a_10x_finer_step():
    peaks, traces = [], []
    for dt in (1e-3, 1e-4):
        p = Plant(1, QUIET, dt=dt, slack=0.01)
        sub = int(round(1e-3 / dt))
        f = []
        for _ in range(2500):
            f.append(p.tension[0])
            for _ in range(sub):
                p.step(np.array([0.3]))
        traces.append(np.array(f))
        peaks.append(max(f))
    assert np.max(np.abs(traces[0] - traces[1])) < 5e-3 * peaks[1]


def test_substeps_are_the_finer_step_with_the_duty_held():
    # 10 substeps of a 1 ms plant integrate as a 0.1 ms plant does; sensors stay at 1 ms.
    fine = Plant(1, QUIET, dt=1e-4, slack=0.01)
    sub = Plant(1, QUIET, dt=1e-3, slack=0.01, substeps=10)
    for k in range(600):
        u = np.array([0.3 if k < 400 else 0.1])
        for _ in range(10):
            fine.step(u)
        sub.step(u)
    np.testing.assert_allclose(sub.tension, fine.tension, rtol=1e-9)
    np.testing.assert_allclose(sub.spool_angle, fine.spool_angle, rtol=1e-9)
    assert sub.t == pytest.approx(0.6) and sub.substeps == 10
    with pytest.raises(ValueError, match='substeps'):
        Plant(1, QUIET, substeps=0)


def test_back_emf_caps_the_free_running_speed():
    p = Plant(1, QUIET, slack=1.0)
    run(p, 1.0, 1.5)
    omega_m = p.spool_velocity[0] * QUIET.gear_ratio
    assert omega_m < QUIET.supply_voltage / QUIET.kt
    np.testing.assert_allclose(
        QUIET.winding_resistance * p.motor_current[0] + QUIET.kt * omega_m,
        QUIET.supply_voltage, rtol=1e-2)


def test_duty_is_clipped_to_max_duty():
    p = Plant(2, dataclasses.replace(QUIET, max_duty=0.5), slack=0.01)
    run(p, [3.0, -3.0], 0.05)
    np.testing.assert_allclose(p.motor_current, [2.5, -2.5], rtol=1e-6)


def test_reset_with_mask_restores_only_those_actuators():
    p = Plant(2, QUIET, slack=0.0)
    run(p, [0.3, 0.3], 1.0)
    t = p.t
    p.reset(mask=np.array([True, False]), slack=0.005)
    assert p.tension[0] == 0.0 and p.tension[1] > 0.0
    assert p.spool_angle[0] == 0.0 and p.slack[0] == 0.005
    assert p.t == t
    p.reset()
    assert p.t == 0.0
    assert np.all((p.slack >= QUIET.slack_min) & (p.slack <= QUIET.slack_max))


@pytest.mark.parametrize('change', [{'spool_radius': 0.0}, {'gear_efficiency': 1.5},
                                    {'hall_bits': 0}, {'latency': -1.0}])
def test_bad_params_are_refused(change):
    with pytest.raises(ValueError):
        Plant(1, dataclasses.replace(PlantParams(), **change))


def test_params_sequence_must_match_n():
    with pytest.raises(ValueError):
        Plant(3, [PlantParams()] * 2)

"""Auto-tuning core: the fit against known models, the design against its request.

The fit is checked three ways: on data from its own reduced model (every parameter
back, tightly), on the plant model with the paper's parameters and the bench's
departures switched off where they blur what "the" gain is (gain, frequency, damping,
friction and delay against their analytic values), and on the full bench plant. The
design is checked on the fitted model and then, the part that matters, on the plant
itself, closed loop through the real observer and controller.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tendon_actuator_driver.core.controller import ControllerGains, TensionController, TUNED
from tendon_actuator_driver.core.observer import LengthObserver
from tendon_actuator_driver.core.plant import Plant, PlantParams
from tendon_actuator_driver.core.tuning import (design_gains, fit_plant, FittedPlantSim,
                                                identification_setpoints,
                                                measure_step, PlantFit,
                                                predict, Request, simulate_step,
                                                step_timing)

DT = 1e-3
#: The gains the identification experiments run with: the node's defaults before the
#: adaptive feedforward (issue 24). With today's stiffer TUNED (kp 0.02, kv 19) the
#: closed-loop data excite the plant less independently of the noise, and the fitted
#: gain of the paper actuator comes out 4.6 % low (502 against 526 N per unit duty),
#: a bias the adapted feedforward then absorbs on the bench (doc/autotune.md).
IDENT = ControllerGains(kp=0.008, ki=0.03, kd=0.0, kff=TUNED.kff, kv=14.0, d_filter=0.01,
                        i_limit=0.15, i_band=3.0)
#: The paper's actuator without the departures that make its gain depend on where the
#: spool is (winding radius) and on the tension (routing friction).
IDEAL = PlantParams(routing_friction=0.0, radius_growth=0.0)


def reduced(p: PlantParams) -> dict:
    """The reduced model's parameters of a plant, from its physical ones."""
    to_tendon = p.gear_efficiency * p.gear_ratio ** 2 / p.spool_radius ** 2
    mass = (p.rotor_inertia + p.gear_inertia) * to_tendon
    stiffness = 1.0 / (1.0 / p.spring_stiffness + 1.0 / p.tendon_stiffness)
    damping = p.viscous_friction * to_tendon
    return dict(
        gain=p.current_gain * p.kt * p.gear_ratio * p.gear_efficiency / p.spool_radius,
        mass=mass, stiffness=stiffness, damping=damping,
        friction=p.coulomb_friction * p.gear_efficiency * p.gear_ratio / p.spool_radius,
        w0=math.sqrt(stiffness / mass),
        zeta=damping / (2.0 * math.sqrt(stiffness * mass)))


class Bench:
    """Plant, length observer and controller at 1 kHz as the node's loop runs them.

    The setpoint is rate limited and the duty limited as the node does; duty, tension,
    length and velocity are recorded at 200 Hz, as the state topic would carry them.
    """

    def __init__(self, params: PlantParams, gains: ControllerGains = IDENT, seed: int = 0,
                 setpoint_rate: float = 5000.0, duty_limit: float = 0.9) -> None:
        self.params = params
        self.plant = Plant(1, [params], dt=DT, seed=seed, slack=[0.0])
        self.observer = LengthObserver(1)
        self.controller = TensionController(1, gains, duty_limit=duty_limit)
        self.rate = setpoint_rate
        self.setpoint = 0.0
        self.rows = []
        self._k = 0

    def run(self, seconds: float, command: float) -> None:
        on = np.ones(1, dtype=bool)
        p = self.params
        for _ in range(int(round(seconds / DT))):
            s = self.plant.sensors()
            y = p.load_cell_gain * (s.load_cell_v - p.load_cell_offset)
            self.observer.update(s.hall_angle, on, DT)
            self.setpoint += float(np.clip(command - self.setpoint, -self.rate * DT,
                                           self.rate * DT))
            u = self.controller.update(np.array([self.setpoint]), y, self.observer.velocity,
                                       on, DT)
            self._k += 1
            if self._k % 5 == 0:
                self.rows.append((self._k * DT, u[0], y[0], self.observer.length[0],
                                  self.observer.velocity[0],
                                  self.controller.damping_term[0]))
            self.plant.step(u)

    def set_gains(self, g: ControllerGains) -> None:
        self.controller.set_gains(0, kp=g.kp, ki=g.ki, kd=g.kd, kff=g.kff, kv=g.kv)

    def columns(self, first: int = 0):
        """t, duty, tension, length, velocity, damping term, from row `first` on."""
        return tuple(np.array(self.rows[first:]).T)

    def identify(self, initial: float = 20.0, setpoint: float = 150.0,
                 duration: float = 4.0) -> PlantFit:
        """Pre-tension, step the setpoint about for `duration` s, fit; as autotune does."""
        self.run(1.0, initial)
        first = len(self.rows)
        for hold, level in identification_setpoints(initial, setpoint, duration):
            self.run(hold, level)
        t, duty, tension, length, velocity, damping = self.columns(first)
        fit = fit_plant(t, duty, tension, length, velocity, damping_term=damping)
        self.run(1.0, initial)
        return fit

    def step(self, request: Request):
        """Step from the request's initial tension to its setpoint; measured metrics."""
        self.run(0.5, request.initial)
        first = len(self.rows)
        self.run(0.2, request.initial)
        duration, _ = step_timing(request.rise_time)
        self.run(duration + 0.01, request.setpoint)
        t, _, y, _, _, _ = self.columns(first)
        return measure_step(t, y, request.setpoint, t[0] + 0.2 - 1e-9, request.rise_time)


KNOWN = PlantFit(gain=500.0, mass=240.0, damping=600.0, stiffness=16000.0, friction=4.0,
                 bias=1.5, delay=0.004, residual=0.0, samples=0)


def test_the_fitted_model_rings_as_a_second_order_system():
    # No friction, no delay: the step response of m x'' + c x' + k x = G u, analytically.
    fit = replace(KNOWN, friction=0.0, bias=0.0, delay=0.0)
    sim = FittedPlantSim(fit, 1, DT)
    u = 0.2
    ys = []
    for _ in range(3000):
        sim.step(np.array([u]))
        ys.append(sim.tension[0])
    t = DT * np.arange(1, 3001)
    w0, z = fit.natural_frequency, fit.damping_ratio
    wd = w0 * math.sqrt(1.0 - z * z)
    exact = fit.gain * u * (1.0 - np.exp(-z * w0 * t) * (np.cos(wd * t)
                                                         + z / math.sqrt(1 - z * z)
                                                         * np.sin(wd * t)))
    np.testing.assert_allclose(ys, exact, atol=0.01 * fit.gain * u)


def test_the_fitted_model_sticks_within_its_friction_band():
    fit = replace(KNOWN, bias=0.0)
    sim = FittedPlantSim(fit, 2, DT, tension=100.0)
    # Duties whose force differs from the tension by less than the friction: no motion.
    hold = np.array([100.0 + 0.9 * fit.friction, 100.0 - 0.9 * fit.friction]) / fit.gain
    for _ in range(500):
        sim.step(hold)
    np.testing.assert_allclose(sim.tension, 100.0)
    np.testing.assert_array_equal(sim.v, 0.0)


def model_data(fit: PlantFit, seconds: float = 5.0, seed: int = 0):
    """Closed-loop data from the reduced model itself, at 200 Hz, with a little noise.

    The setpoint is rate limited as the node limits it (5000 N/s): data sampled at 200 Hz
    cannot resolve the duty's jumps on unlimited steps.
    """
    rng = np.random.default_rng(seed)
    sim = FittedPlantSim(fit, 1, DT, tension=20.0)
    ctl = TensionController(1, replace(IDENT, kff=1.0 / fit.gain), duty_limit=0.9)
    on = np.ones(1, dtype=bool)
    rows = []
    k = 0
    r = 20.0
    for hold, level in identification_setpoints(20.0, 150.0, seconds):
        for _ in range(int(round(hold / DT))):
            r += float(np.clip(level - r, -5000.0 * DT, 5000.0 * DT))
            y = sim.tension + 0.2 * rng.standard_normal()
            u = ctl.update(np.array([r]), y, sim.velocity, on, DT)
            k += 1
            if k % 5 == 0:
                rows.append((k * DT, u[0], y[0], sim.x[0], sim.velocity[0]))
            sim.step(u)
    return np.array(rows).T


def test_fit_recovers_its_own_model():
    # Friction and bias off, the fit is exact but for the sampling and the noise.
    plain = replace(KNOWN, friction=0.0, bias=0.0)
    fit = fit_plant(*model_data(plain))
    for name in ('gain', 'mass', 'damping', 'stiffness'):
        assert getattr(fit, name) == pytest.approx(getattr(plain, name), rel=0.01), name
    assert fit.delay == pytest.approx(plain.delay, abs=2e-4)
    assert fit.friction == pytest.approx(0.0, abs=0.2)
    assert fit.bias == pytest.approx(0.0, abs=0.3)
    assert fit.residual < 0.01
    # With them on, the fit's smoothed friction sign costs it a little.
    fit = fit_plant(*model_data(KNOWN))
    assert fit.gain == pytest.approx(KNOWN.gain, rel=0.02)
    assert fit.mass == pytest.approx(KNOWN.mass, rel=0.02)
    assert fit.stiffness == pytest.approx(KNOWN.stiffness, rel=0.002)
    assert fit.natural_frequency == pytest.approx(KNOWN.natural_frequency, rel=0.01)
    assert fit.damping == pytest.approx(KNOWN.damping, rel=0.1)
    assert fit.friction == pytest.approx(KNOWN.friction, abs=1.0)
    assert fit.bias == pytest.approx(KNOWN.bias, abs=1.5)
    assert fit.delay == pytest.approx(KNOWN.delay, abs=0.001)
    assert fit.residual < 0.02


@pytest.mark.parametrize('seed', [0, 1])
def test_fit_recovers_the_paper_actuator(seed):
    # Plant with the paper's parameters, noisy sensors, closed loop at 1 kHz.
    truth = reduced(IDEAL)
    fit = Bench(IDEAL, seed=seed).identify()
    assert fit.gain == pytest.approx(truth['gain'], rel=0.04)      # 526 N per unit duty
    assert fit.natural_frequency == pytest.approx(truth['w0'], rel=0.02)  # 8.08 rad/s
    assert fit.stiffness == pytest.approx(truth['stiffness'], rel=0.01)
    assert fit.mass == pytest.approx(truth['mass'], rel=0.04)
    assert fit.damping_ratio == pytest.approx(truth['zeta'], abs=0.03)   # 0.15
    assert fit.friction == pytest.approx(truth['friction'], abs=1.5)     # 4.6 N
    # Sensor latency 2 ms plus the driver's 2 ms current lag.
    assert 0.002 <= fit.delay <= 0.006
    assert fit.residual < 0.05


def test_fit_of_the_bench_plant_sees_its_taut_mode():
    # All departures on: the winding radius lowers the gain a little (~2 %), routing
    # friction adds to the Coulomb friction; the mode is still the 1.3 Hz one.
    truth = reduced(PlantParams())
    fit = Bench(PlantParams(), seed=4).identify()
    assert fit.gain == pytest.approx(truth['gain'], rel=0.08)
    assert fit.natural_frequency == pytest.approx(truth['w0'], rel=0.06)
    assert fit.natural_frequency / (2 * math.pi) == pytest.approx(1.3, abs=0.1)


def test_fit_refuses_slack_and_short_data():
    t = np.arange(0.0, 3.0, 0.005)
    z = np.zeros_like(t)
    with pytest.raises(ValueError, match='taut'):
        fit_plant(t, z + 0.1, z, z, z)
    with pytest.raises(ValueError, match='at least'):
        fit_plant(t[:50], z[:50], z[:50] + 50.0, z[:50], z[:50])
    with pytest.raises(ValueError, match='differ'):
        fit_plant(t, z, z[:-1], z, z)


@pytest.mark.parametrize('rise_time, overshoot', [(0.25, 0.05), (0.15, 0.02), (0.4, 0.0)])
def test_design_meets_the_request_on_the_fitted_model(rise_time, overshoot):
    request = Request(rise_time=rise_time, overshoot=overshoot)
    design = design_gains(KNOWN, request)
    assert design.meets and design.feasible > 0
    p = design.predicted
    assert p.rise_time <= 0.8 * rise_time
    assert p.overshoot <= 0.5 * overshoot + 0.002
    assert p.steady_state_error <= 0.5 * request.max_error
    g = design.gains
    assert g.kd == 0.0
    assert g.kff == pytest.approx(1.0 / KNOWN.gain)
    assert g.kp >= 1.0 / KNOWN.gain * 0.999  # feedback at least as stiff as the spring
    assert (g.i_limit, g.i_band, g.d_filter) == (TUNED.i_limit, TUNED.i_band, TUNED.d_filter)
    # The prediction is the plain simulation of those gains.
    again = predict(KNOWN, g, request)
    assert again.rise_time == pytest.approx(p.rise_time)
    assert again.overshoot == pytest.approx(p.overshoot)


def test_faster_requests_get_stiffer_loops():
    slow = design_gains(KNOWN, Request(rise_time=0.3, overshoot=0.05))
    fast = design_gains(KNOWN, Request(rise_time=0.1, overshoot=0.05))
    assert fast.gains.kp > slow.gains.kp
    assert fast.loop_frequency > slow.loop_frequency
    assert fast.predicted.rise_time < slow.predicted.rise_time


def test_design_says_when_the_request_is_out_of_reach():
    # 10 ms from 20 to 150 N would need far more than the duty limit.
    design = design_gains(KNOWN, Request(rise_time=0.01, overshoot=0.05))
    assert not design.meets and design.feasible == 0
    assert design.predicted.rise_time > 0.01


def test_simulated_step_holds_the_pretension_before_the_step():
    t, y = simulate_step(KNOWN, [TUNED], 20.0, 150.0, 1.0)
    assert t[0] < 0.0
    np.testing.assert_allclose(y[0, t < 0.0], 20.0, atol=1e-6)
    assert y[0, -1] == pytest.approx(150.0, abs=3.0)


@pytest.mark.parametrize('seed, rise_time, overshoot', [(1, 0.25, 0.05), (2, 0.15, 0.02)])
def test_designed_gains_meet_the_request_on_the_plant(seed, rise_time, overshoot):
    # What autotune does, with no ROS: identify on the bench plant (all departures, noisy
    # sensors), design on the fit, then step the plant itself with the proposed gains.
    bench = Bench(PlantParams(), seed=seed)
    fit = bench.identify()
    request = Request(rise_time=rise_time, overshoot=overshoot)
    design = design_gains(fit, request)
    assert design.meets
    bench.set_gains(design.gains)
    measured, noise = bench.step(request)
    assert request.met_by(measured, noise), measured
    assert measured.rise_time <= rise_time
    assert measured.overshoot <= overshoot
    # The model predicts the plant's rise time to within ~20 % (it comes out slower).
    assert measured.rise_time == pytest.approx(design.predicted.rise_time, rel=0.2)


@pytest.mark.parametrize('kwargs, words', [
    (dict(rise_time=0.0, overshoot=0.05), 'rise time'),
    (dict(rise_time=math.nan, overshoot=0.05), 'rise time'),
    (dict(rise_time=0.2, overshoot=-0.01), 'overshoot'),
    (dict(rise_time=0.2, overshoot=1.5), 'overshoot'),
    (dict(rise_time=0.2, overshoot=0.05, setpoint=20.0, initial=20.0), 'initial'),
    (dict(rise_time=0.2, overshoot=0.05, max_error=0.0), 'max_error'),
])
def test_request_refuses_nonsense(kwargs, words):
    with pytest.raises(ValueError, match=words):
        Request(**kwargs)


def test_identification_setpoints_span_the_step_and_alternate():
    levels = identification_setpoints(20.0, 150.0, 4.0)
    assert sum(h for h, _ in levels) == pytest.approx(4.0)
    assert all(0.0 < h <= 0.4 for h, _ in levels)
    values = np.array([v for _, v in levels])
    assert values.min() >= 20.0 + 0.1 * 130.0 and values.max() <= 150.0
    mid = 20.0 + 0.55 * 130.0
    assert np.all((values[::2] >= mid)) and np.all(values[1::2] <= mid)
    assert identification_setpoints(20.0, 150.0, 4.0) == levels  # repeatable

"""The online feedforward estimate: it learns, it is bounded, frozen, seeded, bumpless."""

import dataclasses

import numpy as np
import pytest

from tendon_actuator_driver.core.adaptation import FeedforwardAdapter, MIN_SETPOINT
from tendon_actuator_driver.core.controller import TensionController, TUNED
from tendon_actuator_driver.core.plant import Plant, PlantParams
from tendon_actuator_driver.runtime.board_law import BoardLaw

DT = 1e-3


def hold(controller, plant, setpoint, seconds, enabled=True):
    """Close the loop on the plant's true tension; return the largest duty jump (duty)."""
    jump, last = 0.0, None
    for _ in range(int(round(seconds / DT))):
        y = plant.tension
        u = controller.update(np.full(plant.n, setpoint), y, plant.spool_velocity * 0.004,
                              np.full(plant.n, enabled), DT)
        if last is not None:
            jump = max(jump, float(np.max(np.abs(u - last))))
        last = u
        plant.step(u)
    return jump


def test_a_weak_driver_is_learnt_and_the_integral_hands_over():
    # Driver gain 30 % low: the duty a tension needs is 1/0.7 of the calibrated kff's.
    plant = Plant(1, PlantParams(current_gain=3.5, load_cell_noise=0.0), seed=1, slack=0.0)
    c = TensionController(1, TUNED)
    hold(c, plant, 150.0, 2.0)
    i_early = float(c.i_term[0])
    jump = hold(c, plant, 150.0, 8.0)
    ratio = float(c.adapter.ratio[0])
    assert 1.3 < ratio < 1.5, ratio
    assert np.allclose(c.kff_used, TUNED.kff * ratio)
    # The integral gave its share to the feedforward, and the duty never jumped.
    assert abs(c.i_term[0]) < 0.25 * abs(i_early)
    assert jump < 2e-3
    assert c.adapter.confidence[0] > 0.9 and not c.adapter.frozen[0]
    assert abs(plant.tension[0] - 150.0) < 1.5


def test_bounded_in_range_and_rate():
    a = FeedforwardAdapter(2)
    x = np.full(2, 0.3)
    args = dict(setpoint=np.full(2, 140.0), measured=np.full(2, 140.0),
                active=np.ones(2, bool), saturated=np.zeros(2, bool),
                adapt_range=np.array([0.2, 0.9]), adapt_rate=np.array([0.1, 0.1]))
    for k in range(1000):   # 1 s of a target asking for 3x the feedforward
        a.update(x, 3.0 * x, dt=DT, **args)
    np.testing.assert_allclose(a.ratio, [1.1, 1.1], atol=1e-9)  # the rate: 0.1 per s
    for k in range(9000):
        a.update(x, 3.0 * x, dt=DT, **args)
    np.testing.assert_allclose(a.ratio, [1.2, 1.9], atol=1e-9)  # then the range


@pytest.mark.parametrize('why', ['slack', 'saturated', 'disabled', 'low setpoint',
                                 'transient'])
def test_frozen(why):
    a = FeedforwardAdapter(1)
    r = np.array([MIN_SETPOINT / 2 if why == 'low setpoint' else 150.0])
    y = {'slack': 0.0, 'transient': 120.0}.get(why, float(r[0]))
    for _ in range(500):
        d = a.update(np.full(1, 0.3), np.full(1, 0.6), r, np.array([y]),
                     np.array([why != 'disabled']), np.array([why == 'saturated']),
                     np.full(1, 0.5), np.full(1, 0.1), DT)
    assert a.frozen[0] and d[0] == 0.0 and a.ratio[0] == 1.0 and a.confidence[0] == 0.0


def test_a_new_kff_seeds_the_estimate_and_off_is_the_plain_law():
    c = TensionController(1, TUNED)
    c.adapter.ratio[:] = 1.3
    c.adapter.p[:] = 0.01
    c.set_gains(0, **vars(TUNED))          # the same gains again: the estimate is kept
    assert c.adapter.ratio[0] == 1.3
    c.set_gains(0, kff=1.0 / 500.0)        # calibrate_feedforward wrote a new kff
    assert c.adapter.ratio[0] == 1.0 and c.adapter.confidence[0] == 0.0
    off = TensionController(1, dataclasses.replace(TUNED, adapt_ff=0.0))
    off.adapter.ratio[:] = 1.3              # ignored: kff as given
    off.update(np.full(1, 100.0), np.full(1, 100.0), np.zeros(1), np.ones(1, bool), DT)
    assert off.ff_term[0] == pytest.approx(100.0 * TUNED.kff, rel=1e-12)


def test_the_board_law_adapts_and_a_board_reset_forgets():
    # One implementation: the board's law runs the same controller, configured by keys.
    law = BoardLaw(1)
    law.configure(0, dict(vars(TUNED), duty_limit=0.9, max_setpoint_rate=5000.0,
                          load_cell_gain=100.0, load_cell_offset=0.5))
    law.controller.adapter.ratio[:] = 1.2
    law.reset(0)
    assert law.controller.adapter.ratio[0] == 1.0
    assert law.controller.adapt_ff[0] == 1.0 and law.controller.adapt_rate[0] == TUNED.adapt_rate


def test_the_sims_boards_report_their_estimate_with_their_terms():
    from tendon_actuator_sim.sim_backend import SimBackend
    be = SimBackend(['a'], dt=1e-3, slack=[0.0], seed=1)
    be.open()
    try:
        be.configure_actuator(0, dict(vars(TUNED), duty_limit=0.9))
        be.law.controller.adapter.ratio[:] = 1.2
        be.write_commands(np.zeros(1), np.zeros(1), np.zeros(1, dtype=bool),
                          np.ones(1, dtype=bool))
        terms = be.read().control_terms
        assert terms['kff'][0] == pytest.approx(1.2 * TUNED.kff, rel=1e-12)
        assert terms['confidence'][0] == 0.0
    finally:
        be.close()


def test_the_snapshot_takes_the_hosts_or_the_boards_estimate():
    from tendon_actuator_driver.runtime.backend import SensorSample
    from tendon_actuator_driver.runtime.loop_types import (
        ADAPTATION_FROZEN, ADAPTATION_LEARNING, ADAPTATION_OFF, ADAPTATION_UNKNOWN,
        control_terms)
    host = TensionController(3, dataclasses.replace(TUNED, adapt_ff=1.0))
    host.set_gains(2, adapt_ff=0.0)
    host.adapter.ratio[:2] = 1.1  # set_gains holds it at 1 where adapt_ff is 0
    host.adapter.frozen[:] = [True, False, True]
    zeros = np.zeros(3)
    board = {'p': zeros, 'i': zeros, 'd': zeros, 'ff': zeros, 'damping': zeros,
             'kff': np.full(3, 0.5), 'confidence': np.full(3, 0.25),
             'adaptation': np.full(3, ADAPTATION_LEARNING, np.uint8)}
    sample = SensorSample(stamp=0.0, load_cell_v=zeros, hall_angle=zeros, motor_current=zeros,
                          valid=np.ones(3, dtype=bool), control_terms=board)
    t = control_terms(host, np.array([False, True, False]), sample)
    np.testing.assert_allclose(t['kff_estimate'], [1.1 * TUNED.kff, 0.5, TUNED.kff])
    np.testing.assert_array_equal(t['adaptation'],
                                  [ADAPTATION_FROZEN, ADAPTATION_LEARNING, ADAPTATION_OFF])
    assert t['adaptation_confidence'][1] == 0.25
    # A board that reports its terms but not its estimate: NaN and UNKNOWN, nothing made up.
    sample.control_terms = {k: board[k] for k in ('p', 'i', 'd', 'ff', 'damping')}
    t = control_terms(host, np.ones(3, dtype=bool), sample)
    assert np.isnan(t['kff_estimate']).all() and np.isnan(t['adaptation_confidence']).all()
    assert (t['adaptation'] == ADAPTATION_UNKNOWN).all()

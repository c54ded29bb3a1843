"""The feedforward calibration's default sweep through the real node, sim and driver.

Reproduction (issue 14): with its default duties, `calibrate_feedforward` aborted on the
default sim and on the driver with emulated boards: each 1 duty/s ramp rang the tendon
(and the spool hit it at speed after the slack) up to 334-339 N at 0.40 duty, over the
300 N max_tension. The sweep now takes up slack first, ramps slowly, skips any step
whose predicted peak is above max_tension and cuts one whose measured tension nears it.
"""

from __future__ import annotations

import pytest
from conftest import StateWatcher, get_params

rclpy = pytest.importorskip('rclpy')
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402
from tendon_actuator_msgs.srv import CalibrateFeedforward  # noqa: E402

NODE = '/tendon_actuator'
ONE = {'actuators': ['a'], 'enable_on_activate': False, 'a.state_rate': 100.0}


def sweep(client, w, request, timeout=240.0):
    """Run a calibration; returns (response, the states published while it ran)."""
    n = len(w.states['a'])
    r = client.call(CalibrateFeedforward, '/a/calibrate_feedforward', request,
                    timeout=timeout, resend=0)
    return r, w.states['a'][n:]


def check_default_sweep(client, w, hardware=False):
    r, states = sweep(client, w, CalibrateFeedforward.Request(adopt=True))
    if hardware and 'host stalls restarted' in r.message:
        # On hardware a cycle gap of 20 ms restarts the open-loop ramp; the sweep then
        # refuses to fit a corrupted step. On a host too loaded to keep 20 ms deadlines
        # for ~40 s (load 10 on 2 cores here) the premise of this test does not hold.
        pytest.skip(f'host too loaded for a real-time sweep: {r.message}')
    assert r.adopted, r.message
    paper = [0.08, 0.16, 0.24, 0.32, 0.40, 0.48]
    if hardware and len(r.duty_steps) == 5 and 'would peak near' in r.message:
        # Emulated boards, once in a loaded CI run: the guard predicted 315 N for the
        # 0.48 step, so one step before it must have rung to ~1.23 times its steady
        # tension (1.01-1.07 here, idle or at load 6), and it rightly skipped the step.
        # The calibration still succeeded on five; the message says which step rang.
        print('the guard skipped the last step:', r.message)
        paper = paper[:5]
    assert list(r.duty_steps) == pytest.approx(paper)
    # success: every planned step ran (issue 24); a skipped step is not one.
    assert r.success == (len(paper) == 6), r.message
    assert (r.steps_done, r.steps_planned) == (len(paper), 6)
    steady = list(r.steady_tension)
    assert all(b > a for a, b in zip(steady, steady[1:])), steady
    assert r.r_squared >= 0.99
    # The default plant's slope is ~465 N per unit duty.
    assert 1.0 / r.kff == pytest.approx(465.0, rel=0.1)
    assert get_params(client, NODE, ['a.kff'])[0] == pytest.approx(r.kff)
    driven = [m for m in states if m.mode == ActuatorState.MODE_OPEN_LOOP]
    assert len(driven) > 1000 and max(m.duty for m in driven) == pytest.approx(paper[-1])
    assert max(m.tension for m in states) < 300.0
    assert all(m.faults == 0 for m in states)
    # The answer may overtake the last state messages of the sweep.
    w.wait_state('a', lambda m: m.mode == ActuatorState.MODE_DISABLED, 2.0, 'a disabled')


@pytest.mark.parametrize('seed', [5, 12])
def test_default_sweep_succeeds_on_the_sim(node_process, client, seed):
    # Slack drawn as on the bench (7-12 mm) from the seed.
    node_process('sim', params={**ONE, 'sim.seed': seed, 'sim.real_time_factor': 0.0})
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    check_default_sweep(client, w)


def test_default_sweep_succeeds_on_the_driver_with_emulated_boards(node_process, client):
    # The ~40 s sweep runs in real time: on a loaded host (load 8-11 on 2 cores here) a
    # stall of the driver process past the default 0.5 s limits faulted it twice in three
    # runs; the stall and comms guards are not what this test is about.
    node_process('driver', params={**ONE, 'can.emulate': True, 'host_stall_limit': 2.0,
                                   'can.status_timeout': 2.0, 'a.board_watchdog_timeout': 1.0})
    w = StateWatcher(client, ['a'])
    w.wait_measured(30.0)
    check_default_sweep(client, w, hardware=True)


def test_sweep_stops_below_a_low_max_tension_and_fits_what_it_has(node_process, client):
    node_process('sim', params={**ONE, 'sim.seed': 2, 'sim.real_time_factor': 0.0,
                                'a.max_tension': 160.0})
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    r, states = sweep(client, w, CalibrateFeedforward.Request(adopt=False))
    # Stopped early: not a success (issue 24), though the steps it has are fitted.
    assert not r.success and r.steps_done == len(r.duty_steps) and r.steps_planned == 6
    assert 'stopped after' in r.message and 'max_tension' in r.message, r.message
    assert 3 <= len(r.duty_steps) < 6 and max(r.steady_tension) < 160.0
    assert 1.0 / r.kff == pytest.approx(465.0, rel=0.2)
    assert max(m.tension for m in states) < 160.0
    assert all(m.faults == 0 for m in states)


def test_sweep_refuses_to_start_with_a_latched_fault(node_process, client):
    node_process('sim', params={**ONE, 'sim.seed': 2, 'a.sim.slack': 0.0})
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    assert client.call(Trigger, '/a/emergency_stop', Trigger.Request()).success
    w.wait_state('a', lambda m: m.mode == ActuatorState.MODE_FAULT, 2.0, 'a stopped')
    r, states = sweep(client, w, CalibrateFeedforward.Request(duties=[0.1, 0.2]))
    assert not r.success and 'clear_fault first' in r.message, r.message
    assert all(m.duty == 0.0 for m in states)
    assert client.call(Trigger, '/a/clear_fault', Trigger.Request()).success
    assert client.call(SetBool, '/a/enable', SetBool.Request(data=False)).success

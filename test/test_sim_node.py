"""The sim node end to end: its own process, setpoints and state over real DDS."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, StateWatcher

rclpy = pytest.importorskip('rclpy')
from std_msgs.msg import Float64  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402

CONFIG = ROOT / 'config' / 'two_actuators.yaml'


def test_setpoint_settles_and_other_actuator_stays(node_process, client):
    node_process('sim', params_file=CONFIG)
    w = StateWatcher(client, ['biceps', 'triceps'])
    states = w.states
    client.spin_until(lambda: all(states[n] and states[n][-1].measured
                                  for n in ('biceps', 'triceps')), 20.0, 'first states')
    # The load cell reads 0.5 N RMS of noise: compare windows' means, not single samples.
    client.spin_for(0.3)
    before = np.mean([m.tension for m in states['triceps']])
    pub = client.node.create_publisher(Float64, '/biceps/tension_command', 10)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'command subscriber')

    def taken():
        # Best effort, depth 1: a command sent before the node matched us may be lost,
        # so send it until the state shows it (as a node streaming setpoints would).
        pub.publish(Float64(data=100.0))
        client.spin_for(0.05)
        return states['biceps'][-1].tension_command == 100.0
    client.spin_until(taken, 5.0, 'command accepted')
    client.spin_until(lambda: w.settled('biceps', 100.0, 2.0, 0.5), 10.0,
                      'biceps within 2 % of 100 N for 0.5 s')

    last = states['biceps'][-1]
    assert last.tension_setpoint == pytest.approx(100.0)
    assert last.mode == ActuatorState.MODE_TENSION and last.faults == 0
    assert np.isfinite(last.tendon_length) and last.tendon_length > 0.0
    other = states['triceps'][-1]
    assert other.tension_command != 100.0 and other.tension_setpoint != 100.0
    after = np.mean([m.tension for m in states['triceps'][-20:]])
    assert abs(after - before) < 1.0


def test_a_wrong_kff_is_learnt_in_board_and_host_mode_and_reported(node_process, client):
    # biceps: the sim's board closes the loop; triceps: the node's own loop (host mode).
    # Both start from a kff 30 % low; the state reports the estimate moving toward the
    # sim's true slope while taut (LEARNING), held once relaxed at 0 N (FROZEN).
    from tendon_actuator_driver.core.controller import TUNED
    low = 0.7 * TUNED.kff
    node_process('sim', params_file=CONFIG,
                 params={'biceps.kff': low, 'triceps.kff': low,
                         'triceps.control_location': 'host'})
    names = ('biceps', 'triceps')
    w = StateWatcher(client, list(names))
    w.wait_measured()
    first = {n: w.last(n) for n in names}
    for n in names:
        assert first[n].kff_estimate == pytest.approx(low, rel=1e-6)
        assert first[n].adaptation == ActuatorState.ADAPTATION_FROZEN  # not yet taut
    pubs = {n: client.node.create_publisher(Float64, f'/{n}/tension_command', 10)
            for n in names}
    client.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 10.0,
                      'command subscribers')

    def commanded(value):
        def ok():
            for n in names:
                pubs[n].publish(Float64(data=value))
            client.spin_for(0.05)
            return all(w.last(n).tension_command == value for n in names)
        return ok
    client.spin_until(commanded(100.0), 5.0, '100 N accepted')
    for n in names:
        w.wait_state(n, lambda m: m.adaptation == ActuatorState.ADAPTATION_LEARNING, 10.0,
                     f'{n} learning')
        w.wait_state(n, lambda m: m.kff_estimate > 0.8 * TUNED.kff, 30.0,
                     f'{n} estimate a third of the way to the true slope')
        assert 0.0 < w.last(n).adaptation_confidence <= 1.0
    client.spin_until(commanded(0.0), 5.0, '0 N accepted')
    for n in names:
        m = w.wait_state(n, lambda m: m.adaptation == ActuatorState.ADAPTATION_FROZEN, 10.0,
                         f'{n} frozen once relaxed')
        assert m.kff_estimate > 0.8 * TUNED.kff  # held, not reset
        _, d = w.wait_diag(n, lambda st, d: d.get('adaptation') == 'frozen', 10.0,
                           f'{n} diagnostics: frozen')
        assert float(d['kff estimate (duty/N)']) > 0.8 * TUNED.kff
        assert 0.0 < float(d['adaptation confidence']) <= 1.0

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

"""`autotune` against the sim node in its own process, as a user runs it.

The command identifies the running actuator, proposes gains for the requested rise time
and overshoot and measures them; the test checks the request is met in the sim, by the
command's own account and by the states this test records itself, and that the gains
change only with --adopt.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile

import numpy as np
import pytest
from conftest import ROOT, StateWatcher, get_params

rclpy = pytest.importorskip('rclpy')
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402

from tendon_actuator_driver.core.tuning import measure_step  # noqa: E402

NODE = '/tendon_actuator'
PARAMS = {'actuators': ['a'], 'sim.seed': 11, 'a.state_rate': 200.0, 'a.sim.slack': 0.0}
GAINS = ['a.kp', 'a.ki', 'a.kd', 'a.kff', 'a.kv', 'a.d_filter']
RISE_TIME = 0.25
OVERSHOOT = 0.05
SETPOINT = 150.0
REQUEST = ['--actuator', 'a', '--rise-time', str(RISE_TIME), '--overshoot', str(OVERSHOOT),
           '--setpoint', str(SETPOINT)]


def autotune(client, *args: str, timeout: float = 60.0):
    """Run autotune to its end while `client` spins (so its watcher keeps recording)."""
    with tempfile.TemporaryFile('w+') as log:
        proc = subprocess.Popen([sys.executable, '-m', 'tendon_actuator_driver.lab.autotune',
                                 *args], stdout=log, stderr=subprocess.STDOUT, text=True,
                                cwd=str(ROOT), env=os.environ.copy())
        try:
            client.spin_until(lambda: proc.poll() is not None, timeout, 'autotune to finish')
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
        log.seek(0)
        return proc.returncode, log.read()


def printed_gains(output: str) -> dict:
    line = re.search(r'^proposed gains: (.*)$', output, re.M).group(1)
    return {k: float(v) for k, v in (item.split('=') for item in line.split())}


def printed_metrics(output: str):
    """(rise, overshoot, error) as measured, the overshoot less what the noise alone shows.

    The request is met by an overshoot within the noise's own of the request
    (`core.tuning.Request.met_by`): 5.85 % measured with 0.9 % of noise met a 5 % request under
    two CPU burners.
    """
    m = re.search(r'^measured: rise time ([\d.]+) s, overshoot ([\d.]+), '
                  r'steady-state error ([\d.]+)', output, re.M)
    noise = re.search(r'its noise alone shows as ([\d.]+) % overshoot', output)
    rise, overshoot, error = (float(x) for x in m.groups())
    return rise, overshoot - float(noise[1]) / 100.0, error


def recorded_step(states, setpoint: float):
    """Metrics of the last step to `setpoint` among the recorded states."""
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in states])
    y = np.array([m.tension for m in states])
    cmd = np.array([m.tension_command for m in states])
    at = np.flatnonzero(cmd == setpoint)
    # The last run of states with that command, and the step just before it.
    first = at[0]
    for k in range(len(at) - 1, 0, -1):
        if at[k - 1] != at[k] - 1:
            first = at[k]
            break
    t_step = t[first - 1]
    keep = t >= t_step - 0.3
    return measure_step(t[keep], y[keep], setpoint, t_step, RISE_TIME)


def test_autotune_meets_the_request_and_adopts_only_when_asked(node_process, client):
    node_process('sim', params=PARAMS)
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    before = get_params(client, NODE, GAINS)

    # Without --adopt: the request is met, and the gains are as they were.
    code, output = autotune(client, *REQUEST)
    assert code == 0, output
    for words in ('fitted model', 'steady gain G', 'taut mode', 'predicted', 'measured',
                  'gains restored'):
        assert words in output, output
    rise, overshoot, error = printed_metrics(output)
    assert rise <= RISE_TIME and overshoot <= OVERSHOOT and error <= 0.05, output
    # The same step as this test saw it on the state topic.
    seen, noise = recorded_step(w.states['a'], SETPOINT)
    assert seen.rise_time <= RISE_TIME
    assert seen.overshoot <= OVERSHOOT + noise
    assert seen.rise_time == pytest.approx(rise, abs=0.01)
    assert get_params(client, NODE, GAINS) == before
    # Left as found: enabled, back on its old command (0 N at start-up).
    last = w.wait_state('a', lambda m: m.tension_setpoint == 0.0, 5.0, 'the old setpoint')
    assert last.mode == ActuatorState.MODE_TENSION and last.tension_command == 0.0
    proposed = printed_gains(output)
    assert proposed['kd'] == 0.0 and proposed['d_filter'] == before[-1]

    # With --adopt: the node keeps exactly the printed gains.
    code, output = autotune(client, *REQUEST, '--adopt')
    assert code == 0, output
    assert 'adopted' in output
    rise, overshoot, _ = printed_metrics(output)
    assert rise <= RISE_TIME and overshoot <= OVERSHOOT
    adopted = printed_gains(output)
    after = get_params(client, NODE, GAINS)
    assert after == [adopted[name.split('.')[1]] for name in GAINS]
    assert after != before

    # Asking for an actuator the node does not have, or a setpoint above its limit.
    code, output = autotune(client, '--actuator', 'nope', '--rise-time', '0.2',
                            '--overshoot', '0.05')
    assert code == 2 and 'nope' in output
    code, output = autotune(client, *REQUEST[:-1], '400')
    assert code == 2 and 'max_tension' in output


@pytest.mark.parametrize('args, words', [
    (['--actuator', 'a', '--rise-time', '0.2', '--overshoot', '1.5'], 'overshoot'),
    (['--actuator', 'a', '--rise-time', '-1', '--overshoot', '0.05'], 'rise time'),
    (['--actuator', 'a', '--overshoot', '0.05'], '--rise-time'),
    (['--actuator', 'a', '--rise-time', '0.2', '--overshoot', '0.05', '--pretension', '200'],
     'initial'),
])
def test_bad_arguments_exit_2(args, words):
    proc = subprocess.run([sys.executable, '-m', 'tendon_actuator_driver.lab.autotune', *args],
                          capture_output=True, text=True, cwd=str(ROOT),
                          env=os.environ.copy(), timeout=30)
    assert proc.returncode == 2
    assert words in proc.stderr


def test_no_node_exits_1(client):
    code, output = autotune(client, '--actuator', 'a', '--rise-time', '0.2',
                            '--overshoot', '0.05', '--wait', '1')
    assert code == 1 and 'timed out' in output

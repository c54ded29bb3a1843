"""The node's whole ROS interface, with the sim node in its own process and real clients.

Parameters (live gains, refusals), services, lifecycle, diagnostics, the watchdog,
refused setpoints and eight actuators from one YAML file.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from conftest import (ROOT, StateWatcher, commander, get_params, set_params,
                      spin_node_time)

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import GetState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402
from tendon_actuator_msgs.srv import CalibrateFeedforward, SetLengthReference  # noqa: E402

NODE = '/tendon_actuator'
TWO = {'actuators': ['a', 'b'], 'sim.seed': 3, 'diagnostics_rate': 10.0,
       'a.state_rate': 200.0, 'b.state_rate': 200.0, 'a.sim.slack': 0.0, 'b.sim.slack': 0.0}


@pytest.fixture
def two(node_process, client):
    proc = node_process('sim', params=TWO)
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured()
    w.proc = proc
    return w


def peak_after_step(client, w, name, cmd, target, seconds=1.5):
    """Step to `target` and return the highest tension within `seconds`."""
    n = len(w.states[name])
    cmd(target)
    client.spin_for(seconds)
    return max(m.tension for m in w.states[name][n:])


def test_gain_change_shows_in_response_without_jump(node_process, client):
    # Noiseless sensors, so that any jump in duty would stand out.
    node_process('sim', params={**TWO, 'sim.noise': False})
    two = StateWatcher(client, ['a', 'b'])
    two.wait_measured()
    cmd = commander(client, 'a', two)
    cmd(100.0)
    client.spin_until(lambda: two.settled('a', 100.0, 2.0, 0.3), 10.0, 'a settles at 100 N')
    damped = peak_after_step(client, two, 'a', cmd, 200.0)
    assert damped < 210.0
    client.spin_until(lambda: two.settled('a', 200.0, 4.0, 0.3), 10.0, 'a settles at 200 N')

    # Live change of three gains at once, while driving: the duty goes on smoothly.
    n_before = len(two.states['a'])
    kff = get_params(client, NODE, ['a.kff'])[0]
    # (adapt_ff off: the feedforward is then exactly kff r, as checked below.)
    results = set_params(client, NODE, {'a.kv': 0.0, 'a.kp': 0.012, 'a.kff': 0.9 * kff,
                                        'a.adapt_ff': False})
    assert all(r.successful for r in results), [r.reason for r in results]
    client.spin_for(0.3)
    changed = two.states['a'][n_before - 1:]
    steps = [abs(b.duty - a.duty) for a, b in zip(changed, changed[1:])]
    # Without bumpless transfer the feedforward change alone would jump the duty by
    # 0.1 * kff * 200 N (about 0.04) in one cycle; allow half that for the drift between
    # two state messages on a loaded machine.
    assert max(steps) < 0.5 * 0.1 * kff * 200.0, 'gain change made the duty jump'
    last = two.last('a')
    assert last.ff_term == pytest.approx(0.9 * kff * last.tension_setpoint)
    assert last.damping_term == 0.0
    assert last.p_term == pytest.approx(0.012 * (last.tension_setpoint - last.tension), abs=1e-6)

    # Without velocity damping the lightly damped mode shows: a large overshoot.
    cmd(100.0)
    client.spin_until(lambda: two.settled('a', 100.0, 4.0, 0.3), 15.0, 'a back at 100 N')
    undamped = peak_after_step(client, two, 'a', cmd, 200.0)
    assert undamped > 230.0 and undamped - 200.0 > 5 * max(damped - 200.0, 1.0)
    assert two.last('b').tension_command == 0.0


@pytest.mark.parametrize('name, value, words', [
    ('a.kp', math.nan, 'out of range'),
    ('a.kp', math.inf, 'out of range'),
    ('a.ki', -0.5, 'out of range'),
    ('a.max_tension', 400.0, 'out of range'),
    ('a.max_duty', 1.5, 'out of range'),
    ('a.kp', 'fast', 'type'),
    ('a.timeout_action', 'explode', 'must be one of'),
    ('control_rate', 2000.0, 'read-only'),
])
def test_invalid_parameters_are_refused_with_reason(two, client, name, value, words):
    old = get_params(client, NODE, [name])[0]
    result = set_params(client, NODE, {name: value})[0]
    assert not result.successful
    assert words in result.reason.lower() or words in result.reason
    assert get_params(client, NODE, [name])[0] == old


def test_services(two, client):
    cmd = commander(client, 'a', two)
    cmd(80.0)
    client.spin_until(lambda: two.settled('a', 80.0, 2.0, 0.2), 10.0, 'a at 80 N')

    r = client.call(SetBool, '/a/enable', SetBool.Request(data=False))
    assert r.success
    two.wait_state('a', lambda m: m.mode == ActuatorState.MODE_DISABLED and m.duty == 0.0,
                   2.0, 'a disabled')
    client.spin_until(lambda: two.settled('a', 0.0, 4.0, 0.3), 10.0, 'a relaxed')
    spin_node_time(client, two, 'a', 1.1)  # tare wants the motor unpowered for 1 s

    r = client.call(Trigger, '/a/tare', Trigger.Request())
    assert r.success, r.message
    offset = get_params(client, NODE, ['a.load_cell_offset'])[0]
    assert f'{offset:.6f}' in r.message
    client.spin_until(lambda: two.settled('a', 0.0, 1.5, 0.2), 10.0,
                      'tension near 0 after tare')

    r = client.call(SetLengthReference, '/a/set_length_reference',
                    SetLengthReference.Request(length=0.25))
    assert r.success
    m = two.wait_state('a', lambda m: m.length_referenced, 2.0, 'length referenced')
    assert m.tendon_length == pytest.approx(0.25, abs=1e-3)

    r = client.call(SetBool, '/a/enable', SetBool.Request(data=True))
    assert r.success
    cmd(60.0)
    client.spin_until(lambda: two.settled('a', 60.0, 2.0, 0.2), 10.0, 'a at 60 N again')

    r = client.call(Trigger, '/a/emergency_stop', Trigger.Request())
    assert r.success
    m = two.wait_state('a', lambda m: m.faults & ActuatorState.FAULT_EMERGENCY_STOP, 2.0,
                       'emergency stop latched')
    assert m.mode == ActuatorState.MODE_FAULT and m.duty == 0.0
    r = client.call(SetBool, '/a/enable', SetBool.Request(data=True))
    assert not r.success and 'fault' in r.message
    r = client.call(Trigger, '/a/clear_fault', Trigger.Request())
    assert r.success
    two.wait_state('a', lambda m: m.faults == 0 and m.mode == ActuatorState.MODE_DISABLED,
                   2.0, 'fault cleared')

    r = client.call(Trigger, '/emergency_stop', Trigger.Request())
    assert r.success
    for n in ('a', 'b'):
        two.wait_state(n, lambda m: m.mode == ActuatorState.MODE_FAULT, 2.0, f'{n} stopped')


def test_calibrate_feedforward_adopts_on_good_fit(node_process, client):
    node_process('sim', params={**TWO, 'sim.real_time_factor': 4.0, 'sim.noise': True})
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured()
    old = get_params(client, NODE, ['a.kff'])[0]
    set_params(client, NODE, {'a.kff': 0.001})
    # A sweep starts from disabled; the node enabled `a` on activation.
    assert client.call(SetBool, '/a/enable', SetBool.Request(data=False)).success
    req = CalibrateFeedforward.Request(duties=[0.08, 0.16, 0.24, 0.32], hold_time=2.0,
                                       adopt=True)
    r = client.call(CalibrateFeedforward, '/a/calibrate_feedforward', req, timeout=60.0,
                    resend=0)
    assert r.success and r.adopted, r.message
    assert r.r_squared >= 0.99
    steady = list(r.steady_tension)
    assert len(steady) == 4 and all(b > a for a, b in zip(steady, steady[1:]))
    new = get_params(client, NODE, ['a.kff'])[0]
    assert new == pytest.approx(r.kff) and new == pytest.approx(old, rel=0.15)
    # A sweep that asks for more duty than the limit is refused before it starts.
    bad = client.call(CalibrateFeedforward, '/a/calibrate_feedforward',
                      CalibrateFeedforward.Request(duties=[0.95]))
    assert not bad.success and 'max_duty' in bad.message


def test_lifecycle_transitions(node_process, client):
    node_process('sim', params={**TWO, 'autostart': False})
    w = StateWatcher(client, ['a', 'b'])

    def state():
        return client.call(GetState, f'{NODE}/get_state', GetState.Request()).current_state.id

    def change(tid):
        return client.change_state(NODE, tid)

    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert change(Transition.TRANSITION_CONFIGURE)
    assert state() == State.PRIMARY_STATE_INACTIVE
    st, values = w.wait_diag('a', lambda st, v: True, 5.0, 'diagnostics while inactive')
    assert st.level == DiagnosticStatus.WARN and 'inactive' in st.message
    client.spin_for(0.3)
    assert not w.states['a'], 'an inactive node published state'

    assert change(Transition.TRANSITION_ACTIVATE)
    w.wait_measured()
    w.wait_state('a', lambda m: m.mode == ActuatorState.MODE_TENSION, 2.0, 'enabled on activate')

    assert change(Transition.TRANSITION_DEACTIVATE)
    assert state() == State.PRIMARY_STATE_INACTIVE
    client.spin_for(0.2)
    count = len(w.states['a'])
    client.spin_for(0.3)
    assert len(w.states['a']) == count, 'state published after deactivate'
    w.wait_diag('a', lambda st, v: 'inactive' in st.message, 3.0, 'inactive again')

    assert change(Transition.TRANSITION_CLEANUP)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert change(Transition.TRANSITION_CONFIGURE)
    assert change(Transition.TRANSITION_ACTIVATE)
    client.spin_until(lambda: len(w.states['a']) > count + 5, 5.0, 'state after reactivation')
    # The command subscriptions went with cleanup and came back with configure.
    commander(client, 'a', w)(40.0)


def test_commands_follow_the_nodes_name_namespace_and_remaps(node_process, client):
    # The command subscriptions sit on a hidden helper node: a rename, a namespace and a
    # remap given to the process must reach them as they reach the node's other topics.
    node_process('sim', params=TWO, args=[
        '--ros-args', '-r', '__node:=arm', '-r', '__ns:=/left',
        '-r', 'a/tension_command:=/setpoints/a'])
    w = StateWatcher(client, ['left/a', 'left/b'])
    w.wait_measured()
    client.spin_until(lambda: ('_arm_commands', '/left')
                      in client.node.get_node_names_and_namespaces(), 10.0, 'the node graph')
    names = client.node.get_node_names_and_namespaces()
    assert ('arm', '/left') in names
    assert ('_arm_commands', '/left') in names
    assert sum(n == 'arm' for n, _ in names) == 1
    pub = client.node.create_publisher(Float64, '/setpoints/a', 10)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'remapped subscriber')

    def taken():
        pub.publish(Float64(data=60.0))
        client.spin_for(0.05)
        return w.last('left/a').tension_command == 60.0
    client.spin_until(taken, 5.0, 'command on the remapped topic')
    commander(client, 'left/b', w)(30.0)
    assert w.last('left/a').tension_command == 60.0
    assert client.node.count_subscribers('/left/a/tension_command') == 0


def test_watchdog_and_diagnostics(node_process, client):
    node_process('sim', params={**TWO, 'a.command_timeout': 0.3, 'a.timeout_action': 'disable'})
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured()
    cmd = commander(client, 'a', w)
    cmd(90.0)
    w.wait_state('a', lambda m: m.tension_command == 90.0, 2.0, 'command taken')
    m = w.wait_state('a', lambda m: m.watchdog_tripped, 3.0, 'watchdog trip')
    m = w.wait_state('a', lambda m: m.mode == ActuatorState.MODE_DISABLED, 1.0, 'disabled')
    assert m.duty == 0.0
    # (A resent command that arrives late restarts the watchdog: it trips once more.)
    w.wait_diag('a', lambda st, v: int(v['watchdog trips']) >= 1 and 'watchdog' in st.message
                and st.level == DiagnosticStatus.WARN, 3.0, 'trip counted and reported')
    assert w.diag('b')[0].level == DiagnosticStatus.OK

    # A command does not drive a disabled actuator again: only enable does.
    cmd(50.0)
    client.spin_for(0.3)
    assert all(m.mode == ActuatorState.MODE_DISABLED and m.duty == 0.0
               for m in w.states['a'][-20:])
    # The watchdog off: it would disable `a` again 0.3 s after each command below.
    assert set_params(client, NODE, {'a.command_timeout': 0.0})[0].successful
    assert client.call(SetBool, '/a/enable', SetBool.Request(data=True)).success
    w.wait_state('a', lambda m: m.mode == ActuatorState.MODE_TENSION, 2.0, 're-enabled')
    cmd(50.0)
    # Refused setpoints: counted, reasoned, never forwarded.
    # Commands never queue (depth 1): send each only once the previous one was counted
    # (again if best effort lost it: each copy is refused and counted alike).
    refused = int(w.diag('a')[1]['setpoints refused'])
    for bad, words in [(math.nan, 'not a finite number'), (-5.0, 'negative'),
                       (400.0, 'above max_tension'), (math.inf, 'not a finite number')]:
        def counted():
            cmd(bad, taken=False)
            client.spin_for(0.2)
            # Wait for this value's own refusal: a late count of a resent copy of the
            # previous value would otherwise pass with the previous value's reason.
            v = w.diag('a')[1]
            return int(v['setpoints refused']) > refused and words in v['last refusal']
        client.spin_until(counted, 5.0, f'refusal of {bad} counted')
        st, v = w.diag('a')
        refused = int(v['setpoints refused'])
        assert words in v['last refusal']
    assert w.last('a').tension_command == 50.0

    # An induced fault: a load-cell zero moved by 1.3 V (130 N) makes 200 N read as 330 N,
    # above max_tension + margin.
    cmd(200.0)
    w.wait_state('a', lambda m: m.tension > 190.0, 5.0, 'a near 200 N')
    offset = get_params(client, NODE, ['a.load_cell_offset'])[0]
    assert set_params(client, NODE, {'a.load_cell_offset': offset - 1.3})[0].successful
    m = w.wait_state('a', lambda m: m.faults & ActuatorState.FAULT_OVER_TENSION, 2.0,
                     'over-tension latched')
    assert m.duty == 0.0
    st, v = w.wait_diag('a', lambda st, v: st.level == DiagnosticStatus.ERROR, 3.0,
                        'diagnostics error')
    assert 'over-tension' in st.message and v['faults latched'] == '1'


def test_eight_actuators_from_one_yaml(node_process, client):
    proc = node_process('sim', params_file=ROOT / 'config' / 'eight_actuators.yaml')
    names = ['shoulder_flexor', 'shoulder_extensor', 'shoulder_abductor', 'shoulder_adductor',
             'elbow_flexor', 'elbow_extensor', 'wrist_flexor', 'wrist_extensor']
    w = StateWatcher(client, names)
    w.wait_measured(30.0)
    targets = {n: 40.0 + 15.0 * i for i, n in enumerate(names)}
    for n, t in targets.items():
        commander(client, n, w)(t)
    for n, t in targets.items():
        try:
            # Every sample within 4 sigma of the load cell's 0.5 N noise (2 % of 40 N is
            # only 1.6 sigma: 41 samples in a row would rarely all pass), the mean within 2 %.
            client.spin_until(lambda: w.settled(n, t, max(0.02 * t, 2.0), 0.2)
                              and abs(w.window_mean(n, 0.2) - t) <= 0.02 * t, 15.0,
                              f'{n} at {t} N')
        except AssertionError:
            print([(m.tension, m.tension_command, m.mode) for m in w.states[n][-40:]])
            raise
    # Per-actuator settings from the file took effect.
    assert get_params(client, NODE, ['wrist_flexor.max_duty'])[0] == 0.6
    assert proc.stop(signal.SIGTERM) == 0


def test_joint_states_and_effort_commands(node_process, client):
    """The topic shape of topic_based_ros2_control, from a separate process."""
    from sensor_msgs.msg import JointState
    node_process('sim', params={**TWO, 'joint_prefix': 'arm_', 'joint_state_rate': 50.0})
    w = StateWatcher(client, ['a', 'b'])
    joints = []
    client.node.create_subscription(JointState, '/robot_joint_states', joints.append, 10)
    w.wait_measured()
    client.spin_until(lambda: len(joints) > 3, 5.0, 'joint states')
    js = joints[-1]
    assert list(js.name) == ['arm_a', 'arm_b']
    state = w.last('a')
    assert js.effort[0] == pytest.approx(state.tension, abs=5.0)
    assert js.position[0] == pytest.approx(state.tendon_length, abs=1e-3)

    pub = client.node.create_publisher(JointState, '/robot_joint_commands', 10)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'command subscriber')
    # ros2_control sends every joint of the system; ours are picked by name.
    command = JointState(name=['elbow', 'arm_b', 'arm_a'], effort=[1.0, 120.0, 60.0])

    def taken():
        pub.publish(command)
        return w.last('a').tension_command == 60.0 and w.last('b').tension_command == 120.0
    client.spin_until(taken, 5.0, 'effort commands taken')
    client.spin_until(lambda: w.settled('b', 120.0, 2.4, 0.2), 10.0, 'b at 120 N')
    client.spin_until(lambda: abs(joints[-1].effort[1] - 120.0) < 3.0, 2.0,
                      'effort state follows')
    # A malformed command (efforts missing) is refused whole.
    pub.publish(JointState(name=['arm_a'], effort=[]))
    client.spin_for(0.2)
    assert w.last('a').tension_command == 60.0


def test_sim_clock_at_a_real_time_factor(node_process, client):
    """With sim.publish_clock the sim's time goes out on /clock, at its real-time factor.

    At the factor asked when the host has the CPU for it; when it has not (a loaded host:
    0.35x measured at a load of 9), at the factor the sim's own diagnostics report, and
    never faster than asked.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    # Half real time: the factor is what is tested, not whether this 2-core host has the
    # CPU to run two board-mode actuators at 2000 cycles a second (it has not: 1.6x).
    node_process('sim', params={**TWO, 'sim.publish_clock': True, 'sim.real_time_factor': 0.5,
                                'sim.clock_rate': 100.0})
    ticks, achieved = [], []

    def diagnostics(msg):
        for st in msg.status:
            if st.name.endswith(': simulation'):
                value = {kv.key: kv.value for kv in st.values}['real-time factor, last 1 s']
                if value[:1].isdigit():
                    achieved.append((time.monotonic(), float(value.rstrip('x'))))
    client.node.create_subscription(Clock, '/clock',
                                    lambda m: ticks.append((time.monotonic(), m)), 100)
    client.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics, 100)
    client.spin_until(lambda: len(ticks) > 20, 10.0, '/clock')
    first_wall, first = ticks[-1]
    # Long enough that the sim's catch-up after one host stall (this host stalls every
    # process for up to ~150 ms now and then) moves the ratio by well under 0.3.
    client.spin_for(4.0)
    last_wall, last = ticks[-1]
    sim = (last.clock.sec - first.clock.sec) + (last.clock.nanosec - first.clock.nanosec) * 1e-9
    ratio = sim / (last_wall - first_wall)
    # The diagnostics' factors over the last second, each from the window's second on.
    seen = [f for t, f in achieved if first_wall + 1.0 <= t <= last_wall]
    assert seen, 'no real-time factor in the simulation diagnostics'
    assert ratio <= 0.5 * 1.15, f'/clock ran at {ratio:.2f}x, faster than the 0.5x asked'
    if min(seen) >= 0.95 * 0.5:    # the host kept up: the factor asked, exactly
        assert ratio == pytest.approx(0.5, rel=0.15)
        rate = len([t for t, _ in ticks if t >= first_wall]) / (last_wall - first_wall)
        assert rate == pytest.approx(50.0, rel=0.2)  # 100 Hz of sim time at half real time
    else:                           # behind: /clock says what the diagnostics say
        assert ratio == pytest.approx(float(np.mean(seen)), rel=0.25), (ratio, seen)
    # State stamps are on the same clock.
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    stamp = w.last('a').header.stamp
    newest = ticks[-1][1].clock
    # 1 s of sim time is 2 s of wall time at this factor: room for one stall of ours.
    assert abs((stamp.sec + stamp.nanosec * 1e-9) - (newest.sec + newest.nanosec * 1e-9)) < 1.0

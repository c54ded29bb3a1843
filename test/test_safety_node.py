"""An operator's stop sticks: the attack reproductions of the safety review, over ROS.

Each test is one reproduction from a review that attacked the node as a careless or
hostile client would, through the real interfaces (the sim node in its own process,
clients over DDS). On the code before the safety state machine each of them failed:
the motor drove again after a stop, a procedure ran on, a bad request killed the node.
"""

from __future__ import annotations

import math
import signal
import threading
import time

import pytest
from conftest import (StateWatcher, commander, get_params, set_params, spin_node_time,
                      stamp)

rclpy = pytest.importorskip('rclpy')
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402
from tendon_actuator_msgs.srv import CalibrateFeedforward  # noqa: E402

NODE = '/tendon_actuator'
TWO = {'actuators': ['a', 'b'], 'sim.seed': 3, 'diagnostics_rate': 10.0,
       'a.state_rate': 200.0, 'b.state_rate': 200.0, 'a.sim.slack': 0.0, 'b.sim.slack': 0.0}
DISABLED, TENSION, FAULT = (ActuatorState.MODE_DISABLED, ActuatorState.MODE_TENSION,
                            ActuatorState.MODE_FAULT)


def enable(client, name, on=True):
    # `enable true` is sent once: a resent copy whose first was only slow (a loaded host)
    # arrives after the stop this file tests, and rightly re-enables the actuator.
    # Disabling is safe to repeat.
    return client.call(SetBool, f'/{name}/enable', SetBool.Request(data=on),
                       resend=0 if on else 3.0)


def trigger(client, service):
    return client.call(Trigger, service, Trigger.Request())


def undriven_since(w, name, count):
    """True when every state of `name` after the first `count` has zero duty."""
    driven = [(round(stamp(m), 3), m.mode, m.duty) for m in w.states[name][count:]
              if m.duty != 0.0]
    if driven:
        print('driven after the stop (stamp, mode, duty):', driven[:20],
              [(round(stamp(m), 3), m.mode, m.duty) for m in w.states[name][count - 5:count]])
    return not driven


class BackgroundCall:
    """A long service call on a client node and thread of its own; the test goes on."""

    def __init__(self, srv_type, name, request) -> None:
        from conftest import Client
        self.client = Client('background_caller')
        self.result = None
        self.sent = threading.Event()
        """Set once the request is sent."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(srv_type, name, request),
                                        daemon=True)
        self._thread.start()

    def _run(self, srv_type, name, request) -> None:
        cli = self.client.node.create_client(srv_type, name)
        while not cli.service_is_ready() and not self._stop.is_set():
            self.client.executor.spin_once(timeout_sec=0.02)
        # A server just discovered may not have matched our response reader yet, and
        # this call is not one to resend (conftest.Client.call): give matching a moment.
        settle = time.monotonic() + 0.5
        while time.monotonic() < settle:
            self.client.executor.spin_once(timeout_sec=0.02)
        future = cli.call_async(request)
        self.sent.set()
        while not future.done() and not self._stop.is_set():
            self.client.executor.spin_once(timeout_sec=0.02)
        self.result = future.result() if future.done() else None

    def join(self, timeout: float):
        """The response (None if none came within `timeout`); the client closes."""
        self._thread.join(timeout)
        self._stop.set()
        self._thread.join(2.0)
        self.client.close()
        return self.result


def wait(client, predicate, timeout, what):
    client.spin_until(predicate, timeout, what)


@pytest.fixture
def sim(node_process, client):
    def start(**params):
        proc = node_process('sim', params={**TWO, **params})
        w = StateWatcher(client, ['a', 'b'])
        w.wait_measured()
        w.proc = proc
        return w
    return start


def test_a_command_never_reenables_after_a_stop(sim, client):
    # Reproduction: after `enable false`, or e-stop + clear_fault, a plain command
    # re-enabled the actuator whenever the watchdog had tripped with 'disable'.
    w = sim(**{'a.command_timeout': 0.2, 'a.timeout_action': 'disable'})
    cmd = commander(client, 'a', w)
    cmd(100.0)
    w.wait_state('a', lambda m: m.watchdog_tripped and m.mode == DISABLED, 3.0,
                 'watchdog disabled a')
    for stop in ('disable', 'estop'):
        assert enable(client, 'a').success
        # Each wait is for a state that shows the step before it taken: the service
        # answers before the states published meanwhile reach us, and a wait passed by a
        # stale state let the stop below overtake this enable (seen in CI: the states of
        # those few enabled milliseconds arrived after the stop, as if re-enabled).
        w.wait_state('a', lambda m: m.mode == TENSION, 3.0, 'a enabled')
        cmd(100.0)
        w.wait_state('a', lambda m: m.mode == TENSION and m.tension > 50.0, 3.0,
                     'a driving')
        # The watchdog trips again (0.2 s without a command) and disables a ...
        w.wait_state('a', lambda m: m.watchdog_tripped and m.mode == DISABLED, 3.0,
                     'watchdog tripped again')
        # ... and then the operator stops it.
        if stop == 'disable':
            assert enable(client, 'a', False).success
        else:
            assert trigger(client, '/a/emergency_stop').success
            w.wait_state('a', lambda m: m.mode == FAULT, 2.0, 'e-stop latched')
            client.spin_for(0.3)  # the watchdog trips meanwhile
            assert trigger(client, '/a/clear_fault').success
        w.wait_state('a', lambda m: m.mode == DISABLED, 2.0, 'a stopped')
        count = len(w.states['a'])
        for _ in range(10):  # a client that keeps pushing
            cmd(110.0, taken=False)
            client.spin_for(0.05)
        client.spin_for(0.3)
        assert undriven_since(w, 'a', count), f'a command drove a after {stop}'
        assert all(m.mode == DISABLED for m in w.states['a'][count:])


def test_a_stop_cancels_the_calibration_sweep(sim, client):
    # Reproduction: a running sweep drove again at its next step after `enable false`
    # or after e-stop + clear_fault (1,400 open-loop states, duty up to 0.30).
    w = sim()
    for stop in ('disable', 'estop'):
        assert enable(client, 'a', False).success  # a sweep starts from disabled
        req = CalibrateFeedforward.Request(duties=[0.1, 0.2, 0.3], hold_time=1.0)
        sweep = BackgroundCall(CalibrateFeedforward, '/a/calibrate_feedforward', req)
        wait(client, lambda: w.last('a').mode == ActuatorState.MODE_OPEN_LOOP
             and w.last('a').duty > 0.05, 10.0, 'the sweep driving')
        if stop == 'disable':
            assert enable(client, 'a', False).success
        else:
            assert trigger(client, '/a/emergency_stop').success
            assert trigger(client, '/a/clear_fault').success
        result = sweep.join(10.0)
        assert result is not None and not result.success
        assert 'cancelled' in result.message, result.message
        # States computed before the stop may still be on their way: count from the
        # first one that shows it.
        w.wait_state('a', lambda m: m.mode == DISABLED, 2.0, 'a disabled')
        count = len(w.states['a'])
        client.spin_for(1.5)  # the sweep's next step would have come within this
        assert undriven_since(w, 'a', count), f'the sweep drove again after {stop}'
        assert w.last('a').mode == DISABLED


def test_enable_is_refused_while_inactive(node_process, client):
    # Reproduction: `enable true` was accepted while the node was inactive, and
    # activation then drove to a command sent while inactive.
    node_process('sim', params={**TWO, 'autostart': False})
    w = StateWatcher(client, ['a', 'b'])

    def change(tid):
        return client.call(ChangeState, f'{NODE}/change_state',
                           ChangeState.Request(transition=Transition(id=tid))).success
    assert change(Transition.TRANSITION_CONFIGURE)
    r = enable(client, 'a')
    assert not r.success and 'not active' in r.message
    pub = client.node.create_publisher(Float64, '/a/tension_command', 10)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'command subscriber')
    # Refused and counted while inactive (the diagnostics run): nothing is kept.
    pub.publish(Float64(data=150.0))
    w.wait_diag('a', lambda st, v: int(v['setpoints refused']) >= 1
                and 'not active' in v['last refusal'], 5.0, 'command refused while inactive')
    assert change(Transition.TRANSITION_ACTIVATE)  # enable_on_activate: enabled at 0 N
    w.wait_state('a', lambda m: m.mode == TENSION, 5.0, 'enabled on activation')
    client.spin_for(0.5)
    assert all(m.tension_command == 0.0 and m.tension < 10.0 for m in w.states['a'])


def test_tare_needs_evidence_of_an_unloaded_tendon(sim, client):
    # Reproduction: tare right after an e-stop at 150 N took the loaded reading as zero
    # (offset 1.41 V instead of 0.5): the node then read 87 N at a true 178 N.
    w = sim(**{'sim.noise': False})
    offset = get_params(client, NODE, ['a.load_cell_offset'])[0]
    cmd = commander(client, 'a', w)
    cmd(150.0)
    client.spin_until(lambda: w.settled('a', 150.0, 3.0, 0.2), 10.0, 'a at 150 N')
    assert trigger(client, '/a/emergency_stop').success
    r = trigger(client, '/a/tare')
    assert not r.success and 'refused' in r.message
    assert trigger(client, '/a/clear_fault').success
    r = trigger(client, '/a/tare')
    assert not r.success and 'powered' in r.message, r.message
    spin_node_time(client, w, 'a', 1.2)
    loaded = w.last('a').tension
    r = trigger(client, '/a/tare')
    if loaded > 10.0:  # friction holds the spring stretched: the tendon is still loaded
        assert not r.success and 'loaded' in r.message, (loaded, r.message)
        assert get_params(client, NODE, ['a.load_cell_offset'])[0] == offset
    else:
        assert r.success, r.message
    # An explicit override is a parameter away, and said in the refusal.
    assert 'tare_max_correction' in r.message or r.success


def test_pretension_is_refused_on_a_taut_tendon(sim, client):
    # Reproduction: pretension while enabled at 150 N re-referenced the length at 150 N
    # and dropped the load to 3.6 N.
    w = sim()
    cmd = commander(client, 'a', w)
    cmd(150.0)
    client.spin_until(lambda: w.settled('a', 150.0, 3.0, 0.2), 10.0, 'a at 150 N')
    r = trigger(client, '/a/pretension')
    assert not r.success and 'taut' in r.message, r.message
    client.spin_for(0.3)
    assert w.last('a').mode == TENSION and w.settled('a', 150.0, 4.0, 0.3)


def test_lowering_max_tension_ramps_without_a_fault(sim, client):
    # Reproduction: max_tension below the held tension latched over-tension and dropped
    # the load in one cycle (duty 0.314 -> 0).
    w = sim(**{'sim.noise': False, 'a.max_setpoint_rate': 200.0})
    cmd = commander(client, 'a', w)
    cmd(150.0)
    client.spin_until(lambda: w.settled('a', 150.0, 3.0, 0.2), 10.0, 'a at 150 N')
    count = len(w.states['a'])
    assert set_params(client, NODE, {'a.max_tension': 100.0})[0].successful
    client.spin_until(lambda: w.settled('a', 100.0, 3.0, 0.2), 10.0, 'a at 100 N')
    after = w.states['a'][count:]
    assert all(m.faults == 0 and m.mode == TENSION for m in after)
    assert all(m.duty > 0.1 for m in after), 'the load was dropped'
    setpoints = [m.tension_setpoint for m in after]
    # At 200 N/s, 50 N take 0.25 s: the setpoint ramps, no step.
    steps = [abs(b - a) for a, b in zip(setpoints, setpoints[1:])]
    assert max(steps) < 200.0 * 0.005 * 3


@pytest.mark.parametrize('change', [{'a.kff': 0.0}, {'a.i_limit': 0.0}, {'a.max_duty': 0.5},
                                    {'a.kp': 0.02, 'a.kv': 0.0}])
def test_gain_and_limit_changes_are_bumpless(sim, client, change):
    # Reproduction: changing kff or i_limit stepped the duty (+0.21 and -0.27 for kff).
    # The feedforward a little low, so that the integral carries part of the duty.
    w = sim(**{'sim.noise': False, 'a.kff': 0.9 / 465.0})
    cmd = commander(client, 'a', w)
    cmd(150.0)
    client.spin_until(lambda: w.settled('a', 150.0, 3.0, 0.3), 10.0, 'a at 150 N')
    client.spin_for(1.0)
    before = [m.duty for m in w.states['a'][-10:]]  # the last 50 ms
    count = len(w.states['a'])
    assert set_params(client, NODE, change)[0].successful
    client.spin_for(0.3)
    after = [m.duty for m in w.states['a'][count:count + 10]]
    # Mean against mean: the Hall angle's quantisation moves the duty each cycle through
    # the velocity damping; a bump is a step of the mean. Without bumpless transfer, kff
    # to 0 steps it by about 0.3, i_limit to 0 by the integral's share.
    step = abs(sum(after) / len(after) - sum(before) / len(before))
    assert step < 0.03, (change, step, before, after)
    assert all(m.faults == 0 for m in w.states['a'][count:])


def test_bad_calibration_requests_are_refused_before_anything_moves(sim, client):
    # Reproduction: one distinct duty (after driving the motor) and hold_time = inf
    # killed the node with a traceback; 1e6 s blocked every other actuator's services.
    w = sim()
    count = len(w.states['a'])
    for req, words in [
            (CalibrateFeedforward.Request(duties=[0.2, 0.2]), 'two distinct'),
            (CalibrateFeedforward.Request(duties=[0.2], hold_time=1.0), 'two distinct'),
            (CalibrateFeedforward.Request(hold_time=math.inf), 'hold_time'),
            (CalibrateFeedforward.Request(hold_time=1e6), 'hold_time'),
            (CalibrateFeedforward.Request(hold_time=math.nan), 'hold_time'),
            (CalibrateFeedforward.Request(duties=[math.nan, 0.2]), 'duties'),
            (CalibrateFeedforward.Request(duties=[0.01 * k for k in range(1, 40)]), 'steps'),
            (CalibrateFeedforward.Request(min_r_squared=2.0), 'min_r_squared')]:
        r = client.call(CalibrateFeedforward, '/a/calibrate_feedforward', req)
        assert not r.success and words in r.message, (list(req.duties), r.message)
    client.spin_for(0.2)
    assert undriven_since(w, 'a', count)
    assert w.proc.proc.poll() is None


def test_a_long_sweep_blocks_no_one_and_sigint_stops_it(sim, client):
    w = sim()
    assert enable(client, 'a', False).success  # a sweep starts from disabled
    req = CalibrateFeedforward.Request(duties=[0.05, 0.1], hold_time=60.0)
    sweep = BackgroundCall(CalibrateFeedforward, '/a/calibrate_feedforward', req)
    wait(client, lambda: w.last('a').mode == ActuatorState.MODE_OPEN_LOOP, 10.0, 'sweeping')
    # b's slow services answer while a sweeps (b is enabled and taut at 0 N: refusals
    # with a reason are answers too); they are not queued behind a's two minutes.
    t0 = time.monotonic()
    assert enable(client, 'b', False).success
    r = trigger(client, '/b/tare')
    assert r.message and time.monotonic() - t0 < 10.0
    r = trigger(client, '/b/pretension')
    assert r.message and time.monotonic() - t0 < 25.0
    assert w.last('a').mode == ActuatorState.MODE_OPEN_LOOP
    t0 = time.monotonic()
    w.proc.proc.send_signal(signal.SIGINT)
    code = w.proc.proc.wait(10.0)
    elapsed = time.monotonic() - t0
    print(f'SIGINT during a sweep: the node exited {code} after {elapsed:.3f} s')
    # The motors stop on the signal itself; the exit (teardown of DDS and all) follows.
    assert elapsed < 3.0 and code == 0
    sweep.join(2.0)


def test_a_host_stall_faults_the_driving_actuators_of_the_driver(node_process, client):
    # Reproduction: after a 2 s SIGSTOP, with the emulated boards, one run in four saw
    # no fault and the duty reached 0.9; a board was re-energised at the stale duty.
    proc = node_process('driver', params={'actuators': ['a', 'b'], 'can.emulate': True,
                                          'diagnostics_rate': 10.0,
                                          'a.state_rate': 100.0, 'b.state_rate': 100.0})
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured(30.0)
    cmd = commander(client, 'a', w)
    cmd(150.0)
    client.spin_until(lambda: w.settled('a', 150.0, 5.0, 0.2), 10.0, 'a at 150 N')
    stopped = time.time()
    proc.proc.send_signal(signal.SIGSTOP)
    try:
        client.spin_for(2.0)
    finally:
        proc.proc.send_signal(signal.SIGCONT)
    stall_bits = ActuatorState.FAULT_HOST_STALL | ActuatorState.FAULT_COMMS_TIMEOUT
    w.wait_state('a', lambda m: m.faults & stall_bits, 5.0, 'a fault after the stall')
    client.spin_for(0.5)
    after = [m for m in w.states['a']
             if m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 > stopped + 0.1]
    assert after and all(m.duty == 0.0 for m in after), [m.duty for m in after[:10]]
    assert w.last('a').mode == FAULT


def test_commands_queued_during_a_stall_are_refused_as_stale(sim, client):
    # Reproduction: after a 2 s SIGSTOP the node applied 1-2 s old commands as fresh.
    w = sim()
    cmd = commander(client, 'a', w)
    cmd(50.0)
    client.spin_until(lambda: w.settled('a', 50.0, 3.0, 0.2), 10.0, 'a at 50 N')
    pub = client.node.create_publisher(Float64, '/a/tension_command', 10)  # reliable
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'command subscriber')
    w.proc.proc.send_signal(signal.SIGSTOP)
    try:
        for _ in range(5):
            pub.publish(Float64(data=150.0))
            client.spin_for(0.02)
        client.spin_for(1.5)  # what was sent is now 1.5 s old, command_max_age 0.5 s
    finally:
        w.proc.proc.send_signal(signal.SIGCONT)
    count = len(w.states['a'])
    w.wait_diag('a', lambda st, v: int(v['stale commands']) >= 1, 5.0, 'stale refusal')
    client.spin_for(0.5)
    assert all(m.tension_command == 50.0 for m in w.states['a'][count:])
    assert 'stale' in w.diag('a')[1]['last refusal']
    cmd(60.0)  # a fresh one is taken

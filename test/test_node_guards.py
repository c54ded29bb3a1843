"""What no client and no configuration file may do to the node (issue #16).

The node runs in its own process; clients call it over DDS. Each test checks that the
process is still alive and answering afterwards, or, for a bad configuration, that it
refused to start with one clear line and exit code 2.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import yaml
from conftest import (ROOT, StateWatcher, executable, get_params, one_line_refusal,
                      set_params, stop_process)

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402

NODE = '/tendon_actuator'
ONE = {'actuators': ['a'], 'sim.seed': 3, 'a.sim.slack': 0.0, 'diagnostics_rate': 10.0,
       'a.state_rate': 100.0}


def wait_for_node(client, timeout: float = 30.0) -> None:
    """Wait until the node's lifecycle services are up (a loaded host starts it slowly)."""
    client.spin_until(lambda: f'{NODE}/get_state' in dict(
        client.node.get_service_names_and_types()), timeout, f'{NODE}/get_state')


def get_state(client) -> int:
    return client.call(GetState, f'{NODE}/get_state', GetState.Request()).current_state.id


def change(client, transition: int = 0, label: str = '') -> bool:
    """Ask for a transition; Client.call may resend, so judge a success by get_state."""
    request = ChangeState.Request(transition=Transition(id=transition, label=label))
    return client.call(ChangeState, f'{NODE}/change_state', request).success


def alive(proc) -> None:
    assert proc.proc.poll() is None, f'the node died:\n{proc.output()}'


def test_invalid_transitions_are_refused_and_the_node_lives(node_process, client):
    proc = node_process('sim', params={**ONE, 'autostart': False})
    wait_for_node(client)
    assert get_state(client) == State.PRIMARY_STATE_UNCONFIGURED
    assert not change(client, Transition.TRANSITION_ACTIVATE)  # activate while unconfigured
    alive(proc)
    assert not change(client, Transition.TRANSITION_DEACTIVATE)
    change(client, Transition.TRANSITION_CONFIGURE)
    assert get_state(client) == State.PRIMARY_STATE_INACTIVE
    change(client, Transition.TRANSITION_ACTIVATE)
    assert get_state(client) == State.PRIMARY_STATE_ACTIVE
    assert not change(client, Transition.TRANSITION_CONFIGURE)  # configure while active
    assert not change(client, Transition.TRANSITION_ACTIVATE)
    change(client, Transition.TRANSITION_DEACTIVATE)
    assert get_state(client) == State.PRIMARY_STATE_INACTIVE
    assert not change(client, Transition.TRANSITION_DEACTIVATE)  # deactivate twice
    assert not change(client, label='deactivate')
    assert not change(client, label='no_such_transition')
    alive(proc)
    assert get_state(client) == State.PRIMARY_STATE_INACTIVE
    # Still fully working: it activates and publishes state.
    change(client, Transition.TRANSITION_ACTIVATE)
    StateWatcher(client, ['a']).wait_measured()
    alive(proc)
    out = proc.output()
    assert 'Traceback' not in out
    assert "transition 'deactivate' refused" in out


def test_use_sim_time_toggled_and_the_node_lives(node_process, client):
    proc = node_process('sim', params=ONE)
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    # A race (the /clock subscription destroyed under the other executor thread): before
    # the fix the node died within 2 to 14 toggles in each of 6 tries.
    for i in range(30):
        results = set_params(client, NODE, {'use_sim_time': i % 2 == 0})
        assert all(r.successful for r in results), [r.reason for r in results]
    assert get_params(client, NODE, ['use_sim_time']) == [False]
    alive(proc)
    count = len(w.states['a'])
    client.spin_until(lambda: len(w.states['a']) > count + 20, 10.0, 'state after toggling')
    alive(proc)
    assert 'Traceback' not in proc.output()


def test_an_exception_in_a_transition_is_logged_with_its_traceback(client):
    """A backend whose create() raises: configure fails, says why, and the node lives."""
    code = ('import sys\n'
            'from tendon_actuator_sim.sim_backend import SimBackendFactory\n'
            'from tendon_actuator_driver.runtime.node import run\n'
            'class Broken(SimBackendFactory):\n'
            '    def create(self, node, names):\n'
            "        raise RuntimeError('injected failure in create')\n"
            'sys.exit(run(Broken(), sys.argv))\n')
    proc = subprocess.Popen(
        [sys.executable, '-c', code, '--ros-args', '-p', 'actuators:=[a]',
         '-p', 'autostart:=false'], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, cwd=str(ROOT), env=os.environ.copy())
    try:
        wait_for_node(client)
        assert get_state(client) == State.PRIMARY_STATE_UNCONFIGURED
        assert not change(client, Transition.TRANSITION_CONFIGURE)
        assert get_state(client) == State.PRIMARY_STATE_UNCONFIGURED
        assert proc.poll() is None
    finally:
        stop_process(proc)  # SIGINT, as every node test stops its node
        out = proc.stdout.read()
    assert 'on_configure raised' in out, out
    assert 'Traceback' in out and "RuntimeError: injected failure in create" in out, out


# ------------------------------------------------------------------ configuration files

def write_yaml(path, sections) -> str:
    path.write_text(yaml.safe_dump({k: {'ros__parameters': v} for k, v in sections.items()}))
    return str(path)


def start_from(tmp_path, sections, exe='sim', extra=()):
    """Start `exe` with a parameter file; wait for its exit (or 30 s); its code and output."""
    cmd = executable(exe) + ['--ros-args', '--params-file',
                             write_yaml(tmp_path / 'params.yaml', sections), *extra]
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=str(ROOT), env=os.environ.copy(), timeout=30)
    return proc.returncode, proc.stdout


BASE = {'actuators': ['biceps'], 'sim.seed': 1}


@pytest.mark.parametrize('section, values, words', [
    ('/**', {'biceps': {'timeout_action': 'Disable'}},
     ["'biceps.timeout_action'", "'Disable'", 'hold, zero, disable']),
    ('/tendon_actuator', {'biceps': {'max_tension': 400.0}},
     ["'biceps.max_tension'", '400', '0.0', '350']),
    ('/**', {'control_rate': '1000 Hz'}, ["'control_rate'", "'1000 Hz'", 'floating-point']),
    ('/**', {'biceps': {'max_tenison': 250.0}},
     ["unknown parameter 'biceps.max_tenison'", "did you mean 'biceps.max_tension'?"]),
    ('/tendon_actuator', {'sim': {'real_time_factr': 2.0}},
     ["unknown parameter 'sim.real_time_factr'", "did you mean 'sim.real_time_factor'?"]),
])
def test_a_bad_file_value_refuses_to_start_with_one_line(tmp_path, section, values, words):
    """The value (or key) `values` in `section`, beside good ones: exit 2, one clear line."""
    sections = {'/**': {**BASE, **values}} if section == '/**' else {'/**': BASE, section: values}
    code, out = start_from(tmp_path, sections)
    one_line_refusal(code, out, *words)


def test_the_other_backends_keys_are_accepted_and_other_nodes_keys_ignored(
        tmp_path, node_process, client):
    # The driver's keys in a sim run; a section for another node, whose keys are not ours.
    driver_keys = {'can.interface': 'socketcan', 'can.channel': 'can1',
                   'biceps': {'node_id': 3, 'board_current_limit': 5.0, 'sim.slack': 0.0}}
    path = write_yaml(tmp_path / 'sim.yaml', {
        '/**': {**BASE, 'diagnostics_rate': 10.0, **driver_keys},
        '/some_other_node': {'no_such_parameter': 1}})
    proc = node_process('sim', params_file=path)
    StateWatcher(client, ['biceps']).wait_measured()
    alive(proc)
    proc.stop()
    # And the sim's keys in a driver run (left unconfigured: the keys are checked at start).
    path = write_yaml(tmp_path / 'driver.yaml', {
        '/**': {**BASE, 'can.emulate': True, 'sim.noise': False,
                'biceps': {'sim.spring_stiffness': 2.0e4, 'sim.slack': 0.0}},
        '/tendon_actuator': {'autostart': False}})
    proc = node_process('driver', params_file=path)
    wait_for_node(client)
    assert get_state(client) == State.PRIMARY_STATE_UNCONFIGURED
    alive(proc)


# ------------------------------------------------------------------ clocks

class Diagnostics:
    """Every /diagnostics array, with the (monotonic) time it arrived."""

    def __init__(self, client) -> None:
        self.client = client
        self.arrays = []
        client.node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda m: self.arrays.append((time.monotonic(), m)), 50)

    def wait(self, count: int, timeout: float = 20.0) -> None:
        self.client.spin_until(lambda: len(self.arrays) >= count, timeout,
                               f'{count} /diagnostics arrays')

    def median_interval(self) -> float:
        import numpy as np
        return float(np.median(np.diff([t for t, _ in self.arrays])))

    def statuses(self, predicate):
        return [s for _, m in self.arrays for s in m.status if predicate(s)]

    def clock(self):
        """The newest status of the node's clock, or None."""
        found = self.statuses(lambda s: s.name.endswith(': clock'))
        return found[-1] if found else None


def test_use_sim_time_without_clock_keeps_diagnostics_and_says_so(node_process, client):
    proc = node_process('sim', params={**ONE, 'use_sim_time': True})
    d = Diagnostics(client)
    d.wait(12)  # none at all when the timer was on the ROS clock
    # 10 Hz on the steady clock; the median shrugs off this host's stalls.
    assert d.median_interval() < 0.2, d.median_interval()
    st = d.clock()
    assert st.level == DiagnosticStatus.WARN and '/clock' in st.message, st
    # The actuator itself is fine, and the state goes on (the loop keeps its own time).
    client.spin_until(lambda: d.statuses(lambda s: s.hardware_id == 'a')[-1].level
                      == DiagnosticStatus.OK, 10.0, 'actuator a OK')
    StateWatcher(client, ['a']).wait_measured()
    alive(proc)


def test_a_sim_that_publishes_its_own_clock_is_fine(node_process, client):
    # (At the default 1 kHz the node's own /clock callbacks can starve a loaded host.)
    proc = node_process('sim', params={**ONE, 'use_sim_time': True, 'sim.publish_clock': True,
                                       'sim.clock_rate': 100.0})
    d = Diagnostics(client)
    client.spin_until(lambda: d.clock() is not None and d.clock().level == DiagnosticStatus.OK,
                      20.0, 'the clock status OK')
    assert d.clock().message == 'simulated time from /clock'
    stamp = d.arrays[-1][1].header.stamp
    assert stamp.sec > 0 or stamp.nanosec > 0  # on the node's clock: the sim's time
    alive(proc)


# ------------------------------------------------------------------ the messages alone

def test_unknown_parameters_are_named_with_the_nearest_known_one():
    from tendon_actuator_driver.runtime.param_checks import unknown_parameters
    known = {'biceps.max_tension', 'biceps.kp', 'can.channel', 'use_sim_time'}
    assert unknown_parameters(['biceps.kp', 'use_sim_time'], known) is None
    # rclpy's QoS overrides are rclpy's business.
    assert unknown_parameters(['qos_overrides./diagnostics.publisher.depth'], known) is None
    assert unknown_parameters(['can.chanel', 'zzz'], known) == (
        "unknown parameters 'can.chanel' (did you mean 'can.channel'?), 'zzz'")


def test_refusals_name_the_parameter_the_value_and_what_is_allowed():
    from rcl_interfaces.msg import ParameterType
    from tendon_actuator_driver.runtime.param_checks import parameter_descriptor, refusal
    d = parameter_descriptor('rate', 10.0, 5000.0)
    d.type = ParameterType.PARAMETER_DOUBLE
    assert refusal('control_rate', 1, 'DOUBLE', d, wrong_type=True) == (
        "parameter 'control_rate' must be a floating-point number, got 1 (write 1.0)")
    assert refusal('control_rate', 1.0, 'DOUBLE', d) == (
        "parameter 'control_rate' = 1.0 is out of range: allowed 10.0 to 5000.0")
    assert refusal('x.timeout_action', 'Off', 'STRING', None, 'must be one of hold') == (
        "parameter 'x.timeout_action' = 'Off' refused: must be one of hold")
    i = parameter_descriptor('priority', 0, 99, integer=True)
    assert refusal('realtime_priority', 120, 'INTEGER', i) == (
        "parameter 'realtime_priority' = 120 is out of range: allowed 0 to 99")


@pytest.mark.parametrize('factory', ['sim', 'driver'])
def test_each_factory_names_exactly_what_it_declares(factory):
    """The other backend accepts what parameter_names() lists: it must not drift."""
    from types import SimpleNamespace
    from tendon_actuator_driver.main import CanBackendFactory
    from tendon_actuator_sim.sim_backend import SimBackendFactory
    cls = {'sim': SimBackendFactory, 'driver': CanBackendFactory}[factory]
    buses = ['arm', 'hand']

    from tendon_actuator_driver.runtime.params import SPECS

    class Declarations:
        """A node given can.buses [arm, hand]; every other parameter at its default."""

        def __init__(self):
            self.names = []
            self.values = {'control_rate': 1000.0}

        def declare_parameter(self, name, default=None, *args):
            self.names.append(name)
            self.values[name] = buses if name == 'can.buses' else default
            return SimpleNamespace(value=self.values[name])

        declare_list = declare_parameter

        def get_parameter(self, name):
            key = name.partition('.')[2]
            return SimpleNamespace(value=self.values.get(name, getattr(
                SPECS.get(key), 'default', None)))
    node = Declarations()
    cls().declare_parameters(node, ['a', 'b'])
    # The sim knows the driver's parameters by name, can.<bus>.* of the buses given too;
    # the driver (which never imports the sim) knows the sim's by their namespaces.
    if factory == 'driver':
        declared = cls.parameter_names(['a', 'b'], buses)
        assert 'can.hand.bitrate' in declared
        assert sorted(node.names) == sorted(declared)
        given = {'can.buses': buses, 'can.arm.channel': 'can1'}
        assert SimBackendFactory.foreign_parameters(['a', 'b'], given) == declared
        assert not hasattr(SimBackendFactory, 'foreign_namespaces')  # by name only
    else:
        assert sorted(node.names) == sorted(cls.parameter_names(['a', 'b']))
        spaces = tuple(CanBackendFactory.foreign_namespaces(['a', 'b']))
        assert all(name.startswith(spaces) for name in cls.parameter_names(['a', 'b']))


#: A driver configuration with a named bus, as the sim reads it too.
BUSES = {**BASE, 'can': {'buses': ['can0'], 'emulate': True,
                         'can0': {'interface': 'virtual', 'bitrate': 500000}},
         'biceps': {'bus': 'can0'}}


@pytest.mark.parametrize('exe', ['sim', 'driver'])
@pytest.mark.parametrize('bad, words', [
    ({'can': {**BUSES['can'], 'status_timout': 0.2}},
     ["unknown parameter 'can.status_timout'", "did you mean 'can.status_timeout'?"]),
    ({'can': {**BUSES['can'], 'can0': {'bitrat': 500000}}},
     ["unknown parameter 'can.can0.bitrat'", "did you mean 'can.can0.bitrate'?"]),
    ({'can': {**BUSES['can'], 'can1': {'bitrate': 500000}}},  # a bus can.buses does not list
     ["unknown parameter 'can.can1.bitrate'"]),
    ({'can': {'buses': ['1arm']}},
     ["can.buses: bus name '1arm' must be a letter"]),
])
def test_a_misspelt_driver_key_is_refused_by_the_sim_as_by_the_driver(tmp_path, exe, bad,
                                                                      words):
    code, out = start_from(tmp_path, {'/**': {**BUSES, **bad}}, exe)
    one_line_refusal(code, out, *words)


def test_the_driver_keys_of_named_buses_are_accepted_by_the_sim(tmp_path, node_process,
                                                                client):
    path = write_yaml(tmp_path / 'sim.yaml', {'/**': {**BUSES, 'diagnostics_rate': 10.0}})
    proc = node_process('sim', params_file=path)
    StateWatcher(client, ['biceps']).wait_measured()
    alive(proc)

"""Several CAN buses in one node (issue 12): configuration, fault isolation, the robot.

* `from_parameters` builds one backend per bus from ``can.buses`` / ``<a>.bus``; a
  configuration with no named bus is the single ``can.*`` bus of before; the bus budget
  is checked per bus and its refusal names the bus; a bus or FD setting that cannot work
  is refused with one clear error.
* Two emulated buses behind one `MultiBusBackend`: a bus that is unplugged (its reopen
  fails, python-can's virtual interface under the fault-injecting bus) or goes silent
  times out only its own actuators, which get zero duty; the other bus's actuators keep
  valid readings and their commands reach their boards; the unplugged bus comes back. A
  bus unplugged before `open` faults only its own actuators (its reason names the bus and
  the error), is retried with back-off and joins when plugged in; with every bus
  unplugged, `open` fails with one error naming each.
* `config/robot_32.yaml` through the `driver` executable (emulated buses) and the `sim`:
  state from all 32 actuators, one setpoint followed, one /diagnostics status per bus,
  every actuator in each robot_joint_states message.
* The driver node with a bus unplugged mid-run, and with a bus unplugged from the start:
  configure succeeds, that bus's actuators fault with its error in their diagnostics,
  the others follow, and once plugged in the faulted ones clear and enable; with every
  bus unplugged, configure fails with one line and exit code 1.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.canbus.can_backend import CanBackend
from tendon_actuator_driver.canbus.fault_injection import FaultInjectingBus
from tendon_actuator_driver.canbus.multibus import MultiBusBackend
from tendon_actuator_driver.canbus.parameters import (ACTUATOR_PARAMETERS, BUS_KEYS,
                                                      BUS_PARAMETERS, from_parameters)
from tendon_actuator_driver.core.controller import ControllerGains
from tendon_actuator_driver.core.errors import BusError, ConfigurationError
from tendon_actuator_driver.runtime.backend import COMMS_TIMEOUT_BIT

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / 'config' / 'robot_32.yaml'


def wait_until(predicate, timeout=5.0, what='condition'):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.01)


def values_for(names, buses=(), on=None, **over):
    """Parameter values as a node holds them: defaults, `on[a]` the bus of actuator a."""
    v = {s.name: s.default for s in BUS_PARAMETERS}
    for b in buses:
        v.update({f'can.{b}.{s.name}': s.default for s in BUS_KEYS})
        v[f'can.{b}.interface'] = 'virtual'
        v[f'can.{b}.channel'] = f'{b}_{uuid.uuid4().hex}'
    for a in names:
        v.update({f'{a}.{s.name}': s.default for s in ACTUATOR_PARAMETERS})
        v.update({f'{a}.max_duty': 0.8, f'{a}.control_location': 'board',
                  f'{a}.state_rate': 500.0, f'{a}.bus': (on or {}).get(a, '')})
    v.update({'control_rate': 1000.0, 'can.interface': 'virtual', 'can.channel': 'unused'})
    v.update(over)
    return v


# ------------------------------------------------------------------ configuration


def test_no_named_bus_is_the_single_bus_of_before():
    names = ['a', 'b']
    be = from_parameters(names, values_for(names).__getitem__)
    assert isinstance(be, CanBackend) and be.node_ids == [1, 2]


def test_named_buses_make_one_backend_each_in_node_order():
    names = ['a', 'b', 'c', 'd', 'e']
    on = {'a': 'arm', 'b': 'hand', 'c': 'arm', 'e': 'hand'}  # d stays on can.*
    v = values_for(names, ['arm', 'hand'], on, **{'can.hand.bitrate': 500_000})
    be = from_parameters(names, v.__getitem__, buses=['arm', 'hand'])
    assert isinstance(be, MultiBusBackend)
    assert {b: x.names for b, x in be.buses.items()} == {
        'can': ['d'], 'arm': ['a', 'c'], 'hand': ['b', 'e']}
    assert be.buses['hand'].bitrate == 500_000
    assert be.buses['arm'].channel == v['can.arm.channel']
    # Node ids default to the position in 'actuators', whatever the bus.
    assert be.buses['arm'].node_ids == [1, 3] and be.buses['hand'].node_ids == [2, 5]
    assert be.place == [('arm', 0), ('hand', 0), ('arm', 1), ('can', 0), ('hand', 1)]


def test_an_actuator_on_an_unlisted_bus_is_refused():
    v = values_for(['a'], ['arm'], {'a': 'amr'})
    with pytest.raises(ConfigurationError, match=r"actuator 'a': bus 'amr' is not one of "
                                                 r"can.buses \(arm\)"):
        from_parameters(['a'], v.__getitem__, buses=['arm'])


@pytest.mark.parametrize('bad, why', [(['arm', 'arm'], 'distinct'), (['1arm'], 'a letter'),
                                      (['emulate'], 'is a can.'), (['a.b'], 'a letter')])
def test_bad_bus_names_are_refused(bad, why):
    with pytest.raises(ConfigurationError, match=why):
        from_parameters(['a'], values_for(['a']).__getitem__, buses=bad)


def test_the_bus_budget_is_checked_per_bus_and_names_the_bus():
    robot = yaml.safe_load(ROBOT.read_text())['/**']['ros__parameters']
    names = robot['actuators']
    assert len(names) == 32
    # All 32 on one classic bus: refused (500 Hz board-mode state each).
    with pytest.raises(ConfigurationError, match='worst-case CAN bus load'):
        from_parameters(names, values_for(names).__getitem__)
    # Thirteen of them on bus 'arm' (106 %; twelve are 96 %): refused, naming the bus.
    on = {a: 'arm' for a in names[:13]}
    on.update({a: 'hand' for a in names[13:17]})
    with pytest.raises(ConfigurationError, match=r"^bus 'arm': worst-case CAN bus load"):
        from_parameters(names[:17], values_for(names[:17], ['arm', 'hand'], on).__getitem__,
                        buses=['arm', 'hand'])
    # As the robot file spreads them: every bus under its budget.
    buses = robot['can']['buses']
    on = {a: robot[a]['bus'] for a in names}
    be = from_parameters(names, values_for(names, buses, on).__getitem__, buses=buses)
    loads = {b: x.budget.load for b, x in be.buses.items()}
    assert sorted(loads) == sorted(buses)
    assert all(x == pytest.approx(0.64, abs=0.005) for x in loads.values())
    assert all(len(x.names) == 8 for x in be.buses.values())


# ------------------------------------------------------------------ fault isolation


class Plugs:
    """Per bus: a fault-injecting wrapper over its emulated virtual bus, and a plug."""

    def __init__(self):
        self.backends = {}
        self.buses = {}
        self.unplugged = set()

    def factory(self, bus):
        def make():
            if bus in self.unplugged:
                raise can.CanOperationError(f'{bus}: no such device (unplugged)')
            inner = can.Bus(channel=self.backends[bus].channel, interface='virtual',
                            ignore_config=True)
            self.buses[bus] = FaultInjectingBus(inner)
            return self.buses[bus]
        return make


def two_bus_backend(plugs, timeout=0.2):
    names = ['a1', 'h1', 'a2', 'h2']
    on = {'a1': 'arm', 'a2': 'arm', 'h1': 'hand', 'h2': 'hand'}
    v = values_for(names, ['arm', 'hand'], on, **{
        'can.emulate': True, 'can.status_timeout': timeout, 'can.reconnect_delay': 0.05,
        'can.reconnect_max_delay': 0.1})
    be = from_parameters(names, v.__getitem__, buses=['arm', 'hand'],
                         per_bus={b: {'bus_factory': plugs.factory(b)}
                                  for b in ('arm', 'hand')})
    plugs.backends = be.buses
    return be


def all_up(be, buses=('arm', 'hand')):
    """Every board of `buses` reads valid and is configured."""
    s = be.read()
    return all(s.valid[be.indices[b]].all() and all(
        be.buses[b].board_configured(i) for i in range(be.buses[b].n)) for b in buses)


@pytest.fixture
def two_buses():
    plugs = Plugs()
    be = two_bus_backend(plugs)
    be.open()
    try:
        wait_until(lambda: all_up(be), what='every board up and configured')
        yield be, plugs
    finally:
        be.close()


def drive(be, tension, seconds):
    """Command `tension` (N) to every actuator for `seconds`; the last reading."""
    n = be.n
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        be.write_commands(np.full(n, tension), np.zeros(n), np.zeros(n, dtype=bool),
                          np.ones(n, dtype=bool))
        time.sleep(0.002)
    return be.read()


@pytest.mark.parametrize('how', ['unplugged', 'silent'])
def test_a_failing_bus_faults_only_its_own_actuators(two_buses, how):
    be, plugs = two_buses
    arm, hand = be.buses['arm'], be.buses['hand']
    drive(be, 20.0, 0.3)
    assert hand.emulator.board(2).target == pytest.approx(20.0)
    if how == 'unplugged':  # bus-off, and reopening fails while it is unplugged
        plugs.unplugged.add('arm')
        plugs.buses['arm'].state = can.BusState.ERROR
    else:  # the bus stays open but no board answers (cable cut past the host)
        for k in arm.node_ids:
            arm.emulator.mute(k)
    wait_until(lambda: not drive(be, 30.0, 0.02).valid[[0, 2]].any(), timeout=3.0,
               what="bus 'arm' timed out")
    s = drive(be, 30.0, 0.5)
    assert list(s.valid) == [False, True, False, True]
    assert all(s.device_faults[[0, 2]] & COMMS_TIMEOUT_BIT)
    assert not any(s.device_faults[[1, 3]])
    # The other bus's boards follow the new command; the failed bus's are disabled.
    for k in hand.node_ids:
        b = hand.emulator.board(k)
        assert b.target == pytest.approx(30.0) and b.commanded_enable
    assert all(math.isfinite(x) for x in s.load_cell_v[[1, 3]])
    report = {r['bus']: r for r in be.bus_diagnostics()}
    assert report['hand']['level'] == 'ok'
    assert report['arm']['level'] == 'error'
    if how == 'unplugged':
        assert report['arm']['state'] == 'reopening' and int(report['arm']['bus errors']) >= 1
        assert int(report['arm']['tx dropped']) > 0  # its commands had nowhere to go
        plugs.unplugged.discard('arm')
    else:
        assert report['arm']['state'] == 'open'
        for k in arm.node_ids:
            arm.emulator.mute(k, False)
    # Back: the latch releases once commanded zero, then the arm follows again.
    wait_until(lambda: drive(be, 0.0, 0.02).valid.all(), timeout=3.0, what='arm back')
    drive(be, 25.0, 0.3)
    assert arm.emulator.board(3).target == pytest.approx(25.0)
    assert {r['level'] for r in be.bus_diagnostics()} == {'ok'}


def test_closing_zeroes_every_bus(two_buses):
    be, _ = two_buses
    drive(be, 15.0, 0.2)
    emulators = [x.emulator for x in be.buses.values()]
    be.close()
    # The emulators are closed with their backends; their boards last got zero, disabled.
    for emu in emulators:
        for k in emu.node_ids:
            b = emu.board(k)
            assert not b.commanded_enable and not b.enabled and b.commanded_duty == 0.0


def test_a_bus_that_cannot_open_faults_only_its_own_actuators_and_is_retried():
    plugs = Plugs()
    plugs.unplugged.add('arm')
    be = two_bus_backend(plugs, timeout=0.5)
    be.open()  # the hand bus opens: configure goes on
    try:
        hand = be.buses['hand']
        wait_until(lambda: all_up(be, ['hand']), what="bus 'hand' up")
        s = drive(be, 20.0, 0.3)
        assert list(s.valid) == [False, True, False, True]
        assert list(s.device_faults & COMMS_TIMEOUT_BIT != 0) == [True, False, True, False]
        assert not any(math.isfinite(x) for x in s.load_cell_v[[0, 2]])
        for k in hand.node_ids:
            assert hand.emulator.board(k).target == pytest.approx(20.0)
        # Its actuators' diagnostics say which bus and why; its bus status is ERROR.
        why = "bus 'arm' not open: cannot open CAN interface 'virtual' channel"
        diags = be.diagnostics()
        for i in (0, 2):
            assert diags[i]['comms fault'].startswith(why), diags[i]
            assert 'arm: no such device (unplugged)' in diags[i]['comms fault']
            assert diags[i]['can bus'] == 'not opened' and diags[i]['can bus name'] == 'arm'
        assert 'comms fault' not in diags[1] and 'comms fault' not in diags[3]
        report = {r['bus']: r for r in be.bus_diagnostics()}
        assert report['hand']['level'] == 'ok'
        assert report['arm']['level'] == 'error' and report['arm']['state'] == 'not opened'
        assert report['arm']['message'].startswith('bus not opened: cannot open CAN')
        assert be.clear_faults(0) is False  # the cause is still there
        # Retried with back-off (0.05 s, then 0.1 s): more attempts as time goes on.
        wait_until(lambda: int({r['bus']: r for r in be.bus_diagnostics()}['arm'][
            'bus errors']) >= 4, timeout=3.0, what='arm retried')
        assert list(be.unopened()) == ['arm']
        assert be.unopened()['arm'].endswith('arm: no such device (unplugged)')
        # Plugged in: it opens, its boards come up, are configured and follow.
        plugs.unplugged.discard('arm')
        wait_until(lambda: all_up(be), timeout=5.0, what="bus 'arm' opened")
        assert be.unopened() == {}
        assert {r['level'] for r in be.bus_diagnostics()} == {'ok'}
        assert not any('comms fault' in d for d in be.diagnostics())
        drive(be, 25.0, 0.3)
        assert be.buses['arm'].emulator.board(3).target == pytest.approx(25.0)
    finally:
        be.close()
    for x in be.buses.values():  # both closed: their boards last got zero, disabled
        for k in x.node_ids:
            assert not x.emulator.board(k).commanded_enable


def test_when_no_bus_can_open_open_fails_with_one_error_naming_each():
    plugs = Plugs()
    plugs.unplugged.update({'arm', 'hand'})
    be = two_bus_backend(plugs)
    with pytest.raises(BusError) as e:
        be.open()
    text = str(e.value)
    assert '\n' not in text
    assert text.startswith("no CAN bus could be opened: bus 'arm': cannot open CAN interface")
    assert "; bus 'hand': cannot open CAN interface" in text
    assert text.count('no such device (unplugged)') == 2
    assert plugs.buses == {} and be.unopened() == {}  # nothing open, nothing retried
    be.close()  # safe after a failed open


def test_closing_while_a_bus_is_retried_stops_the_retries():
    plugs = Plugs()
    plugs.unplugged.add('arm')
    be = two_bus_backend(plugs)
    be.open()
    time.sleep(0.2)
    be.close()
    assert be.unopened() == {}
    plugs.unplugged.discard('arm')
    time.sleep(0.3)
    assert 'arm' not in plugs.buses  # no attempt after close


# ------------------------------------------------------------------ the robot, end to end

rclpy = pytest.importorskip('rclpy')


@pytest.mark.parametrize('exe', ['driver', 'sim'])
def test_robot_32_runs_from_one_file(node_process, client, exe):
    from conftest import StateWatcher, commander
    from sensor_msgs.msg import JointState
    robot = yaml.safe_load(ROBOT.read_text())['/**']['ros__parameters']
    names = robot['actuators']
    # A longer status timeout: see the unplugged-bus test below.
    params = {'can.emulate': True, 'can.status_timeout': 2.0} if exe == 'driver' else {}
    node_process(exe, params=params, params_file=ROBOT)
    joints = []
    client.node.create_subscription(JointState, '/robot_joint_states', joints.append, 10)
    watcher = StateWatcher(client, names, qos_depth=10)
    watcher.wait_measured(timeout=60.0)
    client.spin_until(lambda: joints, 10.0, 'a robot joint state')
    assert sorted(joints[-1].name) == sorted(names)  # every bus in one message
    target = names[20]  # on right_arm
    send = commander(client, f'{target}', watcher)
    send(20.0)
    client.spin_until(lambda: watcher.settled(target, 20.0, 1.0, 0.3), 20.0,
                      f'{target} settled at 20 N')
    others = [watcher.last(n) for n in names if n != target]
    assert all(m.measured for m in others)
    if exe == 'driver':
        for b in robot['can']['buses']:
            st, values = watcher.wait_diag(f'bus {b}', lambda s, v: s.message.startswith(
                'open'), 20.0, f'bus {b} status')
            assert values['actuators'].split() == [n for n in names if robot[n]['bus'] == b]
            fd = robot['can'][b].get('fd', False)
            assert values['worst-case load (%)'] == ('28.5' if fd else '64.0')
            assert values['frame format'] == ('CAN FD, data 5000000 bit/s' if fd
                                              else 'classic CAN')
    else:
        assert not any(h.startswith('bus ') for h in watcher.diagnostics)


def test_every_controller_gain_reaches_the_board():
    """Each ControllerGains field has a CONFIG key (i_band_rel came after protocol v2)."""
    be = CanBackend(['a'], [1], interface='virtual', channel='unused', locations=['board'])
    gains = {k: float(v) for k, v in vars(ControllerGains(i_band_rel=0.1)).items()}
    be.configure_actuator(0, gains)
    assert be._acts[0].settings[p.ConfigKey.I_BAND_REL] == pytest.approx(0.1)  # float32
    assert be._acts[0].settings[p.ConfigKey.KP] == pytest.approx(gains['kp'])


# ------------------------------------------------------------------ a bus fails in the node


def harness(unplugged=()) -> int:
    """Run the driver as its executable does, each bus pluggable.

    'unplug <bus>' and 'plug <bus>' on stdin; the buses `unplugged` are unplugged from
    the start.
    """
    from tendon_actuator_driver.canbus import parameters as can_parameters
    from tendon_actuator_driver.main import CanBackendFactory
    from tendon_actuator_driver.runtime.node import run
    plugs = Plugs()
    plugs.unplugged.update(unplugged)

    class Factory(CanBackendFactory):
        def create(self, node, names):
            be = can_parameters.from_parameters(
                names, lambda n: node.get_parameter(n).value, buses=self.buses,
                per_bus={b: {'bus_factory': plugs.factory(b)} for b in self.buses})
            plugs.backends = be.buses
            return be

    def serve() -> None:
        for line in sys.stdin:
            op, bus = line.split()
            if op == 'unplug':
                plugs.unplugged.add(bus)
                plugs.buses[bus].state = can.BusState.ERROR
            elif op == 'plug':
                plugs.unplugged.discard(bus)

    threading.Thread(target=serve, name='harness', daemon=True).start()
    return run(Factory(), sys.argv)


def start_harness(params_file, unplugged=(), extra=()):
    """The harness process, its log file; `unplugged`: buses unplugged from the start."""
    log = tempfile.NamedTemporaryFile('w+', prefix='multibus-harness-', suffix='.log',
                                      delete=False)
    cmd = [sys.executable, str(Path(__file__).resolve()), '--harness']
    if unplugged:
        cmd += ['--unplugged', ','.join(unplugged)]
    proc = subprocess.Popen(
        cmd + ['--ros-args', '--params-file', str(params_file), '-p', 'can.emulate:=true',
               '-p', 'diagnostics_rate:=5.0', '-p', 'can.status_timeout:=2.0', *extra],
        stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, text=True, cwd=str(ROOT),
        env=os.environ.copy())
    return proc, log


def four_on_two_buses(tmp_path) -> Path:
    """A parameters file: a1, a2 on bus arm, h1, h2 on bus hand (board mode, 500 Hz)."""
    params = {'actuators': ['a1', 'a2', 'h1', 'h2'],
              'can': {'buses': ['arm', 'hand'], 'arm': {'interface': 'virtual'},
                      'hand': {'interface': 'virtual'}}}
    for a in params['actuators']:
        params[a] = {'bus': 'arm' if a.startswith('a') else 'hand', 'state_rate': 100.0,
                     'control_location': 'board'}
    path = tmp_path / 'two_buses.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    return path


def test_a_bus_unplugged_from_the_start_faults_only_its_own_actuators(client, tmp_path):
    from conftest import StateWatcher, commander, stop_process
    from diagnostic_msgs.msg import DiagnosticStatus
    from std_srvs.srv import SetBool, Trigger
    from tendon_actuator_driver.core.safety import FAULT_COMMS_TIMEOUT
    proc, log = start_harness(four_on_two_buses(tmp_path), unplugged=['arm'])
    try:
        watcher = StateWatcher(client, ['a1', 'a2', 'h1', 'h2'], qos_depth=10)
        client.spin_until(lambda: all(watcher.last(n) and watcher.last(n).measured
                                      for n in ('h1', 'h2')), 60.0, 'h1, h2 measured')
        st, v = watcher.wait_diag('bus arm', lambda st, v: st.level == DiagnosticStatus.ERROR,
                                  20.0, 'bus arm in error')
        assert v['state'] == 'not opened'
        assert st.message.startswith('bus not opened: cannot open CAN interface')
        assert 'arm: no such device (unplugged)' in st.message
        for n in ('a1', 'a2'):
            st, v = watcher.wait_diag(n, lambda st, v: st.level == DiagnosticStatus.ERROR,
                                      10.0, f'{n} faulted')
            assert st.message.startswith(
                "fault: no sensor data (comms timeout): bus 'arm' not open: cannot open CAN "
                "interface 'virtual'"), st.message
            assert st.message.endswith('arm: no such device (unplugged)')
            assert watcher.last(n).faults & FAULT_COMMS_TIMEOUT
        assert watcher.diag('bus hand')[0].level == DiagnosticStatus.OK
        send = commander(client, 'h1', watcher)
        send(20.0)
        client.spin_until(lambda: watcher.settled('h1', 20.0, 2.0, 0.3), 30.0,
                          'h1 settled at 20 N with bus arm unopened')
        assert not watcher.last('h2').faults
        # Plugged in: the bus opens, its boards report; the latched fault then clears and
        # the actuator enables, as after any comms fault.
        proc.stdin.write('plug arm\n')
        proc.stdin.flush()
        watcher.wait_diag('bus arm', lambda st, v: st.level == DiagnosticStatus.OK, 20.0,
                          'bus arm open')
        watcher.wait_state('a1', lambda m: m.measured, 20.0, 'a1 measured')
        assert watcher.last('a1').faults & FAULT_COMMS_TIMEOUT  # latched until cleared
        assert client.call(Trigger, '/a1/clear_fault', Trigger.Request()).success
        reply = client.call(SetBool, '/a1/enable', SetBool.Request(data=True))
        assert reply.success, reply.message
        watcher.wait_state('a1', lambda m: not m.faults and m.mode == m.MODE_TENSION, 10.0,
                           'a1 enabled without fault')
    except BaseException:
        log.flush()
        print(Path(log.name).read_text()[-3000:])
        raise
    finally:
        stop_process(proc)
        proc.stdin.close()


def test_when_no_bus_opens_configure_fails_with_one_line(tmp_path):
    proc, log = start_harness(four_on_two_buses(tmp_path), unplugged=['arm', 'hand'])
    try:
        code = proc.wait(60)
    finally:
        proc.stdin.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    log.flush()
    out = Path(log.name).read_text()
    assert code == 1, out
    lines = [x for x in out.splitlines() if 'no CAN bus could be opened' in x]
    assert len(lines) == 1, out
    assert re.search(r"cannot open the can backend: no CAN bus could be opened: "
                     r"bus 'arm': cannot open CAN interface 'virtual' channel '[^']+': arm: "
                     r"no such device \(unplugged\); bus 'hand': cannot open CAN interface "
                     r"'virtual' channel '[^']+': hand: no such device \(unplugged\)$",
                     lines[0]), lines[0]
    assert 'Traceback' not in out


def test_an_unplugged_bus_in_the_node_faults_only_its_own_actuators(client):
    from conftest import StateWatcher, commander, stop_process
    from diagnostic_msgs.msg import DiagnosticStatus
    from tendon_actuator_driver.core.safety import FAULT_COMMS_TIMEOUT
    robot = yaml.safe_load(ROBOT.read_text())['/**']['ros__parameters']
    names = robot['actuators']
    # The emulated boards share the driver's process, on a shared host whose stalls (600 ms
    # seen) would time every bus out at once: start_harness sets a 2 s status timeout (a
    # failed bus still times out).
    proc, log = start_harness(ROBOT)
    try:
        watcher = StateWatcher(client, names, qos_depth=10)
        watcher.wait_measured(timeout=60.0)
        lost = [n for n in names if robot[n]['bus'] == 'left_arm']
        kept = [n for n in names if n not in lost]
        proc.stdin.write('unplug left_arm\n')
        proc.stdin.flush()
        watcher.wait_diag('bus left_arm', lambda st, v: st.level == DiagnosticStatus.ERROR
                          and v['state'] == 'reopening', 20.0, 'bus left_arm down')
        for n in lost:
            watcher.wait_diag(n, lambda st, v: st.level == DiagnosticStatus.ERROR
                              and 'comms timeout' in st.message, 10.0, f'{n} faulted')
        target = kept[12]  # on right_arm
        send = commander(client, target, watcher)
        send(20.0)
        # Within 10 %: what this test asks is that it is controlled at all, on a host
        # loaded enough to stall the boards' emulation (their accuracy: test_driver_node).
        client.spin_until(lambda: watcher.settled(target, 20.0, 2.0, 0.3), 30.0,
                          f'{target} settled at 20 N with left_arm down')
        for b in ('left_hand', 'right_arm', 'right_hand'):
            assert watcher.diag(f'bus {b}')[0].level == DiagnosticStatus.OK
        for n in kept:
            st, _ = watcher.diag(n)
            assert watcher.last(n).measured and 'comms timeout' not in st.message, n
        assert all(watcher.last(n).faults & FAULT_COMMS_TIMEOUT for n in lost)
        assert not any(watcher.last(n).faults & FAULT_COMMS_TIMEOUT for n in kept)
    except BaseException:
        log.flush()
        print(Path(log.name).read_text()[-3000:])
        print('last state of the target:', watcher.last(target) if 'target' in dir() else None)
        print('its diagnostics:', watcher.diag(target) if 'target' in dir() else None)
        raise
    finally:
        stop_process(proc)
        proc.stdin.close()


if __name__ == '__main__':
    if '--harness' in sys.argv:
        sys.argv.remove('--harness')
        start_unplugged = []
        if '--unplugged' in sys.argv:
            at = sys.argv.index('--unplugged')
            start_unplugged = sys.argv[at + 1].split(',')
            del sys.argv[at:at + 2]
        raise SystemExit(harness(start_unplugged))

"""What a new ROS user meets first (issue #17): help, bad configurations, stores, names.

Every executable answers `--help` with usage and exit 0; each bad configuration of the
sim and the driver stops them with one line naming the file (or -p), the parameter and
what is allowed, and exit 2, never a traceback. Renamed nodes and a sim/driver pair keep
their own default length stores; diagnostics carry fully qualified node names.
"""

from __future__ import annotations

import json
import os
import re
import subprocess

import pytest
import yaml
from conftest import (ROOT, StateWatcher, executable, get_params, one_line_refusal,
                      set_params)

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from tendon_actuator_msgs.srv import SetLengthReference  # noqa: E402

#: Every console script setup.py installs: a new executable is checked without an edit here.
EXECUTABLES = re.findall(r"'(\w+) = tendon_actuator_\w+(?:\.\w+)*:main'",
                         (ROOT / 'setup.py').read_text())
assert {'sim', 'driver', 'recorder', 'identify', 'elbow_demo'} <= set(EXECUTABLES)


def run(exe, *args, cwd=None, timeout=60):
    """Run an executable of the package to its end; (exit code, stdout + stderr)."""
    proc = subprocess.run(executable(exe) + list(args), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, cwd=str(cwd or ROOT),
                          env=os.environ.copy(), timeout=timeout)
    return proc.returncode, proc.stdout


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_every_executable_answers_help(exe):
    code, out = run(exe, '--help')
    assert code == 0, out
    assert 'Traceback' not in out, out
    assert out.lstrip().startswith('usage:'), out
    if exe in ('sim', 'driver'):  # the nodes: what they run, the config, examples
        for words in ('actuators', '--params-file', 'Examples:', f'tendon_actuator {exe}'):
            assert words in out, out
    if exe == 'sim':  # the robot twin's parameter (issue 25.3)
        assert 'sim.model' in out and 'elbow, wrist, hand16' in out, out


def params_file(tmp_path, values, name='params.yaml') -> str:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
    return str(path)


GOOD = {'actuators': ['biceps'], 'sim.seed': 1}

#: (case, what the file holds (a dict of parameters, or raw text), words of the refusal)
BAD_FILES = [
    ('no actuators', {'control_rate': 500.0}, ["'actuators'", 'not set']),
    ('empty actuators', {'actuators': [], 'control_rate': 500.0}, ["'actuators'"]),
    ('rate as a word', {**GOOD, 'control_rate': 'fast'},
     ["'control_rate'", 'floating-point', "'fast'"]),
    ('bool as a string', {**GOOD, 'enable_on_activate': 'true'},
     ["'enable_on_activate'", 'true or false', "'true'"]),
    ('rate 0', {**GOOD, 'control_rate': 0.0}, ["'control_rate'", '0.0', '10.0 to 5000.0']),
    ('rate 1e6', {**GOOD, 'control_rate': 1.0e6},
     ["'control_rate'", '1000000.0', '10.0 to 5000.0']),
    ('max_duty 1.5', {**GOOD, 'biceps': {'max_duty': 1.5}},
     ["'biceps.max_duty'", '1.5', '0.0 to 1.0']),
    ('max_tension 400', {**GOOD, 'biceps': {'max_tension': 400.0}},
     ["'biceps.max_tension'", '400.0', '0.0 to 350.0']),
    ('priority -5', {**GOOD, 'realtime_priority': -5}, ["'realtime_priority'", '0 to 99']),
    ('not YAML', '/**:\n  ros__parameters:\n    actuators: [biceps\n    kp: 1.0\n',
     ['not valid YAML', 'line 4']),
    ('no ros__parameters', 'actuators: [biceps]\n', ['ros__parameters']),
]


#: Every case for the sim; the driver shares its checks, so three cases are enough for it.
BAD_RUNS = [('sim', *c) for c in BAD_FILES] + [
    ('driver', *c) for c in BAD_FILES if c[0] in ('no actuators', 'rate 1e6', 'not YAML')]


@pytest.mark.parametrize('exe, case, content, words', BAD_RUNS,
                         ids=[f'{r[0]}: {r[1]}' for r in BAD_RUNS])
def test_a_bad_configuration_file_stops_with_one_line(tmp_path, exe, case, content, words):
    if isinstance(content, str):
        path = tmp_path / 'params.yaml'
        path.write_text(content)
        path = str(path)
    else:
        path = params_file(tmp_path, content)
    code, out = run(exe, '--ros-args', '--params-file', path, timeout=30)
    line = one_line_refusal(code, out, *words)
    if case != 'no actuators':  # that one comes from no file at all
        assert path in line, line


#: (executable, case, the file's bytes or None, more arguments, words of the refusal):
#: each a traceback, exit 1 or no refusal before (issue 21.11, 21.12, 25.2); the other
#: cases of each are checked on entry's functions alone (test_config_files).
FILE_RUNS = [
    ('sim', 'a Latin-1 comment', b'# r\xe9glage\n' + yaml.safe_dump(
        {'/**': {'ros__parameters': GOOD}}).encode(), [], ['not UTF-8', 'line 1', '0xe9']),
    ('driver', 'one node id twice', None, ['-p', 'actuators:=[a,b]', '-p', 'a.node_id:=2'],
     ["'a.node_id' and 'b.node_id'", 'board 2']),
    ('sim', 'the twin and joint_states_topic on one topic', None,
     ['-p', 'actuators:=[biceps]', '-p', 'sim.model:=elbow', '-p',
      'joint_states_topic:=joint_states'],
     ["'joint_states_topic' and parameter 'sim.joint_states_topic'", '/joint_states']),
    ('sim', 'length_store:=/dev/zero', None, ['-p', 'actuators:=[a]', '-p',
                                              'length_store:=/dev/zero'],
     ["'length_store'", 'not a regular file']),
]


@pytest.mark.parametrize('exe, case, content, args, words', FILE_RUNS,
                         ids=[f'{r[0]}: {r[1]}' for r in FILE_RUNS])
def test_files_names_and_topics_that_cannot_be_one_line_each(tmp_path, exe, case, content,
                                                             args, words):
    path = tmp_path / 'given'
    if content is not None:
        path.write_bytes(content)
        args = ['--params-file', str(path)] + args
    code, out = run(exe, '--ros-args', *args, timeout=30)
    one_line_refusal(code, out, *words)
    if content is not None:
        assert path.read_bytes() == content  # never written over


def test_no_parameters_at_all_says_what_is_needed():
    code, out = run('sim', timeout=30)
    one_line_refusal(code, out, "'actuators'", 'not set', '--help')


def test_a_command_line_value_is_named_as_such(tmp_path):
    code, out = run('sim', '--ros-args', '--params-file', params_file(tmp_path, GOOD),
                    '-p', 'biceps.max_tension:=400.0', timeout=30)
    one_line_refusal(code, out, "'biceps.max_tension'", '0.0 to 350.0', '(set with -p)')


@pytest.mark.parametrize('document', [
    {'a': 1},
    [1, 2, 3],
    {'format': 'tendon_actuator/length_store', 'version': 1, 'actuators': [1, 2]},
    {'format': 'tendon_actuator/length_store', 'version': 1,
     'actuators': {'biceps': {'length': 'long'}}},
])
def test_a_length_store_of_the_wrong_shape_stops_and_is_not_written_over(tmp_path, document):
    store = tmp_path / 'store.json'
    store.write_text(json.dumps(document))
    code, out = run('sim', '--ros-args', '--params-file', params_file(tmp_path, GOOD),
                    '-p', f'length_store:={store}', timeout=30)
    one_line_refusal(code, out, "'length_store'", str(store), "'off'")
    assert json.loads(store.read_text()) == document


def test_integers_are_taken_for_doubles_and_off_turns_the_store_off(
        tmp_path, node_process, client):
    """`control_rate: 1000` in a file and `param set a.kp 0` are the numbers they say."""
    path = params_file(tmp_path, {'actuators': ['a'], 'control_rate': 1000, 'sim.seed': 2,
                                  'a': {'max_tension': 250, 'sim.slack': 0.0}})
    node_process('sim', params_file=path, args=['--ros-args', '-p', 'length_store:=off'])
    StateWatcher(client, ['a']).wait_measured()
    values = get_params(client, '/tendon_actuator',
                        ['control_rate', 'a.max_tension', 'length_store'])
    assert values == [1000.0, 250.0, 'off']
    assert all(isinstance(v, float) for v in values[:2])
    results = set_params(client, '/tendon_actuator', {'a.kp': 0, 'a.i_band': 7})
    assert all(r.successful for r in results), [r.reason for r in results]
    assert get_params(client, '/tendon_actuator', ['a.kp', 'a.i_band']) == [0.0, 7.0]
    # Still refused: an integer out of range.
    assert not set_params(client, '/tendon_actuator', {'a.kp': 2})[0].successful
    assert not os.path.exists(os.path.join(os.environ['ROS_HOME'], 'tendon_actuator'))


def set_reference(client, prefix, length):
    r = client.call(SetLengthReference, f'{prefix}/a/set_length_reference',
                    SetLengthReference.Request(length=length))
    assert r.success, r.message


def test_renamed_nodes_and_a_sim_driver_pair_keep_their_own_stores(node_process, client):
    """Default stores by fully qualified, resolved name and backend; qualified statuses."""
    home = os.path.join(os.environ['ROS_HOME'], 'tendon_actuator')
    common = {'actuators': ['a'], 'sim.seed': 4, 'a.sim.slack': 0.0, 'diagnostics_rate': 10.0}
    runs = [('sim', ['-r', '__node:=left'], '', 0.11, 'left.sim.json', '/left'),
            ('sim', ['-r', '__node:=right', '-r', '__ns:=/arm'], '/arm', 0.22,
             'arm/right.sim.json', '/arm/right'),
            ('driver', ['-r', '__node:=left', '-p', 'can.emulate:=true'], '', 0.33,
             'left.can.json', '/left')]
    for exe, remaps, ns, length, store, fqn in runs:
        proc = node_process(exe, params=common, args=['--ros-args', *remaps])
        w = StateWatcher(client, [f'{ns.strip("/")}/a'.lstrip('/')])
        w.wait_measured(30.0)
        assert get_params(client, fqn, ['length_store']) == [os.path.join(home, store)]
        set_reference(client, ns, length)
        st, _ = w.wait_diag('a', lambda st, v: st.name == f'{fqn}: a', 10.0,
                            f'a status named {fqn}: a')
        assert proc.stop() == 0, proc.output()
    for _, _, _, length, store, _ in runs:
        saved = json.loads(open(os.path.join(home, store)).read())
        assert saved['actuators']['a']['length'] == pytest.approx(length, abs=1e-4), store


def test_refused_joint_commands_and_a_failing_store_show_in_diagnostics(
        tmp_path, node_process, client):
    blocked = tmp_path / 'not_a_dir'
    blocked.write_text('a file where the store wants a directory')
    node_process('sim', params={'actuators': ['a'], 'sim.seed': 5, 'a.sim.slack': 0.0,
                                'diagnostics_rate': 10.0, 'length_store_period': 0.2,
                                'length_store': str(blocked / 'store.json')})
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    pub = client.node.create_publisher(JointState, '/robot_joint_commands', 10)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'joint subscriber')
    pub.publish(JointState(name=['a', 'other'], effort=[10.0]))
    st, v = w.wait_diag('a', lambda st, v: v['joint commands refused'] != '0', 10.0,
                        'the refused joint command counted')
    assert '2 names but 1 efforts' in v['last refusal']
    # Absurd numbers are refused in a few words, not in 309 digits.
    r = client.call(SetLengthReference, '/a/set_length_reference',
                    SetLengthReference.Request(length=-1e308))
    assert not r.success and r.message == 'length -1e+308 m refused: allowed -10 to 10 m ' \
        '(as initial_length)', r.message
    cmd = client.node.create_publisher(Float64, '/a/tension_command', 10)
    client.spin_until(lambda: cmd.get_subscription_count() > 0, 10.0, 'command subscriber')
    cmd.publish(Float64(data=1e308))
    st, v = w.wait_diag('a', lambda st, v: 'max_tension' in v['last refusal'], 10.0,
                        'the refused setpoint')
    assert v['last refusal'] == 'setpoint 1e+308 N is above max_tension 300.0 N'
    set_reference(client, '', 0.1)  # something to store: the write fails from now on
    st, v = w.wait_diag('a', lambda st, v: 'cannot write the length store' in st.message,
                        10.0, 'the failing store on /diagnostics')
    assert st.level == DiagnosticStatus.WARN
    assert 'cannot write the length store' in v['length store']

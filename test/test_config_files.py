"""Parameter files, actuator names and topics refused in one line before a node exists.

Issue 21.12, 21.13 and 25.2, on the pure functions of `runtime.entry` (no rclpy): bytes
that are not UTF-8 anywhere in a file, a UTF-16 file, nesting deeper than Python reads,
a key given twice, a file that is not a regular file; an actuator name too long for ROS's
names, too many actuators; two of a node's topics on one name. test_first_hour runs a
few of them through the executables (exit 2, one line).
"""

from __future__ import annotations

import random

import pytest
from conftest import SPECIAL_FILES, not_a_regular_file

from tendon_actuator_driver.core.errors import ConfigurationError
from tendon_actuator_driver.runtime import entry

GOOD = '/**:\n  ros__parameters:\n    actuators: [biceps]\n    biceps: {kp: 0.004}\n'

#: (case, the file's bytes, words of the refusal): a traceback from each before.
NOT_UTF8 = [
    ('a value', GOOD.encode() + b'    joint_prefix: "\xff\xfe"\n', ['not UTF-8', 'line 5']),
    ('a key', GOOD.encode() + b'    k\xe9y: 1.0\n', ['not UTF-8', 'line 5, column 6', '0xe9']),
    ('a comment', b'# r\xe9glage\n' + GOOD.encode(), ['not UTF-8', 'line 1']),
    ('Latin-1', GOOD.replace('biceps: {', 'biceps: {# b\xedceps\n      ').encode('latin-1'),
     ['not UTF-8', '0xed']),
    ('a UTF-16 BOM', GOOD.encode('utf-16'), ['UTF-16']),
    ('UTF-16 big-endian', b'\xfe\xff' + GOOD.encode('utf-16-be'), ['UTF-16']),
    ('random bytes', bytes(random.Random(7).randrange(128, 256) for _ in range(300)),
     ['not UTF-8', 'line 1, column 1']),
]


@pytest.mark.parametrize('content, words', [c[1:] for c in NOT_UTF8],
                         ids=[c[0] for c in NOT_UTF8])
def test_a_file_that_is_not_utf8_is_refused_saying_where(tmp_path, content, words):
    path = tmp_path / 'params.yaml'
    path.write_bytes(content)
    problem = entry.check_params_file(str(path))
    assert problem is not None and str(path) in problem and '\n' not in problem
    for w in words:
        assert w in problem, problem


@pytest.mark.parametrize('text, words', [
    (GOOD + '    x: ' + '[' * 20000 + ']' * 20000 + '\n', ['nested deeper than', 'line 5']),
    (GOOD + '    biceps: {kd: 0.0}\n', ["duplicate key 'biceps'", 'line 5']),
    (GOOD + '/**:\n  ros__parameters: {control_rate: 500.0}\n', ["duplicate key '/**'"]),
    (GOOD.replace('kp: 0.004', 'kp: 0.004, kp: 0.01'), ["duplicate key 'kp'", 'line 4']),
], ids=['nested 20000 deep', 'a section twice', 'the node twice', 'a value twice'])
def test_nesting_and_keys_given_twice_are_refused(tmp_path, text, words):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    problem = entry.check_params_file(str(path))
    assert problem is not None and '\n' not in problem
    for w in words:
        assert w in problem, problem


def test_anchors_and_merge_keys_are_not_duplicates(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n    actuators: [a, b]\n'
                    '    a: &gains {kp: 0.004, ki: 0.1}\n    b: {<<: *gains, kp: 0.005}\n')
    assert entry.check_params_file(str(path)) is None


@pytest.mark.parametrize('special', SPECIAL_FILES)
def test_only_a_regular_file_is_read(tmp_path, special):
    path = not_a_regular_file(tmp_path, special)
    assert 'not a regular file' in entry.check_params_file(path)


def test_the_good_file_passes(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text(GOOD)
    assert entry.check_params_file(str(path)) is None


@pytest.mark.parametrize('namespace, room', [('/', 224), ('/arm', 220), ('/a/b/c', 218)])
def test_an_actuator_name_fits_ros_names_in_its_namespace(namespace, room):
    """'<ns>/<name>/calibrate_feedforward' is a ROS name: at most 247 characters."""
    assert entry.check_actuator_names(['a' * room], namespace) == ['a' * room]
    with pytest.raises(ConfigurationError, match=f'at most {room}'):
        entry.check_actuator_names(['a' * (room + 1)], namespace)
    with pytest.raises(ConfigurationError, match='4096 characters'):
        entry.check_actuator_names(['b', 'a' * 4096], namespace)


def test_one_node_takes_at_most_max_actuators():
    many = [f'a{i}' for i in range(entry.MAX_ACTUATORS)]
    assert entry.check_actuator_names(many) == many
    with pytest.raises(ConfigurationError, match=f'{len(many) + 1} actuators.*at most'):
        entry.check_actuator_names(many + ['one_more'])
    with pytest.raises(ConfigurationError, match='1000 actuators'):
        entry.check_actuator_names([f'a{i}' for i in range(1000)])


def test_two_of_a_nodes_topics_on_one_name_clash_naming_both():
    def resolve(topic):
        return topic if topic.startswith('/') else f'/arm/{topic}'
    mine = [("parameter 'joint_states_topic'", 'joint_states'), ('unset', '')]
    assert entry.topic_clash(mine, ['a', 'b'], resolve) is None
    clash = entry.topic_clash(mine + [("parameter 'sim.joint_states_topic'", 'joint_states')],
                              ['a'], resolve)
    assert clash.startswith("parameter 'joint_states_topic' and parameter "
                            "'sim.joint_states_topic' are both the topic /arm/joint_states"), clash
    clash = entry.topic_clash([("parameter 'joint_commands_topic'", 'b/state')], ['b'], resolve)
    assert clash.startswith("parameter 'joint_commands_topic' and b/state are both"), clash


def test_a_topic_name_ros_refuses_is_one_line():
    def resolve(topic):
        raise RuntimeError('failed to resolve name: topic name must not contain characters '
                           "other than alphanumerics, at /project/src/rcl/expand_topic_name.c:73")
    clash = entry.topic_clash([("parameter 'joint_states_topic'", 'joint states')], [], resolve)
    assert clash == ("parameter 'joint_states_topic' = 'joint states' refused: not a valid "
                     'topic name (topic name must not contain characters other than '
                     'alphanumerics)'), clash

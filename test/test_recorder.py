"""The recorder executable in its own process, fed by publishers in this one.

Each bag is read back with `rosbags` (types taken from the bag's own schemas) and the
`mcap` library: which topics were chosen, counts, values, sequence numbers, log and
publish times, offered QoS, type hashes. SIGINT and SIGTERM must leave a complete bag;
SIGKILL a bag whose written chunks are intact and which `--recover` completes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Dict, List

import pytest
from bag_order import assert_bags_in_log_time_order, log_times_in_file_order
from conftest import ROOT, executable, intact_messages

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.rosbag2.errors import ReaderError  # noqa: E402
from rosbags.typesys import Stores, get_typestore, get_types_from_msg  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
import yaml  # noqa: E402

try:  # the package's own state type, once the interface package is built and sourced
    from tendon_actuator_msgs.msg import ActuatorState
except ImportError:
    ActuatorState = None

JAZZY = get_typestore(Stores.ROS2_JAZZY)
QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
N = 20
FAST = ['--flush-interval', '0.1', '--diagnostics-period', '0']


@pytest.fixture(autouse=True)
def bags_in_log_time_order(tmp_path):
    """After each test: every bag it wrote holds its messages in log-time order."""
    yield
    assert_bags_in_log_time_order(tmp_path)


def load_info(bag: Path) -> Dict[str, Any]:
    with open(bag / 'metadata.yaml') as f:
        return yaml.safe_load(f)['rosbag2_bagfile_information']


def provisional_count(bag: Path) -> int:
    """Messages on disk, from the metadata.yaml the recorder rewrites after every chunk."""
    try:
        with open(bag / 'metadata.yaml') as f:
            return int(yaml.safe_load(f)['rosbag2_bagfile_information']['message_count'])
    except (OSError, KeyError, TypeError, ValueError):
        return 0


def bag_typestore(reader: Reader) -> Any:
    store = get_typestore(Stores.EMPTY)
    for connection in reader.connections:
        store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
    return store


def state_message(i: int) -> Any:
    if ActuatorState is None:
        # no empty float64[]: rosbags 0.11 rejects rclpy's padding after one
        return JointState(name=['act1'], position=[float(i)], velocity=[0.0], effort=[0.0])
    return ActuatorState(name='act1', measured=True, tension=float(i))


def state_value(msg: Any) -> float:
    return msg.position[0] if ActuatorState is None else msg.tension


def publish_all(client, publishers: Dict[str, Any]) -> tuple:
    """Publish N messages on every publisher, wait until the recorder acknowledged them.

    Returns the time just before the first publication (ns).
    """
    t0 = time.time_ns()
    for i in range(N):
        publishers['/act1/state'].publish(state_message(i))
        publishers['/act1/tension_command'].publish(Float64(data=0.5 * i))
        if i % 4 == 0:
            publishers['/diagnostics'].publish(DiagnosticArray(status=[DiagnosticStatus(
                level=DiagnosticStatus.OK, name='act1', message=f'step {i}',
                values=[KeyValue(key='i', value=str(i))])]))
        publishers['/other/thing'].publish(Float64(data=-1.0))
    for name in ('/act1/state', '/act1/tension_command', '/diagnostics'):
        assert publishers[name].wait_for_all_acked(Duration(seconds=10)), name
    return t0


def start_publishers(client) -> Dict[str, Any]:
    node = client.node
    state_type = JointState if ActuatorState is None else ActuatorState
    return {
        '/act1/state': node.create_publisher(state_type, '/act1/state', QOS),
        '/act1/tension_command': node.create_publisher(Float64, '/act1/tension_command', QOS),
        '/other/thing': node.create_publisher(Float64, '/other/thing', QOS),  # not recorded
    }


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_default_topics_recorded_until_signal(client, node_process, tmp_path, sig):
    bag = tmp_path / 'bag'
    publishers = start_publishers(client)
    args = ['-o', str(bag), *FAST]
    if ActuatorState is None:  # stand-in state type until tendon_actuator_msgs is built
        args += ['--state-type', 'sensor_msgs/msg/JointState']
    recorder = node_process('recorder', args=args)
    wanted = ['/act1/state', '/act1/tension_command']
    client.spin_until(lambda: all(publishers[t].get_subscription_count() for t in wanted),
                      30.0, 'the recorder subscribing to state and command')
    # A topic that appears while the recorder runs is picked up too.
    publishers['/diagnostics'] = client.node.create_publisher(
        DiagnosticArray, '/diagnostics', QOS)
    client.spin_until(lambda: publishers['/diagnostics'].get_subscription_count() > 0,
                      30.0, 'the recorder subscribing to /diagnostics, published later')
    t0 = publish_all(client, publishers)
    expected = 2 * N + N // 4
    client.spin_until(lambda: provisional_count(bag) == expected, 10.0,
                      'the recorder writing every message to disk')
    t1 = time.time_ns()
    assert client.node.count_subscribers('/other/thing') == 0
    assert recorder.stop(sig) == 0, recorder.output()
    assert f'closed {bag}: {expected} messages, 0 dropped' in recorder.output()
    custom = load_info(bag)['custom_data']
    assert json.loads(custom['recorder.dropped_messages']) == {
        '/act1/state': 0, '/act1/tension_command': 0, '/diagnostics': 0}

    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {'/act1/state': N, '/act1/tension_command': N, '/diagnostics': N // 4}
        store = bag_typestore(reader)
        for connection in reader.connections:
            assert store.hash_rihs01(connection.msgtype) == connection.digest, connection.topic
            if connection.msgtype in JAZZY.types:
                assert connection.digest == JAZZY.hash_rihs01(connection.msgtype)
            [qos] = connection.ext.offered_qos_profiles
            assert qos.reliability.name == 'RELIABLE' and qos.durability.name == 'VOLATILE'
        messages: Dict[str, List[Any]] = {}
        log_times: Dict[str, List[int]] = {}
        for connection, timestamp, data in reader.messages():
            messages.setdefault(connection.topic, []).append(
                store.deserialize_cdr(data, connection.msgtype))
            log_times.setdefault(connection.topic, []).append(timestamp)
    assert [m.data for m in messages['/act1/tension_command']] == [0.5 * i for i in range(N)]
    assert [state_value(m) for m in messages['/act1/state']] == [float(i) for i in range(N)]
    assert [m.status[0].message for m in messages['/diagnostics']] == [
        f'step {i}' for i in range(0, N, 4)]
    for times in log_times.values():
        assert times == sorted(times) and t0 <= times[0] and times[-1] <= t1

    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f)
        assert [r.name for r in reader.iter_metadata()] == ['rosbag2']  # closed completely
        for _, channel, message in reader.iter_messages():
            assert t0 <= message.publish_time <= message.log_time <= t1
            if channel.topic == '/act1/tension_command':
                # the publisher's sequence numbers, from the middleware's message info
                assert message.sequence == round(float64_value(message.data) / 0.5) + 1


def float64_value(data: bytes) -> float:
    return JAZZY.deserialize_cdr(data, 'std_msgs/msg/Float64').data


def test_sigkill_leaves_written_chunks_and_recover_completes_them(
        client, node_process, tmp_path):
    bag = tmp_path / 'bag'
    publisher = client.node.create_publisher(Float64, '/act1/tension_command', QOS)
    recorder = node_process('recorder', args=['/act1/tension_command', '-o', str(bag), *FAST])
    client.spin_until(lambda: publisher.get_subscription_count() > 0, 30.0,
                      'the recorder subscribing')
    for i in range(N):
        publisher.publish(Float64(data=0.5 * i))
    assert publisher.wait_for_all_acked(Duration(seconds=10))
    client.spin_until(lambda: provisional_count(bag) == N, 10.0, 'the chunk reaching disk')
    assert recorder.stop(signal.SIGKILL) == -signal.SIGKILL

    mcap_path = next(bag.glob('*.mcap'))
    with pytest.raises(ReaderError):  # no footer: rosbags cannot open it as it is
        with Reader(bag):
            pass
    intact = intact_messages(mcap_path)
    assert [float64_value(m.data) for m in intact] == [0.5 * i for i in range(N)]

    result = subprocess.run(executable('recorder') + ['--recover', str(bag)], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and 'recovered' in result.stdout, result.stderr
    with Reader(bag) as reader:
        assert reader.message_count == N
        values = [JAZZY.deserialize_cdr(d, c.msgtype).data for c, _, d in reader.messages()]
    assert values == [0.5 * i for i in range(N)]


def test_duration_stops_and_closes_an_empty_bag(node_process, tmp_path):
    bag = tmp_path / 'bag'
    recorder = node_process('recorder', args=['/nobody/publishes', '-o', str(bag),
                                              '--duration', '0.5'])
    recorder.proc.wait(timeout=30)
    assert recorder.proc.returncode == 0, recorder.output()
    with Reader(bag) as reader:
        assert reader.message_count == 0 and reader.connections == []
    refused = subprocess.run(executable('recorder') + ['-o', str(bag)], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 1 and 'already exists' in refused.stderr


# --- log-time order ----------------------------------------------------------------------


def test_merge_writes_in_log_time_order_up_to_the_watermark():
    from tendon_actuator_driver.lab.recorder import LogTimeMerge
    written = []
    merge = LogTimeMerge(lambda *args: written.append(args))
    for topic, log in (('/a', 10), ('/a', 30), ('/b', 20), ('/b', 30), ('/c', 5)):
        merge.push(topic, b'x', log, log - 1, 0)
    assert merge.release(20) == 3 and len(merge) == 2
    assert [(w[0], w[2]) for w in written] == [('/c', 5), ('/a', 10), ('/b', 20)]
    merge.push('/c', b'y', 15, 14, 7)  # later than what was written: moved up, kept
    assert merge.release() == 3
    assert [(w[0], w[2], w[3]) for w in written[3:]] == [
        ('/c', 20, 14), ('/a', 30, 29), ('/b', 30, 29)]  # equal log times: taken order
    assert merge.late == 1 and merge.last_ns == 30


def test_busy_topics_are_merged_in_log_time_order(client, node_process, tmp_path):
    """Four topics at once, in bursts: the file is in log-time order, nothing missing."""
    bag = tmp_path / 'bag'
    topics = [f'/act{i}/tension_command' for i in range(4)]
    publishers = [client.node.create_publisher(Float64, t, QOS) for t in topics]
    recorder = node_process('recorder', args=[*topics, '-o', str(bag), *FAST])
    client.spin_until(lambda: all(p.get_subscription_count() for p in publishers), 30.0,
                      'the recorder subscribing to every topic')
    for burst in range(10):
        for i in range(50):
            for publisher in publishers:
                publisher.publish(Float64(data=float(burst * 50 + i)))
        time.sleep(0.02)
    for publisher in publishers:
        assert publisher.wait_for_all_acked(Duration(seconds=10))
    client.spin_until(lambda: provisional_count(bag) == 4 * 500, 20.0, 'every message')
    assert recorder.stop() == 0, recorder.output()
    times = log_times_in_file_order(next(bag.glob('*.mcap')))
    assert len(times) == 2000 and times == sorted(times)
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == dict.fromkeys(topics, 500)


# --- a kill in the first seconds --------------------------------------------------------


@pytest.mark.parametrize('after', [0.5, 1.0, 2.0, 5.0])
def test_sigkill_soon_after_the_first_message_loses_at_most_the_last_second(
        client, node_process, tmp_path, after):
    """Messages at 200 Hz from the moment the recorder subscribes; SIGKILL `after` s later.

    With the default flush interval every message published more than 1 s before the
    kill is on disk, from the very first one.
    """
    bag = tmp_path / 'bag'
    publisher = client.node.create_publisher(Float64, '/act1/tension_command', QOS)
    recorder = node_process('recorder', args=['/act1/tension_command', '-o', str(bag)])
    client.spin_until(lambda: publisher.get_subscription_count() > 0, 30.0,
                      'the recorder subscribing')
    sent = []  # publish time (ns) of message i
    start = time.monotonic()
    while time.monotonic() - start < after:
        sent.append(time.time_ns())
        publisher.publish(Float64(data=float(len(sent) - 1)))
        client.executor.spin_once(timeout_sec=0.005)
    killed_ns = time.time_ns()
    assert recorder.stop(signal.SIGKILL) == -signal.SIGKILL

    mcap_path = next(bag.glob('*.mcap'))
    values = [float64_value(m.data) for m in intact_messages(mcap_path)]
    due = [i for i, t in enumerate(sent) if t <= killed_ns - 1_000_000_000]
    assert values[:len(due)] == [float(i) for i in due], (
        f'{len(sent)} published, {len(due)} more than 1 s before the kill, '
        f'{len(values)} on disk')
    assert values == [float(i) for i in range(len(values))]  # from the first, in order
    assert provisional_count(bag) <= len(values)  # metadata.yaml never claims too much


# --- late and short-lived publishers ----------------------------------------------------


def test_a_publisher_that_comes_late_and_goes_soon_is_recorded(client, node_process, tmp_path):
    """A tension_command publisher appears 5 s into the recording and lives 2 s."""
    bag = tmp_path / 'bag'
    state_type = JointState if ActuatorState is None else ActuatorState
    state = client.node.create_publisher(state_type, '/act1/state', QOS)
    args = ['-o', str(bag), '--diagnostics-period', '0']  # the default discovery interval
    if ActuatorState is None:
        args += ['--state-type', 'sensor_msgs/msg/JointState']
    recorder = node_process('recorder', args=args)
    client.spin_until(lambda: state.get_subscription_count() > 0, 30.0,
                      'the recorder subscribing to the state')
    client.spin_for(5.0)
    command = client.node.create_publisher(Float64, '/act1/tension_command', QOS)
    sent = []  # (value, whether the recorder was subscribed when it was published)
    start = time.monotonic()
    while time.monotonic() - start < 2.0:
        value = float(len(sent))
        matched = command.get_subscription_count() > 0
        command.publish(Float64(data=value))
        sent.append((value, matched))
        client.executor.spin_once(timeout_sec=0.01)
    assert command.wait_for_all_acked(Duration(seconds=10))
    client.node.destroy_publisher(command)
    client.spin_for(0.5)
    assert recorder.stop() == 0, recorder.output()
    with Reader(bag) as reader:
        [connection] = [c for c in reader.connections if c.topic == '/act1/tension_command']
        values = [JAZZY.deserialize_cdr(d, c.msgtype).data
                  for c, _, d in reader.messages([connection])]
    matched = [v for v, m in sent if m]
    assert matched, 'the recorder never subscribed to the late publisher'
    assert set(matched) <= set(values) and values == sorted(values)


# --- drops said out loud ----------------------------------------------------------------


def test_drops_are_counted_per_topic_and_reported(client, node_process, tmp_path):
    """A recorder frozen while 400 messages come, with room for 20: the losses are said.

    In the status on /diagnostics while recording, in the closing line and in the
    metadata's custom data, per topic, and they are exactly published minus recorded.
    """
    bag = tmp_path / 'bag'
    publisher = client.node.create_publisher(Float64, '/act1/tension_command', QOS)
    quiet = client.node.create_publisher(Float64, '/act2/tension_command', QOS)
    statuses = []
    client.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name.startswith('recorder')), 10)
    recorder = node_process('recorder', args=[
        '/act1/tension_command', '/act2/tension_command', '-o', str(bag),
        '--queue-depth', '20', '--diagnostics-period', '0.2'])
    client.spin_until(lambda: publisher.get_subscription_count() > 0
                      and quiet.get_subscription_count() > 0, 30.0, 'the recorder subscribing')
    client.spin_until(lambda: statuses, 10.0, 'a recorder status')
    assert statuses[-1].level == DiagnosticStatus.OK
    published = 0

    def publish(n):
        nonlocal published
        for _ in range(n):
            publisher.publish(Float64(data=float(published)))
            published += 1

    publish(10)
    quiet.publish(Float64(data=1.0))
    client.spin_for(0.5)
    os.kill(recorder.proc.pid, signal.SIGSTOP)
    try:
        publish(400)
        client.spin_for(0.5)
    finally:
        os.kill(recorder.proc.pid, signal.SIGCONT)
    publish(10)  # the last ones are recorded, so every gap lies between recorded ones
    assert publisher.wait_for_all_acked(Duration(seconds=10))
    statuses.clear()
    client.spin_until(lambda: statuses and statuses[-1].level == DiagnosticStatus.WARN, 10.0,
                      'a status that says messages were dropped')
    values = {kv.key: kv.value for kv in statuses[-1].values}
    assert int(values['/act1/tension_command dropped']) > 0
    assert values['/act2/tension_command dropped'] == '0'
    assert recorder.stop() == 0, recorder.output()

    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    lost = published - counts['/act1/tension_command']
    assert lost >= 400 - 2 * 20  # frozen with room for 20, and 20 more in flight
    dropped = json.loads(load_info(bag)['custom_data']['recorder.dropped_messages'])
    assert dropped == {'/act1/tension_command': lost, '/act2/tension_command': 0}
    assert f'{counts["/act1/tension_command"] + 1} messages, {lost} dropped' in \
        recorder.output()
    assert f'/act1/tension_command: {counts["/act1/tension_command"]} ({lost} dropped)' in \
        recorder.output()


def test_help_says_each_default_once():
    result = subprocess.run(executable('recorder') + ['--help'], cwd=ROOT,
                            capture_output=True, text=True, timeout=60,
                            env=dict(os.environ, COLUMNS='200'))  # no line wrapped
    assert result.returncode == 0, result.stderr
    text = ' '.join(result.stdout.split())
    assert '(default: None)' not in text and '(default: False)' not in text
    assert '(default: rosbag2_YYYY_MM_DD-HH_MM_SS)' in text
    assert '(default: 0.5)' in text and '(default: 0.1)' in text


def test_closing_line_is_logged_under_the_node_name(node_process, tmp_path):
    bag = tmp_path / 'bag'
    recorder = node_process('recorder', args=['/nobody/publishes', '-o', str(bag),
                                              '--duration', '0.5', '--ros-args', '-r',
                                              '__node:=my_recorder'])
    recorder.proc.wait(timeout=30)
    assert recorder.proc.returncode == 0, recorder.output()
    [line] = [s for s in recorder.output().splitlines() if 'closed' in s]
    assert '[my_recorder]' in line and f'closed {bag}: 0 messages, 0 dropped' in line


def test_publishers_coming_and_going_are_no_drops(client, node_process, tmp_path):
    """Sequence numbers of two publishers interleave: no gap may be read into them."""
    bag = tmp_path / 'bag'
    first = client.node.create_publisher(Float64, '/act1/tension_command', QOS)
    recorder = node_process('recorder', args=['/act1/tension_command', '-o', str(bag),
                                              *FAST])
    client.spin_until(lambda: first.get_subscription_count() > 0, 30.0, 'the recorder')
    for i in range(20):
        first.publish(Float64(data=1.0))
    client.spin_for(0.3)
    second = client.node.create_publisher(Float64, '/act1/tension_command', QOS)
    client.spin_until(lambda: second.get_subscription_count() > 0, 30.0, 'a second match')
    for i in range(20):
        first.publish(Float64(data=1.0))
        second.publish(Float64(data=2.0))
    assert second.wait_for_all_acked(Duration(seconds=10))
    client.node.destroy_publisher(second)
    client.spin_for(0.5)
    for i in range(20):
        first.publish(Float64(data=1.0))
    assert first.wait_for_all_acked(Duration(seconds=10))
    client.spin_until(lambda: provisional_count(bag) == 80, 10.0, 'every message on disk')
    assert recorder.stop() == 0, recorder.output()
    assert f'closed {bag}: 80 messages, 0 dropped' in recorder.output()
    assert json.loads(load_info(bag)['custom_data']['recorder.dropped_messages']) == {
        '/act1/tension_command': 0}

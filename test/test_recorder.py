"""The recorder executable in its own process, fed by publishers in this one.

Each bag is read back with `rosbags` (types taken from the bag's own schemas) and the
`mcap` library: which topics were chosen, counts, values, sequence numbers, log and
publish times, offered QoS, type hashes. SIGINT and SIGTERM must leave a complete bag;
SIGKILL a bag whose written chunks are intact and which `--recover` completes.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Dict, List

import pytest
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
FAST = ['--discovery-interval', '0.1', '--flush-interval', '0.1']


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

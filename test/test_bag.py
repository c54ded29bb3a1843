"""The rosbag2 MCAP writer on its own, read back by independent readers.

`rosbags` (its rosbag2 Reader, and its type system fed with the schema text stored in
the bag) and the `mcap` library check counts, timestamps, values, the MCAP layout and
every metadata.yaml key Jazzy requires. A writer killed with SIGKILL is checked too.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
from typing import Any, Dict, List

from bag_order import assert_bags_in_log_time_order, log_times_in_file_order
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
import pytest
from conftest import intact_messages
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
import yaml

from tendon_actuator_driver.lab import bag
from tendon_actuator_driver.lab.bag import Rosbag2Writer

ROOT = Path(__file__).resolve().parents[1]
BASE_NS = 1_700_000_000_000_000_000

QOS = {
    'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': {'sec': 9223372036, 'nsec': 854775807},
    'lifespan': {'sec': 9223372036, 'nsec': 854775807},
    'liveliness': 'automatic',
    'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
    'avoid_ros_namespace_conventions': False,
}

# The keys of rosbag2_bagfile_information, in the order Jazzy's yaml.hpp writes them.
JAZZY_KEYS = [
    'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
    'topics_with_message_count', 'compression_format', 'compression_mode',
    'relative_file_paths', 'files', 'custom_data', 'ros_distro',
]

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def float64_cdr(value: float) -> bytes:
    """std_msgs/msg/Float64 in CDR: little-endian encapsulation header, then the double."""
    return b'\x00\x01\x00\x00' + struct.pack('<d', value)


def add(writer: Rosbag2Writer, topic: str, type_name: str, qos=(QOS,)) -> None:
    writer.add_topic(topic, type_name, bag.message_definition(type_name), list(qos),
                     bag.type_description_hash(type_name))


def typestore_from_bag(reader: Reader) -> Any:
    """A typestore that knows only what the bag's own schemas define."""
    store = get_typestore(Stores.EMPTY)
    for connection in reader.connections:
        store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
    return store


def load_metadata(path: Path) -> Dict[str, Any]:
    with open(path / 'metadata.yaml') as f:
        return yaml.safe_load(f)['rosbag2_bagfile_information']


@pytest.fixture(autouse=True)
def bags_in_log_time_order(tmp_path):
    """After each test: every bag it wrote holds its messages in log-time order."""
    yield
    assert_bags_in_log_time_order(tmp_path)


@pytest.fixture
def three_topic_bag(tmp_path):
    """A bag with a command, a diagnostics and a joint-state topic, and what went in.

    The messages are serialized by rclpy, as the recorder receives them.
    """
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    path = tmp_path / 'bag'
    sent: List[tuple] = []  # (topic, log time, publish time, bytes)
    with Rosbag2Writer(path, chunk_size=2048) as writer:
        add(writer, '/act1/tension_command', 'std_msgs/msg/Float64')
        add(writer, '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', qos=(QOS, QOS))
        add(writer, '/act1/state', 'sensor_msgs/msg/JointState')
        for i in range(100):
            t = BASE_NS + i * 2_000_000
            data = float64_cdr(0.5 * i)
            writer.write('/act1/tension_command', data, t, t - 1000, i + 1)
            sent.append(('/act1/tension_command', t, t - 1000, data))
            if i % 20 == 0:
                data = serialize_message(DiagnosticArray(
                    header=Header(stamp=Time(sec=i, nanosec=7), frame_id='bench'),
                    status=[DiagnosticStatus(name=f'act{i}', message='OK', hardware_id='act1')]))
                writer.write('/diagnostics', data, t + 1, t)
                sent.append(('/diagnostics', t + 1, t, data))
            if i % 2 == 0:
                # Not an empty float64[]: rclpy pads after an empty sequence's length,
                # which rosbags 0.11 rejects as a size mismatch.
                data = serialize_message(JointState(
                    header=Header(stamp=Time(sec=0, nanosec=i)), name=['a'],
                    position=[float(i)] * 20, velocity=[0.0], effort=[0.0]))
                writer.write('/act1/state', data, t + 2, t + 2)
                sent.append(('/act1/state', t + 2, t + 2, data))
    return path, sent


def test_rosbags_reads_counts_times_and_values(three_topic_bag):
    path, sent = three_topic_bag
    with Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {'/act1/tension_command': 100, '/diagnostics': 5, '/act1/state': 50}
        assert reader.message_count == len(sent)
        assert reader.start_time == BASE_NS
        assert reader.end_time == BASE_NS + 99 * 2_000_000 + 1  # rosbags: one past the last
        for connection in reader.connections:
            # The hash rosbags computes from the bag's schema text is the one recorded:
            # the schema is complete down to builtin_interfaces/Time.
            store = typestore_from_bag(reader)
            assert store.hash_rihs01(connection.msgtype) == connection.digest
            assert connection.digest == JAZZY.hash_rihs01(connection.msgtype)
            assert connection.ext.serialization_format == 'cdr'
            assert len(connection.ext.offered_qos_profiles) == (
                2 if connection.topic == '/diagnostics' else 1)
        store = typestore_from_bag(reader)
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert got == sorted(((s[0], s[1], s[3]) for s in sent), key=lambda x: x[1])
    commands = [store.deserialize_cdr(d, 'std_msgs/msg/Float64').data
                for topic, _, d in got if topic == '/act1/tension_command']
    assert commands == [0.5 * i for i in range(100)]
    diagnostics = [store.deserialize_cdr(d, 'diagnostic_msgs/msg/DiagnosticArray')
                   for topic, _, d in got if topic == '/diagnostics']
    assert [m.status[0].name for m in diagnostics] == [f'act{i}' for i in range(0, 100, 20)]
    assert [m.header.stamp.nanosec for m in diagnostics] == [7] * 5
    states = [store.deserialize_cdr(d, 'sensor_msgs/msg/JointState')
              for topic, _, d in got if topic == '/act1/state']
    assert [m.position[0] for m in states] == [float(i) for i in range(0, 100, 2)]


def test_mcap_layout_is_rosbag2s(three_topic_bag):
    path, sent = three_topic_bag
    metadata = load_metadata(path)
    with open(path / 'bag_0.mcap', 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        records = list(reader.iter_metadata())
        messages = [(c.topic, m.log_time, m.publish_time, m.data, s)
                    for s, c, m in reader.iter_messages(log_time_order=False)]
    assert header.profile == 'ros2'
    assert summary.statistics.message_count == len(sent)
    assert summary.statistics.chunk_count > 1  # 2 KiB chunks
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        'std_msgs/msg/Float64': 'ros2msg',
        'diagnostic_msgs/msg/DiagnosticArray': 'ros2msg',
        'sensor_msgs/msg/JointState': 'ros2msg',
    }
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0] == QOS
    # The rosbag2 Metadata record holds the same YAML as metadata.yaml.
    assert [r.name for r in records] == ['rosbag2']
    assert yaml.safe_load(records[0].metadata['serialized_metadata']) == metadata
    # Every message as written: bytes, log time, publish time, in file order.
    assert [(m[0], m[1], m[2], m[3]) for m in messages] == sent


def test_metadata_yaml_has_every_jazzy_key(three_topic_bag):
    path, sent = three_topic_bag
    with open(path / 'metadata.yaml') as f:
        document = yaml.safe_load(f)
    assert list(document) == ['rosbag2_bagfile_information']
    info = document['rosbag2_bagfile_information']
    assert list(info) == JAZZY_KEYS
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['custom_data'] == {}
    assert info['relative_file_paths'] == ['bag_0.mcap']
    assert info['message_count'] == len(sent)
    assert info['starting_time'] == {'nanoseconds_since_epoch': BASE_NS}
    assert info["duration"] == {"nanoseconds": 99 * 2_000_000}
    assert info['files'] == [{
        'path': 'bag_0.mcap', 'starting_time': info['starting_time'],
        'duration': info['duration'], 'message_count': len(sent)}]
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['message_count'] for n, t in topics.items()} == {
        '/act1/tension_command': 100, '/diagnostics': 5, '/act1/state': 50}
    command = topics['/act1/tension_command']['topic_metadata']
    assert list(command) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                             'type_description_hash']
    assert command['type'] == 'std_msgs/msg/Float64'
    assert command['serialization_format'] == 'cdr'
    assert command['offered_qos_profiles'] == [QOS]  # a YAML list in version 9
    assert list(command['offered_qos_profiles'][0]) == list(bag.QOS_KEYS)
    assert command['type_description_hash'] == JAZZY.hash_rihs01('std_msgs/msg/Float64')
    assert '&id' not in (path / 'metadata.yaml').read_text()  # no YAML anchors


def test_schema_text_is_rosbag2s_concatenation():
    text = bag.message_definition('diagnostic_msgs/msg/DiagnosticArray')
    share = Path(sys.prefix) / 'share'
    own = (share / 'diagnostic_msgs' / 'msg' / 'DiagnosticArray.msg').read_text()
    assert text.startswith(own)
    sections = text.split('\n' + '=' * 80 + '\n')
    assert [s.split('\n', 1)[0] for s in sections[1:]] == [
        'MSG: diagnostic_msgs/DiagnosticStatus', 'MSG: diagnostic_msgs/KeyValue',
        'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    assert bag.type_description_hash('diagnostic_msgs/msg/DiagnosticArray') == \
        JAZZY.hash_rihs01('diagnostic_msgs/msg/DiagnosticArray')
    assert bag.message_definition('no_such_msgs/msg/Thing') == ''
    assert bag.type_description_hash('no_such_msgs/msg/Thing') == ''


def test_actuator_state_schema_from_its_msg_file(tmp_path):
    """The package's own type, from an install tree laid out as colcon lays it out."""
    share = tmp_path / 'share'
    (share / 'tendon_actuator_msgs' / 'msg').mkdir(parents=True)
    shutil.copy(ROOT / 'tendon_actuator_msgs' / 'msg' / 'ActuatorState.msg',
                share / 'tendon_actuator_msgs' / 'msg')
    index = share / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'tendon_actuator_msgs').touch()
    text = bag.message_definition(
        'tendon_actuator_msgs/msg/ActuatorState', [tmp_path, Path(sys.prefix)])
    assert '\nMSG: std_msgs/Header\n' in text and '\nMSG: builtin_interfaces/Time\n' in text
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, 'tendon_actuator_msgs/msg/ActuatorState'))
    fields = [name for name, _ in store.fielddefs['tendon_actuator_msgs/msg/ActuatorState'][1]]
    assert fields[:3] == ['header', 'name', 'measured'] and 'damping_term' in fields


def test_idl_only_type_falls_back_to_ros2idl(tmp_path):
    msg_dir = tmp_path / 'share' / 'idl_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Thing.idl').write_text(
        '#include "std_msgs/msg/Header.idl"\nmodule idl_msgs { module msg {\n'
        '  struct Thing { std_msgs::msg::Header header; double x; };\n}; };\n')
    text = bag.message_definition('idl_msgs/msg/Thing', [tmp_path, Path(sys.prefix)])
    assert text.startswith('=' * 80 + '\nIDL: idl_msgs/msg/Thing\n#include')
    assert '\nIDL: std_msgs/msg/Header\n' in text
    with Rosbag2Writer(tmp_path / 'bag') as writer:
        writer.add_topic('/thing', 'idl_msgs/msg/Thing', text)
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as f:
        schemas = make_reader(f).get_summary().schemas
    assert [s.encoding for s in schemas.values()] == ['ros2idl']


def test_chunks_are_written_by_size_and_by_age(tmp_path, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(bag.time, 'monotonic', lambda: clock[0])
    path = tmp_path / 'bag'
    writer = Rosbag2Writer(path, chunk_size=1000, flush_interval=0.5)
    add(writer, '/c', 'std_msgs/msg/Float64')
    assert load_metadata(path)['message_count'] == 0  # written at start already
    for i in range(30):  # 12 + 47 bytes each: a chunk closes every 17 messages
        writer.write('/c', float64_cdr(i), BASE_NS + i)
    assert load_metadata(path)['message_count'] == 17
    assert not writer.flush_if_due()
    clock[0] += 0.5  # the open chunk's first message has now waited flush_interval
    assert writer.flush_if_due()
    assert load_metadata(path)['message_count'] == 30
    assert not writer.flush_if_due()  # nothing pending
    writer.write('/c', float64_cdr(30), BASE_NS + 30)
    clock[0] += 0.6
    writer.write('/c', float64_cdr(31), BASE_NS + 31)  # the age limit applies in write too
    assert load_metadata(path)['message_count'] == 32
    writer.close()
    writer.close()  # idempotent
    assert writer.closed and load_metadata(path)['message_count'] == 32
    with pytest.raises(ValueError, match='closed'):
        writer.write('/c', float64_cdr(0), BASE_NS)
    with open(path / 'bag_0.mcap', 'rb') as f:
        assert make_reader(f).get_summary().statistics.chunk_count == 3


@pytest.mark.parametrize('call, message', [
    (lambda w: w.add_topic('c', 'std_msgs/msg/Float64'), 'absolute'),
    (lambda w: w.add_topic('/c', 'std_msgs/Float64'), 'pkg/msg/Type'),
    (lambda w: w.add_topic('/c', 'std_msgs/msg/Float64', '', [{'depth': 1}]), 'lacks history'),
    (lambda w: (w.add_topic('/c', 'std_msgs/msg/Float64'),
                w.add_topic('/c', 'std_msgs/msg/Float64')), 'already added'),
    (lambda w: w.write('/nope', b'', 0), 'not added'),
    (lambda w: (w.add_topic('/c', 'std_msgs/msg/Float64'), w.write('/c', b'', 20),
                w.write('/c', b'', 19)), 'log-time order'),
])
def test_bad_arguments_are_refused(tmp_path, call, message):
    with Rosbag2Writer(tmp_path / 'bag') as writer:
        with pytest.raises(ValueError, match=message):
            call(writer)


def test_refuses_a_non_empty_directory(tmp_path):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'old.mcap').touch()
    with pytest.raises(FileExistsError):
        Rosbag2Writer(tmp_path / 'bag')
    with pytest.raises(ValueError):
        Rosbag2Writer(tmp_path / 'other', compression='bz2')


def test_default_name_is_ros2_bags():
    import datetime
    assert bag.default_bag_name(datetime.datetime(2024, 5, 6, 7, 8, 9)) == \
        'rosbag2_2024_05_06-07_08_09'


# --- SIGKILL ---------------------------------------------------------------------------

KILLED_WRITER = textwrap.dedent('''
    import struct, sys, time
    from tendon_actuator_driver.lab.bag import Rosbag2Writer
    writer = Rosbag2Writer(sys.argv[1], chunk_size=4096, flush_interval=None)
    writer.add_topic('/c', 'std_msgs/msg/Float64', 'float64 data\\n')
    i = 0
    def write():
        global i
        writer.write('/c', b'\\x00\\x01\\x00\\x00' + struct.pack('<d', i), 10**18 + i)
        i += 1
    if sys.argv[2] == 'between':
        # Three complete chunks, then some messages in a chunk that is never written.
        while writer.message_count < 300:
            write()
        writer.flush()
        on_disk = writer.message_count
        for _ in range(20):
            write()
        print(on_disk, flush=True)
        time.sleep(60)
    else:
        while True:  # killed while writing, somewhere in a chunk
            write()
''')


def ends_on_record_boundary(mcap_path: Path) -> bool:
    """True if the file's records, walked by their lengths, end exactly at its end.

    The C++ mcap reader behind `ros2 bag` scans a file without a footer only when no
    record is cut in half.
    """
    data = mcap_path.read_bytes()
    offset = 8  # magic
    while offset + 9 <= len(data):
        (length,) = struct.unpack_from('<Q', data, offset + 1)
        offset += 9 + length
    return offset == len(data)


def run_killed_writer(path: Path, mode: str) -> int:
    """Run KILLED_WRITER, SIGKILL it; return how many messages it had on disk by then."""
    python_path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get('PYTHONPATH')]))
    env = dict(os.environ, PYTHONPATH=python_path)
    process = subprocess.Popen([sys.executable, '-c', KILLED_WRITER, str(path), mode],
                               stdout=subprocess.PIPE, text=True, env=env)
    try:
        if mode == 'between':
            on_disk = int(process.stdout.readline())
        else:
            # Wait for the provisional metadata.yaml to report a few chunks, then kill.
            on_disk = 0
            while on_disk < 1000:
                assert process.poll() is None, 'writer died'
                try:
                    on_disk = load_metadata(path)['message_count']
                except (OSError, TypeError, KeyError):
                    pass
        process.send_signal(signal.SIGKILL)
        process.wait(10)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return on_disk


@pytest.mark.parametrize('mode', ['between', 'while_writing'])
def test_sigkill_keeps_every_complete_chunk(tmp_path, mode):
    path = tmp_path / 'bag'
    on_disk = run_killed_writer(path, mode)
    mcap_path = path / 'bag_0.mcap'

    # What is on disk right after the kill: a metadata.yaml describing complete chunks,
    # and an MCAP file without summary or footer.
    info = load_metadata(path)
    assert list(info) == JAZZY_KEYS
    assert info['message_count'] == info['topics_with_message_count'][0]['message_count']
    assert info['message_count'] >= (on_disk if mode == 'between' else 1000)
    assert not bag.is_complete_mcap(mcap_path)
    intact = intact_messages(mcap_path)
    if mode == 'between':
        assert len(intact) == on_disk == info['message_count']  # nothing of the open chunk
        assert ends_on_record_boundary(mcap_path)
    else:
        assert len(intact) >= info['message_count']  # metadata.yaml never claims too much
    # Each message survives whole, in order, from the first one on.
    assert [struct.unpack('<d', m.data[4:])[0] for m in intact] == list(range(len(intact)))
    assert [m.log_time for m in intact] == [10 ** 18 + i for i in range(len(intact))]
    with pytest.raises(ReaderError):  # rosbags needs the footer ...
        with Reader(path):
            pass

    # ... which recover() restores, keeping every intact message.
    assert bag.recover(path)
    assert bag.is_complete_mcap(mcap_path)
    assert sorted(os.listdir(path)) == ['bag_0.mcap', 'metadata.yaml']
    with Reader(path) as reader:
        assert reader.message_count == len(intact)
        [connection] = reader.connections
        assert connection.topic == '/c' and connection.msgtype == 'std_msgs/msg/Float64'
        values = [JAZZY.deserialize_cdr(d, 'std_msgs/msg/Float64').data
                  for _, _, d in reader.messages()]
    assert values == [float(i) for i in range(len(intact))]
    assert load_metadata(path)['message_count'] == len(intact)
    assert not bag.recover(path)  # complete now: left alone


def test_recover_puts_an_older_recorders_bag_in_log_time_order(tmp_path):
    """A killed bag whose topics were written batch after batch, as the recorder once did."""
    path = tmp_path / 'bag'
    path.mkdir()
    mcap_path = path / 'bag_0.mcap'
    with open(mcap_path, 'wb') as f:
        writer = McapWriter(f, chunk_size=1024)
        writer.start(profile='ros2', library='old recorder')
        schema = writer.register_schema('std_msgs/msg/Float64', 'ros2msg', b'float64 data\n')
        channels = [writer.register_channel(t, 'cdr', schema, {}) for t in ('/a', '/b')]
        for batch in range(20):  # each topic's batch of 5 in turn, 1 ms apart within it
            for k, channel in enumerate(channels):
                for i in range(5):
                    t = BASE_NS + (batch * 5 + i) * 1_000_000 + k
                    writer.add_message(channel, t, float64_cdr(t - BASE_NS), t)
        f.flush()  # killed: no summary, no footer
    times = log_times_in_file_order(mcap_path)
    assert times != sorted(times) and len(times) >= 150
    assert bag.recover(path)
    reordered = log_times_in_file_order(mcap_path)
    assert reordered == sorted(times)  # every intact message, in log-time order
    with Reader(path) as reader:
        got = [(c.topic, t, JAZZY.deserialize_cdr(d, 'std_msgs/msg/Float64').data)
               for c, t, d in reader.messages()]
    assert [t for _, t, _ in got] == reordered
    assert all(value == t - BASE_NS for _, t, value in got)


def test_topics_without_messages_are_in_the_data_section(tmp_path):
    """Schema and Channel records before DataEnd too, not in the summary alone (mcap doctor).

    One topic gets messages and a late one never does; front to back, as a reader without
    the summary goes, every schema and channel of the summary is met, with the same
    content, before DataEnd.
    """
    from mcap.records import Channel, DataEnd, Schema
    from mcap.stream_reader import StreamReader
    path = tmp_path / 'bag'
    with Rosbag2Writer(path, chunk_size=512) as writer:
        add(writer, '/a/tension_command', 'std_msgs/msg/Float64')
        for i in range(50):
            writer.write('/a/tension_command', float64_cdr(i), BASE_NS + i)
        writer.flush()  # no chunk after this one: the late topics get no message
        add(writer, '/a/state', 'tendon_actuator_msgs/msg/ActuatorState')
        add(writer, '/b/state', 'tendon_actuator_msgs/msg/ActuatorState')
    mcap_path = next(path.glob('*.mcap'))
    seen: Dict[tuple, Any] = {}
    with open(mcap_path, 'rb') as f:
        for record in StreamReader(f).records:
            if isinstance(record, DataEnd):
                break
            if isinstance(record, (Schema, Channel)):
                seen.setdefault((type(record).__name__, record.id), record)
    with open(mcap_path, 'rb') as f:
        summary = make_reader(f).get_summary()
    expected = {('Schema', i): s for i, s in summary.schemas.items()}
    expected.update({('Channel', i): c for i, c in summary.channels.items()})
    assert seen == expected and len(summary.channels) == 3
    with Reader(path) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {
            '/a/tension_command': 50, '/a/state': 0, '/b/state': 0}


def test_recover_keeps_every_intact_chunk_after_a_damaged_one(tmp_path):
    """A killed bag with a damaged chunk in the middle: recover keeps all the others."""
    path = tmp_path / 'bag'
    with Rosbag2Writer(path, chunk_size=1024) as writer:
        add(writer, '/a/tension_command', 'std_msgs/msg/Float64')
        for i in range(400):
            writer.write('/a/tension_command', float64_cdr(i), BASE_NS + i * 1000)
    mcap_path = next(path.glob('*.mcap'))
    with open(mcap_path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    middle, last = chunks[len(chunks) // 2], chunks[-1]
    data = bytearray(mcap_path.read_bytes())[
        :last.chunk_start_offset + last.chunk_length + last.message_index_length]
    at = middle.chunk_start_offset + middle.chunk_length // 2
    data[at:at + 20] = bytes(b ^ 0xff for b in data[at:at + 20])  # and no summary: killed
    mcap_path.write_bytes(bytes(data))
    left_out: List[Any] = []
    assert bag.recover(path, left_out)
    with Reader(path) as reader:
        values = [struct.unpack('<d', bytes(d)[4:])[0] for _, _, d in reader.messages()]
    lost = [v for v in range(400) if v not in values]
    assert lost and len(lost) < 40, lost  # the damaged chunk's messages alone
    assert lost == list(range(int(lost[0]), int(lost[-1]) + 1))
    assert max(values) == 399 and load_metadata(path)['message_count'] == len(values)
    assert [p.reason for p in left_out] == ['CRC mismatch']
    assert left_out[0].offset == middle.chunk_start_offset

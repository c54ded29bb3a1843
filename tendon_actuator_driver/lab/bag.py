"""Write ROS 2 Jazzy rosbag2 bags in MCAP, without rosbag2.

A bag is a directory holding `metadata.yaml` and one `.mcap` file, laid out the way
rosbag2_storage_mcap lays it out in Jazzy, so that `ros2 bag info`, `ros2 bag play`,
Foxglove, the `mcap` library and `rosbags` open it:

- MCAP header profile `ros2`; one schema per message type, named `pkg/msg/Type`, encoding
  `ros2msg` (the `.msg` text followed by every nested type's definition) or `ros2idl`;
  one channel per topic with message encoding `cdr` and the channel metadata
  `offered_qos_profiles` (YAML) and `topic_type_hash` (RIHS01).
- Messages are the serialized CDR bytes as received, with log and publish time in ns,
  in log-time order in the file: `write()` refuses a log time earlier than the last one
  written, so readers that stream the file without its index (`mcap doctor
  --strict-message-order`, Foxglove's streaming fallback, rosbag2 reading a bag whose
  summary a crash cut off) see the messages in time order.
- On close: a Metadata record `rosbag2` whose `serialized_metadata` is the bag's YAML,
  the summary section (schemas, channels, statistics, chunk and metadata indexes) and
  `metadata.yaml` version 9.

Crash behaviour. Messages are collected into chunks; a chunk is written to the OS when
it reaches `chunk_size` bytes or has been open for `flush_interval` seconds, whichever
comes first. Each time a chunk is written, `metadata.yaml` is rewritten atomically
(temporary file, then rename) to describe what is on disk so far. So when the process
is killed, the bag directory still holds a `metadata.yaml` that `ros2 bag info` opens
and an MCAP file that ends after its last complete chunk (unless the kill lands inside
the write of a chunk), which readers that scan a file without a summary read: mcap's
C++ reader behind `ros2 bag play` (its fallback scan stops at a record cut in half and
keeps every complete chunk before it) and mcap's `StreamReader` (up to the cut). At
most the last `flush_interval` seconds are lost. `rosbags` needs the MCAP footer;
`recover()` rewrites a cut file into a complete one, whatever the cut (the counterpart
of `ros2 bag reindex`).

Nothing here imports rclpy: the module is plain Python over the `mcap` and `yaml`
libraries. `message_definition()` and `type_description_hash()` (from `interfaces`) read
the interface files an installed ROS package ships under `share/<pkg>/msg/`.
"""

from __future__ import annotations

from dataclasses import dataclass
import datetime
import heapq
import os
from pathlib import Path
import time
from typing import (Any, BinaryIO, Callable, Dict, List, Mapping, Optional, Sequence,
                    Tuple, Union)

from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer
import yaml

from .mcap_salvage import read_mcap
from .interfaces import (ament_prefixes, DEFINITION_DELIMITER, message_definition,
                         type_description_hash)

__all__ = [
    'METADATA_FILE',
    'METADATA_VERSION',
    'QOS_KEYS',
    'Rosbag2Writer',
    'LogTimeMerge',
    'ament_prefixes',
    'default_bag_name',
    'dump_qos_profiles',
    'is_complete_mcap',
    'message_definition',
    'recover',
    'type_description_hash',
]

METADATA_FILE = 'metadata.yaml'
"""Name of the bag's metadata file inside the bag directory."""

METADATA_VERSION = 9
"""rosbag2 metadata version written by Jazzy."""

QOS_KEYS = (
    'history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
    'liveliness_lease_duration', 'avoid_ros_namespace_conventions',
)
"""Keys of one offered QoS profile, in rosbag2's order.

Version 9 spells the policies as rmw's strings (`keep_last`, `reliable`, `volatile`,
`automatic`, `unknown`, ...) and each duration as `{sec: ..., nsec: ...}`.
"""

MCAP_MAGIC = b'\x89MCAP0\r\n'
_FOOTER_PREFIX = b'\x02\x14\x00\x00\x00\x00\x00\x00\x00'  # opcode 0x02, length 20
_MESSAGE_RECORD_OVERHEAD = 31  # opcode, length, channel, sequence, log and publish time
_MESSAGE_INDEX_ENTRY = 16  # (log time, offset) in the chunk's message index
_LIBRARY = 'tendon_actuator_driver.lab.bag'

_COMPRESSION = {
    'none': CompressionType.NONE,
    'lz4': CompressionType.LZ4,
    'zstd': CompressionType.ZSTD,
}


class _Dumper(getattr(yaml, 'CSafeDumper', yaml.SafeDumper)):  # type: ignore[misc]
    """Safe YAML dumper that writes shared values out in full, as yaml-cpp does."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


_YAML_DUMPER = _Dumper
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

QosProfileDict = Mapping[str, Any]


def _dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_YAML_DUMPER, default_flow_style=False, sort_keys=False)


def _load_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_YAML_LOADER)


def dump_qos_profiles(profiles: Sequence[QosProfileDict]) -> str:
    """Serialize offered QoS profiles as the channel metadata string rosbag2 writes."""
    if not profiles:
        return '[]\n'
    return _dump_yaml([dict(p) for p in profiles])


def _check_qos_profiles(topic: str, profiles: Sequence[QosProfileDict]) -> List[Dict[str, Any]]:
    checked = []
    for profile in profiles:
        missing = [key for key in QOS_KEYS if key not in profile]
        if missing:
            raise ValueError(f'offered QoS profile of {topic} lacks {", ".join(missing)}')
        checked.append({key: profile[key] for key in QOS_KEYS})
    return checked


def default_bag_name(now: Optional[datetime.datetime] = None) -> str:
    """Return the directory name `ros2 bag record` would choose: rosbag2_YYYY_MM_DD-HH_MM_SS."""
    now = datetime.datetime.now() if now is None else now
    return now.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


@dataclass
class _Topic:
    name: str
    type_name: str
    channel_id: int
    offered_qos_profiles: List[Dict[str, Any]]
    type_description_hash: str
    serialization_format: str
    message_count: int = 0


class Rosbag2Writer:
    """Writes one rosbag2 bag directory (metadata.yaml + one MCAP file).

    Use as a context manager or call `close()`; `close()` is safe to call twice. The
    writer is not thread-safe: call it from one thread (one executor thread).

    :param path: the bag directory; created, and must not exist or be empty.
    :param chunk_size: bytes of messages per chunk before it is written out.
    :param flush_interval: longest time a message waits in an open chunk (s); 0 or None
        disables the time limit.
    :param compression: chunk compression, 'none' (rosbag2's default), 'lz4' or 'zstd'.
    :param fsync: also fsync the MCAP file and metadata.yaml whenever a chunk is written,
        which makes the kill guarantee hold across power loss at the cost of latency.
    :param file_name: name of the MCAP file in the directory; rosbag2's
        `<directory name>_0.mcap` by default.
    :param ros_distro: the `ros_distro` written to the metadata.
    :param custom_data: string key/value pairs for the metadata's `custom_data`.
    """

    def __init__(
        self,
        path: Union[str, 'os.PathLike[str]'],
        *,
        chunk_size: int = 256 * 1024,
        flush_interval: Optional[float] = 1.0,
        compression: str = 'none',
        fsync: bool = False,
        file_name: Optional[str] = None,
        ros_distro: str = 'jazzy',
        custom_data: Optional[Mapping[str, str]] = None,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f'chunk_size must be positive, got {chunk_size}')
        if flush_interval is not None and flush_interval < 0:
            raise ValueError(f'flush_interval must not be negative, got {flush_interval}')
        if compression not in _COMPRESSION:
            raise ValueError(
                f'compression must be one of {", ".join(_COMPRESSION)}, got {compression!r}')
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f'bag directory {self.path} already exists and is not empty')
        self.file_name = file_name or f'{self.path.name}_0.mcap'
        self._chunk_size = int(chunk_size)
        self._flush_interval = float(flush_interval) if flush_interval else None
        self._fsync = fsync
        self._ros_distro = ros_distro
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._topics: Dict[str, _Topic] = {}
        self._schema_ids: Dict[str, int] = {}
        self._message_count = 0
        self._start_ns = 0
        self._end_ns = 0  # also the last log time written: they never decrease
        self._pending_bytes = 0
        self._flush_deadline = float('inf')
        self._closed = False

        self.path.mkdir(parents=True, exist_ok=True)
        self._stream: BinaryIO = open(self.path / self.file_name, 'wb')
        # Chunks are closed here, not by mcap's own size check, so that every chunk that
        # reaches the file is followed by a matching metadata.yaml.
        self._mcap = Writer(
            self._stream, chunk_size=2 ** 62, compression=_COMPRESSION[compression],
            enable_crcs=True)
        self._mcap.start(profile='ros2', library=_LIBRARY)
        self._mcap.flush()
        self._write_metadata_file()

    # --- context manager -----------------------------------------------------------------

    def __enter__(self) -> 'Rosbag2Writer':
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- topics --------------------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        type_name: str,
        message_definition: str = '',
        offered_qos_profiles: Sequence[QosProfileDict] = (),
        type_description_hash: str = '',
        *,
        serialization_format: str = 'cdr',
    ) -> None:
        """Declare a topic before writing to it.

        :param name: absolute topic name, e.g. '/arm/biceps/state'.
        :param type_name: 'pkg/msg/Type'.
        :param message_definition: the schema text (see `message_definition()`); empty when
            unknown, which readers then cannot decode without their own type definitions.
        :param offered_qos_profiles: the publishers' offered QoS, one mapping per
            publisher with the keys of `QOS_KEYS`.
        :param type_description_hash: 'RIHS01_<64 hex digits>', or '' when unknown.
        """
        if self._closed:
            raise ValueError('cannot add a topic to a closed bag')
        if not name.startswith('/'):
            raise ValueError(f'topic name must be absolute, got {name!r}')
        if name in self._topics:
            raise ValueError(f'topic {name} was already added')
        if type_name.count('/') != 2:
            raise ValueError(f'type name must read pkg/msg/Type, got {type_name!r}')
        profiles = _check_qos_profiles(name, offered_qos_profiles)
        schema_id = self._schema_ids.get(type_name)
        records = RecordBuilder()
        if schema_id is None:
            if message_definition.startswith(DEFINITION_DELIMITER + 'IDL: '):
                encoding = 'ros2idl'
            elif message_definition:
                encoding = 'ros2msg'
            else:
                encoding = ''
            schema_id = self._mcap.register_schema(
                name=type_name, encoding=encoding, data=message_definition.encode())
            self._schema_ids[type_name] = schema_id
            Schema(id=schema_id, name=type_name, encoding=encoding,
                   data=message_definition.encode()).write(records)
        metadata = {'offered_qos_profiles': dump_qos_profiles(profiles),
                    'topic_type_hash': type_description_hash}
        channel_id = self._mcap.register_channel(
            topic=name, message_encoding=serialization_format, schema_id=schema_id,
            metadata=metadata)
        # mcap's writer puts the two records only into the next chunk, which a topic that
        # never gets a message never reaches: they would be in the summary alone, which
        # `mcap doctor` refuses. So they also go into the data section at once, outside
        # any chunk (the MCAP spec allows repeating them), where a reader scanning a
        # damaged file also finds them when that chunk is lost.
        Channel(id=channel_id, schema_id=schema_id, topic=name,
                message_encoding=serialization_format, metadata=metadata).write(records)
        self._stream.write(records.end())
        self._stream.flush()
        self._topics[name] = _Topic(
            name, type_name, channel_id, profiles, type_description_hash, serialization_format)

    @property
    def topics(self) -> Dict[str, str]:
        """Topic name to type name, for every topic added."""
        return {t.name: t.type_name for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._message_count

    def topic_message_counts(self) -> Dict[str, int]:
        """Messages written so far, per topic."""
        return {t.name: t.message_count for t in self._topics.values()}

    @property
    def closed(self) -> bool:
        return self._closed

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one entry of the metadata's `custom_data`; written with the next chunk."""
        if self._closed:
            raise ValueError('cannot change the metadata of a closed bag')
        self._custom_data[str(key)] = str(value)

    # --- messages ------------------------------------------------------------------------

    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: Optional[int] = None,
        sequence: int = 0,
    ) -> None:
        """Write one serialized message.

        :param topic: a topic added with `add_topic()`.
        :param data: the message's CDR bytes, as they came off the wire.
        :param log_time_ns: reception time (ns since the epoch; rosbag2's recv_timestamp);
            not earlier than the last message's (ValueError otherwise), so that the file
            is in log-time order.
        :param publish_time_ns: publication time (ns); the log time when None.
        :param sequence: the publisher's sequence number, 0 when unknown (uint32).
        """
        entry = self._topics.get(topic)
        if entry is None:
            raise ValueError(f'topic {topic} was not added to the bag')
        if self._closed:
            raise ValueError('cannot write to a closed bag')
        if self._message_count and log_time_ns < self._end_ns:
            raise ValueError(
                f'log time {log_time_ns} ns on {topic} is earlier than the last message\'s'
                f' ({self._end_ns} ns): a bag is written in log-time order')
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        self._mcap.add_message(entry.channel_id, log_time_ns, data, publish_time_ns, sequence)
        entry.message_count += 1
        if self._message_count == 0:
            self._start_ns = log_time_ns
        self._end_ns = log_time_ns
        self._message_count += 1
        now = time.monotonic()
        if self._pending_bytes == 0 and self._flush_interval:
            self._flush_deadline = now + self._flush_interval  # first message of a chunk
        self._pending_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD + _MESSAGE_INDEX_ENTRY
        if self._pending_bytes >= self._chunk_size or now >= self._flush_deadline:
            self.flush()

    def flush_if_due(self) -> bool:
        """Write out the open chunk if it has waited `flush_interval`; True if it did.

        Call this periodically when messages may stop arriving, so that the last ones do
        not stay in memory indefinitely.
        """
        if self._closed or self._pending_bytes == 0 or time.monotonic() < self._flush_deadline:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Write the open chunk to the file and rewrite metadata.yaml to match it."""
        if self._closed:
            return
        self._mcap.flush()  # closes the chunk and flushes the stream to the OS
        if self._fsync:
            os.fsync(self._stream.fileno())
        self._pending_bytes = 0
        self._flush_deadline = float('inf')
        self._write_metadata_file()

    # --- closing -------------------------------------------------------------------------

    def close(self) -> None:
        """Finish the MCAP file (metadata record, summary, footer) and write metadata.yaml.

        Safe to call more than once.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.flush()
            self._mcap.add_metadata(
                'rosbag2', {'serialized_metadata': _dump_yaml(self._bag_information())})
            self._mcap.finish()
            self._stream.flush()
            if self._fsync:
                os.fsync(self._stream.fileno())
        finally:
            self._stream.close()  # mcap's finish() leaves the stream open on purpose
        self._write_metadata_file()

    # --- metadata ------------------------------------------------------------------------

    def _bag_information(self) -> Dict[str, Any]:
        """Return the content of rosbag2_bagfile_information, in rosbag2's key order."""
        duration = {'nanoseconds': self._end_ns - self._start_ns}
        starting_time = {'nanoseconds_since_epoch': self._start_ns}
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': duration,
            'starting_time': starting_time,
            'message_count': self._message_count,
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.type_name,
                        'serialization_format': t.serialization_format,
                        'offered_qos_profiles': t.offered_qos_profiles,
                        'type_description_hash': t.type_description_hash,
                    },
                    'message_count': t.message_count,
                }
                for t in self._topics.values()
            ],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [{
                'path': self.file_name,
                'starting_time': dict(starting_time),
                'duration': dict(duration),
                'message_count': self._message_count,
            }],
            'custom_data': dict(self._custom_data),
            'ros_distro': self._ros_distro,
        }

    def _write_metadata_file(self) -> None:
        """Replace metadata.yaml atomically, so a reader never sees half a file."""
        text = _dump_yaml({'rosbag2_bagfile_information': self._bag_information()})
        target = self.path / METADATA_FILE
        temporary = self.path / (METADATA_FILE + '.tmp')
        with open(temporary, 'w', encoding='utf-8') as f:
            f.write(text)
            if self._fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(temporary, target)


class LogTimeMerge:
    """Merges the batches taken from several subscriptions into one log-time order.

    A drain takes each subscription's waiting messages in turn, so the batches overlap
    in time. Messages wait here, in a heap by log time, until no earlier one can still
    come: `release(watermark_ns)` writes, in log-time order, every message received
    before `watermark_ns`. The caller's watermark is the time its drain started, less
    `margin_ns` for a message the middleware stamped but had not yet queued.

    A message that still comes later than what was written (a middleware thread
    stalled longer than the margin between stamping and queueing it) is written with
    the last written log time, keeping its publish time, and counted in `late`.

    :param write: the writer's `write(topic, data, log_time, publish_time, sequence)`.
    """

    def __init__(self, write: Callable[[str, bytes, int, int, int], None]) -> None:
        self._write = write
        self._heap: List[Tuple[int, int, str, bytes, int, int]] = []
        self._count = 0  # tie-breaker: equal log times keep the order they were taken in
        self.last_ns = 0
        """Log time of the last message written (ns)."""
        self.late = 0
        """Messages written with a log time moved up to the last written one."""

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, topic: str, data: bytes, log_ns: int, publish_ns: int, seq: int) -> None:
        heapq.heappush(self._heap, (log_ns, self._count, topic, data, publish_ns, seq))
        self._count += 1

    def release(self, watermark_ns: float = float('inf')) -> int:
        """Write every held message with a log time up to `watermark_ns`; how many."""
        heap = self._heap
        written = 0
        while heap and heap[0][0] <= watermark_ns:
            log_ns, _, topic, data, publish_ns, seq = heapq.heappop(heap)
            if log_ns < self.last_ns:
                log_ns = self.last_ns
                self.late += 1
            self._write(topic, data, log_ns, publish_ns, seq)
            self.last_ns = log_ns
            written += 1
        return written


# --- reading back and recovering ---------------------------------------------------------


def is_complete_mcap(path: Union[str, 'os.PathLike[str]']) -> bool:
    """Return True if the MCAP file ends with a footer and the closing magic."""
    with open(path, 'rb') as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < 8 + 37:
            return False
        f.seek(size - 37)
        tail = f.read(37)
    return tail[:9] == _FOOTER_PREFIX and tail[-8:] == MCAP_MAGIC


def recover(path: Union[str, 'os.PathLike[str]'], left_out: Optional[list] = None) -> bool:
    """Make a bag whose recording was killed complete again, like `ros2 bag reindex`.

    Every message of every intact chunk of the MCAP file (`mcap_salvage.read_mcap`: a
    damaged chunk costs itself, not the rest) is rewritten, in log-time order, into a new
    file with summary and footer, which then replaces the old one, and
    metadata.yaml is rewritten to match. Returns False, changing nothing, if the file was
    already complete.

    :param left_out: if given, gets a `mcap_salvage.Skipped` for each part of the file
        that did not read back (a damaged chunk, the cut).
    """
    bag = Path(path)
    names: List[str] = []
    metadata_path = bag / METADATA_FILE
    if metadata_path.exists():
        info = _load_yaml(metadata_path.read_text(encoding='utf-8'))
        names = list(info['rosbag2_bagfile_information']['relative_file_paths'])
    if not names:
        names = sorted(p.name for p in bag.glob('*.mcap'))
    if len(names) != 1:
        raise ValueError(f'{bag} must hold exactly one MCAP file, found {names}')
    source = bag / names[0]
    if is_complete_mcap(source):
        return False
    staging = bag / '.recovering'
    if staging.exists():
        for leftover in staging.iterdir():
            leftover.unlink()
        staging.rmdir()
    found = read_mcap(source)
    if left_out is not None:
        left_out.extend(found.skipped)
    with Rosbag2Writer(staging, file_name=source.name, flush_interval=None) as writer:
        for channel in sorted(found.channels.values(), key=lambda c: c.id):
            schema = found.schemas.get(channel.schema_id)
            profiles = _load_yaml(channel.metadata.get('offered_qos_profiles', '') or '[]')
            writer.add_topic(
                channel.topic,
                schema.name if schema else '',
                schema.data.decode() if schema else '',
                profiles or (),
                channel.metadata.get('topic_type_hash', ''),
                serialization_format=channel.message_encoding)
        topic_of_channel = {c.id: c.topic for c in found.channels.values()}
        # Bags of older recorders hold their messages out of log-time order; the stable
        # sort keeps file order among equal log times.
        for record in sorted((m for m in found.messages if m.channel_id in topic_of_channel),
                             key=lambda m: m.log_time):
            writer.write(topic_of_channel[record.channel_id], record.data, record.log_time,
                         record.publish_time, record.sequence)
    os.replace(staging / source.name, source)
    os.replace(staging / METADATA_FILE, metadata_path)
    staging.rmdir()
    # A kill between writing the temporary metadata file and renaming it leaves it behind.
    (bag / (METADATA_FILE + '.tmp')).unlink(missing_ok=True)
    return True

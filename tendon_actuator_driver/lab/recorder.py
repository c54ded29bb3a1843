"""Record topics into a rosbag2 bag (MCAP) from rclpy, without rosbag2.

    recorder [TOPIC ...] [-a] [-o DIR] [--duration S] [--chunk-size BYTES] ...

With no topic named, records every topic of type tendon_actuator_msgs/msg/ActuatorState,
each such topic's sibling `tension_command` topic, and /diagnostics, and keeps looking
for new ones while it runs. Subscriptions are raw: the CDR bytes go from the middleware
into the bag unchanged, with the middleware's reception time as log time and the
publisher's source time as publish time. Each topic is subscribed once a publisher
offers it, with a QoS that matches every publisher (rosbag2's rule), and the offered QoS
profiles are recorded. SIGINT or SIGTERM finishes the bag; see
tendon_actuator_driver.lab.bag for what survives a SIGKILL.

The hot path: rclpy's executor costs about 100 us of Python per message it dispatches,
which at 8 x 500 Hz is nearly half a core. The subscriptions are therefore kept out of the
executor (`DrainedCallbackGroup`) and a timer takes every waiting message in one go
every few milliseconds, about 30 us per message including the middleware's own work.

The bag format lives in tendon_actuator_driver.lab.bag; this module is the ROS glue.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from typing import Any, Dict, Iterable, List, Optional, Sequence, Set, Tuple

import rclpy
import rclpy.logging
from rclpy.callback_groups import CallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
)
from rclpy.task import Future
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rclpy.utilities import remove_ros_args

from .bag import (
    Rosbag2Writer, default_bag_name, message_definition, recover, type_description_hash,
)
from ..runtime.signals import ignore_signals, stop_on_signal

STATE_TYPE = 'tendon_actuator_msgs/msg/ActuatorState'
"""Type whose topics are recorded by default."""

COMMAND_TOPIC = 'tension_command'
"""Last name component of an actuator's command topic, beside its state topic."""

DIAGNOSTICS_TOPIC = '/diagnostics'

_UINT32 = 0xFFFFFFFF


def qos_profile_to_dict(qos: QoSProfile) -> Dict[str, Any]:
    """Return one offered QoS profile the way rosbag2 version 9 writes it."""
    def duration(value: Any) -> Dict[str, int]:
        nanoseconds = int(value.nanoseconds)
        return {'sec': nanoseconds // 1_000_000_000, 'nsec': nanoseconds % 1_000_000_000}

    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': duration(qos.deadline),
        'lifespan': duration(qos.lifespan),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': duration(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def request_qos(offers: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """Return a subscription QoS compatible with every offer (rosbag2's adapt_request_to_offers).

    Reliable only if every publisher is, transient-local only if every publisher is; the
    history is keep-last with `depth` so that bursts wait in the middleware, not dropped.
    """
    reliable = bool(offers) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    latched = bool(offers) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def command_topic_of(state_topic: str) -> str:
    """Return the command topic beside a state topic: /a/b/state -> /a/b/tension_command."""
    namespace = state_topic.rsplit('/', 1)[0]
    return f'{namespace}/{COMMAND_TOPIC}'


def import_message_type(type_name: str) -> Any:
    """Import the Python class of 'pkg/msg/Type' (raises ImportError/AttributeError)."""
    package, namespace, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def _hash_of(type_name: str, publishers: Iterable[TopicEndpointInfo]) -> str:
    for info in publishers:
        value = str(info.topic_type_hash)
        if value.startswith('RIHS01_') and value[len('RIHS01_'):].strip('0'):
            return value
    return type_description_hash(type_name)


class DrainedCallbackGroup(CallbackGroup):
    """A callback group no executor ever runs: its subscriptions are drained by hand.

    rclpy's executors leave out of their wait sets every entity whose group says it cannot
    execute, so these subscriptions cost the executor nothing; the recorder takes their
    messages in batches from a timer instead of one executor cycle per message.
    """

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


def _never_called(message: bytes) -> None:
    raise AssertionError('a drained subscription was executed')  # pragma: no cover


class RecorderNode(Node):
    """Subscribes raw to the selected topics and writes every message into a bag writer.

    The subscriptions sit in a `DrainedCallbackGroup`: a timer every `poll_interval`
    takes whatever each one holds and writes it, with the middleware's reception time
    as log time, the publisher's source time as publish time and its sequence number.
    Between two polls messages wait in the middleware's history (`queue_depth` per topic).

    :param writer: an open Rosbag2Writer; the node writes to it but does not close it.
    :param topics: topics to record; empty for the default selection (every topic of
        `state_type`, their `tension_command` siblings, /diagnostics).
    :param record_all: record every topic except hidden ones.
    :param queue_depth: subscription history depth: how many messages per topic may wait
        between two polls before the oldest is lost.
    :param poll_interval: how often the subscriptions are drained (s).
    :param discovery_interval: how often to look for new topics (s).
    :param duration: stop after this many seconds (`done` completes); None runs until
        shut down.
    """

    def __init__(
        self,
        writer: Rosbag2Writer,
        *,
        topics: Sequence[str] = (),
        state_type: str = STATE_TYPE,
        record_all: bool = False,
        queue_depth: int = 1000,
        poll_interval: float = 0.005,
        discovery_interval: float = 1.0,
        flush_check_interval: float = 0.25,
        duration: Optional[float] = None,
        **node_kwargs: Any,
    ) -> None:
        # No parameter services: the configuration is the command line.
        node_kwargs.setdefault('start_parameter_services', False)
        super().__init__('recorder', **node_kwargs)
        if queue_depth < 1:
            raise ValueError(f'queue_depth must be at least 1, got {queue_depth}')
        if poll_interval <= 0:
            raise ValueError(f'poll_interval must be positive, got {poll_interval}')
        self._writer = writer
        self._topics = {self.resolve_topic_name(t) for t in topics}
        self._state_type = state_type
        self._record_all = record_all
        self._queue_depth = queue_depth
        self._drained = DrainedCallbackGroup()
        self._sources: List[Tuple[str, Any]] = []  # (topic, subscription), in order added
        self._subscribed: Set[str] = set()
        self._rejected: Set[str] = set()
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.done = Future()
        """Completes when the requested duration has passed."""
        self._poll_timer = self.create_timer(poll_interval, self.drain)
        self._discovery_timer = self.create_timer(discovery_interval, self.discover)
        self._flush_timer = self.create_timer(flush_check_interval, self._flush_callback)
        self._stop_timer = (
            self.create_timer(duration, self._duration_callback) if duration else None)
        self.discover()

    @property
    def recorded_topics(self) -> List[str]:
        return sorted(self._subscribed)

    def _selected(self, name: str, state_topics: Set[str], command_topics: Set[str]) -> bool:
        if self._record_all:
            return not any(part.startswith('_') for part in name.split('/'))
        if self._topics:
            return name in self._topics
        return name in state_topics or name in command_topics or name == DIAGNOSTICS_TOPIC

    def discover(self) -> None:
        """Subscribe to every selected topic that has appeared since the last look."""
        names_and_types = self.get_topic_names_and_types()
        state_topics = {n for n, types in names_and_types if self._state_type in types}
        command_topics = {command_topic_of(n) for n in state_topics}
        for name, types in names_and_types:
            if name in self._subscribed or name in self._rejected:
                continue
            if not self._selected(name, state_topics, command_topics):
                continue
            if len(types) != 1:
                self.get_logger().warning(
                    f'not recording {name}: it carries several types ({", ".join(types)})')
                self._rejected.add(name)
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if publishers:  # the offered QoS is only known once somebody publishes
                self._subscribe(name, types[0], publishers)

    def _subscribe(self, name: str, type_name: str, publishers: List[TopicEndpointInfo]) -> None:
        try:
            msg_type = import_message_type(type_name)
        except (ImportError, AttributeError, ValueError) as error:
            self.get_logger().error(
                f'not recording {name}: type {type_name} is not installed for Python ({error});'
                ' build and source its interface package')
            self._rejected.add(name)
            return
        offers = [p.qos_profile for p in publishers]
        definition = message_definition(type_name)
        if not definition:
            self.get_logger().warning(
                f'no .msg/.idl definition of {type_name} found under the ament prefixes;'
                f' {name} is recorded without a schema')
        self._writer.add_topic(
            name, type_name, definition, [qos_profile_to_dict(q) for q in offers],
            _hash_of(type_name, publishers))
        subscription = self.create_subscription(
            msg_type, name, _never_called, request_qos(offers, self._queue_depth),
            callback_group=self._drained, raw=True)
        self._sources.append((name, subscription))
        self._subscribed.add(name)
        self.get_logger().info(f'recording {name} ({type_name})')

    def drain(self) -> int:
        """Write every message waiting in the subscriptions; return how many there were.

        At most `queue_depth` per topic per call, so that one busy topic cannot hold the
        others back.
        """
        write = self._writer.write
        time_ns = self.get_clock().now if self._use_sim_time else None
        count = 0
        for topic, subscription in self._sources:
            handle = subscription.handle
            msg_type = subscription.msg_type
            # What rclpy's executors do to run a subscription, minus the coroutine per
            # message: take the serialized message and its rmw message info.
            with handle:
                for _ in range(self._queue_depth):
                    taken = handle.take_message(msg_type, True)
                    if taken is None:
                        break
                    data, info = taken
                    if time_ns is None:
                        log_time = info['received_timestamp'] or time.time_ns()
                        publish_time = info['source_timestamp']
                    else:  # use_sim_time: the node's clock, as rosbag2 does
                        log_time = publish_time = time_ns().nanoseconds
                    sequence = (info['publication_sequence_number'] or 0) & _UINT32
                    write(topic, data, log_time, publish_time, sequence)
                    count += 1
        return count

    def _flush_callback(self) -> None:
        self._writer.flush_if_due()

    def _duration_callback(self) -> None:
        if self._stop_timer is not None:
            self._stop_timer.cancel()
        if not self.done.done():
            self.done.set_result(True)


class _StopSignals:
    """Turns SIGINT/SIGTERM into a flag instead of a KeyboardInterrupt.

    rclpy's own handlers (installed by rclpy.init for the default context) shut the
    context down, which ends the spin, and then call the Python handler found here. With
    Python's default SIGINT handler that would raise KeyboardInterrupt wherever the main
    thread happens to be, possibly half-way through writing a chunk; this handler only
    records that the signal came.
    """

    def __init__(self) -> None:
        self.received: Optional[int] = None
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._handler)

    def _handler(self, signum: int, frame: object) -> None:
        self.received = signum


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='recorder', description=__doc__.split('\n\n')[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument(
        'topics', nargs='*', metavar='TOPIC',
        help='topics to record; default: every actuator state topic, its tension_command'
             ' sibling, and /diagnostics')
    parser.add_argument('-a', '--all', action='store_true', help='record every topic')
    parser.add_argument(
        '-o', '--output', help='bag directory to create (default: rosbag2_YYYY_MM_DD-HH_MM_SS)')
    parser.add_argument('--duration', type=float, help='stop after this many seconds')
    parser.add_argument(
        '--chunk-size', type=int, default=256 * 1024,
        help='bytes per MCAP chunk; a SIGKILL loses at most the chunk being filled')
    parser.add_argument(
        '--flush-interval', type=float, default=1.0,
        help='longest time (s) a message waits in an unwritten chunk')
    parser.add_argument('--compression', choices=('none', 'lz4', 'zstd'), default='none')
    parser.add_argument(
        '--fsync', action='store_true', help='fsync each chunk (survives power loss)')
    parser.add_argument(
        '--queue-depth', type=int, default=1000,
        help='messages per topic that may wait in the middleware between two polls')
    parser.add_argument(
        '--poll-interval', type=float, default=0.005,
        help='seconds between two takes of every waiting message')
    parser.add_argument(
        '--discovery-interval', type=float, default=1.0, help='seconds between topic scans')
    parser.add_argument(
        '--state-type', default=STATE_TYPE, help='type of the state topics to discover')
    parser.add_argument(
        '--recover', metavar='BAG',
        help='make a bag cut short by a crash complete again, then exit')
    return parser.parse_args(list(argv))


def main(argv: Optional[List[str]] = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    options = parse_args(remove_ros_args(argv)[1:])
    if options.recover:
        changed = recover(options.recover)
        print(f'{options.recover}: {"recovered" if changed else "already complete"}')
        return
    stop = _StopSignals()
    try:
        writer = Rosbag2Writer(
            options.output or default_bag_name(), chunk_size=options.chunk_size,
            flush_interval=options.flush_interval, compression=options.compression,
            fsync=options.fsync)
    except (OSError, ValueError) as error:
        sys.exit(f'recorder: {error}')
    node: Optional[RecorderNode] = None
    try:
        rclpy.init(args=argv)
        with stop_on_signal():
            node = RecorderNode(
                writer, topics=options.topics, state_type=options.state_type,
                record_all=options.all, queue_depth=options.queue_depth,
                poll_interval=options.poll_interval,
                discovery_interval=options.discovery_interval, duration=options.duration)
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            if stop.received is None:
                executor.spin_until_future_complete(node.done)
    finally:
        ignore_signals()  # a second signal must not cut the bag's closing short
        try:
            if node is not None:
                try:
                    node.drain()  # what the subscriptions had already received
                finally:
                    node.destroy_node()
        finally:
            writer.close()
            counts = ', '.join(f'{t}: {n}' for t, n in writer.topic_message_counts().items())
            rclpy.logging.get_logger('recorder').info(
                f'closed {writer.path}: {writer.message_count} messages'
                f' ({counts or "no topics"})')
            rclpy.try_shutdown()


if __name__ == '__main__':
    main()

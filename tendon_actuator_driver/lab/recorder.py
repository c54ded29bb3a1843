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
import json
import signal
import sys
import time
from typing import Any, Dict, Iterable, List, Optional, Sequence, Set, Tuple

import rclpy
import rclpy.logging
from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import (
    EventHandler, QoSSubscriptionEventType, UnsupportedEventTypeError,
)
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
)
from rclpy.task import Future
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rclpy.utilities import remove_ros_args

from .bag import (  # LogTimeMerge: re-exported, part of the recorder's story
    LogTimeMerge, Rosbag2Writer, default_bag_name, message_definition, recover,
    type_description_hash,
)
from ..runtime.signals import ignore_signals, stop_on_signal

STATE_TYPE = 'tendon_actuator_msgs/msg/ActuatorState'
"""Type whose topics are recorded by default."""

COMMAND_TOPIC = 'tension_command'
"""Last name component of an actuator's command topic, beside its state topic."""

DIAGNOSTICS_TOPIC = '/diagnostics'

DROPPED_KEY = 'recorder.dropped_messages'
"""Key of the metadata's custom data: messages lost per topic, a JSON (and YAML) map."""

LATE_KEY = 'recorder.late_messages'
"""Key of the metadata's custom data: messages whose log time was moved up to keep order."""

_UINT32 = 0xFFFFFFFF
_UNKNOWN_SEQUENCE = 2 ** 63  # rmw's "unsupported" sequence number is 2**64 - 1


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


def _never_called(message: Any) -> None:
    raise AssertionError('a drained entity was executed')  # pragma: no cover


class _PolledEvent(EventHandler):
    """A QoS event read when asked (`poll`) instead of waited on by an executor."""

    def poll(self) -> Any:
        """Return the event's current status (e.g. total counts), or None."""
        self._ready_to_take_data = True
        return self.take_data()


class RecorderNode(Node):
    """Subscribes raw to the selected topics and writes every message into a bag writer.

    The subscriptions sit in a `DrainedCallbackGroup`: a timer every `poll_interval`
    takes whatever each one holds, with the middleware's reception time as log time,
    the publisher's source time as publish time and its sequence number, and writes it
    in log-time order through a `LogTimeMerge`. Between two polls messages wait in the
    middleware's history (`queue_depth` per topic).

    Losses are counted per topic two ways: gaps in the publisher's sequence numbers
    (exact while a topic has one publisher) and the middleware's message-lost events.
    `dropped()` gives the larger of the two per topic; a diagnostics status on
    /diagnostics says it while recording, every `diagnostics_period`.

    :param writer: an open Rosbag2Writer; the node writes to it but does not close it.
    :param topics: topics to record; empty for the default selection (every topic of
        `state_type`, their `tension_command` siblings, /diagnostics).
    :param record_all: record every topic except hidden ones.
    :param queue_depth: subscription history depth: how many messages per topic may wait
        between two polls before the oldest is lost.
    :param poll_interval: how often the subscriptions are drained (s).
    :param discovery_interval: how often to look for new topics (s); rosbag2 looks
        every 100 ms.
    :param flush_check_interval: how often to write out a chunk that has waited its
        flush interval when no message comes to do it (s).
    :param merge_margin: how long a message is held back for an earlier one still on
        its way through the middleware (s).
    :param diagnostics_period: how often the recorder's status goes on /diagnostics (s);
        0 publishes none.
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
        discovery_interval: float = 0.1,
        flush_check_interval: float = 0.05,
        merge_margin: float = 0.02,
        diagnostics_period: float = 1.0,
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
        if merge_margin < 0:
            raise ValueError(f'merge_margin must not be negative, got {merge_margin}')
        self._writer = writer
        self._merge = LogTimeMerge(writer.write)
        self._merge_margin_ns = int(merge_margin * 1e9)
        self._topics = {self.resolve_topic_name(t) for t in topics}
        self._state_type = state_type
        self._record_all = record_all
        self._queue_depth = queue_depth
        self._drained = DrainedCallbackGroup()
        self._sources: List[Tuple[str, Any]] = []  # (topic, subscription), in order added
        self._subscribed: Set[str] = set()
        self._rejected: Set[str] = set()
        self._publisher_counts: Dict[str, int] = {}
        self._last_sequence: Dict[str, int] = {}
        self._sequence_gaps: Dict[str, int] = {}
        self._middleware_lost: Dict[str, int] = {}
        self._lost_events: List[Tuple[str, '_PolledEvent']] = []
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.done = Future()
        """Completes when the requested duration has passed."""
        self._poll_timer = self.create_timer(poll_interval, self.drain)
        self._discovery_timer = self.create_timer(discovery_interval, self.discover)
        self._flush_timer = self.create_timer(flush_check_interval, self._flush_callback)
        self._stop_timer = (
            self.create_timer(duration, self._duration_callback) if duration else None)
        self._diagnostics = None
        if diagnostics_period > 0:
            from diagnostic_msgs.msg import DiagnosticArray
            self._diagnostics = self.create_publisher(
                DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
            self._diagnostics_timer = self.create_timer(
                diagnostics_period, self.publish_diagnostics)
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
        self._watch_message_lost(name, subscription)
        self._sources.append((name, subscription))
        self._subscribed.add(name)
        self._publisher_counts[name] = 0  # read at each drain
        self._sequence_gaps[name] = self._middleware_lost[name] = 0
        self.get_logger().info(f'recording {name} ({type_name})')

    def _watch_message_lost(self, name: str, subscription: Any) -> None:
        """Make the middleware's message-lost count of a subscription readable.

        The event sits in the drained group, out of the executor's wait set (waiting on
        one per topic cost ~30 % of a core at 8 x 500 Hz); `_poll_message_lost` reads
        the counts with the diagnostics instead.
        """
        try:
            handler = _PolledEvent(
                callback_group=self._drained, callback=_never_called,
                event_type=QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST,
                parent_impl=subscription.handle)
        except UnsupportedEventTypeError:
            return  # a middleware without the event: sequence gaps only
        subscription.event_handlers.append(handler)  # destroyed with the subscription
        self.add_waitable(handler)
        self._lost_events.append((name, handler))

    def _poll_message_lost(self) -> None:
        for name, handler in self._lost_events:
            status = handler.poll()
            if status is not None:
                self._middleware_lost[name] = int(status.total_count)

    def drain(self) -> int:
        """Take every message waiting in the subscriptions; return how many there were.

        At most `queue_depth` per topic per call, so that one busy topic cannot hold the
        others back. What was taken is written in log-time order, up to the time this
        call started less the merge margin; the rest waits for the next call.
        """
        push = self._merge.push
        time_ns = self.get_clock().now if self._use_sim_time else None
        # Whatever the middleware received before now is taken below, or was before.
        watermark = time.time_ns() - self._merge_margin_ns
        count = 0
        for topic, subscription in self._sources:
            handle = subscription.handle
            msg_type = subscription.msg_type
            # Sequence numbers are one publisher's: compare them only while the topic
            # has one, and start afresh when the number of publishers changes.
            publishers = subscription.get_publisher_count()
            one_publisher = publishers == 1 == self._publisher_counts[topic]
            if publishers != self._publisher_counts[topic]:
                self._publisher_counts[topic] = publishers
                self._last_sequence[topic] = -1
            last_sequence = self._last_sequence.get(topic, -1)
            gaps = 0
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
                    sequence = info['publication_sequence_number'] or 0
                    if one_publisher and 0 <= last_sequence < sequence < _UNKNOWN_SEQUENCE:
                        gaps += sequence - last_sequence - 1
                    last_sequence = sequence
                    push(topic, data, log_time, publish_time, sequence & _UINT32)
                    count += 1
                else:  # more may wait, received before the last one taken
                    if time_ns is None:
                        watermark = min(watermark, log_time)
            self._last_sequence[topic] = last_sequence
            if gaps:
                self._sequence_gaps[topic] += gaps
        self._merge.release(float('inf') if time_ns is not None else watermark)
        return count

    def finish(self) -> None:
        """Take what the subscriptions hold and write everything held back; at closing."""
        self.drain()
        self._merge.release()

    def dropped(self) -> Dict[str, int]:
        """Messages lost so far per recorded topic (see the class docstring)."""
        self._poll_message_lost()
        return {t: max(self._sequence_gaps.get(t, 0), self._middleware_lost.get(t, 0))
                for t, _ in self._sources}

    @property
    def late(self) -> int:
        """Messages that came after later ones were written (their log time moved up)."""
        return self._merge.late

    def publish_diagnostics(self) -> None:
        """Publish the recorder's status: WARN once a topic lost a message."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        if self._diagnostics is None:
            return
        dropped = self.dropped()
        counts = self._writer.topic_message_counts()
        total = sum(dropped.values())
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if total else DiagnosticStatus.OK,
            name=f'{self.get_name()}: {self._writer.path.name}',
            hardware_id=self.get_fully_qualified_name(),
            message=(f'{total} messages dropped' if total else 'recording, no drops'),
            values=[KeyValue(key='bag', value=str(self._writer.path)),
                    KeyValue(key='messages', value=str(self._writer.message_count))]
            + [KeyValue(key=f'{t} recorded', value=str(counts.get(t, 0))) for t in dropped]
            + [KeyValue(key=f'{t} dropped', value=str(n)) for t, n in dropped.items()])
        self._writer.set_custom_data(DROPPED_KEY, _counts_text(dropped))
        self._writer.set_custom_data(LATE_KEY, str(self.late))
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)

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
    parser = argparse.ArgumentParser(prog='recorder', description=__doc__.split('\n\n')[0])
    parser.add_argument(
        'topics', nargs='*', metavar='TOPIC',
        help='topics to record (default: every actuator state topic, its tension_command'
             ' sibling, and /diagnostics)')
    parser.add_argument('-a', '--all', action='store_true', help='record every topic')
    parser.add_argument(
        '-o', '--output', help='bag directory to create (default: rosbag2_YYYY_MM_DD-HH_MM_SS)')
    parser.add_argument(
        '--duration', type=float, help='stop after this many seconds (default: run until'
                                       ' SIGINT or SIGTERM)')
    parser.add_argument(
        '--chunk-size', type=int, default=256 * 1024,
        help='bytes per MCAP chunk; a SIGKILL loses at most the chunk being filled'
             ' (default: %(default)s)')
    parser.add_argument(
        '--flush-interval', type=float, default=0.5,
        help='longest time (s) a message waits in an unwritten chunk (default: %(default)s)')
    parser.add_argument('--compression', choices=('none', 'lz4', 'zstd'), default='none',
                        help='chunk compression (default: %(default)s)')
    parser.add_argument(
        '--fsync', action='store_true', help='fsync each chunk (survives power loss)')
    parser.add_argument(
        '--queue-depth', type=int, default=1000,
        help='messages per topic that may wait in the middleware between two polls'
             ' (default: %(default)s)')
    parser.add_argument(
        '--poll-interval', type=float, default=0.005,
        help='seconds between two takes of every waiting message (default: %(default)s)')
    parser.add_argument(
        '--discovery-interval', type=float, default=0.1,
        help='seconds between topic scans (default: %(default)s)')
    parser.add_argument(
        '--diagnostics-period', type=float, default=1.0,
        help='seconds between two recorder statuses on /diagnostics; 0: none'
             ' (default: %(default)s)')
    parser.add_argument(
        '--state-type', default=STATE_TYPE,
        help='type of the state topics to discover (default: %(default)s)')
    parser.add_argument(
        '--recover', metavar='BAG',
        help='make a bag cut short by a crash complete again, then exit')
    return parser.parse_args(list(argv))


def _counts_text(counts: Dict[str, int]) -> str:
    return json.dumps(counts, separators=(', ', ': '))


def closing_line(writer: Rosbag2Writer, dropped: Dict[str, int], late: int) -> str:
    """Return the recorder's last log line: messages written and lost, per topic."""
    counts = writer.topic_message_counts()
    per_topic = ', '.join(
        f'{t}: {n}' + (f' ({dropped[t]} dropped)' if dropped.get(t) else '')
        for t, n in counts.items())
    total = sum(dropped.values())
    return (f'closed {writer.path}: {writer.message_count} messages, {total} dropped'
            + (f', {late} late' if late else '') + f' ({per_topic or "no topics"})')


def main(argv: Optional[List[str]] = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    options = parse_args(remove_ros_args(argv)[1:])
    if options.recover:
        left_out: List[Any] = []
        changed = recover(options.recover, left_out)
        print(f'{options.recover}: {"recovered" if changed else "already complete"}'
              + ''.join(f'; left out {p.length} bytes at byte {p.offset} ({p.reason})'
                        for p in left_out))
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
    logger = rclpy.logging.get_logger('recorder')
    dropped: Dict[str, int] = {}
    late = 0
    try:
        rclpy.init(args=argv)
        with stop_on_signal():
            node = RecorderNode(
                writer, topics=options.topics, state_type=options.state_type,
                record_all=options.all, queue_depth=options.queue_depth,
                poll_interval=options.poll_interval,
                discovery_interval=options.discovery_interval,
                diagnostics_period=options.diagnostics_period, duration=options.duration)
            logger = node.get_logger()  # the node's name, remapped or not
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            if stop.received is None:
                executor.spin_until_future_complete(node.done)
    finally:
        ignore_signals()  # a second signal must not cut the bag's closing short
        try:
            if node is not None:
                try:
                    node.finish()  # what the subscriptions had already received
                    dropped, late = node.dropped(), node.late
                finally:
                    node.destroy_node()
        finally:
            writer.set_custom_data(DROPPED_KEY, _counts_text(dropped))
            writer.set_custom_data(LATE_KEY, str(late))
            writer.close()
            logger.info(closing_line(writer, dropped, late))
            rclpy.try_shutdown()


if __name__ == '__main__':
    main()

"""Tension commands in: their own small hidden node and executor thread.

The command subscriptions of an `ActuatorNode` live here, apart from its services, so
that a setpoint never waits behind a service call. See `CommandIntake`.
"""

from __future__ import annotations

from collections import deque, OrderedDict
import math
import threading
import time
import traceback
from typing import Any, Callable, Deque, Dict, List, Optional, Tuple

import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import HIDDEN_NODE_PREFIX, Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import sample_take
from .command_age import CommandTime, PublisherClock


#: Commands from reliable publishers (`ros2 topic pub`, a default-QoS publisher): only
#: the newest matters, and DDS resends it until it is in, so neither a one-shot setpoint
#: nor the last of a burst is lost. A reliable reader matches reliable writers only.
COMMAND_QOS_RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                  reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.VOLATILE)

#: Commands from best-effort publishers (sensor-data QoS streams): only the newest
#: matters. A best-effort reader matches every writer, so a reliable writer's messages
#: arrive here as well as on COMMAND_QOS_RELIABLE; `CommandIntake` delivers them once.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)

#: Publishers remembered per topic (the least recently heard is forgotten first): every
#: `ros2 topic pub --once` is a publisher of its own.
PUBLISHERS_KEPT = 64
#: Sequence numbers remembered per publisher, to tell a copy from an overtaken message.
_RECENT = 8
#: A dropped command or a publisher's clock this recent (s, steady) shows in diagnostics.
RECENT_S = 10.0

#: What a command callback is given: the message, and when and by whom it was sent and
#: received (`CommandTime`).
CommandCallback = Callable[[Any, CommandTime], None]


class _Publisher:
    """What the intake remembers of one publisher of a topic."""

    __slots__ = ('gid', 'last', 'recent', 'offset_ns', 'heard', 'clock')

    def __init__(self, gid: str) -> None:
        self.gid = gid
        self.last = -1  # its newest sequence number delivered
        self.recent: Deque[int] = deque(maxlen=_RECENT)
        self.offset_ns = 0  # source timestamp - receipt, of its latest message
        self.heard = 0.0  # steady time of its latest message
        self.clock = PublisherClock()


class _CommandStream:
    """One command topic's two subscriptions merged: each publisher's messages once, in order.

    A sample is known by its publisher's GID and that publisher's sequence number; a
    reliable publisher's samples come in on both subscriptions, and the second copy is
    dropped silently (`copies`). A sample older than one already delivered from the same
    publisher (overtaken on the other subscription) is dropped, counted (`dropped`) and
    logged with its publisher. Publishers are never compared with one another: whatever
    their clocks say, each one's newest message is delivered when it arrives. Both
    subscriptions are served by the intake's one thread, so this needs no lock.
    """

    def __init__(self, topic: str, callback: CommandCallback,
                 on_drop: Optional[Callable[[str], None]] = None) -> None:
        self.topic = topic
        self._callback = callback
        self._on_drop = on_drop
        self._publishers: 'OrderedDict[str, _Publisher]' = OrderedDict()
        self._seen: Deque[Tuple[int, Optional[int]]] = deque(maxlen=_RECENT)  # no GID
        self.delivered = 0
        self.copies = 0  # the same message again, from the other subscription
        self.dropped = 0  # older than its publisher's last delivered: overtaken
        self.last_dropped = ''  # the publisher of the latest dropped message, and why
        self.dropped_at = -math.inf  # steady time of the latest drop

    def publishers(self):
        """The publishers remembered, least recently heard first."""
        return list(self._publishers.values())

    def receive(self, msg, info: Dict[str, Any]) -> None:
        """A subscription's callback: the message and its info (rclpy's MessageInfo dict)."""
        source = info.get('source_timestamp') or 0
        received = info.get('received_timestamp') or 0
        seq = info.get('publication_sequence_number')
        gid = info.get('publisher_gid')
        gid = gid.hex() if gid else ''
        ahead_seen = 0
        if gid and seq is not None:
            pub = self._publishers.pop(gid, None) or _Publisher(gid)
            self._publishers[gid] = pub  # the most recently heard goes last
            while len(self._publishers) > PUBLISHERS_KEPT:
                self._publishers.popitem(last=False)
            pub.heard = time.monotonic()
            if source and received:
                pub.offset_ns = source - received
            ahead_seen = pub.clock.observe(source, received, pub.heard)
            if seq in pub.recent:
                self.copies += 1
                return
            pub.recent.append(seq)
            if seq < pub.last:
                self._drop(f'publisher {gid}: its message #{seq} came after its #{pub.last}')
                return
            pub.last = seq
        elif source:  # no GID (another middleware): an exact copy is all it can tell
            key = (source, seq)
            if key in self._seen:
                self.copies += 1
                return
            self._seen.append(key)
        self.delivered += 1
        self._callback(msg, CommandTime(source, received, gid, self.topic,
                                        ahead_seen_ns=ahead_seen))

    def _drop(self, why: str) -> None:
        self.dropped += 1
        self.last_dropped = why
        self.dropped_at = time.monotonic()
        if self._on_drop is not None:
            self._on_drop(f'{self.topic}: dropped a command of {why} (overtaken)')


def stamp_ns(stamp, clock) -> int:
    """A header stamp (builtin_interfaces/Time) in ns on the system clock's time line.

    `clock` is the node's: on simulated time the stamp is moved by the system clock's
    lead over it. 0 stays 0 (unstamped).
    """
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    if ns and clock.ros_time_is_active:
        ns += time.time_ns() - clock.now().nanoseconds
    return ns


class CommandIntake:
    """The tension commands' own small node, spun by its own executor thread.

    A setpoint's way from DDS to the control loop is the driver's latency. rclpy's
    MultiThreadedExecutor, which the node needs so that a slow service (a calibration
    sweep, a tare) never blocks an emergency stop, adds 0.5-5 ms to it here (p50-p90)
    against 0.2-0.4 ms for a SingleThreadedExecutor over a wait set of a few
    subscriptions. So the command subscriptions live here, on a hidden node (its name
    starts with '_', as tf2_ros's listener node does) in the parent's namespace. It takes
    no global arguments: the parent resolves each topic, remaps included, and this node
    subscribes to the result, so a remap or namespace given to the parent applies.

    Each topic is subscribed twice, reliable (COMMAND_QOS_RELIABLE) and best effort
    (COMMAND_QOS), both keep last 1, so that every publisher matches and a reliable one
    gets its newest setpoint through. A message that arrives on both is delivered once:
    see `_CommandStream`. The subscriptions are `sample_take.InfoSubscription`s, which
    tell each sample's publisher (GID) and log nothing for the publishers that only the
    other subscription of the pair can take.
    """

    def __init__(self, parent: Node) -> None:
        self._parent = parent
        # No type description service: nobody needs one from a node that only subscribes
        # (a publisher's node describes the type), and in Jazzy each one left about 100 kB
        # behind when its node was destroyed, on every configure/cleanup cycle.
        self.node = rclpy.create_node(
            f'{HIDDEN_NODE_PREFIX}{parent.get_name()}_commands',
            namespace=parent.get_namespace(),
            context=parent.context, use_global_arguments=False, enable_rosout=False,
            start_parameter_services=False,
            parameter_overrides=[Parameter('start_type_description_service', value=False)])
        self._executor = SingleThreadedExecutor(context=parent.context)
        self._executor.add_node(self.node)
        self.streams: List[_CommandStream] = []
        self._subscriptions: List[sample_take.InfoSubscription] = []
        # close() sets the event, then triggers the guard: its (empty) callback is work for
        # spin_once(), which then returns, and the thread sees the event. A trigger stays
        # pending until a wait takes it, so one that comes between the thread's look at
        # the event and its wait still ends the wait. (Jazzy's Executor.shutdown() does not
        # wait for a spinning thread, and destroys the wait's guard conditions under it;
        # spin_until_future_complete() adds a done callback to the future on every wait,
        # which is a leak when the future is done only at the end.)
        self._stopping = threading.Event()
        self._wake = self.node.create_guard_condition(lambda: None)
        self._thread = threading.Thread(target=self._spin, name='command_intake',
                                        daemon=True)

    def subscribe(self, msg_type, topic: str, callback: CommandCallback) -> None:
        """Subscribe to the parent's `topic`, as the parent resolves it.

        `callback(msg, when)` gets each publisher's messages once, in order, with a
        `CommandTime`: the publisher's source timestamp and GID, and when DDS received
        the message here.
        """
        name = self._parent.resolve_topic_name(topic)
        logger = self._parent.get_logger()
        stream = _CommandStream(
            name, callback,
            on_drop=lambda line: logger.warning(line, throttle_duration_sec=1.0))
        self.streams.append(stream)
        for qos in (COMMAND_QOS_RELIABLE, COMMAND_QOS):
            if sample_take.available():
                sub = sample_take.InfoSubscription(self.node, msg_type, name, qos,
                                                   stream.receive)
                self.node.add_waitable(sub)
                self._subscriptions.append(sub)
            else:  # no publisher GID: copies are still told apart by their timestamps
                self.node.create_subscription(
                    msg_type, name, stream.receive, qos,
                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def start(self) -> None:
        """Start taking commands, once every subscription is made."""
        self._thread.start()

    def _spin(self) -> None:
        while not self._stopping.is_set() and self._parent.context.ok():
            try:
                self._executor.spin_once()
            except (ExternalShutdownException, _rclpy.RCLError):
                return  # the context went down under the wait: shutting down
            except Exception:  # noqa: B902 - one bad callback must not end the intake
                # Said loudly, and the intake goes on: a dead intake would ignore every
                # command while the node looked healthy.
                self._parent.get_logger().error(
                    f'command callback failed:\n{traceback.format_exc()}',
                    throttle_duration_sec=1.0)

    def close(self) -> None:
        """Stop taking commands: the thread stops, then the executor and the node go.

        Safe to call twice.
        """
        if self._stopping.is_set():
            return
        self._stopping.set()
        self._wake.trigger()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        self._executor.shutdown()
        for sub in self._subscriptions:
            self.node.remove_waitable(sub)
            sub.destroy()
        self._subscriptions.clear()
        self.node.destroy_node()


__all__ = ['COMMAND_QOS', 'COMMAND_QOS_RELIABLE', 'CommandCallback', 'CommandIntake',
           'PUBLISHERS_KEPT', 'RECENT_S', 'stamp_ns']

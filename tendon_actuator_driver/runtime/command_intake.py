"""Tension commands in: their own small hidden node and executor thread.

The command subscriptions of an `ActuatorNode` live here, apart from its services, so
that a setpoint never waits behind a service call. See `CommandIntake`.
"""

from __future__ import annotations

import threading
import traceback
from typing import Any, Callable, Dict, List, Optional

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import HIDDEN_NODE_PREFIX, Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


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

#: A message at most this much older (by its source timestamp, ns) than the last one
#: delivered on its topic is a copy or an overtaken message, and dropped. Older still, it
#: comes from a clock that stepped back or from another publisher's clock, and counts.
#: The two subscriptions of a topic see the same messages within a few milliseconds; a
#: clock step back by less than this loses at most this long of commands.
REORDER_WINDOW_NS = 100_000_000

#: What a command callback is given: the message, and the time the publisher sent it
#: (its source timestamp, ns since the epoch by the system clock; 0 if unknown).
CommandCallback = Callable[[Any, int], None]


class _CommandStream:
    """One command topic's two subscriptions merged: each message once, in order.

    Both subscriptions are served by the intake's one thread, so this needs no lock.
    """

    def __init__(self, topic: str, callback: CommandCallback) -> None:
        self.topic = topic
        self._callback = callback
        self._last_ns: Optional[int] = None
        self.delivered = 0
        self.dropped = 0  # copies from the other subscription, and overtaken messages

    def receive(self, msg, info: Dict[str, Any]) -> None:
        """A subscription's callback: rclpy passes the message and its MessageInfo dict."""
        sent_ns = info.get('source_timestamp') or 0
        if sent_ns:
            last = self._last_ns
            if last is not None and 0 <= last - sent_ns < REORDER_WINDOW_NS:
                self.dropped += 1
                return
            self._last_ns = sent_ns
        self.delivered += 1
        self._callback(msg, sent_ns)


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
    see `_CommandStream`.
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

        `callback(msg, sent_ns)` gets each message once, in order, with the publisher's
        source timestamp (ns since the epoch, 0 if the middleware gives none).
        """
        name = self._parent.resolve_topic_name(topic)
        stream = _CommandStream(name, callback)
        self.streams.append(stream)
        for qos in (COMMAND_QOS_RELIABLE, COMMAND_QOS):
            self.node.create_subscription(msg_type, name, stream.receive, qos)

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
        self.node.destroy_node()


__all__ = ['COMMAND_QOS', 'COMMAND_QOS_RELIABLE', 'CommandCallback', 'CommandIntake',
           'REORDER_WINDOW_NS']

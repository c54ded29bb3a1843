"""Tension commands in: their own small hidden node and executor thread.

The command subscriptions of an `ActuatorNode` live here, apart from its services, so
that a setpoint never waits behind a service call. See `CommandIntake`.
"""

from __future__ import annotations

import threading
import traceback

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import HIDDEN_NODE_PREFIX, Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future


#: Commands: only the newest matters (a stale setpoint is worth nothing), and best
#: effort matches every publisher, reliable or not.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)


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
    """

    def __init__(self, parent: Node) -> None:
        self._parent = parent
        self.node = rclpy.create_node(
            f'{HIDDEN_NODE_PREFIX}{parent.get_name()}_commands',
            namespace=parent.get_namespace(),
            context=parent.context, use_global_arguments=False, enable_rosout=False,
            start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=parent.context)
        self._executor.add_node(self.node)
        # Set by close(): the spin thread stops itself. (Jazzy's Executor.shutdown() does
        # not wait for a spinning thread, and destroys the wait's guard conditions under
        # it.)
        self._stopped = Future()
        self._thread = threading.Thread(target=self._spin, name='command_intake',
                                        daemon=True)

    def subscribe(self, msg_type, topic: str, callback) -> None:
        """Subscribe to the parent's `topic`, as the parent resolves it, with COMMAND_QOS."""
        self.node.create_subscription(msg_type, self._parent.resolve_topic_name(topic),
                                      callback, COMMAND_QOS)

    def start(self) -> None:
        """Start taking commands, once every subscription is made."""
        self._thread.start()

    def _spin(self) -> None:
        while not self._stopped.done() and self._parent.context.ok():
            try:
                self._executor.spin_until_future_complete(self._stopped)
            except (ExternalShutdownException, _rclpy.RCLError):
                return  # the context went down under the wait: shutting down
            except Exception:  # noqa: B902 - one bad callback must not end the intake
                # Said loudly, and the intake goes on: a dead intake would ignore every
                # command while the node looked healthy.
                self._parent.get_logger().error(
                    f'command callback failed:\n{traceback.format_exc()}',
                    throttle_duration_sec=1.0)

    def close(self) -> None:
        """Stop taking commands: the thread stops, then the executor and the node go."""
        self._stopped.set_result(None)  # its done callback wakes the executor
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        self._executor.shutdown()
        self.node.destroy_node()


__all__ = ['COMMAND_QOS', 'CommandIntake']

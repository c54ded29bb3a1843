"""What keeps a client from killing the node: lifecycle refusals, logged transitions, clocks.

Jazzy's rclpy lets three things through that end an `ActuatorNode`'s process or hide
why it failed, and this module closes each:

* A transition that is not available from the current state (deactivate twice,
  configure while active), asked through the standard ``change_state`` service, raises
  RCLError inside the service callback, and the executor re-raises it out of spin().
  `refuse_unavailable_transitions` answers it with ``success: false`` instead.
* An exception inside a transition callback is swallowed by rclpy (the transition
  just fails). `log_transition_exceptions` logs it with its traceback first.
* Setting ``use_sim_time`` false destroys the /clock subscription while the other
  executor thread may be building its wait set, and Jazzy's executor guards a destroyed
  subscription but not its QoS event handlers (``event_handler.add_to_wait_set``:
  ``InvalidHandle: cannot use Destroyable because destruction was requested``).
  `ClockWatchingTimeSource` subscribes to /clock without event handlers, and notes when
  /clock last arrived, for diagnostics.
"""

from __future__ import annotations

import functools
import time
import traceback
from typing import Optional, Tuple

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time_source import CLOCK_TOPIC, TimeSource
import rosgraph_msgs.msg

#: /clock older than this (s, on the steady clock) counts as missing under use_sim_time.
CLOCK_STALE_AFTER = 1.0
_LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN}


def steady_clock() -> Clock:
    """A clock for timers that must run whatever use_sim_time says (diagnostics, stores)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def refuse_unavailable_transitions(node: LifecycleNode) -> None:
    """Answer ``change_state`` requests for unavailable transitions with success false.

    The check uses the state machine's own list of transitions from the current state,
    so every valid transition is passed on unchanged to rclpy's handler.
    """
    service = node._service_change_state
    handle = service.callback

    def change_state(request, response):
        machine = node._state_machine
        wanted = request.transition
        available = machine.available_transitions
        if wanted.label:
            match = any(label == wanted.label for _, label, *_ in available)
            what = f"'{wanted.label}'"
        else:
            match = any(tid == wanted.id for tid, *_ in available)
            label = _transition_label(wanted.id)
            what = f"'{label}'" if label else f'id {wanted.id}'
        state = machine.current_state[1]
        if not match:
            names = ', '.join(sorted({label for _, label, *_ in available})) or 'none'
            node.get_logger().warning(
                f"transition {what} refused: not available in state '{state}' "
                f'(available: {names})')
            response.success = False
            return response
        try:
            return handle(request, response)
        except _rclpy.RCLError as e:  # not expected after the check: a refusal all the same
            node.get_logger().error(f"transition {what} refused in state '{state}': {e}")
            response.success = False
            return response

    service.callback = change_state


def _transition_label(transition_id: int) -> Optional[str]:
    """The label of a transition id, as lifecycle_msgs/Transition names it, or None."""
    from lifecycle_msgs.msg import Transition
    for name in dir(Transition):
        if name.startswith('TRANSITION_') and getattr(Transition, name) == transition_id:
            label = name[len('TRANSITION_'):].lower()
            return label.split('_')[-1] if label.endswith('shutdown') else label
    return None


def log_transition_exceptions(node: LifecycleNode) -> None:
    """Log an exception raised by any transition callback, with its traceback.

    The exception then goes on to rclpy as before, which fails the transition
    (ERROR: the node's on_error runs and the node goes back to unconfigured).
    """
    callbacks = node._callbacks
    for state_id, callback in list(callbacks.items()):
        callbacks[state_id] = _logged(node, callback)


def _logged(node: LifecycleNode, callback):
    @functools.wraps(callback)
    def call(state):
        try:
            return callback(state)
        except Exception:  # noqa: B902 - logged and re-raised: rclpy fails the transition
            node.get_logger().error(
                f"{getattr(callback, '__name__', 'transition callback')} raised (from "
                f"state '{state.label}'); the transition fails:\n{traceback.format_exc()}")
            raise
    return call


class ClockWatchingTimeSource(TimeSource):
    """rclpy's TimeSource, with a /clock subscription that is safe to destroy while spinning.

    The subscription has no QoS event handlers (the default ones only log an
    incompatible QoS), so use_sim_time may go on and off under a MultiThreadedExecutor.
    It also notes when the last /clock message arrived (steady time), so that
    diagnostics can tell a missing /clock.
    """

    def __init__(self, *, node=None) -> None:
        self._last_clock_steady: Optional[float] = None
        super().__init__(node=node)

    def _subscribe_to_clock_topic(self) -> None:
        # As rclpy's, but without event handlers: see the module's docstring.
        if self._clock_sub is None:
            node = self._get_node()
            if node is not None:
                self._clock_sub = node.create_subscription(
                    rosgraph_msgs.msg.Clock, CLOCK_TOPIC, self.clock_callback,
                    QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT),
                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def clock_callback(self, msg) -> None:
        self._last_clock_steady = time.monotonic()
        super().clock_callback(msg)

    def clock_age(self) -> Optional[float]:
        """Seconds since the last /clock message arrived; None if none ever did."""
        last = self._last_clock_steady
        return None if last is None else time.monotonic() - last


def install_time_source(node) -> ClockWatchingTimeSource:
    """Replace the node's TimeSource by a ClockWatchingTimeSource (before it spins)."""
    old = node._time_source
    node.remove_on_set_parameters_callback(old._on_parameter_event)
    old.detach_node()
    new = ClockWatchingTimeSource(node=node)
    new.attach_clock(node.get_clock())
    node._time_source = new
    return new


def clock_status(node) -> DiagnosticStatus:
    """The diagnostic status of a node's clock (with a ClockWatchingTimeSource installed)."""
    source = node._time_source
    level, message = clock_health(source.ros_time_is_active, source.clock_age())
    return DiagnosticStatus(level=_LEVELS[level], name=f'{node.get_fully_qualified_name()}: clock',
                            message=message)


def clock_health(use_sim_time: bool, age: Optional[float]) -> Tuple[str, str]:
    """The level ('ok'/'warn') and message of the node's clock, for diagnostics."""
    if not use_sim_time:
        return 'ok', 'system time (use_sim_time is false)'
    if age is None:
        return 'warn', 'use_sim_time is true but no /clock message has arrived'
    if age > CLOCK_STALE_AFTER:
        return 'warn', f'use_sim_time is true but no /clock message for {age:.1f} s'
    return 'ok', 'simulated time from /clock'


__all__ = ['CLOCK_STALE_AFTER', 'ClockWatchingTimeSource', 'clock_health', 'clock_status',
           'install_time_source',
           'log_transition_exceptions', 'refuse_unavailable_transitions', 'steady_clock']

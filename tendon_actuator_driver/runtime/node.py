"""The one node both the driver and the sim present: topics, parameters, services, lifecycle.

`ActuatorNode` owns every ROS interface and runs a `ControlLoop` over a backend made by
a `BackendFactory`: the CAN hardware (`tendon_actuator_driver.canbus.can_backend`) or the plant
model (`tendon_actuator_sim`). What a user sees is therefore identical by construction.

Per actuator `<a>` (relative names, so a namespace applies):
  <a>/tension_command  std_msgs/Float64 (N)           subscribed reliable and best effort
                       (by the hidden node _<node>_commands: see CommandIntake)
  <a>/state            tendon_actuator_msgs/ActuatorState  published at <a>.state_rate
  <a>/enable           std_srvs/SetBool
  <a>/emergency_stop, <a>/clear_fault, <a>/tare      std_srvs/Trigger
  <a>/set_length_reference   tendon_actuator_msgs/SetLengthReference
  <a>/calibrate_feedforward  tendon_actuator_msgs/CalibrateFeedforward
and emergency_stop (all actuators), /diagnostics, and /clock from a sim that asks for it.
"""

from __future__ import annotations

import collections
import ctypes
import functools
import gc
import threading
from typing import Any, Callable, Deque, List, Mapping, Optional, Protocol

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterUninitializedException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from tendon_actuator_msgs.msg import ActuatorState

from .backend import Backend
from .command_age import NO_TIME, CommandTime, judge
from .command_intake import COMMAND_QOS, RECENT_S, CommandIntake, stamp_ns
from . import entry
from . import guards
from . import length_store
from . import requests
from .control_loop import NO_REFERENCE, ControlLoop, LoopSnapshot
from .diagnostics import actuator_statuses, bus_statuses, command_status
from ..core.errors import ConfigurationError, TendonActuatorError
from .param_checks import CheckedDeclarations, parameter_descriptor
from .params import ACTUATOR_PARAMS, SPECS, check_value, settings_from
from .services import ActuatorServices
from .state_cdr import ActuatorStateEncoder

#: State: reliable so that any subscriber (echo, recorder, a controller) matches it, and a
#: deep history so that a recorder descheduled for a moment gets every message resent
#: (10 deep lost messages whenever a process stalled > 20 ms at 500 Hz; 1000 never did).
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: The event handlers of every publisher made on configure: none. Jazzy's executor skips a
#: destroyed publisher but not its QoS event handlers, so cleanup under a spinning
#: executor could end it (`event_handler.add_to_wait_set`: InvalidHandle); the default
#: handlers only log an incompatible subscriber, which that subscriber's side logs too.
#: Each handler also left a dead weakref in the callback group on every cycle.
NO_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)

#: Snapshots waiting for the state publisher: 0.25 s at a 1 kHz loop.
STATE_BACKLOG = 250


def _find_malloc_trim() -> Optional[Callable[[int], int]]:
    """Return glibc's malloc_trim, or None on another C library."""
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


#: A configure takes about 8 MB from malloc (5.5 MB of it the DDS readers and writers of
#: the services, for 8 actuators), in the arena of whichever executor thread runs the
#: transition. Cleanup frees it, but glibc keeps it in that arena: each time another
#: thread ran a configure, RSS went up by several MB and stayed (2-18 MB over 100 cycles,
#: by which threads ran them). Trimming after cleanup gives it back to the system.
_MALLOC_TRIM = _find_malloc_trim()


class BackendFactory(Protocol):
    """Makes the backend of an ActuatorNode: CAN hardware or the plant model."""

    #: Shown in diagnostics and logs: 'can', 'sim', ...
    kind: str

    def declare_parameters(self, node: Node, names: List[str]) -> None:
        """Declare the backend's own parameters on the node (at construction)."""

    def foreign_parameters(self, names: List[str], given: Mapping[str, Any]) -> List[str]:
        """Optional: other backends' parameters, accepted and ignored (one YAML, both).

        `given`: the node's parameter overrides (name -> value), for names that depend on
        them (the driver's ``can.<bus>.*`` on its ``can.buses``).
        """

    def foreign_namespaces(self, names: List[str]) -> List[str]:
        """Optional: name prefixes another backend owns, accepted and ignored."""

    def create(self, node: Node, names: List[str]) -> Backend:
        """Build the (unopened) backend from the node's parameters (on configure)."""


class ActuatorNode(CheckedDeclarations, LifecycleNode):
    """A managed node exposing every actuator of one backend.

    A parameter value from a file or `-p` that fails its checks, or a parameter no one
    declares, raises ConfigurationError here (see param_checks).
    """

    def __init__(self, factory: BackendFactory, node_name: str = 'tendon_actuator',
                 **kwargs) -> None:
        self.names: List[str] = []  # read by the checks, which run from the first declaration
        super().__init__(node_name, **kwargs)
        self._factory = factory
        guards.install_time_source(self)
        guards.refuse_unavailable_transitions(self)
        guards.log_transition_exceptions(self)
        # Before declaring: file and `-p` values then pass the same checks as `param set`.
        self.add_on_set_parameters_callback(self._validate_parameters_callback)
        self.declare_parameter('actuators', Parameter.Type.STRING_ARRAY, parameter_descriptor(
            'names of the actuators, each with its own topics, services and parameters',
            read_only=True))
        self.declare_parameter('control_rate', 1000.0, parameter_descriptor(
            'control loop rate (Hz)', 10.0, 5000.0, read_only=True))
        self.declare_parameter('realtime_priority', 0, parameter_descriptor(
            'SCHED_FIFO priority (1-99) of the control loop thread; 0: normal scheduling',
            0, 99, read_only=True, integer=True))
        self.declare_parameter('host_stall_limit', 0.5, parameter_descriptor(
            'on hardware, no control cycle for this long (s) faults every driving actuator; '
            '0: never', 0.0, 60.0, read_only=True))
        self.declare_parameter('diagnostics_rate', 1.0, parameter_descriptor(
            '/diagnostics publication rate (Hz)', 0.1, 50.0, read_only=True))
        # Off on hardware (after a restart nothing drives before an explicit enable), on
        # in the sim and with emulated boards: the factory says which (README: Safety).
        overrides = {k: p.value for k, p in self._parameter_overrides.items()}
        self.declare_parameter('enable_on_activate', bool(getattr(
            factory, 'enables_on_activate', lambda given: True)(overrides)),
            parameter_descriptor('enable tension control of every actuator when the node '
                                 'activates (default: true in the sim and with emulated '
                                 'boards, false on hardware)'))
        self.declare_parameter('autostart', True, parameter_descriptor(
            'configure and activate at start-up, without a lifecycle manager',
            read_only=True))
        # `-p length_store:=off` arrives as the YAML boolean false: it means 'off'.
        override = self._parameter_overrides.get('length_store')
        if override is not None and override.type_ == Parameter.Type.BOOL and not override.value:
            self._parameter_overrides['length_store'] = Parameter('length_store', value='off')
        self.declare_parameter(
            'length_store', length_store.default_path(self.get_fully_qualified_name(),
                                                      factory.kind),
            parameter_descriptor("file that keeps each actuator's length reference across "
                                 "restarts; 'off' (or '') disables", read_only=True))
        self._check_store(self.get_parameter('length_store').value)
        self.declare_parameter('length_store_period', 1.0, parameter_descriptor(
            'how often the length store is written while running (s); it is also written '
            'on every stop', 0.1, 3600.0, read_only=True))
        self.declare_parameter('restore_tolerance', 0.05, parameter_descriptor(
            'largest single-turn angle change accepted when restoring a stored length (rad)',
            0.001, 1.0, read_only=True))
        self.declare_parameter('joint_states_topic', 'robot_joint_states', parameter_descriptor(
            'sensor_msgs/JointState of every actuator (position = tendon length m, velocity '
            "m/s, effort = tension N), as topic_based_ros2_control reads it; '' disables",
            read_only=True))
        self.declare_parameter(
            'joint_commands_topic', 'robot_joint_commands', parameter_descriptor(
                'sensor_msgs/JointState effort commands (tension N) by joint name, as '
                "topic_based_ros2_control writes them; '' disables", read_only=True))
        self.declare_parameter('joint_state_rate', 100.0, parameter_descriptor(
            'joint state publication rate (Hz)', 1.0, 1000.0, read_only=True))
        self.declare_parameter('joint_prefix', '', parameter_descriptor(
            'joint name = joint_prefix + actuator name', read_only=True))
        try:
            given = list(self.get_parameter('actuators').value)
        except ParameterUninitializedException:
            given = None
        self.names = self._check_names(given)
        for name in self.names:
            for spec in ACTUATOR_PARAMS:
                self.declare_parameter(f'{name}.{spec.name}', spec.default, parameter_descriptor(
                    spec.description, spec.low, spec.high))
        factory.declare_parameters(self, self.names)
        foreign = getattr(factory, 'foreign_parameters', lambda names, given: [])
        foreign_namespaces = getattr(factory, 'foreign_namespaces', lambda names: [])
        self.refuse_unknown_overrides(foreign(self.names, overrides),
                                      foreign_namespaces(self.names))
        self._refuse_topic_clash(getattr(factory, 'topics', lambda node: [])(self))
        self.add_post_set_parameters_callback(self._apply_parameters_callback)

        self.loop: Optional[ControlLoop] = None
        self._backend: Optional[Backend] = None
        self._service_set: Optional[ActuatorServices] = None
        self._intake: Optional[CommandIntake] = None
        self._state_pubs: list = []
        self._diag_pub = None
        self._clock_pub = None
        self._diag_timer = None
        self._store_timer = None
        self._store_path = ''
        self._joint_pub = None
        self._encoders = [ActuatorStateEncoder(n, n) for n in self.names]
        self._last_refusal: List[str] = [''] * len(self.names)
        self._joint_commands_refused = 0
        self._clock_refused: List[int] = [0] * len(self.names)  # publisher's clock ahead
        self._store_error = ''
        self._length_logged: List[str] = [''] * len(self.names)
        self._pending: Deque[LoopSnapshot] = collections.deque(maxlen=STATE_BACKLOG)
        self._states_dropped = 0
        self._states_published = 0
        self._wake = threading.Condition()
        self._publishing = False
        self._publisher_thread: Optional[threading.Thread] = None
        self._clock_every = 1
        self._cycle_count = 0
        self._clock_msg = Clock()
        self._steady = guards.steady_clock()  # timers that run whatever use_sim_time says
        # Signals shut the context down first: stop driving at once, not at teardown.
        self.context.on_shutdown(functools.partial(ActuatorNode._stop_driving, self))

    # ------------------------------------------------------------- configuration
    def _check_names(self, names: Optional[List[str]]) -> List[str]:
        return entry.check_actuator_names(names, self.get_namespace())

    @staticmethod
    def _check_store(path: str) -> None:
        if length_store.is_off(path):
            return
        try:
            length_store.check_format(path)
        except length_store.StoreFormatError as e:
            raise ConfigurationError(
                f"parameter 'length_store' = '{path}' refused: {e}; allowed: a length "
                "store written by this node, a file that does not exist yet, or 'off'") from None

    def _refuse_topic_clash(self, backend_topics) -> None:
        """Refuse two of this node's topics on one name (see `entry.topic_clash`)."""
        topics = [(f"parameter '{p}'", self.get_parameter(p).value)
                  for p in ('joint_states_topic', 'joint_commands_topic')]
        clash = entry.topic_clash(topics + list(backend_topics), self.names,
                                  self.resolve_topic_name)
        if clash is not None:
            raise ConfigurationError(clash)

    def _split(self, full: str):
        name, _, key = full.partition('.')
        if name in self.names and key in SPECS:
            return self.names.index(name), key
        return None, None

    def _validate_parameters_callback(self, params: List[Parameter]) -> SetParametersResult:
        for p in params:
            index, key = self._split(p.name)
            if index is None:
                continue
            reason = check_value(key, p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters_callback(self, params: List[Parameter]) -> None:
        if self.loop is None:
            return
        touched = set()
        for p in params:
            index, key = self._split(p.name)
            if index is None:
                continue
            touched.add(index)
            if key == 'max_duty' and self._backend is not None:
                # The device enforces the duty limit too, independently of this node.
                self._backend.configure_actuator(index, {'duty_limit': float(p.value)})
        for index in touched:
            self.loop.apply_settings(index, self._settings(index))

    def _settings(self, index: int):
        name = self.names[index]
        values = {s.name: self.get_parameter(f'{name}.{s.name}').value for s in ACTUATOR_PARAMS}
        return settings_from(values)

    # ------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            backend = self._factory.create(self, self.names)
            backend.open()
        except (TendonActuatorError, OSError, ValueError) as e:
            self.get_logger().error(f'cannot open the {self._factory.kind} backend: {e}')
            return TransitionCallbackReturn.FAILURE
        self._backend = backend
        rate = self.get_parameter('control_rate').value
        self.loop = ControlLoop(backend, [self._settings(i) for i in range(len(self.names))],
                                rate=rate,
                                real_time_factor=getattr(backend, 'real_time_factor', 1.0),
                                priority=self.get_parameter('realtime_priority').value,
                                stall_limit=self.get_parameter('host_stall_limit').value)
        self.loop.on_state = self._on_state
        self._restore_lengths()
        if getattr(backend, 'publish_clock', False):
            self._clock_pub = self.create_publisher(Clock, '/clock', 10,
                                                    event_callbacks=NO_PUBLISHER_EVENTS)
            clock_rate = getattr(backend, 'clock_rate', rate)
            self._clock_every = max(1, int(round(rate / clock_rate)))
            self.loop.on_cycle = self._on_cycle
        self._state_pubs = [self.create_lifecycle_publisher(
            ActuatorState, f'{n}/state', STATE_QOS, event_callbacks=NO_PUBLISHER_EVENTS)
            for n in self.names]
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10,
                                               event_callbacks=NO_PUBLISHER_EVENTS)
        self._intake = CommandIntake(self)
        for i, n in enumerate(self.names):
            self._intake.subscribe(Float64, f'{n}/tension_command',
                                   lambda msg, t, i=i: self._command_callback(i, msg.data, t))
        self._service_set = ActuatorServices(self)
        prefix = self.get_parameter('joint_prefix').value
        self._joint_names = [prefix + n for n in self.names]
        self._joint_index = {j: i for i, j in enumerate(self._joint_names)}
        topic = self.get_parameter('joint_commands_topic').value
        if topic:
            self._intake.subscribe(JointState, topic, self._joint_command_callback)
        self._intake.start()
        topic = self.get_parameter('joint_states_topic').value
        if topic:
            self._joint_pub = self.create_lifecycle_publisher(
                JointState, topic, STATE_QOS, event_callbacks=NO_PUBLISHER_EVENTS)
            self._joint_period_ns = int(1e9 / self.get_parameter('joint_state_rate').value)
            self._next_joint_ns = 0
        self._diag_timer = self.create_timer(
            1.0 / self.get_parameter('diagnostics_rate').value, self._publish_diagnostics,
            clock=self._steady)
        if self._store_path:
            self._store_timer = self.create_timer(
                self.get_parameter('length_store_period').value, self._save_lengths,
                clock=self._steady)
        self.get_logger().info(
            f"configured {len(self.names)} actuators ({', '.join(self.names)}) on the "
            f'{self._factory.kind} backend at {rate:g} Hz')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.loop is not None
        self._publishing = True
        self._publisher_thread = threading.Thread(target=self._publisher_run,
                                                  name='state_publisher', daemon=True)
        self._publisher_thread.start()
        since = [self.loop.stops(i) for i in range(len(self.names))]  # see requests
        self.loop.start()
        if self.get_parameter('enable_on_activate').value:
            requests.enable_all_when_measured(self.loop, self.names, since,
                                              self.get_logger().warning)
        if self.loop.priority_error:
            self.get_logger().warning(f'control loop: {self.loop.priority_error}')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_driving()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _restore_lengths(self) -> None:
        path = self.get_parameter('length_store').value
        self._store_path = '' if length_store.is_off(path) else path
        if not self._store_path:
            return
        tolerance = self.get_parameter('restore_tolerance').value
        try:
            entries = length_store.load(path)
        except length_store.StoreError as e:
            if isinstance(e, length_store.StoreFormatError):
                self._store_path = ''  # someone else's file: never written over
            self.get_logger().warning(f'length store refused, lengths unreferenced: {e}')
            self.loop.refuse_length_store(f'length store refused: {e}')
            return
        for i, name in enumerate(self.names):
            if name in entries:
                self.loop.restore_length(i, entries[name], tolerance)

    def _save_lengths(self) -> None:
        if not self._store_path or self.loop is None:
            return
        entries = self.loop.stored_lengths()
        if not entries:
            return
        try:
            length_store.save(self._store_path, entries)
        except OSError as e:
            self._store_error = f'cannot write the length store: {e}'
            self.get_logger().error(self._store_error, throttle_duration_sec=10.0)
        else:
            self._store_error = ''

    def _stop_driving(self) -> None:
        """Stop the loop with every motor unpowered, and the state publisher with it."""
        if self.loop is not None:
            self.loop.stop()
            self._save_lengths()
        self._publishing = False
        with self._wake:
            self._wake.notify_all()
        if self._publisher_thread is not None:
            self._publisher_thread.join(timeout=2.0)
            self._publisher_thread = None

    def _release(self) -> None:
        """Undo configure: motors off, backend closed, interfaces destroyed (idempotent)."""
        if self._intake is not None:
            self._intake.close()
            self._intake = None
        self._stop_driving()  # first: every procedure and queued request ends at once
        if self._service_set is not None:
            self._service_set.destroy()  # once no request is being served
            self._service_set = None
        if self._backend is not None:
            self._backend.close()
            self._backend = None
        for pub in self._state_pubs + ([self._joint_pub] if self._joint_pub else []):
            self.destroy_lifecycle_publisher(pub)
        self._state_pubs = []
        self._joint_pub = None
        for pub in (self._diag_pub, self._clock_pub):
            if pub is not None:
                self.destroy_publisher(pub)
        self._diag_pub = self._clock_pub = None
        for timer in (self._diag_timer, self._store_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._diag_timer = self._store_timer = None
        self.loop = None
        # rclpy's callback group keeps a weak reference to each entity ever added and never
        # drops it: without this, about 40 dead ones (5 kB) more on every cycle.
        group = self.default_callback_group
        group.entities.difference_update([r for r in list(group.entities) if r() is None])
        # The CAN backend leaves its boards, links and emulator in reference cycles: they
        # and their memory stayed until the cyclic collector's next full pass, about 20 kB
        # more per cycle in host mode (issue 21, item 14). Collected now, they go at once.
        gc.collect()
        if _MALLOC_TRIM is not None:
            _MALLOC_TRIM(0)  # see _MALLOC_TRIM

    @property
    def backend(self) -> Optional[Backend]:
        """The backend, between configure and cleanup."""
        return self._backend

    def destroy_node(self) -> None:
        """Leave every motor unpowered before the node goes."""
        self._release()
        super().destroy_node()

    # ------------------------------------------------------------- commands
    def _command_callback(self, index: int, value: float, when: CommandTime = NO_TIME) -> None:
        loop = self.loop  # once: cleanup may drop it from another thread
        if loop is None:
            return
        basis_ns, reason = judge(when, loop.settings[index].command_max_age)
        if reason is None:
            reason = loop.command(index, value, basis_ns)  # refused when stale, by its age
        else:
            self._clock_refused[index] += 1
        if reason is not None:
            self._last_refusal[index] = reason
            self.get_logger().warning(f'{self.names[index]}: refused: {reason} ({when.who()})',
                                      throttle_duration_sec=1.0)

    def _joint_command_callback(self, msg: JointState, when: CommandTime = NO_TIME) -> None:
        """Effort commands by joint name; joints that are not ours are someone else's.

        The header stamp is checked as the source timestamp is (`command_age`); 0 is
        unstamped (the DDS timestamps alone count).
        """
        if len(msg.effort) != len(msg.name):
            reason = f'joint command refused: {len(msg.name)} names but {len(msg.effort)} efforts'
            self._joint_commands_refused += 1
            for joint in msg.name:
                if joint in self._joint_index:
                    self._last_refusal[self._joint_index[joint]] = reason
            self.get_logger().warning(reason, throttle_duration_sec=1.0)
            return
        when = when.with_stamp(stamp_ns(msg.header.stamp, self.get_clock()))
        for joint, effort in zip(msg.name, msg.effort):
            index = self._joint_index.get(joint)
            if index is not None:
                self._command_callback(index, effort, when)

    # ------------------------------------------------------------- state out
    def _on_state(self, snap: LoopSnapshot) -> None:
        """Called by the loop thread: queue the state for publication, never block.

        The queue holds STATE_BACKLOG snapshots: a publisher that falls behind for a
        moment catches up without a gap in the record; one that cannot keep up at all
        loses the oldest states, counted in diagnostics.
        """
        if len(self._pending) == self._pending.maxlen:
            self._states_dropped += 1
        self._pending.append(snap)
        if self._wake.acquire(blocking=False):
            self._wake.notify()
            self._wake.release()

    def _on_cycle(self, stamp_ns: int) -> None:
        self._cycle_count += 1
        if self._cycle_count % self._clock_every == 0 and self._clock_pub is not None \
                and self.context.ok():
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(
                stamp_ns, 1_000_000_000)
            try:
                self._clock_pub.publish(self._clock_msg)
            except _rclpy.RCLError:
                if self.context.ok():
                    raise

    def _publisher_run(self) -> None:
        while self._publishing:
            with self._wake:
                if not self._pending:
                    self._wake.wait(0.1)
            try:
                snap = self._pending.popleft()
            except IndexError:
                continue
            try:
                self._publish_states(snap)
                if self._joint_pub is not None and snap.stamp_ns >= self._next_joint_ns:
                    self._next_joint_ns = max(self._next_joint_ns + self._joint_period_ns,
                                              snap.stamp_ns)
                    self._joint_pub.publish(self._joint_state(snap))
            except _rclpy.RCLError:
                if self.context.ok():
                    raise
                return  # shutting down: the context went first

    def _joint_state(self, s: LoopSnapshot) -> JointState:
        msg = JointState(name=self._joint_names)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(s.stamp_ns, 1_000_000_000)
        msg.position = s.length.tolist()
        msg.velocity = s.velocity.tolist()
        msg.effort = s.tension.tolist()
        return msg

    def _publish_states(self, s: LoopSnapshot) -> None:
        """Publish the state of every actuator due, as CDR bytes packed in one go."""
        due = np.flatnonzero(s.due)
        sec, nanosec = divmod(s.stamp_ns, 1_000_000_000)
        middle = np.stack([s.tension, s.setpoint, s.command, s.duty, s.motor_current,
                           s.spool_angle, s.spool_angle_raw, s.length, s.velocity],
                          axis=1)[due].tolist()
        terms = np.stack([s.p_term, s.i_term, s.d_term, s.ff_term, s.damping_term,
                          s.kff_estimate, s.adaptation_confidence], axis=1)[due].tolist()
        adaptation = s.adaptation[due].tolist()
        flags = zip(s.measured[due].tolist(), s.mode[due].tolist(), s.faults[due].tolist(),
                    s.watchdog_tripped[due].tolist(), s.length_referenced[due].tolist())
        for k, (i, (measured, mode, faults, tripped, referenced)) in enumerate(
                zip(due.tolist(), flags)):
            self._state_pubs[i].publish(self._encoders[i].encode(
                sec, nanosec, measured, mode, faults, tripped, middle[k], referenced,
                terms[k], adaptation[k]))
        self._states_published += len(due)

    def _publish_diagnostics(self) -> None:
        # The timer shares the default group with the lifecycle transitions, so cleanup
        # cannot run under it; the handles are still taken once.
        loop, pub = self.loop, self._diag_pub
        if loop is None or pub is None:
            return
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        snap = loop.snapshot()
        extra = self._backend.diagnostics() if self._backend is not None else []
        extra = [dict(extra[i] if i < len(extra) else {}, **{
            'joint commands refused': str(self._joint_commands_refused),
            'length store': self._store_error or (self._store_path or 'off')})
            for i in range(len(self.names))]
        statuses = actuator_statuses(
            self.get_fully_qualified_name(), self.names, self._factory.kind, loop, snap,
            extra, self._last_refusal, self._states_published, self._states_dropped,
            self._clock_refused)
        for status, values in zip(statuses, extra):
            # The backend knows why the link is lost (a bus that never opened): say it.
            if values.get('comms fault') and 'comms timeout' in status.message:
                status.message = f"{status.message}: {values['comms fault']}"
            if self._store_error and status.level == DiagnosticStatus.OK:
                status.level, status.message = DiagnosticStatus.WARN, self._store_error
        self._log_length_status(loop)
        arr.status.extend(statuses)
        per_bus = getattr(self._backend, 'bus_diagnostics', None)  # several CAN buses
        if per_bus is not None:
            arr.status.extend(bus_statuses(self.get_fully_qualified_name(), per_bus()))
        arr.status.append(guards.clock_status(self))
        if self._intake is not None:
            arr.status.append(command_status(self.get_fully_qualified_name(),
                                             self._intake.streams, RECENT_S))
        pub.publish(arr)

    def _log_length_status(self, loop: ControlLoop) -> None:
        """Log each actuator's length status when it changes: a refused restore in full."""
        for i, (name, status) in enumerate(zip(self.names, loop.length_status)):
            if status != self._length_logged[i]:
                self._length_logged[i] = status
                if status.startswith('unreferenced: ') and status != NO_REFERENCE:
                    self.get_logger().warning(f'{name}: length {status}')
                elif status.startswith('restored'):
                    self.get_logger().info(f'{name}: length {status}')


def run(factory: BackendFactory, args: Optional[List[str]] = None) -> int:
    """Entry point shared by the driver and the sim executables (see `entry.run`)."""
    return entry.run(factory, args)


def make_main(factory_builder: Callable[[], BackendFactory]) -> Callable[[], int]:
    """A console-script `main` for a backend factory."""
    return entry.make_main(factory_builder)


__all__ = ['ActuatorNode', 'BackendFactory', 'COMMAND_QOS', 'CommandIntake', 'STATE_QOS',
           'make_main', 'parameter_descriptor', 'run']

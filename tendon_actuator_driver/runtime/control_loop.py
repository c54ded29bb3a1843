"""The control loop: sensors in, safety, observer, tension controller, duty out.

It runs in a thread of its own at the configured rate, whatever the ROS executor is
doing, over any `Backend`. It imports no rclpy: the node hands it commands through
`command()` and takes its state from `snapshot()` or the `on_state` callback, neither of
which blocks the loop. Everything sent to a motor passes through `_limit_duty()`, the one
place that enforces each actuator's duty limit, enable and fault state. The procedures
callers ask of it (pretension, the calibration's drive, length references, captures) are
in `procedures`; its settings, snapshot and counters in `loop_types`.
"""

from __future__ import annotations

import math
import os
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from .backend import COMMS_TIMEOUT_BIT, Backend, SensorSample
from ..core.controller import TensionController
from ..core.observer import LengthObserver
from ..core.safety import (DRIVING_MODES, FAULT_COMMS_TIMEOUT, FAULT_DEVICE,  # noqa: F401
                           FAULT_EMERGENCY_STOP, FAULT_HOST_OVERLOAD, FAULT_HOST_STALL,
                           FAULT_NAMES, FAULT_OVER_TENSION, FAULT_SENSOR_RANGE, MODE_DISABLED,
                           MODE_FAULT, MODE_NAMES, MODE_OPEN_LOOP, MODE_PRETENSION, MODE_TARE,
                           MODE_TENSION, Refused, SafetyStateMachine, Ticket, describe_faults)
from .loop_types import (DEADLINE_GAP_PERIODS, HARDWARE_MAX_TENSION,  # noqa: F401
                         MAX_SPOOL_SPEED, NO_REFERENCE, STALL_GAP_PERIODS, TENSION_FILTER,
                         TIMEOUT_ACTIONS, ActuatorSettings, Capture, Counters, DeadlineWatch,
                         LoopSnapshot, board_settings, control_terms)
from .procedures import Procedures


class ControlLoop(Procedures):
    """Closed-loop tension control of every actuator of one backend."""

    def __init__(
        self,
        backend: Backend,
        settings: Sequence[ActuatorSettings],
        rate: float = 1000.0,
        real_time_factor: float = 1.0,
        start_time_ns: Optional[int] = None,
        priority: int = 0,
        stall_limit: float = 0.5,
    ) -> None:
        if rate <= 0 or not math.isfinite(rate):
            raise ValueError(f'control rate must be positive and finite, got {rate}')
        if len(settings) != backend.n:
            raise ValueError('one ActuatorSettings per actuator of the backend')
        self.backend = backend
        self.names = backend.names
        self.n = n = backend.n
        self.period = 1.0 / rate
        self.real_time_factor = real_time_factor
        self.priority = priority
        """SCHED_FIFO priority of the loop thread (1-99), 0 for normal scheduling."""
        self.stall_limit = stall_limit
        """On hardware, a gap between cycles this long (s) faults every driving actuator:
        its boards' watchdogs have fired and its readings are stale; 0: never."""
        self.priority_error: Optional[str] = None
        """Why the loop thread could not get its real-time priority, if it could not."""
        self.on_state: Optional[Callable[[LoopSnapshot], None]] = None
        self.on_cycle: Optional[Callable[[int], None]] = None
        """Called after every cycle with the loop time (ns), e.g. to publish /clock."""

        self.controller = TensionController(n, [s.gains for s in settings])
        self.observer = LengthObserver(n)
        self._lock = threading.Lock()
        self.settings: List[ActuatorSettings] = []
        self._max_tension = np.zeros(n)
        self._fault_tension = np.zeros(n)
        self._max_duty = np.zeros(n)
        self._rate_limit = np.zeros(n)
        self._lc_gain = np.zeros(n)
        self._lc_offset = np.zeros(n)
        self._lc_min = np.zeros(n)
        self._lc_max = np.zeros(n)
        self._timeout = np.zeros(n)
        self._timeout_action = [''] * n
        self._zero_on_timeout = np.zeros(n, dtype=bool)
        self._state_period = np.zeros(n)
        self._board = np.zeros(n, dtype=bool)
        self._located = np.zeros(n, dtype=bool)
        self._host_closed = True
        """Where the board closes the loop (control_location 'board' on a backend that can)."""
        self._hold = np.zeros(n)
        self._reading_time = np.full(n, math.nan)

        self.safety = SafetyStateMachine(n)
        # The state machine's own arrays: read here, changed only through its events.
        self._mode = self.safety.mode
        self._faults = self.safety.faults
        self._seen_mode = self._mode.copy()
        self._seen_epoch = self.safety.epoch.copy()
        self._fault_level = np.zeros(n)
        self._smooth_tension = np.full(n, math.nan)
        self._last_driven = np.full(n, -math.inf)
        self._gap = 0.0
        self._command = np.zeros(n)
        self._command_time = np.full(n, -math.inf)
        self._setpoint = np.zeros(n)
        self._open_loop_duty = np.zeros(n)
        self._open_loop_target = np.zeros(n)
        self._open_loop_rate = np.full(n, math.inf)
        self._tripped = np.zeros(n, dtype=bool)
        self._measured = np.zeros(n, dtype=bool)
        self._referenced = np.zeros(n, dtype=bool)
        self._tension = np.full(n, math.nan)
        self._duty = np.zeros(n)
        self._target = np.zeros(n)
        self._next_publish = np.zeros(n)
        self._sample: Optional[SensorSample] = None
        self.counters = Counters(
            setpoints_refused=np.zeros(n, dtype=np.int64),
            watchdog_trips=np.zeros(n, dtype=np.int64),
            faults_latched=np.zeros(n, dtype=np.int64),
            stale_commands=np.zeros(n, dtype=np.int64),
        )
        self._captures: List[Capture] = []
        self._restore: Dict[int, tuple] = {}
        self._pt_start = np.zeros(n)
        self._pt_integral = np.zeros(n)
        self._pt_speed = np.zeros(n)
        self._pt_result: List[Optional[str]] = [None] * n
        self._pt_ticket: List[Optional[Ticket]] = [None] * n
        self.length_status: List[str] = [NO_REFERENCE] * n
        """Why each actuator's length is, or is not, referenced."""

        self._t = 0.0  # loop time since start (s): simulated, or monotonic on hardware
        self._t0_ns = time.time_ns() if start_time_ns is None else start_time_ns
        self.clock = time.monotonic  # hardware's: a cycle's start (a test's fake is late)
        self._mono0 = self.clock()
        self.deadlines = DeadlineWatch()
        """Host mode's deadline check (hardware): too many late cycles fault."""
        self._cycle_start: Optional[float] = None
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self.error: Optional[BaseException] = None
        """What stopped the loop thread, if it died rather than being stopped."""
        for i, s in enumerate(settings):
            self.apply_settings(i, s)

    # ----------------------------------------------------------------- settings
    def apply_settings(self, index: int, s: ActuatorSettings) -> None:
        """Adopt new settings for one actuator; gains change bumplessly."""
        with self._lock:
            if index < len(self.settings):
                self.settings[index] = s
            else:
                self.settings.append(s)
            g = s.gains
            board = s.control_location == 'board' and self.backend.board_control
            if bool(self._board[index]) != board and self._located[index]:
                self.safety.disable(index, f'control_location changed to {s.control_location}')
            self._located[index] = True
            self._board[index] = board
            self._hold[index] = s.board_setpoint_hold
            if board:
                self.backend.configure_actuator(index, board_settings(s))
            self.controller.set_gains(index, **vars(g))
            # Through set_gains: a new limit is bumpless too (max_duty 0 drives nothing).
            self.controller.set_gains(index, duty_limit=max(abs(s.max_duty), 1e-9))
            self._max_tension[index] = min(s.max_tension, HARDWARE_MAX_TENSION)
            self._fault_tension[index] = self._max_tension[index] + s.tension_fault_margin
            # A higher limit holds at once; a lower one is reached as the tension comes
            # down (see _check_faults), so lowering max_tension ramps, never faults.
            self._fault_level[index] = max(self._fault_level[index],
                                           self._fault_tension[index])
            self._command[index] = min(self._command[index], self._max_tension[index])
            self._max_duty[index] = min(abs(s.max_duty), 1.0)
            self._rate_limit[index] = s.max_setpoint_rate
            self._lc_gain[index] = s.load_cell_gain
            self._lc_offset[index] = s.load_cell_offset
            self._lc_min[index], self._lc_max[index] = s.load_cell_range
            self._timeout[index] = s.command_timeout
            self._timeout_action[index] = s.timeout_action
            self._zero_on_timeout[index] = s.timeout_action == 'zero'
            self._state_period[index] = 1.0 / s.state_rate if s.state_rate > 0 else math.inf
            self._pt_speed[index] = s.pretension_speed
            self.observer.spool_radius[index] = s.spool_radius
            self.observer.ks_slope[index] = s.ks_slope
            if not self._referenced[index]:
                self.observer.initial_length[index] = s.initial_length

    # ----------------------------------------------------------------- commands
    def check_setpoint(self, index: int, value: float) -> Optional[str]:
        """Return why `value` is not an acceptable tension setpoint, or None if it is."""
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return f'setpoint {value!r} is not a finite number'
        if value < 0.0:
            return f'setpoint {value:.6g} N is negative (a tendon can only pull)'
        if value > self._max_tension[index]:  # .6g: 1e308 is not printed in 309 digits
            return (f'setpoint {value:.6g} N is above max_tension '
                    f'{self._max_tension[index]:.1f} N')
        return None

    def command(self, index: int, value: float, sent_ns: int = 0) -> Optional[str]:
        """Set actuator `index`'s tension setpoint (N); returns the refusal reason, if any.

        `sent_ns` is when the command was sent (ns since the epoch, the publisher's source
        timestamp; 0: unknown): a command older than `command_max_age` is refused as
        stale. Only the newest command counts: nothing queues behind anything. A command
        never changes the actuator's state: a disabled actuator stays disabled.
        """
        with self._lock:  # checked and stored at once: a limit cannot change in between
            return self._command_locked(index, value, sent_ns)

    def _command_locked(self, index: int, value: float, sent_ns: int) -> Optional[str]:
        reason = self.check_setpoint(index, value)
        if reason is None and not self.safety.active:
            reason = 'the node is not active: commands count only while it is'
        if reason is None and sent_ns > 0:
            max_age = self.settings[index].command_max_age
            age = (time.time_ns() - sent_ns) * 1e-9
            if max_age > 0.0 and age > max_age:
                self.counters.stale_commands[index] += 1
                reason = (f'stale command: sent {age:.3f} s ago, more than command_max_age '
                          f'{max_age:g} s')
        if reason is not None:
            self.counters.setpoints_refused[index] += 1
            return reason
        self._command[index] = float(value)
        self._command_time[index] = self._t
        self._tripped[index] = False
        return None

    def activate(self) -> None:
        """Allow enabling and procedures (start() does this; for loops stepped by hand)."""
        with self._lock:
            self.safety.activate()

    def enable(self, index: int, on: bool, since: Optional[int] = None) -> Optional[str]:
        """Enable or disable closed-loop tension control; returns why not, if refused.

        Enabling never resumes an old command, nor follows a stop after `since` (the
        request's stop count, `stops()`). Disabling ends any procedure at once.
        """
        with self._lock:
            if not on:
                self.safety.disable(index, 'disabled by request')
                return None
            was = int(self._mode[index])
            # pretension_on_enable takes up slack first, unless the tendon is taut already.
            slack = (self.settings[index].pretension_on_enable and was == MODE_DISABLED
                     and self._measured[index] and self.observer.initialised[index]
                     and self._tension[index] < self.settings[index].pretension_tension)
            try:
                if slack:
                    self._begin_pretension(index, since)
                else:
                    self.safety.enable(index, bool(self._measured[index]), since)
            except Refused as e:
                return str(e)
            if was != MODE_TENSION:
                self._command[index] = 0.0
                # The watchdog runs from the first command after enabling: until then
                # the setpoint is 0 N and there is no command stream to lose.
                self._command_time[index] = math.inf
            self._tripped[index] = False
        return None

    def emergency_stop(self, index: Optional[int] = None) -> None:
        """Latch an emergency-stop fault: duty 0 until clear_fault."""
        indices = range(self.n) if index is None else [index]
        with self._lock:
            for i in indices:
                self._latch(i, FAULT_EMERGENCY_STOP)
            self._cancel_captures()

    def clear_fault(self, index: int, seen: Optional[int] = None,
                    since: Optional[int] = None) -> Optional[str]:
        """Clear latched faults into disabled; refused while the cause is still there.

        `seen`: the fault bits the operator saw when asking (default: those latched now);
        a fault latched since then is not cleared with them, nor after a stop since `since`.
        """
        with self._lock:
            bits = int(self._faults[index])
            if seen is not None and bits & ~seen:
                return (f'a new fault was latched meanwhile: {describe_faults(bits & ~seen)}; '
                        'clear_fault again to clear it too')
            try:
                self.safety.clear_fault(index, self._fault_causes(index), since)
            except Refused as e:
                return str(e)
        return None

    # ----------------------------------------------------------------- state
    @property
    def time(self) -> float:
        """Loop time since start (s)."""
        return self._t

    @property
    def stamp_ns(self) -> int:
        """Loop time as nanoseconds since the epoch (the sim's clock, or the wall clock)."""
        return self._t0_ns + int(round(self._t * 1e9))

    def snapshot(self) -> Optional[LoopSnapshot]:
        """The state after the latest cycle (None before the first)."""
        with self._lock:
            if self._sample is None:
                return None
            return self._make_snapshot(self._sample, np.zeros(self.n, dtype=bool))

    @property
    def faults(self) -> np.ndarray:
        return self._faults.copy()

    @property
    def modes(self) -> np.ndarray:
        return self._mode.copy()

    @property
    def watchdog_tripped(self) -> np.ndarray:
        return self._tripped.copy()

    @property
    def last_sample(self) -> Optional[SensorSample]:
        return self._sample

    # ----------------------------------------------------------------- thread
    def start(self) -> None:
        """Start the loop thread (idempotent); actuators may then be enabled.

        Raises RuntimeError while a thread that was told to stop has not yet ended: two
        loop threads would run the actuators at twice the rate.
        """
        if self._thread is not None and self._thread.is_alive():
            if not self._stop.is_set():
                return
            self._thread.join(timeout=2.0)
            if self._thread.is_alive():
                raise RuntimeError('the previous control loop thread has not stopped')
        self._stop = threading.Event()  # each thread its own: an old one stays stopped
        self.activate()
        self._thread = threading.Thread(target=self._run, args=(self._stop,),
                                        name='control_loop', daemon=True)
        self._thread.start()

    def stop(self, reason: str = 'control loop stopped') -> None:
        """Stop every actuator and procedure, then the thread; motors unpowered (idempotent)."""
        with self._lock:
            self.safety.deactivate(reason)
            self._cancel_captures(all_of_them=True)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            if not self._thread.is_alive():
                self._thread = None  # else kept: start() must not run a second one
        self._duty[:] = 0.0
        self.backend.write(np.zeros(self.n), np.zeros(self.n, dtype=bool))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self, stop: threading.Event) -> None:
        if self.priority > 0:
            try:
                # pid 0: this thread. On a PREEMPT_RT kernel this is what keeps the loop
                # on time under load; it needs CAP_SYS_NICE or an rtprio limit.
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except (OSError, AttributeError) as e:
                self.priority_error = f'SCHED_FIFO {self.priority} refused: {e}'
        try:
            self._pace(stop)
        except BaseException as e:  # noqa: B902 - whatever killed the loop, stop the motors
            self.error = e
            raise
        finally:
            with self._lock:
                # Nothing may be enabled, nor any procedure wait, on a loop that is gone.
                if not stop.is_set():
                    self.safety.deactivate(f'control loop stopped: {self.error!r}')
                    self._cancel_captures(all_of_them=True)
            self._duty[:] = 0.0
            self.backend.write(np.zeros(self.n), np.zeros(self.n, dtype=bool))

    def _pace(self, stop: threading.Event) -> None:
        """Run cycles at the control period (scaled by the real-time factor)."""
        rtf = self.real_time_factor
        period_wall = self.period / rtf if rtf > 0 and math.isfinite(rtf) else 0.0
        # A sim catches up after a hiccup (this host stalls every process for 50-160 ms
        # now and then), so its time keeps pace with the wall clock; hardware never rushes
        # through cycles whose moment has passed.
        catch_up = 0.5 if self.backend.simulated else period_wall
        c = self.counters
        next_deadline = time.perf_counter()
        while not stop.is_set():
            started = time.perf_counter()
            if period_wall > 0.0:
                late = started - next_deadline
                c.record_wakeup(late)
                if late > period_wall:
                    c.deadlines_missed += 1
                if late > catch_up:
                    next_deadline = started
            self.step()
            elapsed = time.perf_counter() - started
            c.cycles += 1
            c.max_cycle_time = max(c.max_cycle_time, elapsed)
            if period_wall <= 0.0:
                continue
            next_deadline += period_wall
            delay = next_deadline - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    # ----------------------------------------------------------------- one cycle
    def _next_time(self, dt: float) -> float:
        if self.backend.simulated:
            return self._t + dt
        return self._cycle_start

    def _cycle_dt(self) -> float:
        """The time step of this cycle: nominal in simulation, as measured on hardware.

        On hardware it is the time from the previous cycle's start to this one's, the
        same instant of each cycle, so the steps add up to the time that passed.
        """
        if self.backend.simulated:
            return self.period
        now = self.clock() - self._mono0
        previous, self._cycle_start = self._cycle_start, now
        if previous is None:
            return self.period
        self._gap = now - previous
        return min(max(now - previous, 0.2 * self.period), 5.0 * self.period)

    def step(self) -> None:
        """Run one control cycle: read, check, observe, control, limit, write."""
        dt = self._cycle_dt()
        sample = self.backend.read()
        self._sample = sample
        with self._lock:
            valid = np.asarray(sample.valid, dtype=bool)
            tension = self._lc_gain * (sample.load_cell_v - self._lc_offset)
            tension = np.where(valid, tension, math.nan)
            self._measured |= valid
            self._tension = np.where(valid, tension, self._tension)
            stalled = self._check_stall()
            bad_hall = self._check_faults(sample, valid)
            # A reading outside [0, 2 pi) latches a fault and never reaches the observer,
            # whose cumulative angle it would make NaN for good.
            self._observe(sample, valid & ~bad_hall, dt)
            if self._restore:
                for i in [i for i in self._restore if valid[i]]:
                    self._apply_restore(i, float(sample.hall_angle[i]))

            self._watchdog()
            self._follow_modes()
            # Setpoint: the newest command, rate limited, never above the limit.
            tension_mode = self._mode == MODE_TENSION
            target = np.where(tension_mode, self._command, 0.0)
            zero = self._tripped & self._zero_on_timeout
            target = np.where(zero, 0.0, target)
            target = np.minimum(target, self._max_tension)
            step_max = self._rate_limit * dt
            self._setpoint += np.clip(target - self._setpoint, -step_max, step_max)
            self._setpoint = np.where(tension_mode, self._setpoint,
                                      np.where(np.isfinite(self._tension), self._tension, 0.0)
                                      .clip(0.0, None))

            # A zero setpoint means relax: no duty, and no integral winding up against a
            # slack tendon whose load cell reads a hair below zero.
            closed = tension_mode & valid & (self._setpoint > 0.0) & ~self._board
            measured = np.where(valid, self._tension, self._setpoint)
            if closed.any() or self._host_closed:
                duty = self.controller.update(
                    self._setpoint, measured, self.observer.velocity, closed, dt)
            else:  # nothing closes here, nor did (board mode): its state is clear already
                duty = np.zeros(self.n)
            self._host_closed = bool(closed.any())
            ramp = self._open_loop_rate * dt
            self._open_loop_duty += np.clip(self._open_loop_target - self._open_loop_duty,
                                            -ramp, ramp)
            duty = np.where(self._mode == MODE_OPEN_LOOP, self._open_loop_duty, duty)
            duty = self._pretension(duty, dt)
            # Board mode: the board closes the loop on the target (it rate-limits it the
            # same way as _setpoint here); procedures drive duty from here in both modes.
            on_board = tension_mode & self._board
            if stalled:
                # The readings this duty came from may predate the stall: send nothing
                # computed from them; the next cycle starts afresh. A board-mode setpoint
                # is not computed from readings: it goes on.
                duty = np.zeros(self.n)
            driving = self._driving()  # no mode changes after this in the cycle
            self._duty = self._limit_duty(duty, driving)
            self._target = np.where(driving & on_board, target, 0.0)
            if sample.control_terms is not None:
                terms = sample.control_terms
                raw = sum(terms[k] for k in ('p', 'i', 'd', 'damping', 'ff'))
                self._duty = np.where(on_board, np.clip(raw, -self._max_duty, self._max_duty)
                                      * driving, self._duty)
            self._t = self._next_time(dt)
            self._last_driven = np.where(driving & (self._duty != 0.0), self._t,
                                         self._last_driven)
            if self._captures:
                self._cancel_captures()
                self._serve_captures(sample)
            snap = None
            if self.on_state is not None:
                due = self._due()
                if due.any():
                    snap = self._make_snapshot(sample, due)
        if self.backend.board_control:
            self.backend.write_commands(self._target, self._duty, ~on_board, driving)
        else:
            self.backend.write(self._duty, driving)
        if snap is not None:
            self.on_state(snap)
        if self.on_cycle is not None:
            self.on_cycle(self.stamp_ns)

    def _driving(self) -> np.ndarray:
        """Which motors may be powered: the state machine's word, in an active loop."""
        return self.safety.driving()

    def _limit_duty(self, duty: np.ndarray, driving: np.ndarray) -> np.ndarray:
        """The last word on what reaches a motor: finite, within max_duty, 0 unless driving."""
        duty = np.where(np.isfinite(duty), duty, 0.0)
        duty = np.clip(duty, -self._max_duty, self._max_duty)
        return np.where(driving, duty, 0.0)

    def _check_stall(self) -> bool:
        """On hardware, a gap between cycles of stall_limit or more faults the driving."""
        gap, self._gap = self._gap, 0.0
        if not self.backend.simulated and self.deadlines.record(
                gap > DEADLINE_GAP_PERIODS * self.period):
            for i in np.flatnonzero(self._driving() & ~self._board):  # the host drives these
                self._latch(int(i), FAULT_HOST_OVERLOAD)
        c = self.counters
        c.longest_stall = max(c.longest_stall, gap)
        floor = max(STALL_GAP_PERIODS * self.period, 0.02)
        if gap < (min(floor, self.stall_limit) if self.stall_limit > 0.0 else floor):
            return False
        c.host_stalls += 1
        if self.stall_limit > 0.0 and gap >= self.stall_limit:
            # A board closing the loop holds its setpoint for board_setpoint_hold: only a
            # longer stall has made it act.
            held = (self._mode == MODE_TENSION) & self._board & (gap < self._hold)
            for i in np.flatnonzero(self._driving() & ~held):
                self._latch(int(i), FAULT_HOST_STALL)
        # Whatever came before the stall is old news: the controllers start again from
        # the readings of this cycle (bumpless, from the measured tension).
        self._seen_epoch[:] = -1
        self._follow_modes()
        return True

    def _check_faults(self, sample: SensorSample, valid: np.ndarray) -> np.ndarray:
        """Latch every fault this reading shows; returns where the Hall reading is bad."""
        v = sample.load_cell_v
        # The over-tension level: max_tension + margin, or, just after max_tension was
        # lowered, the tension now + margin while it comes down to the new limit. It follows
        # the tension filtered over ~20 ms, so that the load cell's noise cannot pull it
        # down under the next noisy reading.
        alpha = min(1.0, self.period / TENSION_FILTER)
        self._smooth_tension = np.where(
            np.isfinite(self._smooth_tension),
            self._smooth_tension + alpha * (self._tension - self._smooth_tension),
            self._tension)
        self._fault_level = np.maximum(
            self._fault_tension,
            np.fmin(self._fault_level, self._smooth_tension + (self._fault_tension
                                                               - self._max_tension)))
        with np.errstate(invalid='ignore'):
            bad_lc = valid & ~((v >= self._lc_min) & (v <= self._lc_max))
            bad_hall = valid & ~((sample.hall_angle >= 0.0) & (sample.hall_angle < 2 * math.pi))
            bad_current = valid & ~np.isfinite(sample.motor_current)
            over = valid & (self._tension > self._fault_level)
        for i in np.flatnonzero(bad_lc | bad_hall | bad_current):
            self._latch(int(i), FAULT_SENSOR_RANGE)
        for i in np.flatnonzero(over):
            self._latch(int(i), FAULT_OVER_TENSION)
        # Open loop nothing brings the tension down: a sweep or a pretension that goes
        # above max_tension ends there, before the fault level is reached.
        with np.errstate(invalid='ignore'):
            above = (valid & ((self._mode == MODE_OPEN_LOOP) | (self._mode == MODE_PRETENSION))
                     & (self._tension > self._max_tension))
        for i in np.flatnonzero(above):
            self.safety.disable(int(i), f'tension {self._tension[i]:.1f} N above max_tension '
                                f'{self._max_tension[i]:g} N in {MODE_NAMES[int(self._mode[i])]}')
        for i in np.flatnonzero(~valid & self._measured):
            self._latch(int(i), FAULT_COMMS_TIMEOUT)
        dev = sample.device_faults
        if len(dev) == self.n:
            lost = (dev & COMMS_TIMEOUT_BIT) != 0
            dev = dev & ~np.uint32(COMMS_TIMEOUT_BIT)
            for i in np.flatnonzero(lost):
                self._latch(int(i), FAULT_COMMS_TIMEOUT)
            for i in np.flatnonzero(dev != 0):
                self._latch(int(i), FAULT_DEVICE)
        self._current_causes = (bad_lc | bad_hall | bad_current, over, ~valid, dev)
        return bad_hall

    def _fault_causes(self, index: int) -> int:
        """Fault bits whose cause is still present at the latest cycle."""
        causes = getattr(self, '_current_causes', None)
        if causes is None:
            return 0
        rng, over, invalid, dev = causes
        bits = 0
        bits |= FAULT_SENSOR_RANGE if rng[index] else 0
        bits |= FAULT_OVER_TENSION if over[index] else 0
        bits |= FAULT_COMMS_TIMEOUT if invalid[index] else 0
        bits |= FAULT_DEVICE if len(dev) == self.n and dev[index] else 0
        bits |= FAULT_HOST_OVERLOAD if self.deadlines.overloaded else 0
        return bits & int(self._faults[index])

    def _latch(self, index: int, bit: int) -> None:
        if self.safety.latch(index, bit):
            self.counters.faults_latched[index] += 1

    def _follow_modes(self) -> None:
        """Start the controller afresh where the state machine changed state or epoch.

        Entering tension control is bumpless: the setpoint starts at the tension and
        ramps to the command.
        """
        changed = (self._mode != self._seen_mode) | (self.safety.epoch != self._seen_epoch)
        if not changed.any():
            return
        self.controller.reset(changed)
        entering = changed & (self._mode == MODE_TENSION)
        t = np.where(np.isfinite(self._tension), self._tension, 0.0).clip(0.0, None)
        self._setpoint = np.where(entering, t, self._setpoint)
        self._open_loop_duty = np.where(changed, 0.0, self._open_loop_duty)
        self._open_loop_target = np.where(changed & (self._mode != MODE_OPEN_LOOP), 0.0,
                                          self._open_loop_target)
        self._seen_mode = self._mode.copy()
        self._seen_epoch = self.safety.epoch.copy()

    def _watchdog(self) -> None:
        active = (self._mode == MODE_TENSION) & (self._timeout > 0)
        late = active & ((self._t - self._command_time) > self._timeout)
        for i in np.flatnonzero(late & ~self._tripped):
            i = int(i)
            self._tripped[i] = True
            self.counters.watchdog_trips[i] += 1
            if self._timeout_action[i] == 'disable':
                self.safety.watchdog_disable(i)

    def _due(self) -> np.ndarray:
        """Which actuators' state is due for publication now (and schedule the next)."""
        due = self._t + 1e-9 >= self._next_publish
        if due.any():
            self._next_publish = np.where(
                due, np.maximum(self._next_publish + self._state_period, self._t),
                self._next_publish)
        return due

    def _observe(self, sample: SensorSample, ok: np.ndarray, dt: float) -> None:
        """Feed the observer; refuse what it cannot unwrap safely (length unreferenced).

        Where the device counts turns itself (board mode) its multi-turn angle is taken as
        it is. Otherwise each new reading must come soon enough after the last one that the
        spool, at most MAX_SPOOL_SPEED, cannot have turned half a turn beyond what the
        velocity predicts; and the step taken must imply a physical speed. A reading that
        fails either is refused: the observer restarts from it, unreferenced, with why.
        """
        ob = self.observer
        n = self.n
        for i, why in (sample.turns_lost or {}).items():
            self._unreference(i, f'unreferenced: {why}; set a reference')
        multi = sample.multi_turn_angle if len(sample.multi_turn_angle) == n else None
        counted = (self._board & np.isfinite(multi)) if multi is not None else np.zeros(n, bool)
        rt = sample.reading_time if len(sample.reading_time) == n else None
        if rt is None:  # no reading times: the gap is the loop's time since a valid one
            fresh = ok
            gap = np.where(ob.initialised, ob.since_reading + dt, math.nan)
        else:
            fresh = ok & (rt != self._reading_time)
            gap = rt - self._reading_time
        with np.errstate(invalid='ignore'):
            reach = (MAX_SPOOL_SPEED + np.abs(ob.angular_velocity)) * gap
            too_long = fresh & ~counted & ob.initialised & np.isfinite(gap) & (reach >= math.pi)
        before = ob.cumulative_angle.copy()
        ob.update(sample.hall_angle, ok, dt, multi_turn=multi, counted=counted)
        with np.errstate(invalid='ignore', divide='ignore'):
            # Readings are stamped on arrival: a burst of them arrives closer together than
            # they were taken, at least a control period apart in host mode.
            speed = np.abs(ob.cumulative_angle - before) / np.maximum(gap, self.period)
            too_fast = fresh & ~too_long & ~counted & np.isfinite(gap) & (
                speed > MAX_SPOOL_SPEED)
        if rt is not None:
            self._reading_time = np.where(fresh, rt, self._reading_time)
        for i in np.flatnonzero(too_long | too_fast):
            i = int(i)
            if too_long[i]:
                why = (f'reading gap of {gap[i] * 1e3:.0f} ms: the spool may have turned more '
                       f'than half a turn (at up to {MAX_SPOOL_SPEED:g} rad/s)')
            else:
                why = (f'reading implies {speed[i]:.0f} rad/s, above the spool\'s '
                       f'{MAX_SPOOL_SPEED:g} rad/s')
            self._unreference(i, f'unreferenced: {why}; turns may be lost, set a reference')

    def _unreference(self, index: int, why: str) -> None:
        mask = np.zeros(self.n, dtype=bool)
        mask[index] = True
        self.observer.reset(mask)
        self._referenced[index] = False
        self._restore.pop(index, None)
        self.length_status[index] = why

    def _make_snapshot(self, sample: SensorSample, due: np.ndarray) -> LoopSnapshot:
        m = self._measured
        nan = math.nan
        ob = self.observer
        return LoopSnapshot(
            stamp_ns=self.stamp_ns,
            measured=m.copy(),
            mode=self._mode.copy(),
            faults=self._faults.copy(),
            watchdog_tripped=self._tripped.copy(),
            tension=self._tension.copy(),
            setpoint=self._setpoint.copy(),
            command=self._command.copy(),
            duty=self._duty.copy(),
            motor_current=np.where(m, sample.motor_current, nan),
            spool_angle=np.where(ob.initialised, ob.cumulative_angle, nan),
            spool_angle_raw=np.where(m, sample.hall_angle, nan),
            length=np.where(ob.initialised, ob.length, nan),
            velocity=np.where(ob.initialised, ob.velocity, nan),
            length_referenced=self._referenced.copy(),
            **control_terms(self.controller, self._board, sample),
            due=due,
        )

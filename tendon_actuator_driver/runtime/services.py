"""The node's per-actuator services: enable, stop, fault clearing and the procedures.

`ActuatorServices` creates every service of an `ActuatorNode` on configure and destroys
them on cleanup, once no request of theirs is being served (`ServiceGroup`). The enable
and stop services answer at once and never wait behind anything; clear_fault, tare,
pretension and the feedforward calibration take seconds, run one at a time per actuator
in the order they arrived, and never hold up another actuator's. Every such request is
bound to the stops its actuator had when it arrived (`requests.RequestGate`): a stop
refuses it, queued or not yet begun, with what stopped it. Every request is validated
before anything moves, and every procedure runs under a ticket of the actuator's safety
state machine (`core.safety`): any stop cancels it at once, and the service then answers
with what stopped it.
"""

from __future__ import annotations

import math
import threading
from typing import Callable, Optional

import numpy as np
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool, Trigger
from tendon_actuator_msgs.srv import CalibrateFeedforward, SetLengthReference

from .control_loop import MODE_PRETENSION, Refused
from ..core.calibration import (PAPER_DUTIES, SWEEP_RAMP_RATE, SweepGuard, TAKE_UP_TAUT,
                                TAKE_UP_TIME, fit_feedforward, sweep_time, take_up_duty)
from .loop_types import HARDWARE_MAX_TENSION
from .params import SPECS
from .requests import RequestGate, serve_in_turn

#: Bounds of a calibration request: steps, hold time per step (s), the whole sweep (s).
MAX_SWEEP_STEPS = 20
HOLD_RANGE = (0.1, 60.0)
DEFAULT_HOLD = 2.5
MAX_SWEEP_TIME = 900.0
#: Tare's evidence that the tendon is at rest and unloaded: the motor unpowered for
#: TARE_REST s, then over TARE_WINDOW s the reading steady within TARE_STEADY N and the
#: spool still within TARE_STILL m/s, both judged on the means of TARE_CHUNKS parts.
TARE_REST = 1.0
TARE_WINDOW = 0.5
TARE_STEADY = 1.0
TARE_STILL = 0.001
TARE_CHUNKS = 5
#: The sweep watches the tension in captures this long (s of loop time): a step whose
#: tension reaches the guard's cut level is cut within one of them.
SWEEP_WATCH = 0.02
#: Prior slope of steady tension on duty (N) when the actuator has no kff yet: 1.5 times
#: the default plant's ~465 N, so that the first step's prediction errs high.
PRIOR_SLOPE = 700.0
#: How often a step is measured again after a host stall restarted its duty ramp.
SWEEP_RESTARTS = 5


class SweepCut(Exception):
    """A sweep step was cut: its measured tension reached the guard's cut level."""


class ServiceGroup(ReentrantCallbackGroup):
    """A reentrant callback group that knows how many of its requests are being served.

    rclpy sends a service's response after its callback returned; a service destroyed in
    between (cleanup) made the executor raise InvalidHandle and the node die. `close`
    stops the group taking new requests and waits until none is being served, so the
    services are destroyed only when no request of theirs is in flight.
    """

    def __init__(self) -> None:
        super().__init__()
        self._busy = threading.Condition()
        self._serving = 0
        self._closing = False
        self._then: Optional[Callable[[], None]] = None

    def can_execute(self, entity) -> bool:
        return not self._closing

    def beginning_execution(self, entity) -> bool:
        with self._busy:
            if self._closing:
                return False
            self._serving += 1
            return True

    def ending_execution(self, entity) -> None:
        with self._busy:
            self._serving -= 1
            then = self._then if self._serving == 0 else None
            self._then = None if then is not None else self._then
            self._busy.notify_all()
        if then is not None:
            then()

    def close(self, then: Callable[[], None], timeout: float) -> bool:
        """Take no new request; run `then` once none is being served.

        Waits up to `timeout` s; a request still served then runs `then` itself when it
        ends. Returns True when `then` ran here.
        """
        with self._busy:
            self._closing = True
            if not self._busy.wait_for(lambda: self._serving == 0, timeout):
                self._then = then
                return False
        then()
        return True


class ActuatorServices:
    """Every service of one ActuatorNode, from its configure to its cleanup."""

    def __init__(self, node) -> None:
        self._node = node
        self._handles: list = []
        h = self._handles
        # Every service may run beside any other: enable and the stops answer at once and
        # never wait behind a slow request (a sweep, a clear_fault waiting for the boards).
        # The slow requests of one actuator run one at a time in the order they arrived,
        # each bound to the stops seen on arrival (`requests.RequestGate`).
        self._group = group = ServiceGroup()
        self._gate = RequestGate(len(node.names))
        for i, n in enumerate(node.names):
            h.append(node.create_service(SetBool, f'{n}/enable',
                                         lambda rq, rs, i=i: self._enable_callback(i, rq, rs),
                                         callback_group=group))
            h.append(node.create_service(Trigger, f'{n}/emergency_stop',
                                         lambda rq, rs, i=i: self._estop_callback(i, rs),
                                         callback_group=group))
            for srv_type, name, work, what in (
                    (Trigger, 'clear_fault', self._clear, 'clear_fault'),
                    (Trigger, 'tare', self._tare, 'tare'),
                    (Trigger, 'pretension', self._pretension, 'pretension'),
                    (CalibrateFeedforward, 'calibrate_feedforward', self._calibrate,
                     'calibration')):
                h.append(node.create_service(srv_type, f'{n}/{name}',
                                             self._queued(i, work, what),
                                             callback_group=group))
            h.append(node.create_service(
                SetLengthReference, f'{n}/set_length_reference',
                lambda rq, rs, i=i: self._length_callback(i, rq, rs), callback_group=group))
        h.append(node.create_service(Trigger, 'emergency_stop',
                                     lambda rq, rs: self._estop_callback(None, rs),
                                     callback_group=group))

    def destroy(self, timeout: float = 5.0) -> None:
        """Destroy every service once none is serving a request (idempotent).

        Call it after stopping the loop: every procedure then ends at once. A request
        still served after `timeout` s destroys the services itself when it ends.
        """
        handles, self._handles = self._handles, []

        def destroy():
            for service in handles:
                self._node.destroy_service(service)
        if handles and not self._group.close(destroy, timeout):
            self._node.get_logger().warning(
                f'cleanup: a service request is still being served after {timeout:g} s; '
                'the services go when it ends')

    def _queued(self, index: int, work, what: str):
        """A slow service's callback: bound to the stops on arrival, then in turn."""
        def callback(request, response):
            loop = self._loop(response)
            if loop is None:
                return response
            try:  # bound to the stops as they are now, on arrival
                return serve_in_turn(self._gate, loop, index,
                                     lambda since: work(index, request, response, since))
            except Refused as e:
                response.success = False
                response.message = f'{what} refused: {e}'
                return response
        return callback

    def _loop(self, response):
        """The control loop, or None with the response saying the node is not configured."""
        loop = self._node.loop  # once: cleanup may drop it from another thread
        if loop is None:
            response.success = False
            response.message = 'the node is not configured'
        return loop

    def _enable_callback(self, index, request, response):
        loop = self._loop(response)
        if loop is None:
            return response
        reason = loop.enable(index, bool(request.data))
        response.success = reason is None
        response.message = reason or ('enabled' if request.data else 'disabled')
        return response

    def _estop_callback(self, index, response):
        loop = self._loop(response)
        if loop is None:
            return response
        loop.emergency_stop(index)
        who = 'all actuators' if index is None else self._node.names[index]
        self._node.get_logger().warning(f'emergency stop: {who}')
        response.success = True
        response.message = f'emergency stop latched on {who}; clear_fault to release'
        return response

    def _clear(self, index, request, response, since):
        loop, backend = self._node.loop, self._node.backend
        if loop is None or backend is None:
            response.message = 'the node is not configured'
            return response
        seen = int(loop.faults[index])  # only these: not one latched while we clear
        if not backend.clear_faults(index):
            response.success = False
            response.message = 'the device did not clear its faults'
            return response
        # Judge the causes on readings taken after the device answered, not before.
        try:
            loop.capture(index, 2 * loop.period)
        except (Refused, TimeoutError) as e:
            response.message = f'clear_fault: {e}'
            return response
        reason = loop.clear_fault(index, seen, since)
        response.success = reason is None
        response.message = reason or 'faults cleared; actuator disabled, enable to drive'
        return response

    def _tare(self, index, request, response, since):
        """Zero the load cell, only on evidence that the tendon is at rest and unloaded."""
        loop = self._loop(response)
        if loop is None:
            return response
        name = self._node.names[index]
        settings = loop.settings[index]
        try:
            ticket = loop.begin_procedure(index, 'tare', since)
        except Refused as e:
            response.message = f'tare refused: {e}'
            return response
        try:
            rest = loop.unpowered_for(index)
            if rest < TARE_REST:
                raise Refused(f'the motor was powered {rest:.2f} s ago; tare needs it '
                              f'unpowered for {TARE_REST:g} s, so the tendon has come to rest')
            rows = loop.capture(index, TARE_WINDOW,
                                lambda s, i: (s.load_cell_v[i], loop.observer.velocity[i]),
                                ticket=ticket)
            volts = np.array([v[0] for _, v in rows])
            speed = np.array([v[1] for _, v in rows])
            if volts.size < 2 * TARE_CHUNKS or not np.all(np.isfinite(volts)):
                raise Refused('no valid load-cell readings')
            if not np.all(np.isfinite(speed)):
                raise Refused('no spool angle reading: cannot tell whether the spool is still')
            gain = settings.load_cell_gain
            # Means over a tenth of a second each: the noise averages out, a tendon that
            # is being pulled or is still relaxing does not.
            chunks = np.array_split(volts, TARE_CHUNKS)
            means = np.array([c.mean() for c in chunks]) * gain
            if np.ptp(means) > TARE_STEADY:
                raise Refused(f'the reading is not steady: it moved {np.ptp(means):.2f} N within '
                              f'{TARE_WINDOW:g} s (at most {TARE_STEADY:g} N)')
            moving = max(abs(c.mean()) for c in np.array_split(speed, TARE_CHUNKS))
            if moving > TARE_STILL:
                raise Refused(f'the spool is moving ({moving * 1e3:.2f} mm/s)')
            offset = float(volts.mean())
            change = (offset - settings.load_cell_offset) * gain
            if abs(change) > settings.tare_max_correction:
                raise Refused(
                    f'the tendon looks loaded: the zero would move by {change:.1f} N, more '
                    f'than tare_max_correction {settings.tare_max_correction:g} N; unload '
                    'it, or raise tare_max_correction if the offset really moved')
        except Refused as e:
            loop.finish_procedure(ticket, reason='tare refused')
            response.message = f'tare refused: {e}'
            return response
        loop.finish_procedure(ticket, reason='tare done')
        result = self._node.set_parameters(
            [Parameter(f'{name}.load_cell_offset', value=offset)])[0]
        response.success = result.successful
        response.message = (f'load_cell_offset = {offset:.6f} V (zero moved by {change:.2f} N)'
                            if result.successful else f'tare refused: {result.reason}')
        return response

    def _pretension(self, index, request, response, since):
        """Take up slack, set the length reference at the taut point, hold the pretension."""
        loop = self._loop(response)
        if loop is None:
            return response
        reason = loop.start_pretension(index, since)
        if reason is not None:
            response.message = f'pretension refused: {reason}'
            return response
        timeout = loop.settings[index].pretension_timeout
        pause = threading.Event()
        wall = 2.0 + timeout / max(loop.real_time_factor or 1.0, 0.01)
        waited = 0.0
        while loop.pretension_result(index) is None and waited < wall:
            if loop.modes[index] != MODE_PRETENSION:
                break
            pause.wait(0.01)
            waited += 0.01
        result = loop.pretension_result(index) or 'failed: interrupted'
        response.success = result.startswith('ok')
        response.message = result
        self._node.get_logger().info(f'{self._node.names[index]}: pretension {result}')
        return response

    def _length_callback(self, index, request, response):
        loop = self._loop(response)
        if loop is None:
            return response
        low, high = SPECS['initial_length'].low, SPECS['initial_length'].high
        if not (math.isfinite(request.length) and low <= request.length <= high):
            response.message = (f'length {request.length:.6g} m refused: allowed {low:g} '
                                f'to {high:g} m (as initial_length)')
            return response
        reason = loop.set_length_reference(index, request.length)
        response.success = reason is None
        response.message = reason or f'tendon length set to {request.length:.6f} m'
        return response

    @staticmethod
    def check_sweep(request, max_duty: float):
        """The sweep a calibration request asks for: (duties, hold, min_r2).

        Raises Refused with the reason; nothing has moved when it refuses.
        """
        duties = [float(d) for d in request.duties] or list(PAPER_DUTIES)
        hold = float(request.hold_time)
        min_r2 = float(request.min_r_squared)
        if not math.isfinite(hold) or hold < 0.0:
            raise Refused(f'hold_time {hold!r} must be finite and >= 0 (0: default)')
        hold = hold or DEFAULT_HOLD
        if not HOLD_RANGE[0] <= hold <= HOLD_RANGE[1]:
            raise Refused(f'hold_time {hold:g} s is outside [{HOLD_RANGE[0]:g}, '
                          f'{HOLD_RANGE[1]:g}] s')
        if not math.isfinite(min_r2) or not 0.0 <= min_r2 <= 1.0:
            raise Refused(f'min_r_squared {min_r2!r} must be in [0, 1] (0: default)')
        min_r2 = min_r2 or 0.99
        if len(duties) > MAX_SWEEP_STEPS:
            raise Refused(f'{len(duties)} duty steps: at most {MAX_SWEEP_STEPS}')
        bad = [d for d in duties if not (math.isfinite(d) and 0.0 < d <= max_duty)]
        if bad:
            raise Refused(f'duties must be in (0, max_duty={max_duty:g}]: {bad}')
        if len(set(duties)) < 2:
            raise Refused(f'a fit needs at least two distinct duties, got {sorted(set(duties))}')
        total = sweep_time(duties, hold)
        if total > MAX_SWEEP_TIME:
            raise Refused(f'the sweep would take {total:.0f} s, more than {MAX_SWEEP_TIME:g} s')
        return duties, hold, min_r2

    def _calibrate(self, index, request, response, since):
        """Open-loop duty sweep, steady state per step, linear fit, Kff on a good fit.

        The sweep takes up slack at a small duty, then runs its steps in ascending order,
        each ramped at SWEEP_RAMP_RATE; a `SweepGuard` skips every step whose predicted
        peak would exceed max_tension and cuts one whose measured tension comes near it,
        and the fit then uses the steps completed. Runs as a procedure: any stop
        (disable, emergency stop, a fault, deactivation, Ctrl-C) cancels it at once and
        the motor is not driven again. It ends with the actuator disabled.
        """
        loop = self._loop(response)
        if loop is None:
            return response
        name = self._node.names[index]
        log = self._node.get_logger()
        settings = loop.settings[index]
        try:
            if not settings.max_tension > 0.0:  # SweepGuard needs a positive limit
                raise Refused('max_tension is 0 N: no step may pull; raise it first')
            if int(loop.faults[index]):
                raise Refused('a fault is latched: clear_fault first')
            duties, hold, min_r2 = self.check_sweep(request, settings.max_duty)
            kff = settings.gains.kff
            guard = SweepGuard(min(settings.max_tension, HARDWARE_MAX_TENSION),
                               1.0 / kff if kff > 0.0 else PRIOR_SLOPE)
            ticket = loop.begin_procedure(index, 'calibration', since)
        except Refused as e:
            response.message = f'calibration refused: {e}'
            return response
        try:
            stopped = self._sweep(loop, index, ticket, sorted(duties), hold, guard)
        except (Refused, TimeoutError) as e:
            loop.finish_procedure(ticket, reason='calibration aborted')
            response.message = f'sweep aborted: {e}'
            log.warning(f'{name}: {response.message}')
            return response
        loop.finish_procedure(ticket, reason='calibration finished; enable to drive')
        if stopped:
            log.warning(f'{name}: sweep stopped early: {stopped}')
        steady = guard.tensions
        response.duty_steps = list(guard.duties)
        response.steady_tension = list(steady)
        response.steps_done, response.steps_planned = len(steady), len(duties)
        note = f'; sweep stopped after {len(steady)} steps: {stopped}' if stopped else ''
        try:
            fit = fit_feedforward(np.array(guard.duties), np.array(steady))
        except (ValueError, np.linalg.LinAlgError) as e:
            response.message = f'no fit: {e}{note}; actuator disabled, enable to drive'
            return response
        response.success = not stopped and len(steady) == len(duties)
        response.kff = float(fit.kff)
        response.r_squared = float(fit.r_squared)
        refusal = fit.refusal(min_r2)
        if refusal is not None:
            response.message = f'{fit.summary()}: not adopted: {refusal}'
        elif not request.adopt:
            response.message = f'{fit.summary()}: not adopted (adopt=false)'
        else:
            result = self._node.set_parameters(
                [Parameter(f'{name}.kff', value=float(fit.kff))])[0]
            response.adopted = result.successful
            response.message = (f'{fit.summary()}: adopted' if result.successful
                                else f'{fit.summary()}: kff refused: {result.reason}')
        response.message += note + '; actuator disabled, enable to drive'
        return response

    def _sweep(self, loop, index, ticket, duties, hold, guard):
        """Take up slack, then run each step the guard allows; returns why it stopped early.

        Returns None when every step ran. Raises Refused or TimeoutError when the
        procedure is cancelled (nothing more is driven then).
        """
        log = self._node.get_logger()
        name = self._node.names[index]
        d0 = take_up_duty(duties)
        try:
            rows = []
            loop.set_open_loop(ticket, d0, SWEEP_RAMP_RATE)
            rows += self._watch(loop, index, ticket, TAKE_UP_TIME[0] + d0 / SWEEP_RAMP_RATE,
                                guard)
            # Until the tendon reads taut and steady over two quarter-seconds.
            last = float(np.nanmean([v for t, v in rows if t >= rows[-1][0] - 0.25]))
            while rows[-1][0] - rows[0][0] < TAKE_UP_TIME[1]:
                chunk = self._watch(loop, index, ticket, 0.25, guard)
                rows += chunk
                before, last = last, float(np.nanmean([v for _, v in chunk]))
                if last >= TAKE_UP_TAUT and abs(last - before) < 1.0:
                    break
            guard.take_up(d0, last)
            level = d0
            for d in duties:
                reason = guard.refusal(d)
                if reason is not None:
                    loop.set_open_loop(ticket, 0.0, SWEEP_RAMP_RATE)
                    loop.capture(index, level / SWEEP_RAMP_RATE + min(hold, 1.0),
                                 ticket=ticket)
                    return reason
                log.info(f'{name}: open-loop duty {d:.2f} for {hold:g} s')
                loop.set_open_loop(ticket, d, SWEEP_RAMP_RATE)
                stalls = loop.counters.host_stalls
                rows = self._watch(loop, index, ticket, hold + abs(d - level) / SWEEP_RAMP_RATE,
                                   guard)
                # On hardware a host stall (a cycle gap of 20 ms or more) restarts the
                # open-loop duty from 0: measure the step again once the ramp is back.
                restarts = 0
                while loop.counters.host_stalls != stalls:
                    if restarts == SWEEP_RESTARTS:
                        loop.set_open_loop(ticket, 0.0, SWEEP_RAMP_RATE)
                        loop.capture(index, d / SWEEP_RAMP_RATE + min(hold, 1.0),
                                     ticket=ticket)
                        return (f'host stalls restarted the duty {d:g} step '
                                f'{restarts + 1} times; the steps before it are fitted')
                    restarts += 1
                    stalls = loop.counters.host_stalls
                    rows = self._watch(loop, index, ticket, hold + d / SWEEP_RAMP_RATE, guard)
                rows = np.array(rows)
                window = rows[:, 0] >= rows[-1, 0] - min(0.5, hold / 4)
                guard.add(d, float(np.mean(rows[window, 1])), float(np.max(rows[:, 1])))
                loop.set_open_loop(ticket, 0.0, SWEEP_RAMP_RATE)
                self._watch(loop, index, ticket, d / SWEEP_RAMP_RATE + min(hold, 1.0), guard)
                level = 0.0
        except SweepCut as e:
            loop.capture(index, min(hold, 1.0), ticket=ticket)
            return str(e)
        return None

    @staticmethod
    def _watch(loop, index, ticket, duration, guard):
        """Capture (t, tension) for `duration`, cutting the drive at the guard's level."""
        rows = []
        end = loop.time + duration
        while True:
            left = end - loop.time
            if left <= 0.0 and rows:
                return rows
            chunk = loop.capture(index, max(min(SWEEP_WATCH, left), 0.0), ticket=ticket)
            rows += chunk
            peak = float(np.nanmax([v for _, v in chunk] or [0.0]))
            if peak >= guard.cut_level:
                loop.set_open_loop(ticket, 0.0)
                raise SweepCut(f'tension {peak:.1f} N reached {guard.cut_level:.0f} N '
                               f'({guard.max_tension:g} N max_tension): step cut')

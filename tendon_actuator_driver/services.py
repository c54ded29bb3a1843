"""The node's per-actuator services: enable, stop, fault clearing and the procedures.

`ActuatorServices` creates every service of an `ActuatorNode` on configure and destroys
them on cleanup. The enable, stop and fault services answer at once; tare, pretension
and the feedforward calibration take seconds and run in a callback group of their own,
so an emergency stop is never queued behind them.
"""

from __future__ import annotations

import threading

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool, Trigger
from tendon_actuator_msgs.srv import CalibrateFeedforward, SetLengthReference

from .control_loop import MODE_DISABLED, MODE_FAULT, MODE_PRETENSION, describe_faults
from .core.calibration import fit_feedforward

PAPER_SWEEP = (0.08, 0.16, 0.24, 0.32, 0.40, 0.48)
#: Duty ramp of the calibration sweep (1/s): no step excites the spring mode.
SWEEP_RAMP_RATE = 1.0


class ActuatorServices:
    """Every service of one ActuatorNode, from its configure to its cleanup."""

    def __init__(self, node) -> None:
        self._node = node
        self._slow_group = MutuallyExclusiveCallbackGroup()
        self._handles: list = []
        h = self._handles
        for i, n in enumerate(node.names):
            h.append(node.create_service(SetBool, f'{n}/enable',
                                         lambda rq, rs, i=i: self._enable_callback(i, rq, rs)))
            h.append(node.create_service(Trigger, f'{n}/emergency_stop',
                                         lambda rq, rs, i=i: self._estop_callback(i, rs)))
            h.append(node.create_service(Trigger, f'{n}/clear_fault',
                                         lambda rq, rs, i=i: self._clear_callback(i, rs)))
            h.append(node.create_service(
                Trigger, f'{n}/tare', lambda rq, rs, i=i: self._tare_callback(i, rs),
                callback_group=self._slow_group))
            h.append(node.create_service(
                Trigger, f'{n}/pretension', lambda rq, rs, i=i: self._pretension_callback(i, rs),
                callback_group=self._slow_group))
            h.append(node.create_service(
                SetLengthReference, f'{n}/set_length_reference',
                lambda rq, rs, i=i: self._length_callback(i, rq, rs)))
            h.append(node.create_service(
                CalibrateFeedforward, f'{n}/calibrate_feedforward',
                lambda rq, rs, i=i: self._calibrate_callback(i, rq, rs),
                callback_group=self._slow_group))
        h.append(node.create_service(Trigger, 'emergency_stop',
                                     lambda rq, rs: self._estop_callback(None, rs)))

    def destroy(self) -> None:
        """Destroy every service (idempotent)."""
        for service in self._handles:
            self._node.destroy_service(service)
        self._handles = []

    def _enable_callback(self, index, request, response):
        reason = self._node.loop.enable(index, bool(request.data))
        response.success = reason is None
        response.message = reason or ('enabled' if request.data else 'disabled')
        return response

    def _estop_callback(self, index, response):
        self._node.loop.emergency_stop(index)
        who = 'all actuators' if index is None else self._node.names[index]
        self._node.get_logger().warning(f'emergency stop: {who}')
        response.success = True
        response.message = f'emergency stop latched on {who}; clear_fault to release'
        return response

    def _clear_callback(self, index, response):
        if not self._node.backend.clear_faults(index):
            response.success = False
            response.message = 'the device did not clear its faults'
            return response
        # Judge the causes on readings taken after the device answered, not before.
        self._node.loop.capture(index, 2 * self._node.loop.period)
        reason = self._node.loop.clear_fault(index)
        response.success = reason is None
        response.message = reason or 'faults cleared; actuator disabled, enable to drive'
        return response

    def _tare_callback(self, index, response):
        name = self._node.names[index]
        if self._node.loop.modes[index] not in (MODE_DISABLED, MODE_FAULT):
            response.success = False
            response.message = ('disable the actuator first: tare needs the tendon unloaded '
                                f'(mode {int(self._node.loop.modes[index])})')
            return response
        try:
            offset = self._node.loop.mean_load_cell_v(index, 0.2)
        except (RuntimeError, TimeoutError) as e:
            response.success = False
            response.message = f'tare failed: {e}'
            return response
        result = self._node.set_parameters(
            [Parameter(f'{name}.load_cell_offset', value=offset)])[0]
        response.success = result.successful
        response.message = (f'load_cell_offset = {offset:.6f} V' if result.successful
                            else f'tare refused: {result.reason}')
        return response

    def _pretension_callback(self, index, response):
        """Take up slack, set the length reference at the taut point, hold the pretension."""
        loop = self._node.loop
        reason = loop.start_pretension(index)
        if reason is not None:
            response.message = f'pretension refused: {reason}'
            return response
        timeout = loop.settings[index].pretension_timeout
        done = threading.Event()
        wall = 2.0 + timeout / max(loop.real_time_factor or 1.0, 0.01)
        waited = 0.0
        while loop.pretension_result(index) is None and waited < wall:
            if loop.modes[index] != MODE_PRETENSION:
                break
            done.wait(0.01)
            waited += 0.01
        result = loop.pretension_result(index) or 'interrupted (mode changed)'
        response.success = result.startswith('ok')
        response.message = result
        self._node.get_logger().info(f'{self._node.names[index]}: pretension {result}')
        return response

    def _length_callback(self, index, request, response):
        reason = self._node.loop.set_length_reference(index, request.length)
        response.success = reason is None
        response.message = reason or f'tendon length set to {request.length:.6f} m'
        return response

    def _calibrate_callback(self, index, request, response):
        """Open-loop duty sweep, steady state per step, linear fit, Kff on a good fit."""
        loop = self._node.loop
        name = self._node.names[index]
        duties = list(request.duties) or list(PAPER_SWEEP)
        hold = request.hold_time if request.hold_time > 0 else 2.5
        min_r2 = request.min_r_squared if request.min_r_squared > 0 else 0.99
        max_duty = loop.settings[index].max_duty
        bad = [d for d in duties if not (0.0 < d <= max_duty)]
        if bad:
            response.message = f'duties must be in (0, max_duty={max_duty}]: {bad}'
            return response
        was_enabled = loop.modes[index] != MODE_DISABLED
        steady = []
        try:
            for d in duties:
                self._node.get_logger().info(f'{name}: open-loop duty {d:.2f} for {hold:g} s')
                loop.set_open_loop(index, d, SWEEP_RAMP_RATE)
                rows = np.array(loop.capture(index, hold + d / SWEEP_RAMP_RATE))
                if loop.faults[index]:
                    raise RuntimeError(describe_faults(int(loop.faults[index])))
                window = rows[:, 0] >= rows[-1, 0] - min(0.5, hold / 4)
                steady.append(float(np.mean(rows[window, 1])))
                loop.set_open_loop(index, 0.0, SWEEP_RAMP_RATE)
                loop.capture(index, d / SWEEP_RAMP_RATE + min(hold, 1.0))
        except (RuntimeError, TimeoutError) as e:
            loop.enable(index, False)
            response.message = f'sweep aborted: {e}'
            return response
        loop.enable(index, False)
        if was_enabled:
            loop.enable(index, True)
        fit = fit_feedforward(np.array(duties), np.array(steady))
        response.success = True
        response.kff = float(fit.kff)
        response.r_squared = float(fit.r_squared)
        response.duty_steps = [float(d) for d in duties]
        response.steady_tension = steady
        if request.adopt and fit.good(min_r2):
            result = self._node.set_parameters([Parameter(f'{name}.kff', value=float(fit.kff))])[0]
            response.adopted = result.successful
            response.message = (f'kff = {fit.kff:.6g} adopted (R^2 = {fit.r_squared:.4f})'
                                if result.successful else f'kff refused: {result.reason}')
        else:
            response.message = (f'kff = {fit.kff:.6g}, R^2 = {fit.r_squared:.4f}: '
                                + ('not adopted (adopt=false)' if request.adopt is False
                                   and fit.good(min_r2) else
                                   f'fit below R^2 {min_r2}, not adopted'))
        return response

"""`ros2 run tendon_actuator autotune`: identify a running actuator and propose its gains.

    autotune --actuator A --rise-time S --overshoot F [--setpoint N] [--pretension N]
             [--max-error F] [--ident-time S] [--node NAME] [--adopt]

Works on whatever actuator node is running, the sim or the driver, through its topics
and parameter services only (`<a>/state`, `<a>/tension_command`, `<a>/enable`,
`<node>/set_parameters`):

1. pre-tension: hold `--pretension` N with the actuator's current gains, so the tendon is
   taut and the slack plays no part;
2. identification: `--ident-time` s of setpoint steps between the pre-tension and
   `--setpoint`, still with the current gains, recording duty, tension, length and
   velocity from the state topic;
3. fit the reduced plant (steady gain, mass, stiffness, damping, friction, delay) and
   design kp, ki, kff, kv (kd = 0) for the request on it, printing the fitted model, the
   proposed gains and the metrics the model predicts (`core/tuning.py`);
4. verification: set the proposed gains, step from the pre-tension to the setpoint, and
   print the measured rise time, overshoot and steady-state error;
5. restore: the old gains (unless --adopt and the request was met), the old setpoint,
   the old enable state and state rate.

Time is the actuator's own (state stamps), so a sim running faster or slower than real
time runs the same experiment. Exit status: 0 when the measured metrics meet the
request, 1 when they do not or the run fails (no node, fault, node gone), 2 on bad
arguments, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
from rcl_interfaces.msg import ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from tendon_actuator_msgs.msg import ActuatorState

from ..core.controller import ControllerGains, TUNED
from ..core.metrics import StepMetrics
from ..core.tuning import (design_gains, fit_plant, identification_setpoints,
                           MEASURED_SMOOTHING, measure_step, Request, step_timing)
from ..runtime.signals import ignore_signals
from .session import close_session, interrupted, open_session

#: Gains the design sets; d_filter is kept as it is.
DESIGNED = ('kp', 'ki', 'kd', 'kff', 'kv')
SAVED = DESIGNED + ('d_filter',)
LIMITS = ('max_duty', 'max_setpoint_rate', 'max_tension', 'state_rate')
#: The fit wants at least this state rate (Hz); a slower one is raised for the run.
MIN_STATE_RATE = 200.0
STATE_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
MODE_NAMES = {ActuatorState.MODE_DISABLED: 'disabled', ActuatorState.MODE_TENSION: 'tension',
              ActuatorState.MODE_OPEN_LOOP: 'open loop', ActuatorState.MODE_FAULT: 'fault'}


class AutotuneError(Exception):
    """The run cannot go on: say what is wrong and stop (exit 1)."""


class UsageError(Exception):
    """The request cannot be run as given (exit 2)."""


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The command line (without the program name and ROS arguments)."""
    parser = argparse.ArgumentParser(
        prog='autotune', description=__doc__.splitlines()[0].split(': ', 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='Needs a running sim or driver node with the actuator enabled.\n'
               'example: ros2 run tendon_actuator autotune --actuator biceps --rise-time 0.3 '
               '--overshoot 0.05\n'
               'Exit status: 0 request met, 1 not met or run failed, 2 bad arguments.')
    parser.add_argument('--actuator', required=True, help='name of the actuator to tune')
    parser.add_argument('--rise-time', type=float, required=True,
                        help='largest 10-90 %% rise time of the step (s)')
    parser.add_argument('--overshoot', type=float, required=True,
                        help='largest overshoot, a fraction of the step (0.05 = 5 %%)')
    parser.add_argument('--setpoint', type=float, default=150.0,
                        help='tension after the step (N; default 150)')
    parser.add_argument('--pretension', type=float, default=20.0,
                        help='tension held before identifying and before the step (N; '
                             'default 20)')
    parser.add_argument('--max-error', type=float, default=0.05,
                        help='largest steady-state error, a fraction of the setpoint '
                             '(default 0.05)')
    parser.add_argument('--ident-time', type=float, default=4.0,
                        help='length of the identification (s; default 4)')
    parser.add_argument('--node', default='tendon_actuator',
                        help='the actuator node, with its namespace if any '
                             '(default tendon_actuator)')
    parser.add_argument('--adopt', action='store_true',
                        help='keep the proposed gains when the measured step meets the '
                             'request (default: restore the old gains)')
    parser.add_argument('--wait', type=float, default=20.0,
                        help='how long to wait for the node to appear (s; default 20)')
    return parser.parse_args(argv)


def _stamp(msg: ActuatorState) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def format_gains(g: Dict[str, float]) -> str:
    """`kp=... ki=...` as printed, and as --adopt sets them (6 significant digits)."""
    return ' '.join(f'{k}={g[k]:.6g}' for k in SAVED if k in g)


def metrics_line(label: str, m: StepMetrics) -> str:
    """One row of the metrics table."""
    return (f'{label:<10} {m.rise_time * 1e3:9.0f} ms {m.overshoot * 100:9.1f} % '
            f'{m.steady_state_error * 100:9.2f} %')


class Link:
    """The actuator as seen through its topics and its node's parameter services."""

    def __init__(self, node, executor: SingleThreadedExecutor, target: str,
                 actuator: str) -> None:
        self.node = node
        self.executor = executor
        self.actuator = actuator
        target = '/' + target.strip('/')
        self.target = target
        ns = target.rsplit('/', 1)[0]
        base = f'{ns}/{actuator}'
        self.states: List[ActuatorState] = []
        self.out_of_order = 0
        """States older than the one before: two nodes publishing one actuator."""
        self._last_arrival = time.monotonic()
        node.create_subscription(ActuatorState, f'{base}/state', self._state_callback,
                                 STATE_QOS)
        self._pub = node.create_publisher(Float64, f'{base}/tension_command', 10)
        self._enable = node.create_client(SetBool, f'{base}/enable')
        self._params = AsyncParameterClient(node, target)
        self.state_topic = f'{base}/state'

    def _state_callback(self, msg: ActuatorState) -> None:
        if msg.measured:
            if self.states and _stamp(msg) < _stamp(self.states[-1]):
                self.out_of_order += 1
            self.states.append(msg)
            self._last_arrival = time.monotonic()

    def last(self) -> Optional[ActuatorState]:
        """The newest measured state, if any."""
        return self.states[-1] if self.states else None

    def now(self) -> float:
        """The actuator's time: the stamp of its latest state (s)."""
        return _stamp(self.states[-1])

    def spin_until(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        """Spin until `predicate()`; AutotuneError after `timeout` s of wall time."""
        deadline = time.monotonic() + timeout
        # Time spent not spinning (fitting, designing) is no silence of the node.
        self._last_arrival = max(self._last_arrival, time.monotonic() - 0.5)
        while not predicate():
            if time.monotonic() > deadline:
                raise AutotuneError(f'timed out after {timeout:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.02)

    def check(self) -> None:
        """Fail when the actuator faults or leaves tension control, or its node went."""
        if self.out_of_order:
            raise AutotuneError(f'states on {self.state_topic} go back in time: two nodes '
                                'publish it (another node with the same ROS_DOMAIN_ID?)')
        m = self.last()
        if m is not None and m.faults:
            raise AutotuneError(f'{self.actuator} latched a fault (bits {m.faults}); '
                                'clear_fault, then run again')
        if m is not None and m.mode not in (ActuatorState.MODE_TENSION,):
            raise AutotuneError(f'{self.actuator} left tension control (mode '
                                f'{MODE_NAMES.get(m.mode, m.mode)})')
        if time.monotonic() - self._last_arrival > 3.0:
            raise AutotuneError(f'no state from {self.actuator} for 3 s: is the node gone?')

    # --- parameters -------------------------------------------------------------------
    def get_params(self, names: Sequence[str], timeout: float = 10.0) -> Dict[str, object]:
        """Values of the node's parameters `names`; UsageError if one is not declared."""
        self.spin_until(self._params.services_are_ready, timeout,
                        f'the parameter services of {self.target}')
        future = self._params.get_parameters(list(names))
        self.spin_until(future.done, timeout, 'get_parameters')
        values = future.result().values
        if len(values) != len(names):  # rclpy answers nothing when one is undeclared
            raise UsageError(f'{self.target} lacks some of the parameters '
                             f"{', '.join(names)}: is '{self.actuator}' one of its actuators?")
        out = {}
        for name, value in zip(names, values):
            if value.type == ParameterType.PARAMETER_NOT_SET:
                raise UsageError(f'{self.target} has no parameter {name}: is '
                                 f"'{self.actuator}' one of its actuators?")
            out[name] = parameter_value_to_python(value)
        return out

    def set_params(self, values: Dict[str, object], timeout: float = 10.0) -> None:
        """Set parameters in one request; AutotuneError naming any the node refuses."""
        future = self._params.set_parameters([Parameter(k, value=v)
                                              for k, v in values.items()])
        self.spin_until(future.done, timeout, 'set_parameters')
        refused = [f'{k}: {r.reason}' for k, r in zip(values, future.result().results)
                   if not r.successful]
        if refused:
            raise AutotuneError('parameters refused: ' + '; '.join(refused))

    # --- commands ---------------------------------------------------------------------
    def enable(self, on: bool, timeout: float = 10.0) -> None:
        """Enable or disable tension control through the `<a>/enable` service."""
        self.spin_until(self._enable.service_is_ready, timeout, 'the enable service')
        future = self._enable.call_async(SetBool.Request(data=on))
        self.spin_until(future.done, timeout, 'the enable service to answer')
        if not future.result().success:
            raise AutotuneError(f'{self.actuator}: enable({on}) refused: '
                                f'{future.result().message}')

    def command(self, value: float, timeout: float = 5.0) -> None:
        """Send a tension command and wait until the node shows it taken."""
        deadline = time.monotonic() + timeout
        self._pub.publish(Float64(data=float(value)))
        # Best effort on the node's side: repeat until the state shows it.
        while not (self.last() and self.last().tension_command == float(value)):
            if time.monotonic() > deadline:
                raise AutotuneError(f'{self.actuator} did not take the command {value} N')
            self.executor.spin_once(timeout_sec=0.02)
            self._pub.publish(Float64(data=float(value)))

    def hold(self, seconds: float) -> List[ActuatorState]:
        """Spin for `seconds` of actuator time; returns the states received meanwhile."""
        first = len(self.states)
        t_end = self.now() + seconds

        def done() -> bool:
            self.check()
            return self.now() >= t_end
        self.spin_until(done, 5.0 + 3.0 * seconds, f'{seconds:g} s of state')
        return self.states[first:]

    def settle(self, target: float, timeout: float = 5.0, hold: float = 0.3) -> None:
        """Wait (actuator time) until the tension stays near `target` for `hold` s.

        Near: within max(5 N, 10 %), since friction (~5 N) may hold the tendon anywhere
        in a band; the experiment needs it taut and still, not exactly on target.
        """
        band = max(5.0, 0.1 * target)
        t_start = self.now()
        first = len(self.states)

        def settled() -> bool:
            self.check()
            recent = [m for m in self.states[first:] if _stamp(m) >= self.now() - hold]
            if self.now() - t_start > timeout:
                raise AutotuneError(f'{self.actuator} did not settle at {target:g} N within '
                                    f'{timeout:g} s (now {self.last().tension:.1f} N)')
            return (self.now() - t_start >= hold
                    and all(abs(m.tension - target) <= band for m in recent))
        self.spin_until(settled, 5.0 + 3.0 * timeout, f'the tension to settle at {target} N')


def columns(states: Sequence[ActuatorState]) -> Dict[str, np.ndarray]:
    """The fields the fit and the metrics need, as arrays over `states`."""
    return {
        't': np.array([_stamp(m) for m in states]),
        'duty': np.array([m.duty for m in states]),
        'tension': np.array([m.tension for m in states]),
        'length': np.array([m.tendon_length for m in states]),
        'velocity': np.array([m.tendon_velocity for m in states]),
        'command': np.array([m.tension_command for m in states]),
        'damping_term': np.array([m.damping_term for m in states]),
    }


def run(link: Link, options: argparse.Namespace, request: Request,
        out: Callable[[str], None]) -> int:
    """The whole auto-tuning; returns the exit status. Restores what it changed."""
    name = link.actuator
    wall0 = time.monotonic()

    def say(text: str) -> None:
        out(f'[{time.monotonic() - wall0:5.1f} s] {text}')

    keys = [f'{name}.{k}' for k in SAVED + LIMITS]
    found = link.get_params(keys, timeout=options.wait)
    old = {k: float(found[f'{name}.{k}']) for k in SAVED}
    limits = {k: float(found[f'{name}.{k}']) for k in LIMITS}
    # The integral's clamp and band, which the design keeps (parameters of newer nodes).
    try:
        found = link.get_params([f'{name}.i_limit', f'{name}.i_band'])
        shape = {'i_limit': float(found[f'{name}.i_limit']),
                 'i_band': float(found[f'{name}.i_band'])}
    except UsageError:
        shape = {'i_limit': TUNED.i_limit, 'i_band': TUNED.i_band}
    if request.setpoint > limits['max_tension']:
        raise UsageError(f'--setpoint {request.setpoint:g} N is above {name}.max_tension '
                         f"{limits['max_tension']:g} N")
    link.spin_until(lambda: link.last() is not None, options.wait,
                    f'a measured state on {link.state_topic}')
    publishers = link.node.count_publishers(link.state_topic)
    if publishers > 1:
        raise AutotuneError(f'{publishers} nodes publish {link.state_topic}: two actuators '
                            'under one name (another node with the same ROS_DOMAIN_ID?)')
    first = link.last()
    if first.faults:
        raise AutotuneError(f'{name} has a latched fault (bits {first.faults}); '
                            'clear_fault first')
    restore_command = first.tension_command
    was_disabled = first.mode == ActuatorState.MODE_DISABLED
    restore: Dict[str, object] = {}
    adopted = False
    status = 1
    try:
        if limits['state_rate'] < MIN_STATE_RATE:
            restore[f'{name}.state_rate'] = limits['state_rate']
            link.set_params({f'{name}.state_rate': MIN_STATE_RATE})
        if was_disabled:
            say(f'enabling {name}')
            link.enable(True)
        # Enabling may start a pre-tensioning phase first: wait for tension control.
        link.spin_until(lambda: link.last().mode == ActuatorState.MODE_TENSION, 15.0,
                        f'{name} in tension control')
        say(f'pre-tensioning {name} to {request.initial:g} N with its current gains '
            f'({format_gains(old)})')
        link.command(request.initial)
        link.settle(request.initial)

        levels = identification_setpoints(request.initial, request.setpoint,
                                          options.ident_time)
        say(f'identification: {len(levels)} setpoint steps between '
            f'{min(v for _, v in levels):.0f} and {max(v for _, v in levels):.0f} N '
            f'over {options.ident_time:g} s')
        first_row = len(link.states)
        for hold, level in levels:
            link.command(level)
            link.hold(hold)
        ident = columns(link.states[first_row:])
        link.command(request.initial)
        try:
            fit = fit_plant(ident['t'], ident['duty'], ident['tension'], ident['length'],
                            ident['velocity'], damping_term=ident['damping_term'])
        except ValueError as e:
            raise AutotuneError(f'identification failed: {e}') from None
        out('fitted model (duty -> tension, tendon taut):')
        for line in fit.describe():
            out('  ' + line)

        base = ControllerGains(d_filter=old['d_filter'], **shape)
        design = design_gains(fit, request, base=base, duty_limit=limits['max_duty'],
                              setpoint_rate=limits['max_setpoint_rate'])
        proposed = {k: float(f'{getattr(design.gains, k):.6g}') for k in DESIGNED}
        proposed['d_filter'] = old['d_filter']
        out(f'design: closed loop {design.loop_frequency:.1f} rad/s, damping ratio '
            f'{design.loop_damping:.2f}; {design.feasible} of {design.candidates} candidates '
            'meet the request on the model' if design.meets else
            f'design: no candidate meets the request on the model; closest of '
            f'{design.candidates} proposed')
        out(f'proposed gains: {format_gains(proposed)}')
        out(f'current gains:  {format_gains(old)}')

        link.settle(request.initial)
        say(f'verification: proposed gains, step {request.initial:g} -> '
            f'{request.setpoint:g} N')
        restore.update({f'{name}.{k}': v for k, v in old.items()})
        link.set_params({f'{name}.{k}': v for k, v in proposed.items()})
        link.settle(request.initial, hold=0.5)
        before = link.hold(0.2)
        link.command(request.setpoint)
        duration, _ = step_timing(request.rise_time)
        after = link.hold(duration + 0.05)
        step_rows = before + after
        d = columns(step_rows)
        # The step starts after the last state that still had the old command.
        taken = np.flatnonzero(d['command'] == request.setpoint)
        t_step = float(d['t'][max(int(taken[0]) - 1, 0)])
        measured, noise = measure_step(d['t'], d['tension'], request.setpoint, t_step,
                                       request.rise_time)
        link.command(request.initial)

        met = request.met_by(measured, noise)
        out('')
        out(f'{"":<10} {"rise time":>12} {"overshoot":>11} {"ss error":>11}')
        out(f'{"requested":<10} {"<= " + format(request.rise_time * 1e3, ".0f"):>9} ms '
            f'{"<= " + format(request.overshoot * 100, ".1f"):>9} % '
            f'{"<= " + format(request.max_error * 100, ".2f"):>9} %')
        out(metrics_line('predicted', design.predicted))
        out(metrics_line('measured', measured))
        out('')
        out(f'(measured from the load cell smoothed over {MEASURED_SMOOTHING * 1e3:.0f} ms; '
            f'its noise alone shows as {noise * 100:.1f} % overshoot)')
        out(f'measured: rise time {measured.rise_time:.4f} s, overshoot '
            f'{measured.overshoot:.4f}, steady-state error {measured.steady_state_error:.4f}'
            f'; request {"met" if met else "NOT met"}')
        if options.adopt and met:
            adopted = True
            for k in SAVED:
                restore.pop(f'{name}.{k}', None)
        status = 0 if met else 1
        return status
    finally:
        # Back to where we found it, whatever happened: gains, setpoint, enable, rate;
        # a second Ctrl-C must not cut that short.
        ignore_signals()
        try:
            if link.last() is not None and link.last().mode == ActuatorState.MODE_TENSION:
                link.command(restore_command)
            if restore:
                link.set_params(restore)
            if was_disabled:
                link.enable(False)
        except AutotuneError as e:
            out(f'autotune: could not restore everything: {e}')
        if adopted:
            out(f'adopted: {name} keeps {format_gains(proposed)}')
        elif any(k.endswith('.kp') for k in restore):
            out(f'gains restored: {format_gains(old)}'
                + ('' if options.adopt else ' (pass --adopt to keep the proposed ones)')
                + (' (not adopted: the request was not met)'
                   if options.adopt and status != 0 else ''))


def main(argv: Optional[List[str]] = None) -> int:
    """Run the auto-tuning; `argv` as sys.argv (program name first, ROS arguments allowed)."""
    argv = list(sys.argv if argv is None else argv)
    try:
        options = parse_args(remove_ros_args(argv)[1:])
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return int(e.code) if isinstance(e.code, int) else 2
    try:
        request = Request(rise_time=options.rise_time, overshoot=options.overshoot,
                          setpoint=options.setpoint, initial=options.pretension,
                          max_error=options.max_error)
        if not (options.ident_time >= 1.0 and math.isfinite(options.ident_time)):
            raise ValueError(f'--ident-time must be at least 1 s, got {options.ident_time}')
    except ValueError as e:
        print(f'autotune: {e}', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    def out(line: str) -> None:
        print(line, flush=True)

    # Ctrl-C must reach us as KeyboardInterrupt with the context still up, so that the
    # old gains and setpoint are restored before we leave.
    node, executor = open_session(argv, 'tendon_actuator_autotune', [signal.SIGTERM])
    status = 1
    try:
        link = Link(node, executor, options.node, options.actuator)
        out(f'autotune {options.actuator}: rise time <= {request.rise_time:g} s, overshoot '
            f'<= {request.overshoot * 100:g} %, steady error <= {request.max_error * 100:g} % '
            f'for a step {request.initial:g} -> {request.setpoint:g} N')
        status = run(link, options, request, out)
    except UsageError as e:
        print(f'autotune: {e}', file=sys.stderr, flush=True)
        status = 2
    except AutotuneError as e:
        print(f'autotune: {e}', file=sys.stderr, flush=True)
        status = 1
    except KeyboardInterrupt:
        status = interrupted('autotune')
    finally:
        ignore_signals()
        close_session(node, executor)
    return status


if __name__ == '__main__':
    raise SystemExit(main())

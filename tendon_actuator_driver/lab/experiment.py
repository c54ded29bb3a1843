"""`ros2 run tendon_actuator experiment`: the paper's bench protocols on running actuators.

    experiment [--actuators A ...] [--protocol steps|sweep|paper] [--setpoints N ...]
               [--hold S] [--rest S] [--ramp N/s] [--duties D ...] [--record DIR]
               [--sim [PARAMS_FILE]]

Talks to whatever actuator node is running, the sim or the driver, through its topics
and services only: `<a>/state`, `<a>/tension_command`, `<a>/enable`,
`<a>/calibrate_feedforward`. Without --actuators it uses every topic of type
tendon_actuator_msgs/msg/ActuatorState it discovers. Protocols (paper section 4):

* `paper`: the closed-loop protocol: for each setpoint 50 ... 300 N in 50 N steps, 2 s at
  0 N, a step to the setpoint held 3 s, then back to 0 N (step at 2 s, steady state over
  4.5-5.0 s, as in Tables 4-5). Every actuator at once.
* `steps`: the same shape with your --setpoints, --hold, --rest and --ramp (N/s, 0 for
  steps); --rest 0 makes a staircase without returns to 0 N.
* `sweep`: the open-loop duty sweep (8 ... 48 % by default) through each actuator's
  calibrate_feedforward service, one actuator after another; --adopt sets kff on a good
  fit.

Time is the actuators' own (their state stamps), so a sim running faster or slower than
real time runs the same protocol. Progress goes to the terminal; at the end a table of
each step from the live data. --record DIR records the run into a rosbag2 bag (the
`recorder` executable, started before and closed cleanly after); `analyze DIR` turns it
into the report. --sim starts the sim node first (with the package's two-actuator
configuration, or the parameter file given) and stops it at the end.

Exit status: 0 on success, 1 when no actuator is found or the run fails (fault, node
gone, recorder failure), 2 on bad arguments, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
import os
from pathlib import Path
import signal
import sys
import time
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from . import report, tables
from .processes import (default_sim_config, ExperimentError,  # noqa: F401
                        Recording, SimProcess)
from .schedule import (MIN_LEAD_IN, PAPER_HOLD, PAPER_REST, PAPER_SETPOINTS,  # noqa: F401
                       Phase, ramp_value, schedule_duration, step_schedule)
from ..core.calibration import PAPER_DUTIES, sweep_step_time
from ..runtime.signals import ignore_signals
from .session import close_session, interrupted, open_session
from tendon_actuator_msgs.msg import ActuatorState
from tendon_actuator_msgs.srv import CalibrateFeedforward

STATE_TYPE = 'tendon_actuator_msgs/msg/ActuatorState'
#: How long an actuator may take to show a new setpoint in its state (s).
SETPOINT_TAKE_TIME = 1.0
STATE_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


# ------------------------------------------------------------------------ ROS side


class Sample(NamedTuple):
    """What is kept of one ActuatorState: a long run at 1 kHz must not fill memory."""

    stamp_ns: int
    measured: bool
    mode: int
    faults: int
    tension: float
    setpoint: float
    length: float
    duty: float

    @classmethod
    def of(cls, m: ActuatorState) -> 'Sample':
        return cls(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m.measured,
                   m.mode, m.faults, m.tension, m.tension_setpoint, m.tendon_length, m.duty)


@dataclass
class Actuator:
    """One actuator's topics, services and what has been received from it."""

    name: str
    state_topic: str
    publisher: object
    states: List[Sample]
    enable: object
    calibrate: object
    enabled_by_us: bool = False

    @property
    def base(self) -> str:
        return self.state_topic[:-len('state')]

    def last(self) -> Optional[Sample]:
        return self.states[-1] if self.states else None

    def series(self) -> report.ActuatorSeries:
        columns = list(zip(*self.states)) if self.states else [()] * len(Sample._fields)
        c = dict(zip(Sample._fields, columns))
        return report.ActuatorSeries(self.name, c['stamp_ns'], c['tension'], c['setpoint'],
                                     c['length'], c['duty'], c['mode'], c['measured'],
                                     topic=self.state_topic)


class Experiment:
    """Runs protocols from the calling thread, spinning its node while it waits."""

    def __init__(self, node: Node, executor: SingleThreadedExecutor,
                 out: Callable[[str], None] = print) -> None:
        self.node = node
        self.executor = executor
        self.out = out
        self.actuators: List[Actuator] = []
        self._last_arrival = time.monotonic()
        #: Called while waiting; raises ExperimentError when something we started died.
        self.watch: Callable[[], None] = lambda: None

    # --- discovery --------------------------------------------------------------------
    def _state_topics(self) -> List[str]:
        return sorted(n for n, types in self.node.get_topic_names_and_types()
                      if STATE_TYPE in types and self.node.count_publishers(n) > 0)

    def discover(self, names: Sequence[str], timeout: float) -> List[str]:
        """Return the state topics to use: those of `names`, or every one that appears."""
        deadline = time.monotonic() + timeout
        if names:
            wanted = [self.node.resolve_topic_name(f'{n}/state') for n in names]
            while True:
                self.watch()
                found = set(self._state_topics())
                missing = [t for t in wanted if t not in found]
                if not missing:
                    return wanted
                if time.monotonic() > deadline:
                    raise ExperimentError(
                        f'no actuator publishing {", ".join(missing)} after {timeout:g} s '
                        f'(state topics seen: {", ".join(sorted(found)) or "none"}); is the '
                        'sim or the driver running, with the same ROS_DOMAIN_ID?')
                self.executor.spin_once(timeout_sec=0.05)
        topics: List[str] = []
        stable_since = time.monotonic()
        while True:
            self.watch()
            now_topics = self._state_topics()
            if now_topics != topics:
                topics, stable_since = now_topics, time.monotonic()
            # All actuators of a node show up together; wait a moment for stragglers.
            if topics and time.monotonic() - stable_since > 1.0:
                return topics
            if time.monotonic() > deadline:
                if topics:
                    return topics
                raise ExperimentError(
                    f'no actuator found: no topic of type {STATE_TYPE} after {timeout:g} s; '
                    'is the sim or the driver running, with the same ROS_DOMAIN_ID?')
            self.executor.spin_once(timeout_sec=0.05)

    def connect(self, state_topics: Sequence[str], timeout: float) -> None:
        """Subscribe, advertise commands, and wait for a measured state from each."""
        for topic in state_topics:
            name = topic[:-len('/state')].strip('/') if topic.endswith('/state') else topic
            a = Actuator(name, topic, None, [], None, None)
            self.node.create_subscription(ActuatorState, topic,
                                          lambda m, a=a: self._state_callback(a, m),
                                          STATE_QOS)
            a.publisher = self.node.create_publisher(Float64, a.base + 'tension_command', 10)
            a.enable = self.node.create_client(SetBool, a.base + 'enable')
            a.calibrate = self.node.create_client(CalibrateFeedforward,
                                                  a.base + 'calibrate_feedforward')
            self.actuators.append(a)
        self.spin_until(lambda: all(a.states and a.last().measured
                                    and a.publisher.get_subscription_count() > 0
                                    for a in self.actuators),
                        timeout, 'a measured state from every actuator and its command '
                        'subscription')

    def _state_callback(self, a: Actuator, msg: ActuatorState) -> None:
        a.states.append(Sample.of(msg))
        self._last_arrival = time.monotonic()

    # --- waiting ----------------------------------------------------------------------
    def spin_until(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            self.watch()
            if time.monotonic() > deadline:
                raise ExperimentError(f'timed out after {timeout:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.02)

    def now_ns(self) -> int:
        """Return the actuators' time: the newest state stamp (ns)."""
        return max(a.last().stamp_ns for a in self.actuators if a.states)

    def _check(self) -> None:
        if time.monotonic() - self._last_arrival > 3.0:
            raise ExperimentError('no state for 3 s: has the actuator node stopped?')
        for a in self.actuators:
            m = a.last()
            if m.mode == ActuatorState.MODE_FAULT:
                raise ExperimentError(f'{a.name}: fault latched (faults={m.faults}); '
                                      f'clear it with the {a.base}clear_fault service')
            if m.mode == ActuatorState.MODE_DISABLED:
                raise ExperimentError(f'{a.name}: disabled during the run')

    def call(self, client, request, timeout: float, progress: Callable[[], None] = None):
        self.spin_until(client.service_is_ready, 10.0, f'service {client.srv_name}')
        future = client.call_async(request)
        self.spin_until(lambda: (progress() if progress else None) or future.done(),
                        timeout, f'the response of {client.srv_name}')
        return future.result()

    # --- control mode -----------------------------------------------------------------
    def prepare(self, closed_loop: bool) -> None:
        """Refuse faulted or busy actuators; enable disabled ones for closed-loop work."""
        for a in self.actuators:
            m = a.last()
            if m.mode == ActuatorState.MODE_FAULT:
                raise ExperimentError(
                    f'{a.name}: fault latched (faults={m.faults}); clear it first with the '
                    f'{a.base}clear_fault service')
            if m.mode == ActuatorState.MODE_OPEN_LOOP:
                raise ExperimentError(f'{a.name}: in open-loop mode (a calibration running?)')
            if closed_loop and m.mode == ActuatorState.MODE_DISABLED:
                result = self.call(a.enable, SetBool.Request(data=True), 10.0)
                if not result.success:
                    raise ExperimentError(f'{a.name}: cannot enable: {result.message}')
                a.enabled_by_us = True
                self.spin_until(lambda a=a: a.last().mode == ActuatorState.MODE_TENSION, 5.0,
                                f'{a.name} to report tension mode')
                self.out(f'experiment: {a.name}: enabled')

    def restore(self) -> None:
        """Disable what this run enabled (best effort: also after a failure)."""
        for a in self.actuators:
            if a.enabled_by_us and a.enable.service_is_ready():
                try:
                    self.call(a.enable, SetBool.Request(data=False), 5.0)
                    a.enabled_by_us = False
                except ExperimentError:
                    pass

    def command_all(self, value: float) -> None:
        for a in self.actuators:
            a.publisher.publish(Float64(data=float(value)))

    def release(self) -> None:
        """Command 0 N to every actuator, a few times (the command topic is best effort)."""
        for _ in range(3):
            self.command_all(0.0)
            self.executor.spin_once(timeout_sec=0.01)

    # --- protocols --------------------------------------------------------------------
    def _taken_ns(self, marks: List[int], previous: float) -> Optional[int]:
        """When every actuator's state first showed a setpoint other than `previous`.

        `marks` (per actuator, where to resume scanning) is advanced as states are seen;
        None until every actuator has taken the new setpoint.
        """
        stamps = []
        for k, a in enumerate(self.actuators):
            found = None
            while marks[k] < len(a.states):
                m = a.states[marks[k]]
                if abs(m.setpoint - previous) > 1e-6:
                    found = m.stamp_ns
                    break
                marks[k] += 1
            if found is None:
                return None
            stamps.append(found)
        return max(stamps)

    def run_steps(self, phases: Sequence[Phase], ramp: float, command_rate: float,
                  progress_every: float) -> None:
        """Run a step schedule on every actuator at once, in the actuators' time.

        A phase's time counts from when the actuators' state shows the new setpoint, the
        instant the analysis calls the step; so a state arriving late cannot shorten it.
        """
        value = 0.0
        next_print = 0.0
        period = 1.0 / command_rate
        t_first = self.now_ns()
        for phase in phases:
            start_value, start_ns = value, self.now_ns()
            ramp_time = abs(phase.setpoint - start_value) / ramp if ramp > 0 else 0.0
            length_ns = int((ramp_time + phase.duration) * 1e9)
            marks = [len(a.states) for a in self.actuators]
            taken_ns = None if abs(phase.setpoint - start_value) > 1e-6 else start_ns
            next_command = 0.0
            while True:
                now = self.now_ns()
                if taken_ns is None:
                    taken_ns = self._taken_ns(marks, start_value)
                    if taken_ns is None and now - start_ns > SETPOINT_TAKE_TIME * 1e9:
                        late = [a.name for k, a in enumerate(self.actuators)
                                if marks[k] >= len(a.states)]
                        raise ExperimentError(
                            f'{", ".join(late)}: setpoint {phase.setpoint:g} N not taken '
                            f'within {SETPOINT_TAKE_TIME:g} s (above max_tension? see the '
                            "'last refusal' on /diagnostics)")
                if taken_ns is not None and now >= taken_ns + length_ns:
                    break
                value = ramp_value(start_value, phase.setpoint, ramp, (now - start_ns) * 1e-9)
                wall = time.monotonic()
                if wall >= next_command:
                    # Repeated while held: a lost best-effort message or a command
                    # watchdog on the node must not end the step.
                    self.command_all(value)
                    next_command = wall + period
                if wall >= next_print:
                    self._check()
                    live = '  '.join(f'{a.name} {a.last().tension:7.1f} N'
                                     for a in self.actuators)
                    self.out(f'{(now - t_first) * 1e-9:7.2f} s  {phase.label:<11} '
                             f'setpoint {value:6.1f} N   {live}')
                    next_print = wall + progress_every
                self.executor.spin_once(timeout_sec=min(period, 0.01))
            value = phase.setpoint
        self.release()

    def run_sweep(self, duties: Sequence[float], hold: float, adopt: bool,
                  progress_every: float) -> List[CalibrateFeedforward.Response]:
        """Run the open-loop sweep on each actuator in turn, through calibrate_feedforward."""
        results = []
        per_step = [sweep_step_time(d, hold) for d in duties]
        for a in self.actuators:
            self.out(f'experiment: {a.name}: open-loop sweep, duties '
                     f'{", ".join(f"{d * 100:g} %" for d in duties)}, {hold:g} s each, '
                     f'about {sum(per_step):.0f} s')
            state = {'next': 0.0}
            t_first = self.now_ns()

            def progress(a=a, state=state, t_first=t_first) -> None:
                wall = time.monotonic()
                if wall >= state['next'] and a.states:
                    m = a.last()
                    self.out(f'{(m.stamp_ns - t_first) * 1e-9:7.2f} s  sweep {a.name}: '
                             f'duty {m.duty * 100:5.1f} %  tension {m.tension:7.1f} N')
                    state['next'] = wall + progress_every
            # A sweep starts from disabled (from tension control it would drop the load).
            disabled = self.call(a.enable, SetBool.Request(data=False), 10.0)
            if not disabled.success:
                raise ExperimentError(f'{a.name}: cannot disable for the sweep: '
                                      f'{disabled.message}')
            request = CalibrateFeedforward.Request(duties=[float(d) for d in duties],
                                                   hold_time=float(hold), adopt=adopt)
            result = self.call(a.calibrate, request, 30.0 + 3.0 * sum(per_step), progress)
            if not result.success:
                raise ExperimentError(f'{a.name}: sweep failed: {result.message}')
            self.out(tables.Table(
                ['duty (%)', 'steady tension (N)'],
                [[f'{d * 100:g}', f'{f:.1f}']
                 for d, f in zip(result.duty_steps, result.steady_tension)]).text())
            self.out(f'experiment: {a.name}: {result.message}')
            results.append(result)
        return results

    def series(self) -> Dict[str, report.ActuatorSeries]:
        return {a.name: a.series() for a in self.actuators}


# ------------------------------------------------------------------------ entry point


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='experiment', description="Run the paper's bench protocols on running actuators "
        '(a sim or driver node already running, or --sim to start one).',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='protocols:\n' + __doc__.split('Protocols (paper section 4):\n\n')[1]
        .split('\n\nTime is')[0] + '\n\nexamples:\n'
        '  ros2 run tendon_actuator experiment --sim --protocol paper --record bags/paper_sim\n'
        '  ros2 run tendon_actuator experiment --actuators biceps --setpoints 50 100')
    parser.add_argument('--actuators', nargs='+', default=[], metavar='A',
                        help='actuator names (default: every ActuatorState topic found)')
    parser.add_argument('--protocol', choices=('steps', 'sweep', 'paper'), default='steps',
                        help='steps (default), sweep, or paper (the fixed closed-loop one)')
    parser.add_argument('--setpoints', nargs='+', type=float, metavar='N',
                        help='tension setpoints (N); default 50 100 150 200 250 300')
    parser.add_argument('--hold', type=float, metavar='S',
                        help='time at each setpoint or duty (s); default 3 (sweep: 2.5)')
    parser.add_argument('--rest', type=float, metavar='S',
                        help='time at 0 N before and after each setpoint (s); 0: a '
                             'staircase; default 2')
    parser.add_argument('--ramp', type=float, metavar='N/s',
                        help='setpoint ramp rate (N/s); 0 (default): steps')
    parser.add_argument('--duties', nargs='+', type=float, metavar='D',
                        help="sweep duties (fractions); default the paper's 0.08 ... 0.48")
    parser.add_argument('--adopt', action='store_true',
                        help='sweep: let the node adopt the fitted kff on a good fit')
    parser.add_argument('--record', type=Path, metavar='DIR',
                        help='record the run into this (new) rosbag2 bag directory')
    parser.add_argument('--sim', nargs='?', type=Path, const=Path(), metavar='PARAMS_FILE',
                        help='start the sim node for the run (default configuration: '
                             'config/two_actuators.yaml)')
    parser.add_argument('--wait', type=float, default=15.0, metavar='S',
                        help='how long to wait for actuators and the recorder (s)')
    parser.add_argument('--command-rate', type=float, default=50.0, metavar='HZ',
                        help='how often setpoints are published (Hz)')
    parser.add_argument('--progress', type=float, default=0.5, metavar='S',
                        help='seconds between progress lines')
    a = parser.parse_args(list(argv))
    closed_loop_options = ('setpoints', 'hold', 'rest', 'ramp')
    if a.protocol == 'paper':
        given = [o for o in closed_loop_options if getattr(a, o) is not None]
        if given:
            parser.error(f'--protocol paper fixes {", ".join("--" + o for o in given)}; '
                         'use --protocol steps to choose them')
    if a.protocol == 'sweep':
        given = [o for o in ('setpoints', 'rest', 'ramp') if getattr(a, o) is not None]
        if given:
            parser.error(f'{", ".join("--" + o for o in given)}: not for the sweep')
        a.duties = a.duties or list(PAPER_DUTIES)
        a.hold = 2.5 if a.hold is None else a.hold
        if any(not 0.0 < d <= 1.0 for d in a.duties):
            parser.error('--duties must be fractions in (0, 1]')
    else:
        if a.duties is not None or a.adopt:
            parser.error('--duties and --adopt are for --protocol sweep')
        a.setpoints = a.setpoints or list(PAPER_SETPOINTS)
        a.hold = PAPER_HOLD if a.hold is None else a.hold
        a.rest = PAPER_REST if a.rest is None else a.rest
        a.ramp = 0.0 if a.ramp is None else a.ramp
        if any(not (math.isfinite(s) and s >= 0) for s in a.setpoints):
            parser.error('--setpoints must be non-negative tensions (N)')
        if a.rest < 0 or a.ramp < 0:
            parser.error('--rest and --ramp must not be negative')
    if a.hold <= 0:
        parser.error('--hold must be positive')
    if a.command_rate <= 0 or a.progress <= 0 or a.wait <= 0:
        parser.error('--command-rate, --progress and --wait must be positive')
    if a.record is not None and a.record.exists() and (
            not a.record.is_dir() or any(a.record.iterdir())):
        parser.error(f'--record {a.record}: exists and is not an empty directory')
    return a


def _print_live_table(experiment: Experiment, t0_ns: int, out: Callable[[str], None]) -> bool:
    """Print the steps as received live, times since `t0_ns`; False if there were none."""
    series = experiment.series()
    steps = {n: report.analyze_steps(s, t0_ns).steps for n, s in series.items()}
    found = [s for v in steps.values() for s in v]
    if not found:
        return False
    out('\n' + tables.step_table(found).text())
    return True


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    options = parse_args(remove_ros_args(argv)[1:])
    sim: Optional[SimProcess] = None
    if options.sim is not None:
        # Our own sim: keep discovery on this machine, for it and for us, as the demo does.
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        config = options.sim if options.sim != Path() else default_sim_config()
        if not config.is_file():
            print(f'experiment: --sim {config}: no such parameter file', file=sys.stderr)
            return 2
        sim = SimProcess(config)

    def out(line: str) -> None:
        print(line, flush=True)

    # Ctrl-C must reach us as KeyboardInterrupt, with the context still up, so that the
    # actuators get 0 N and the bag is closed before we leave.
    # SIGINT too: also when started with SIGINT ignored.
    node, executor = open_session(argv, 'tendon_actuator_experiment',
                                  [signal.SIGINT, signal.SIGTERM])
    experiment = Experiment(node, executor, out)
    if sim is not None:
        experiment.watch = sim.check
    recording: Optional[Recording] = None
    status = 0
    try:
        topics = experiment.discover(options.actuators, options.wait)
        experiment.connect(topics, options.wait)
        names = ', '.join(a.name for a in experiment.actuators)
        closed_loop = options.protocol != 'sweep'
        if closed_loop:
            phases = step_schedule(options.setpoints, options.hold, options.rest)
            shape = f'ramp {options.ramp:g} N/s' if options.ramp > 0 else 'steps'
            out(f'experiment: {options.protocol} on {names}: '
                f'{", ".join(f"{s:g}" for s in options.setpoints)} N, hold {options.hold:g} s, '
                f'rest {options.rest:g} s, {shape}; about '
                f'{schedule_duration(phases, options.ramp):.0f} s')
        experiment.prepare(closed_loop)
        if options.record is not None:
            to_record = [a.state_topic for a in experiment.actuators] + \
                [a.base + 'tension_command' for a in experiment.actuators]
            recording = Recording(options.record, to_record + ['/diagnostics'],
                                  bool(node.get_parameter('use_sim_time').value))
            recording.wait_ready(experiment, to_record, options.wait + 10.0)
            out(f'experiment: recording to {options.record}')
        if closed_loop:
            t0 = experiment.now_ns()
            experiment.run_steps(phases, options.ramp, options.command_rate, options.progress)
            if not _print_live_table(experiment, t0, out):
                raise ExperimentError('no step seen in the live data')
        else:
            experiment.run_sweep(options.duties, options.hold, options.adopt, options.progress)
    except ExperimentError as e:
        print(f'experiment: {e}', file=sys.stderr, flush=True)
        status = 1
    except KeyboardInterrupt:
        status = interrupted('experiment')
    finally:
        ignore_signals()  # finish the clean-up in any case
        if experiment.actuators:
            experiment.release()
            experiment.restore()
        if recording is not None:
            code = recording.stop()
            if not recording.complete():
                print(f'experiment: the recorder exited with {code} and left the bag '
                      f'incomplete; `recorder --recover {options.record}` repairs it',
                      file=sys.stderr, flush=True)
                status = status or 1
            else:
                if code != 0:
                    print(f'experiment: warning: the recorder exited with {code}, but the '
                          'bag is complete', file=sys.stderr, flush=True)
                out(f'experiment: bag closed: {options.record}  (report: analyze '
                    f'{options.record})')
        if sim is not None:
            sim.stop()
        close_session(node, executor)
    return status


if __name__ == '__main__':
    raise SystemExit(main())

#!/usr/bin/env python3
"""The CAN driver's timing: control-loop jitter at 1 kHz, and setpoint-to-bus latency.

1. Jitter. For 1, 4 and 8 actuators, runs the driver's `ControlLoop` over the backend
   the `driver` executable builds (`canbus.parameters.from_parameters`) with emulated
   boards, in this process: the same loop thread, the same CAN I/O threads and the same
   emulated boards as `driver -p can.emulate:=true` (which runs them in a process per
   bus; here they share this one), without the ROS executor. Host mode
   (the loop closes the tension loop, a duty frame every cycle): one classic 1 Mbit/s bus
   holds 4 such actuators at 1 kHz (the bus budget refuses 8: 137 %), so 8 run on two
   buses of 4 (``can.buses``), each with its own I/O thread. Every actuator holds 80 N
   under closed-loop control. Reports the wake-up
   lateness of each cycle (its start minus its deadline: p50, p99, max), the deadlines
   missed (a cycle that starts more than one period late; the loop then skips ahead), the
   cycles run per second and the longest cycle.
2. Latency. Starts the driver node in a process of its own (the driver executable's entry
   point, `node.run`, with its own backend factory; 4 emulated actuators), and publishes
   setpoint steps from this process, in turn to each actuator. The latency of a step runs
   from just before `publish()` here to the first duty frame on the bus that carries the
   step, as python-can stamped it when the driver sent it (both `time.time()`, one host
   clock). The emulated board that received the frame records it. The same run also
   gives the full driver process's loop jitter (with the ROS executor and state
   publication at 100 Hz per actuator). For comparison, the same publications go to a
   plain subscriber process with the node's QoS and executor: what DDS and rclpy alone
   take on this host.
3. Host stalls. A probe process that sleeps 1 ms at a time and notes how late it wakes
   runs alone first, then beside every measurement: the machine's own stalls, with and
   without our load, so the figures above can be read against them. The latency is also
   given over just the steps during which the probe beside it ran on time: what the
   driver takes when the host does not hold it up. That subset is not the goal's figure:
   a host can stall one process and not another.

    tools/setup.sh python tools/bench_driver.py [--counts 1 4 8] [--seconds 10]
        [--latency-actuators 4] [--latency-steps 400]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RATE = 1000.0
HOLD = 80.0
LOW, HIGH = 100.0, 150.0
"""Latency steps alternate each actuator between these setpoints (N)."""
JUMP = 0.2
"""A step of 50 N moves the duty by (kp + kff) * 50 = 0.5 in one cycle; noise moves it by
about 0.01. The first frame after the publication whose duty moved by more than this, in
the step's direction, is the one that carries the step."""
HICCUP = 0.001
"""A probe wake-up later than this (s) marks a span in which the host did not run it. A
latency step that overlaps such a span is counted apart, as one the host held up."""


def percentiles_ms(x: np.ndarray) -> Dict[str, float]:
    x = np.asarray(x, dtype=float) * 1e3
    if x.size == 0:
        return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
    return {'p50': float(np.percentile(x, 50)), 'p99': float(np.percentile(x, 99)),
            'max': float(x.max())}


# ------------------------------------------------------------------ stall probe (child)

def probe(seconds: float) -> int:
    """Sleep 1 ms at a time for `seconds`; print how late the wake-ups were (JSON)."""
    late, spans = [], []
    t = time.perf_counter()
    end = t + seconds
    while t < end:
        time.sleep(0.001)
        now = time.perf_counter()
        wall = time.time()
        late.append(now - t - 0.001)
        if late[-1] > HICCUP:
            # When, on the host clock the latency is measured with, the probe should have
            # run and did not.
            spans.append((wall - late[-1], wall))
        t = now
    late = np.array(late)
    big = late[late > 0.010]
    print(json.dumps({'wakeups': int(late.size), 'p99_ms': float(np.percentile(late, 99) * 1e3),
                      'stalls': int(big.size), 'longest_ms': float(late.max() * 1e3),
                      'stalled_s': float(big.sum()), 'spans': spans}))
    return 0


class Probe:
    """The stall probe in its own process, for `seconds`."""

    def __init__(self, seconds: float) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, '--probe', str(seconds)],
                                     stdout=subprocess.PIPE, text=True)

    def result(self) -> dict:
        out, _ = self.proc.communicate(timeout=120)
        return json.loads(out)


def probe_text(r: dict) -> str:
    return (f"{r['stalls']} stalls > 10 ms (longest {r['longest_ms']:.0f} ms, "
            f"{r['stalled_s']:.2f} s in all), wake-up lateness p99 {r['p99_ms']:.2f} ms")


# ------------------------------------------------------------------ DDS floor (child)

def dds_sink(seconds: float) -> int:
    """Receive time stamps on /bench_driver_floor as the node receives commands.

    Prints their delivery delays (JSON).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64
    from tendon_actuator_driver.runtime.command_intake import COMMAND_QOS

    rclpy.init()
    node = rclpy.create_node('bench_driver_floor_sink')
    delays: List[float] = []
    node.create_subscription(Float64, '/bench_driver_floor',
                             lambda m: delays.append(time.time() - m.data), COMMAND_QOS)
    executor = SingleThreadedExecutor()  # as the node's CommandIntake
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    print(json.dumps({'received': len(delays), **percentiles_ms(np.array(delays))}))
    return 0


def dds_floor(count: int, spacing: float) -> dict:
    """Publish `count` stamps to a plain subscriber process: DDS and rclpy alone."""
    import rclpy
    from std_msgs.msg import Float64

    seconds = count * spacing + 10.0
    sink = subprocess.Popen([sys.executable, __file__, '--dds-sink', str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_driver_floor_source', context=context)
    pub = node.create_publisher(Float64, '/bench_driver_floor', 10)
    try:
        deadline = time.monotonic() + 8.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)  # the subscriber's side of the match, too
        next_at = time.monotonic()
        for _ in range(count):
            next_at += spacing
            time.sleep(max(next_at - time.monotonic(), 0.0))
            pub.publish(Float64(data=time.time()))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out, _ = sink.communicate(timeout=seconds + 30)
    return {'sent': count, **json.loads(out)}


# ------------------------------------------------------------------ 1. loop jitter

def hold_all(loop, names: List[str], tension: float, timeout: float) -> None:
    """Wait until every emulated board reports, then enable each actuator at `tension`."""
    deadline = time.monotonic() + timeout
    while not (loop.last_sample is not None and loop.last_sample.valid.all()):
        if time.monotonic() > deadline:
            raise RuntimeError('the emulated boards did not report')
        time.sleep(0.01)
    for i, name in enumerate(names):
        reason = loop.enable(i, True)
        if reason is not None:
            raise RuntimeError(f'{name}: {reason}')
        loop.command(i, tension)


HOST_PER_BUS = 4
"""Host-mode actuators one classic 1 Mbit/s bus holds at 1 kHz (status and duty frames)."""
BOARD_PER_BUS = 8
"""Board-mode actuators at 500 Hz state one such bus holds (64 % worst case)."""


def bus_layout(n: int, per_bus: int) -> List[str]:
    """Return the ``<actuator>.bus`` of `n` actuators, `per_bus` to a bus.

    All '' (the ``can.*`` bus) if they fit on one, else ``bus0``, ``bus1``, ...
    """
    if n <= per_bus:
        return [''] * n
    return [f'bus{i // per_bus}' for i in range(n)]


def driver_values(names: List[str], on: List[str], location: str,
                  state_rate: float) -> Dict[str, object]:
    """Every parameter value the driver node would hold for `names` on buses `on`, emulated.

    Defaults, then: ``can.buses`` from `on`, each actuator's control location and state
    rate (Hz), max_duty 0.9. For `canbus.parameters.from_parameters` in this process.
    """
    from tendon_actuator_driver.canbus.parameters import (ACTUATOR_PARAMETERS, BUS_KEYS,
                                                          BUS_PARAMETERS)
    v: Dict[str, object] = {s.name: s.default for s in BUS_PARAMETERS}
    v.update({'can.emulate': True, 'control_rate': RATE})
    for b in dict.fromkeys(x for x in on if x):
        v.update({f'can.{b}.{s.name}': s.default for s in BUS_KEYS})
    for a, b in zip(names, on):
        v.update({f'{a}.{s.name}': s.default for s in ACTUATOR_PARAMETERS})
        v.update({f'{a}.max_duty': 0.9, f'{a}.control_location': location,
                  f'{a}.state_rate': state_rate, f'{a}.bus': b})
    return v


def emulated_backend(names: List[str], on: List[str], location: str, state_rate: float,
                     **extra):
    """The backend the driver builds for `names` on buses `on`, emulated (unopened)."""
    from tendon_actuator_driver.canbus.parameters import from_parameters
    v = driver_values(names, on, location, state_rate)
    return from_parameters(names, v.__getitem__, buses=list(dict.fromkeys(x for x in on if x)),
                           **extra)


def loop_jitter(n: int, seconds: float) -> dict:
    from tendon_actuator_driver.runtime.control_loop import ControlLoop
    from tendon_actuator_driver.runtime.params import default_settings

    names = [f'act{i}' for i in range(n)]
    on = bus_layout(n, HOST_PER_BUS)
    be = emulated_backend(names, on, 'host', RATE, emulator_options={'seed': n})
    be.open()
    try:
        loop = ControlLoop(be, [default_settings() for _ in names], rate=RATE)
        loop.start()
        try:
            hold_all(loop, names, HOLD, timeout=10.0)
            time.sleep(1.0)  # warm-up: slack taken up, tension at the setpoint
            c = loop.counters
            cycles0, missed0 = c.cycles, c.deadlines_missed
            c.max_cycle_time = 0.0
            probe_run = Probe(seconds)
            t0 = time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - t0
            cycles, missed = c.cycles - cycles0, c.deadlines_missed - missed0
            late = c.lateness()[-cycles:]
            max_cycle = c.max_cycle_time
            faults = int((loop.faults != 0).sum())
        finally:
            loop.stop()
    finally:
        be.close()
    return {'n': n, 'buses': len(set(on)), 'cycles': cycles, 'rate': cycles / wall,
            'late': percentiles_ms(late), 'missed': missed, 'max_cycle_ms': max_cycle * 1e3,
            'faults': faults, 'probe': probe_run.result()}


# ------------------------------------------------------------------ 2. the driver (child)

def driver_child(report: str) -> int:
    """Run the driver as its executable does; on exit, write what the boards received."""
    from tendon_actuator_driver.canbus import parameters as can_parameters
    from tendon_actuator_driver.main import CanBackendFactory
    from tendon_actuator_driver.runtime.node import ActuatorNode, run

    from bench_board import apart_from_env, command_columns, per_bus_from_env  # sibling
    made: dict = {}
    per_bus = per_bus_from_env()  # boards in processes of their own: each bus's port

    class Factory(CanBackendFactory):
        def create(self, node, names):
            be = can_parameters.from_parameters(names, lambda k: node.get_parameter(k).value,
                                                buses=self.buses, per_bus=per_bus,
                                                emulator_options={'record_commands': 2_000_000},
                                                **apart_from_env())
            made['node'], made['backend'] = node, be
            return be

    def keep_loop() -> None:
        # The node drops its loop when it is destroyed: keep it for the figures.
        while 'loop' not in made:
            node = made.get('node')
            if node is not None and node.loop is not None:
                made['loop'] = node.loop
            time.sleep(0.01)

    threading.Thread(target=keep_loop, daemon=True).start()
    # Note when each command reaches the node's callback, to split the latency in two.
    arrivals: List[tuple] = []
    take = ActuatorNode._command_callback

    def noted(self, index: int, value: float, *rest) -> None:
        arrivals.append((time.time(), index + 1, value))
        take(self, index, value, *rest)
    ActuatorNode._command_callback = noted
    code = run(Factory(), [sys.argv[0]] + sys.argv[sys.argv.index('--ros-args'):])
    out: dict = {'code': code, 'arrivals': arrivals}
    if 'backend' in made:
        be = made['backend']
        emulators = [x.emulator for x in getattr(be, 'buses', {'': be}).values()
                     if x.emulator is not None]
        if emulators:  # boards in this process; else the boards' processes keep the log
            out['commands'] = command_columns(emulators)
    if 'loop' in made:
        c = made['loop'].counters
        out['loop'] = {'cycles': c.cycles, 'missed': c.deadlines_missed,
                       'late': c.lateness().tolist(), 'max_cycle_ms': c.max_cycle_time * 1e3,
                       'faults_latched': c.faults_latched.tolist()}
    Path(report).write_text(json.dumps(out))
    return code


def yaml_params(n: int, path: Path, location: str = 'host', on: Optional[List[str]] = None,
                state_rate: float = 100.0, extra: Optional[dict] = None) -> List[str]:
    """Write the driver's parameters file for `n` emulated actuators on buses `on`.

    `extra`: further parameter values, over these (`bench_board.BoardsApart.params`).
    """
    import yaml
    names = [f'act{i}' for i in range(n)]
    on = on or [''] * n
    params = {'actuators': names, 'control_rate': RATE, 'can.emulate': True,
              'diagnostics_rate': 1.0}
    if any(on):
        params['can.buses'] = list(dict.fromkeys(x for x in on if x))
    for name, bus in zip(names, on):
        params[f'{name}.max_setpoint_rate'] = 1.0e6  # a step shows in one cycle's duty
        params[f'{name}.state_rate'] = state_rate
        params[f'{name}.control_location'] = location
        params[f'{name}.bus'] = bus
    params.update(extra or {})
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    return names


def cpu_seconds(pid: int) -> float:
    """User and system CPU time of process `pid` so far (s), from /proc; NaN if gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def latency(n: int, steps: int, spacing: float, location: str = 'host',
            on: Optional[List[str]] = None, state_rate: float = 100.0,
            boards=None, after: float = 0.0) -> dict:
    """Setpoint latency through the driver node in its own process (see the module doc).

    `on`: each actuator's bus (default: all on the ``can.*`` bus); the result then has
    the latency per bus too (``by_bus``). Also the node process's CPU over the steps
    (``cpu``, fraction of one core).

    `boards`: a started `bench_board.BoardsApart`, the boards out of the driver's process;
    its processes' CPU over the steps is ``boards_cpu`` (one figure a process); its
    ``pids`` are read once the node is up.

    `after` > 0: then, holding the last setpoints, the state messages the node publishes
    over `after` seconds (by their stamps) against what its rates configure
    (``states``), and one emergency stop per actuator, `spacing` apart, from the service
    call here to the frame that disables its board (``estop``, p50 / p99).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64
    from tendon_actuator_msgs.msg import ActuatorState

    tmp = Path(tempfile.mkdtemp(prefix='bench_driver_'))
    on = on or [''] * n
    names = yaml_params(n, tmp / 'params.yaml', location, on, state_rate,
                        boards.params if boards is not None else None)
    report = tmp / 'report.json'
    log = open(tmp / 'driver.log', 'w')
    proc = subprocess.Popen([sys.executable, __file__, '--driver-child', str(report),
                             '--ros-args', '--params-file', str(tmp / 'params.yaml'),
                             '--log-level', 'warn'], stdout=log, stderr=subprocess.STDOUT,
                            cwd=str(ROOT), env=dict(os.environ, **(boards.env if boards else {})))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_driver', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    seen: Dict[str, ActuatorState] = {}
    subs = [node.create_subscription(ActuatorState, f'/{a}/state',
                                     lambda m, a=a: seen.__setitem__(a, m), 10) for a in names]
    pubs = [node.create_publisher(Float64, f'/{a}/tension_command', 10) for a in names]
    sent = []
    try:
        def spin_until(predicate, timeout: float, what: str) -> None:
            deadline = time.monotonic() + timeout
            while not predicate():
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f'driver: no {what} (log: {tmp / "driver.log"})')
                executor.spin_once(timeout_sec=0.02)

        spin_until(lambda: len(seen) == n and all(
            m.measured and m.mode == ActuatorState.MODE_TENSION for m in seen.values()),
            max(30.0, 2.0 * n), 'measured state in tension mode')
        spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), 10.0,
                   'command subscribers')
        for i, p in enumerate(pubs):  # start from LOW, until each actuator took it
            spin_until(lambda: (p.publish(Float64(data=LOW)) or
                                seen[names[i]].tension_command == LOW), 5.0, 'first command')
        for s in subs:
            node.destroy_subscription(s)
        watched = boards.pids if boards is not None else []
        time.sleep(1.0)  # let the tensions settle near LOW before the steps start
        level = [LOW] * n
        probe_run = Probe(steps * spacing + 1.0)
        cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
        others0 = [cpu_seconds(p) for p in watched]
        next_at = time.monotonic()
        for k in range(steps):
            i = k % n
            level[i] = HIGH if level[i] == LOW else LOW
            next_at += spacing
            time.sleep(max(next_at - time.monotonic(), 0.0))
            before = time.time()
            pubs[i].publish(Float64(data=level[i]))
            sent.append((before, time.time(), i + 1, level[i]))
        wall = time.monotonic() - t0
        cpu = (cpu_seconds(proc.pid) - cpu0) / wall
        boards_cpu = [(cpu_seconds(p) - c) / wall for p, c in zip(watched, others0)]
        states, stops = after_steps(node, executor, names, after, spacing) if after > 0 \
            else (None, [])
        time.sleep(0.2)
        probe_result = probe_run.result()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        log.close()
        commands = boards.stop() if boards is not None else None
    data = json.loads(report.read_text())
    if commands is not None:
        data['commands'] = commands
    t = np.array(data['commands']['t'])
    board = np.array(data['commands']['node'])
    duty = np.array(data['commands']['duty'])
    tension = np.array(data['commands']['tension'])
    taken = np.array(data['commands']['taken'])
    arrivals = np.array(data['arrivals']).reshape(-1, 3)
    lat, to_node, clear, missing, applied, where = [], [], [], 0, [], []
    spans = probe_result['spans']
    for before, _, k, value in sent:
        idx = np.flatnonzero(board == k)
        tk, dk = t[idx], duty[idx]
        if location == 'board':  # the setpoint frame that carries the new tension
            hit = np.flatnonzero((tk[1:] > before)
                                 & (np.abs(tension[idx][1:] - value) < 0.05))
        else:
            jump = np.diff(dk) * (1.0 if value == HIGH else -1.0)
            hit = np.flatnonzero((tk[1:] > before) & (jump > JUMP))
        # Found only before the next command to this actuator: a step seen later is the
        # next one, this one lost on the way (best effort), not late.
        if hit.size == 0 or tk[1 + hit[0]] - before > n * spacing:
            missing += 1
            continue
        on_bus = tk[1 + hit[0]]
        lat.append(on_bus - before)
        where.append(on[k - 1] or 'can')
        applied.append(taken[idx][1 + hit[0]] - before)
        got = arrivals[(arrivals[:, 0] > before) & (arrivals[:, 1] == k)
                       & (arrivals[:, 2] == value), 0]
        to_node.append(got[0] - before if got.size and got[0] <= on_bus else np.nan)
        clear.append(not any(a < on_bus and b > before for a, b in spans))
    publish = np.array([after - before for before, after, _, _ in sent])
    loop = data.get('loop', {})
    late = np.array(loop.get('late', []))
    lat, clear, to_node = np.array(lat), np.array(clear, dtype=bool), np.array(to_node)
    arrived = np.isfinite(to_node)
    where = np.array(where)
    by_bus = {b: percentiles_ms(lat[where == b]) for b in dict.fromkeys(x or 'can' for x in on)}
    estop = []
    for called, k in stops:  # the first frame after the call that disables board k
        hit = np.flatnonzero((board == k) & (t > called) & ~taken_enable(data, board))
        if hit.size:
            estop.append(t[hit[0]] - called)
    if states is not None:
        states['configured'] = n * state_rate * after
    return {'n': n, 'steps': len(sent), 'latency': percentiles_ms(lat), 'by_bus': by_bus,
            'cpu': cpu, 'boards_cpu': boards_cpu, 'states': states,
            'estop': {'count': len(estop), 'of': len(stops), **percentiles_ms(np.array(estop))},
            'to_board': percentiles_ms(np.array(applied)), 'location': location,
            'to_node': percentiles_ms(to_node[arrived]),
            'to_bus': percentiles_ms((lat - to_node)[arrived]),
            'unstalled': {'count': int(clear.sum()), **percentiles_ms(lat[clear])},
            'missing': missing, 'publish': percentiles_ms(publish), 'probe': probe_result,
            'loop': {'cycles': loop.get('cycles', 0), 'missed': loop.get('missed', 0),
                     'late': percentiles_ms(late), 'max_cycle_ms': loop.get('max_cycle_ms'),
                     'faults_latched': sum(loop.get('faults_latched', []))},
            'log': str(tmp / 'driver.log')}


def taken_enable(data: dict, board: np.ndarray) -> np.ndarray:
    """The command log's enable column (True where the board was commanded enabled)."""
    return np.array(data['commands'].get('enable', [True] * board.size), dtype=bool)


def after_steps(node, executor, names: List[str], seconds: float, spacing: float):
    """`latency`'s states over `seconds` and one emergency stop per actuator.

    The states are counted by their stamps, from a KEEP_LAST 1000 subscription (as the
    node publishes), so this process taking them late loses none.
    """
    from std_srvs.srv import Trigger
    from tendon_actuator_driver.runtime.node import STATE_QOS
    from tendon_actuator_msgs.msg import ActuatorState
    got: List[float] = []
    subs = [node.create_subscription(
        ActuatorState, f'/{a}/state',
        lambda m: got.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9), STATE_QOS)
        for a in names]
    end = time.monotonic() + 1.0
    while time.monotonic() < end:  # matched, and the first messages in
        executor.spin_once(timeout_sec=0.01)
    t0 = time.time()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    last, end = (len(got), time.monotonic()), time.monotonic() + 5.0
    while time.monotonic() < end and time.monotonic() - last[1] < 0.5:  # drained
        executor.spin_once(timeout_sec=0.01)
        if len(got) != last[0]:
            last = (len(got), time.monotonic())
    states = {'delivered': int(np.sum((np.array(got) >= t0) & (np.array(got) < t0 + seconds)))}
    for s in subs:
        node.destroy_subscription(s)
    clients = [node.create_client(Trigger, f'/{a}/emergency_stop') for a in names]
    for c in clients:
        c.wait_for_service(timeout_sec=10.0)
    stops = []
    for k, c in enumerate(clients):
        called = time.time()
        future = c.call_async(Trigger.Request())
        stops.append((called, k + 1))
        end = time.monotonic() + max(spacing, 0.05)
        while time.monotonic() < end or not future.done():
            executor.spin_once(timeout_sec=0.005)
            if time.monotonic() > end + 5.0:
                break
    return states, stops


# ------------------------------------------------------------------ report

def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--counts', type=int, nargs='+', default=[1, 4, 8],
                        help='actuator counts of the jitter runs')
    parser.add_argument('--seconds', type=float, default=10.0, help='length of each jitter run')
    parser.add_argument('--latency-actuators', type=int, default=4)
    parser.add_argument('--latency-steps', type=int, default=400)
    parser.add_argument('--spacing', type=float, default=0.05,
                        help='time between setpoint publications (s)')
    parser.add_argument('--probe', type=float, help=argparse.SUPPRESS)
    parser.add_argument('--driver-child', help=argparse.SUPPRESS)
    parser.add_argument('--dds-sink', type=float, help=argparse.SUPPRESS)
    args, _ = parser.parse_known_args()
    if args.probe is not None:
        return probe(args.probe)
    if args.dds_sink is not None:
        return dds_sink(args.dds_sink)
    if args.driver_child is not None:
        return driver_child(args.driver_child)

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))
    # As the driver's entry point does: the loop thread gets the interpreter back promptly.
    sys.setswitchinterval(1e-4)
    load = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'host: {os.cpu_count()} CPUs, load average {load} (other users\' work included)')
    alone = Probe(5.0).result()
    print(f'stall probe alone, 5 s (a process sleeping 1 ms at a time): {probe_text(alone)}')
    print()
    print(f'1. Control-loop jitter at {RATE:g} Hz: ControlLoop + CanBackend + emulated boards '
          f'in one process,\n   no ROS executor; every actuator at {HOLD:g} N; '
          f'{args.seconds:g} s per run after 1 s of warm-up')
    print(f'   host mode; up to {HOST_PER_BUS} actuators on one bus, more on buses of '
          f'{HOST_PER_BUS} (its budget at 1 kHz)')
    print(f'{"actuators":>9} {"buses":>5} {"cycles/s":>9} {"late p50":>9} {"p99":>7} '
          f'{"max":>7} {"missed":>7} {"missed %":>8} {"max cycle":>9}  stall probe beside it')
    print(f'{"":>9} {"":>5} {"":>9} {"ms":>9} {"ms":>7} {"ms":>7} {"":>7} {"":>8} {"ms":>9}')
    jitter = {}
    for n in args.counts:
        r = jitter[n] = loop_jitter(n, args.seconds)
        j = r['late']
        faults = f', {r["faults"]} actuators faulted' if r['faults'] else ''
        print(f'{n:9d} {r["buses"]:5d} {r["rate"]:9.0f} {j["p50"]:9.3f} {j["p99"]:7.2f} '
              f'{j["max"]:7.1f} {r["missed"]:7d} {100 * r["missed"] / max(r["cycles"], 1):8.2f} '
              f'{r["max_cycle_ms"]:9.2f}  {probe_text(r["probe"])}{faults}')
    print()
    n = args.latency_actuators
    print(f'2. Setpoint-to-bus latency: the driver node in its own process ({n} emulated '
          f'actuators), setpoints\n   published by this process, {args.latency_steps} steps '
          f'{LOW:g} <-> {HIGH:g} N, one every {args.spacing * 1e3:g} ms, to each actuator '
          'in turn')
    r = latency(n, args.latency_steps, args.spacing)
    lat, loop = r['latency'], r['loop']
    print(f'   latency, publish() -> duty frame on the bus: p50 {lat["p50"]:.2f} ms, '
          f'p99 {lat["p99"]:.2f} ms, max {lat["max"]:.1f} ms\n   '
          f'({r["steps"] - r["missing"]} of {r["steps"]} steps found on the bus; a step not '
          'on it before the next command\n   to its actuator was lost on the way, as best '
          'effort may)')
    a, b = r['to_node'], r['to_bus']
    print(f'   in two parts: publish() -> the node\'s command callback p50 {a["p50"]:.2f} ms, '
          f'p99 {a["p99"]:.2f} ms;\n   callback -> duty frame on the bus (waiting for the next '
          f'cycle, the cycle, the send) p50 {b["p50"]:.2f} ms, p99 {b["p99"]:.2f} ms')
    u = r['unstalled']
    print(f'   of those, the {u["count"]} steps during which the stall probe beside it ran on '
          f'time (no wake-up\n   over {HICCUP * 1e3:g} ms late): p50 {u["p50"]:.2f} ms, '
          f'p99 {u["p99"]:.2f} ms, max {u["max"]:.1f} ms')
    print(f'   publish() itself took p99 {r["publish"]["p99"]:.3f} ms, max '
          f'{r["publish"]["max"]:.2f} ms')
    lj = loop['late']
    print(f'   the driver process\'s loop over the run: {loop["cycles"]} cycles, wake-up '
          f'lateness p50 {lj["p50"]:.3f} ms, p99 {lj["p99"]:.2f} ms, max {lj["max"]:.1f} ms, '
          f'{loop["missed"]} deadlines missed, longest cycle {loop["max_cycle_ms"]:.2f} ms')
    if loop['faults_latched']:
        print(f'   {loop["faults_latched"]} faults latched during the run (a latched actuator '
              'sends zero duty: its steps\n   do not reach the bus; see the driver log '
              f'{r["log"]})')
    print(f'   stall probe beside it: {probe_text(r["probe"])}')
    floor = dds_floor(min(args.latency_steps, 200), args.spacing)
    print(f'   for comparison, DDS and rclpy alone (a plain subscriber process, the node\'s '
          f'QoS and executor):\n   p50 {floor["p50"]:.2f} ms, p99 {floor["p99"]:.2f} ms, max '
          f'{floor["max"]:.1f} ms ({floor["received"]} of {floor["sent"]} received)')
    print('   How it is measured: the setpoint is stamped with time.time() just before '
          'publish(); the duty\n   frame with python-can\'s own stamp, time.time() in the '
          'driver as it sent the frame on the\n   virtual bus, as recorded by the emulated '
          'board that received it. On a real 1 Mbit/s bus add\n   the frame\'s transmission '
          '(at most 0.135 ms, and up to one frame ahead of it). max_setpoint_rate\n   is raised '
          'to 1e6 N/s so that a step shows in the duty of the first cycle that sees it.')
    print()
    verdict = []
    if 4 in jitter:
        p99 = jitter[4]['late']['p99']
        verdict.append(f'p99 jitter {p99:.2f} ms with 4 actuators (goal < 0.5 ms): '
                       + ('met' if p99 < 0.5 else 'NOT met'))
    if n == 4:
        verdict.append(f'p99 latency {lat["p99"]:.2f} ms (goal < 3 ms): '
                       + ('met' if lat['p99'] < 3.0 else 'NOT met'))
    for line in verdict:
        print(line)
    load = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    print(f'host load average at the end: {load}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

#!/usr/bin/env python3
"""Measure how many actuators the sim node keeps at a 1 kHz control rate in real time.

For each actuator count, starts the sim node pinned to one core (state published at
200 Hz per actuator, every actuator under closed-loop control at a 100 N setpoint),
lets it run, and reads from /diagnostics how many control cycles ran and how many
deadlines were missed, and from /proc how much CPU the node used. A subscriber on the
other core counts the state messages that arrived.

    tools/setup.sh python tools/bench_sim.py [--counts 8 32 64 96] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
WATCHED = 4


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process and its threads (s)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def write_config(n: int, path: Path, state_rate: float) -> list:
    names = [f'act{i:03d}' for i in range(n)]
    params = {'actuators': names, 'control_rate': 1000.0, 'sim.seed': 1,
              'diagnostics_rate': 10.0}
    for name in names:
        params[f'{name}.state_rate'] = state_rate
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    return names


def run_one(n: int, seconds: float, state_rate: float, core: int) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    from tendon_actuator_msgs.msg import ActuatorState

    cfg = Path(tempfile.mkdtemp()) / 'bench.yaml'
    names = write_config(n, cfg, state_rate)
    proc = subprocess.Popen(
        ['taskset', '-c', str(core), sys.executable, '-m', 'tendon_actuator_sim.main',
         '--ros-args', '--params-file', str(cfg), '--log-level', 'warn'], cwd=str(ROOT))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_sim', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    counts = {'state': 0}
    diag = {}

    def on_state(msg):
        counts['state'] += 1

    def on_diag(msg):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            values['arrived'] = time.monotonic()
            diag[st.hardware_id] = values

    # The node's own counters say what it published; a subscriber here on the other core
    # checks delivery on a few topics (one Python callback per message could not take
    # 64 x 200 messages a second itself, and would measure itself, not the node).
    watched = names[:WATCHED]
    subs = [node.create_subscription(ActuatorState, f'/{a}/state', on_state, 1000)
            for a in watched]
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    pubs = [node.create_publisher(Float64, f'/{a}/tension_command', 1) for a in names]
    deadline = time.monotonic() + 60
    while len(diag) < n and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for p in pubs:
        p.publish(Float64(data=100.0))
    executor.spin_once(timeout_sec=0.5)
    start_diag = dict(diag[names[0]])
    c0, t0 = cpu_seconds(proc.pid), time.monotonic()
    counts['state'] = 0
    while time.monotonic() - t0 < seconds:
        executor.spin_once(timeout_sec=0.01)
    c1, t1 = cpu_seconds(proc.pid), time.monotonic()
    received = counts['state']
    # Wait for the next diagnostics after the window.
    before = diag[names[0]]['control cycles']
    wait = time.monotonic() + 3
    while diag[names[0]]['control cycles'] == before and time.monotonic() < wait:
        executor.spin_once(timeout_sec=0.05)
    end_diag = diag[names[0]]
    proc.send_signal(signal.SIGINT)
    proc.wait(20)
    for s in subs:
        node.destroy_subscription(s)
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    cycles = int(end_diag['control cycles']) - int(start_diag['control cycles'])
    span = end_diag['arrived'] - start_diag['arrived']
    published = (int(end_diag['state messages published'])
                 - int(start_diag['state messages published']))
    missed = (int(end_diag['control deadlines missed'])
              - int(start_diag['control deadlines missed']))
    wall = t1 - t0
    return {
        'n': n, 'wall': wall, 'cpu': (c1 - c0) / wall,
        'cycles_per_s': cycles / span,
        'missed': missed, 'cycles': cycles,
        'state_rate': published / span / n,
        'delivered_rate': received / wall / len(watched),
        'dropped': int(end_diag['state messages dropped']),
        'max_cycle_ms': float(end_diag['max cycle time (s)']) * 1e3,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--counts', type=int, nargs='+', default=[8, 32, 64, 96])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--state-rate', type=float, default=200.0)
    parser.add_argument('--core', type=int, default=0, help='core the node is pinned to')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))
    os.sched_setaffinity(0, {1 - args.core} if os.cpu_count() > 1 else {0})
    print(f'sim node on core {args.core}, 1 kHz control, state at {args.state_rate:g} Hz '
          f'per actuator, {args.seconds:g} s per run')
    print(f'{"actuators":>9} {"node CPU %":>10} {"CPU/actuator %":>14} {"late":>6} '
          f'{"cycles/s":>9} {"published Hz/act":>16} {"delivered Hz":>12} {"dropped":>7} '
          f'{"max cycle ms":>12}  real time?')
    best = 0
    for n in args.counts:
        r = run_one(n, args.seconds, args.state_rate, args.core)
        cps = r['cycles_per_s']
        # Real time: the sim's clock keeps pace with the wall clock (1000 cycles a second,
        # catching up after the host's stalls), every state is published at its rate, and
        # the node needs less than the one core it is pinned to.
        ok = cps >= 990 and r['state_rate'] >= 0.98 * args.state_rate \
            and r['cpu'] < 0.95 and r['dropped'] == 0
        best = max(best, n) if ok else best
        print(f'{n:9d} {r["cpu"] * 100:10.1f} {r["cpu"] * 100 / n:14.2f} {r["missed"]:6d} '
              f'{cps:9.0f} {r["state_rate"]:16.1f} {r["delivered_rate"]:12.1f} '
              f'{r["dropped"]:7d} {r["max_cycle_ms"]:12.2f}  {"yes" if ok else "no"}')
    print(f'largest count kept in real time: {best}  (late: cycles that started over a '
          'period late, mostly the catch-up after a host stall)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

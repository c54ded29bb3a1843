#!/usr/bin/env python3
"""Measure the sim node's memory while commands stream in, and over lifecycle cycles.

    tools/setup.sh python tools/bench_memory.py [--minutes 30] [--part stream|lifecycle|both]
        [--backend sim|board|host]

(a) stream: the sim node in its own process with 8 actuators; a publisher process sends
    a tension command to every actuator at 1 kHz (actuators 0-3 from reliable
    publishers, default QoS depth 10, as `ros2 topic pub` and most nodes publish; 4-7
    from best-effort ones, as a streaming controller may). The node's resident set size
    (VmRSS, /proc) is sampled every few seconds; after a warm-up (1 min) it prints the
    RSS at start and end, the growth, and the slope of a straight line fitted to the
    samples (MB/h). Goal: < 2 MB growth over 30 min.
(b) lifecycle: the node started unconfigured (autostart false): the sim, or with
    --backend board|host the driver on emulated boards; 100 configure / cleanup cycles
    through /tendon_actuator/change_state; RSS before and after (after a few warm-up
    cycles), and the slope of RSS sampled after each cycle over each half of them (a
    leak keeps its slope, allocator pools filling do not). Goal: < 1 MB.

A script that prints its figures, not a test: (a) takes --minutes plus the warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import List, Tuple

ROOT = Path(__file__).resolve().parents[1]
NODE = '/tendon_actuator'


def proc_status(pid: int, key: str) -> int:
    """A number from /proc/<pid>/status (`VmRSS` in kB, `Threads`, ...)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith(key + ':'):
            return int(line.split()[1])
    raise RuntimeError(f'no {key} for pid {pid}')


def rss_bytes(pid: int) -> int:
    """Resident set size of a process (bytes), from /proc/<pid>/status."""
    return proc_status(pid, 'VmRSS') * 1024


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process and its threads (s)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def names(actuators: int) -> List[str]:
    return [f'a{i}' for i in range(actuators)]


#: `--backend`: the executable's module and its parameters. `board`, `host`: the driver
#: on emulated boards, every actuator's tension loop on the board or in the node (host:
#: four actuators per emulated bus, as the bus budget allows).
BACKENDS = {
    'sim': ('tendon_actuator_sim.main', []),
    'board': ('tendon_actuator_driver.main', ['-p', 'can.emulate:=true']),
    'host': ('tendon_actuator_driver.main', ['-p', 'can.emulate:=true']),
}


def start_node(actuators: int, extra: List[str], log: Path,
               backend: str = 'sim') -> subprocess.Popen:
    """The node of `backend` in its own process (`python -m <module>`)."""
    module, params = BACKENDS[backend]
    if backend in ('board', 'host'):
        params = params + [a for n in names(actuators)
                           for a in ('-p', f'{n}.control_location:={backend}')]
    if backend == 'host':  # four host-mode actuators fill a bus (68 % at 1 kHz): a bus each
        buses = [f'b{k}' for k in range((actuators + 3) // 4)]
        params += ['-p', f"can.buses:=[{','.join(buses)}]"] + [
            a for b in buses for a in ('-p', f'can.{b}.interface:=virtual')] + [
            a for i, n in enumerate(names(actuators)) for a in ('-p', f'{n}.bus:=b{i // 4}')]
    cmd = [sys.executable, '-m', module, '--ros-args',
           '-p', f"actuators:=[{','.join(names(actuators))}]", '--log-level', 'warn'] + (
               params + extra)
    return subprocess.Popen(cmd, cwd=str(ROOT), stdout=log.open('w'),
                            stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def fit_slope(samples: List[Tuple[float, int]]) -> float:
    """Least-squares slope of RSS over time (bytes/s), or over cycles (bytes/cycle)."""
    import numpy as np
    t = np.array([s[0] for s in samples])
    y = np.array([s[1] for s in samples], dtype=float)
    return float(np.polyfit(t - t[0], y, 1)[0])


MB = 1e6


# ------------------------------------------------------------------ (a) stream

def publisher_child(actuators: int, rate: float, seconds: float) -> int:
    """Publish a tension command to every actuator at `rate` Hz for `seconds` (child).

    Prints what it sent (JSON). Ticks are on an absolute schedule; a tick that a stall
    made late is sent at once, ticks missed entirely are skipped (no bursts).
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node('bench_memory_publisher')
    half = actuators // 2
    pubs = []
    for i, n in enumerate(names(actuators)):
        qos = QoSProfile(depth=10) if i < half else QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        pubs.append(node.create_publisher(Float64, f'/{n}/tension_command', qos))
    deadline = time.monotonic() + 60.0
    while not all(p.get_subscription_count() > 0 for p in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'no subscriber matched within 60 s'}))
            return 1
        time.sleep(0.05)
    period = 1.0 / rate
    sent = ticks = skipped = 0
    start = next_t = time.monotonic()
    end = start + seconds
    msg = Float64()
    try:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if now < next_t:
                time.sleep(next_t - now)
            msg.data = 50.0 + (ticks % 100) * 0.5  # a valid setpoint that keeps changing
            for p in pubs:
                p.publish(msg)
            sent += len(pubs)
            ticks += 1
            next_t += period
            behind = time.monotonic() - next_t
            if behind > period:
                missed = int(behind / period)
                skipped += missed
                next_t += missed * period
    except KeyboardInterrupt:
        pass
    wall = time.monotonic() - start
    node.destroy_node()
    rclpy.try_shutdown()
    print(json.dumps({'sent': sent, 'ticks': ticks, 'skipped': skipped, 'wall': wall}))
    return 0


def stream(args: argparse.Namespace, workdir: Path) -> bool:
    print(f'(a) stream: the sim node with {args.actuators} actuators, a tension command to '
          f'each at {args.rate:g} Hz ({args.actuators // 2} reliable, the rest best effort), '
          f'{args.warmup:g} s warm-up, then {args.minutes:g} min; RSS every {args.every:g} s',
          flush=True)
    node = start_node(args.actuators, [], workdir / 'stream-node.log')
    seconds = args.warmup + args.minutes * 60.0
    publisher = subprocess.Popen(
        [sys.executable, __file__, '--publisher', str(args.actuators), str(args.rate),
         str(seconds)], cwd=str(ROOT), stdout=subprocess.PIPE, text=True)
    samples: List[Tuple[float, int]] = []
    try:
        t0 = time.monotonic()
        time.sleep(args.warmup)
        c0 = cpu_seconds(node.pid)
        t_start = time.monotonic()
        next_print = t_start
        while publisher.poll() is None and node.poll() is None:
            now = time.monotonic()
            samples.append((now, rss_bytes(node.pid)))
            if now >= next_print:
                print(f'    {(now - t0) / 60:5.1f} min: RSS {samples[-1][1] / MB:.2f} MB',
                      flush=True)
                next_print += 300.0
            time.sleep(args.every)
        if node.poll() is None:
            samples.append((time.monotonic(), rss_bytes(node.pid)))
            cpu = (cpu_seconds(node.pid) - c0) / (time.monotonic() - t_start)
        else:
            cpu = float('nan')
        out, _ = publisher.communicate(timeout=60)
    finally:
        if publisher.poll() is None:
            publisher.kill()
        code = stop(node)
    sent = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    if len(samples) < 3 or 'sent' not in sent:
        print(f'    FAILED: node exit {code}, publisher said {sent}; node log in {workdir}')
        return False
    start_rss, end_rss = samples[0][1], samples[-1][1]
    minutes = (samples[-1][0] - samples[0][0]) / 60.0
    slope = fit_slope(samples) * 3600.0 / MB
    growth = (end_rss - start_rss) / MB
    print(f"    publisher: {sent['sent']} commands in {sent['wall']:.0f} s "
          f"({sent['sent'] / sent['wall']:.0f}/s in all, {sent['skipped']} ticks skipped "
          'to stalls)')
    print(f'    node CPU over the measurement: {cpu * 100:.0f} % of a core')
    print(f'    RSS after warm-up {start_rss / MB:.2f} MB, after {minutes:.1f} min '
          f'{end_rss / MB:.2f} MB: growth {growth:+.2f} MB, fitted slope {slope:+.2f} MB/h '
          f'({len(samples)} samples, min {min(s[1] for s in samples) / MB:.2f}, '
          f'max {max(s[1] for s in samples) / MB:.2f} MB)')
    ok = growth < 2.0 * args.minutes / 30.0
    print(f'    growth goal < 2 MB per 30 min: {"met" if ok else "NOT met"}', flush=True)
    return ok


# ------------------------------------------------------------------ (b) lifecycle

def lifecycle(args: argparse.Namespace, workdir: Path) -> bool:
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    print(f'(b) lifecycle: {args.cycles} configure/cleanup cycles of the {args.backend} '
          f'node ({args.actuators} actuators), after {args.warmup_cycles} warm-up cycles',
          flush=True)
    node_proc = start_node(args.actuators, ['-p', 'autostart:=false'],
                           workdir / 'lifecycle-node.log', args.backend)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_memory_lifecycle', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    change = node.create_client(ChangeState, f'{NODE}/change_state')
    get = node.create_client(GetState, f'{NODE}/get_state')

    def call(client, request, timeout: float, resend: float):
        end = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            give_up = min(end, time.monotonic() + resend)
            while not future.done() and time.monotonic() < give_up:
                executor.spin_once(timeout_sec=0.05)
            if future.done():
                return future.result()
            client.remove_pending_request(future)
            if time.monotonic() >= end:
                raise RuntimeError(f'no answer from {client.srv_name} in {timeout} s')

    def transition(tid: int) -> None:
        # Not resent: a second configure would be refused. The first get_state (which
        # may be resent) has made sure the service's answers reach us.
        result = call(change, ChangeState.Request(transition=Transition(id=tid)), 60.0, 60.0)
        if not result.success:
            raise RuntimeError(f'transition {tid} refused')

    try:
        deadline = time.monotonic() + 60.0
        while not (change.service_is_ready() and get.service_is_ready()):
            if time.monotonic() > deadline:
                raise RuntimeError('lifecycle services not found in 60 s')
            executor.spin_once(timeout_sec=0.05)
        call(get, GetState.Request(), 30.0, 2.0)
        for _ in range(args.warmup_cycles):
            transition(Transition.TRANSITION_CONFIGURE)
            transition(Transition.TRANSITION_CLEANUP)
        time.sleep(1.0)
        before = rss_bytes(node_proc.pid)
        threads_before = proc_status(node_proc.pid, 'Threads')
        t0 = time.monotonic()
        per_cycle: List[Tuple[float, int]] = []
        for k in range(args.cycles):
            transition(Transition.TRANSITION_CONFIGURE)
            transition(Transition.TRANSITION_CLEANUP)
            per_cycle.append((float(k), rss_bytes(node_proc.pid)))
        wall = time.monotonic() - t0
        time.sleep(1.0)
        after = rss_bytes(node_proc.pid)
        threads_after = proc_status(node_proc.pid, 'Threads')
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop(node_proc)
    growth = (after - before) / MB
    print(f'    {args.cycles} cycles in {wall:.1f} s; RSS before {before / MB:.2f} MB, after '
          f'{after / MB:.2f} MB: growth {growth:+.2f} MB '
          f'({(after - before) / args.cycles / 1e3:+.1f} kB per cycle); threads '
          f'{threads_before} before, {threads_after} after')
    if len(per_cycle) >= 4:  # a plateau (allocator pools filled) or a steady leak?
        half = len(per_cycle) // 2
        first, second = per_cycle[:half], per_cycle[half:]
        print(f'    RSS sampled after each cycle: fitted slope {fit_slope(first) / 1e3:+.1f} '
              f'kB per cycle over the first {len(first)}, '
              f'{fit_slope(second) / 1e3:+.1f} over the last {len(second)}')
    ok = growth < 1.0
    print(f'    growth goal < 1 MB: {"met" if ok else "NOT met"}', flush=True)
    return ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--part', choices=('stream', 'lifecycle', 'both'), default='both')
    parser.add_argument('--minutes', type=float, default=30.0,
                        help='(a) measurement time after the warm-up (min)')
    parser.add_argument('--warmup', type=float, default=60.0, help='(a) warm-up (s)')
    parser.add_argument('--every', type=float, default=5.0, help='(a) RSS sampling period (s)')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='(a) commands per second to each actuator')
    parser.add_argument('--actuators', type=int, default=8)
    parser.add_argument('--cycles', type=int, default=100, help='(b) configure/cleanup cycles')
    parser.add_argument('--warmup-cycles', type=int, default=5)
    parser.add_argument('--backend', choices=sorted(BACKENDS), default='sim',
                        help="(b) the node cycled: the sim, or the driver on emulated boards "
                        "with the loop on the 'board' or the 'host'")
    parser.add_argument('--publisher', nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        n, rate, seconds = args.publisher
        return publisher_child(int(n), float(rate), float(seconds))

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))
    workdir = Path(tempfile.mkdtemp(prefix='bench_memory-'))
    os.environ['ROS_HOME'] = str(workdir / 'ros_home')  # the length store goes there
    with open('/proc/loadavg') as f:
        load = ' '.join(f.read().split()[:3])
    print(f'host: {os.cpu_count()} CPUs, load average {load}; '
          f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}; logs in {workdir}", flush=True)
    ok = True
    if args.part in ('lifecycle', 'both'):
        ok = lifecycle(args, workdir) and ok
    if args.part in ('stream', 'both'):
        ok = stream(args, workdir) and ok
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())

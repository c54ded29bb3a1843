"""Benchmark: how much the recorder catches of a publisher that comes late, lives briefly.

    ROS_DOMAIN_ID=18 tools/setup.sh python test/bench_late_publisher.py [RUNS] [LIFE]

Each run starts a fresh `recorder` (default selection, default discovery interval) in
its own process, with a 100 Hz `/act1/state` publisher in this one; once the recorder has
subscribed to the state, waits 3 s, then creates a reliable `/act1/tension_command`
publisher, publishes at 100 Hz for LIFE seconds (default 0.5), destroys it, waits 1 s
and stops the recorder with SIGINT. Prints per run how many commands were published and
recorded, and how long after the publisher's first message the first recorded one was
sent (what was lost at its start); then how many runs caught any. Not a test: it takes
about 10 s a run, and its answer depends on the machine's load (DDS discovery).
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from tendon_actuator_driver.lab.analyze import read_bag

try:
    from tendon_actuator_msgs.msg import ActuatorState
except ImportError:  # pragma: no cover - the workspace is built by tools/setup.sh
    sys.exit('build and source the workspace first (tools/setup.sh)')

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
RATE = 100.0  # Hz, both publishers


def spin_for(executor, seconds: float, tick=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if tick is not None:
            tick()
        executor.spin_once(timeout_sec=1.0 / RATE)


def one_run(node, executor, state_pub, bag: Path, life: float) -> tuple:
    """(published, recorded, s from the first publication to the first recorded one)."""
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'tendon_actuator_driver.lab.recorder', '-o', str(bag),
         '--diagnostics-period', '0'], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    state = ActuatorState(name='act1', measured=True)

    def tick() -> None:
        state_pub.publish(state)

    try:
        deadline = time.monotonic() + 60.0
        while state_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            spin_for(executor, 0.05, tick)
        spin_for(executor, 3.0, tick)
        command = node.create_publisher(Float64, '/act1/tension_command', QOS)
        sent = []  # (value, monotonic time)
        start = time.monotonic()
        while time.monotonic() - start < life:
            command.publish(Float64(data=float(len(sent))))
            sent.append(time.monotonic() - start)
            tick()
            executor.spin_once(timeout_sec=1.0 / RATE)
        node.destroy_publisher(command)
        spin_for(executor, 1.0, tick)
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
    data = read_bag(bag)
    series = data.series.get('act1')
    values = [] if series is None else [int(v) for v in series.command]
    first = sent[min(values)] if values else float('nan')
    return len(sent), len(values), first


def main(argv) -> int:
    runs = int(argv[1]) if len(argv) > 1 else 10
    life = float(argv[2]) if len(argv) > 2 else 0.5
    rclpy.init()
    node = rclpy.create_node('bench_late_publisher')
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    state_pub = node.create_publisher(ActuatorState, '/act1/state', QOS)
    caught = 0
    print(f'late publisher of {life:g} s at {RATE:g} Hz, {runs} runs, '
          f'load average {os.getloadavg()[0]:.2f} at the start')
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(runs):
            published, recorded, first = one_run(node, executor, state_pub,
                                                 Path(tmp) / f'bag{k}', life)
            caught += recorded > 0
            lost = f'first {first:.2f} s lost' if recorded else 'missed'
            print(f'run {k + 1}: published {published}, recorded {recorded} ({lost}); '
                  f'load {os.getloadavg()[0]:.2f}', flush=True)
    print(f'caught in {caught} of {runs} runs')
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv))

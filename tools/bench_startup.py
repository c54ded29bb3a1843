"""Start-up time: from starting `sim` (or `driver` with emulated boards) to the first state.

What a user waits for after `ros2 run`: a subscriber already up and waiting on
`/<actuator>/state` receives the first message. Each run starts the installed executable
as `ros2 run` would, with the package's two-actuator file, and prints the time to that
first message and to the node's "configured" log line. Run it on an idle machine:

    tools/setup.sh python tools/bench_startup.py [--runs 5] [--backend sim driver]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from tendon_actuator_msgs.msg import ActuatorState

ROOT = Path(__file__).resolve().parents[1]


def executable(name: str) -> str:
    from ament_index_python.packages import get_package_prefix
    return str(Path(get_package_prefix('tendon_actuator')) / 'lib' / 'tendon_actuator' / name)


def config() -> str:
    from ament_index_python.packages import get_package_share_directory
    return str(Path(get_package_share_directory('tendon_actuator')) / 'config'
               / 'two_actuators.yaml')


def one_run(node, executor, backend: str, store: Path) -> dict:
    """Start the node, wait for its first state; seconds to each milestone."""
    got = threading.Event()
    first = {}

    def on_state(msg):
        if not got.is_set():
            first['t'] = time.monotonic()
            got.set()
    sub = node.create_subscription(ActuatorState, '/biceps/state', on_state,
                                   QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    cmd = [executable('sim' if backend == 'sim' else 'driver'), '--ros-args',
           '--params-file', config(), '-p', f'length_store:={store}']
    if backend == 'driver':
        cmd += ['-p', 'can.emulate:=true']
    lines = []
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def read():
        for line in proc.stdout:
            lines.append((time.monotonic(), line))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = t0 + 30.0
        while not got.is_set() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
    finally:
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        reader.join(2)
        node.destroy_subscription(sub)
    configured = next((t for t, line in lines if 'configured' in line), None)
    return {'first state': first['t'] - t0 if 't' in first else float('nan'),
            'configured': configured - t0 if configured else float('nan')}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=5, help='starts per backend (default 5)')
    parser.add_argument('--backend', nargs='+', default=['sim', 'driver'],
                        choices=('sim', 'driver'), help='which executables (default both)')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rclpy.init()
    node = rclpy.create_node('startup_bench')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    store = Path(os.environ.get('TMPDIR', '/tmp')) / f'bench_startup_{os.getpid()}.json'
    try:
        for backend in args.backend:
            runs = [one_run(node, executor, backend, store) for _ in range(args.runs)]
            for key in ('configured', 'first state'):
                values = [r[key] for r in runs]
                print(f'{backend:6s} {key:12s} median {statistics.median(values):.2f} s, '
                      f'min {min(values):.2f}, max {max(values):.2f} '
                      f"({', '.join(f'{v:.2f}' for v in values)})")
    finally:
        if store.exists():
            store.unlink()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

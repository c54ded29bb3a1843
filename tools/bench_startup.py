"""Start-up time: from starting `sim` (or `driver` with emulated boards) to the first state.

What a user waits for after `ros2 run`: a subscriber already up and waiting on
`/<actuator>/state` receives the first message. Each run starts the installed executable
as `ros2 run` would, with the package's two-actuator file, and prints the time to that
first message and to the node's "configured" log line, and their difference, the time
DDS discovery took. Run it on an idle machine:

    tools/setup.sh python tools/bench_startup.py [--runs 5] [--backend sim driver] [--compare]

`--compare` alternates each start with one where the node's process loads Fast DDS'
defaults instead of the package's discovery profile (README: Start-up), which is what a
user's own FASTRTPS_DEFAULT_PROFILES_FILE does too.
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


#: A profile that changes nothing: Fast DDS' defaults, and the user's choice wins over ours.
DEFAULTS_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="defaults" is_default_profile="true"><rtps/></participant>
  </profiles>
</dds>
"""


def one_run(node, executor, backend: str, store: Path, env: dict) -> dict:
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
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)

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
    result = {'first state': first['t'] - t0 if 't' in first else float('nan'),
              'configured': configured - t0 if configured else float('nan')}
    result['discovery'] = result['first state'] - result['configured']
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=5, help='starts per backend (default 5)')
    parser.add_argument('--backend', nargs='+', default=['sim', 'driver'],
                        choices=('sim', 'driver'), help='which executables (default both)')
    parser.add_argument('--compare', action='store_true',
                        help="alternate with starts on Fast DDS' defaults (no package profile)")
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    print(f"load average {open('/proc/loadavg').read().split()[0]} at the start; "
          f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, "
          f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
    own = [n for n in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
           if os.environ.get(n)]
    if own:
        print(f"note: {own[0]} is set: the node uses it instead of the package's profile, "
              'and so does this subscriber')
    rclpy.init()
    node = rclpy.create_node('startup_bench')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    store = Path(os.environ.get('TMPDIR', '/tmp')) / f'bench_startup_{os.getpid()}.json'
    defaults = store.with_suffix('.xml')
    defaults.write_text(DEFAULTS_PROFILE)
    variants = {'profile': dict(os.environ)}
    if args.compare:
        variants['defaults'] = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(defaults))
    try:
        for backend in args.backend:
            runs = {name: [] for name in variants}
            for _ in range(args.runs):
                for name, env in variants.items():
                    runs[name].append(one_run(node, executor, backend, store, env))
            for name, results in runs.items():
                label = f'{backend} ({name})' if args.compare else backend
                for key in ('configured', 'first state', 'discovery'):
                    values = [r[key] for r in results]
                    print(f'{label:18s} {key:12s} median {statistics.median(values):.2f} s, '
                          f'min {min(values):.2f}, max {max(values):.2f} '
                          f"({', '.join(f'{v:.2f}' for v in values)})")
        print(f"load average {open('/proc/loadavg').read().split()[0]} at the end")
    finally:
        for path in (store, defaults):
            if path.exists():
                path.unlink()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

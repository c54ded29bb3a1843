#!/usr/bin/env python3
"""Benchmark the bag recorder: N actuators' state at R Hz each, zero drops expected.

    python tools/bench_recorder.py [--actuators 8] [--rate 500] [--seconds 10]

Runs three processes: the recorder (`python -m tendon_actuator_driver.lab.recorder`), a
publisher process (this script with --publisher) that publishes one state message per
actuator every 1/R s for the given time, and this one, which measures the recorder's
CPU time from /proc while the publisher runs, then stops the recorder with SIGINT,
reads the bag back with the mcap library and prints throughput, drops (published minus
recorded, per topic, and what the recorder itself counted), messages out of log-time
order in the file, and CPU cost.

The message is tendon_actuator_msgs/msg/ActuatorState when that interface package is
built and sourced; otherwise sensor_msgs/msg/JointState carrying 22 doubles, which
serializes to about the same size, stands in (the output says which). The publishers
are reliable with the driver's state history depth unless --publisher-depth says
otherwise; --stall freezes the recorder for a while to show what that depth forgives.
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
from typing import Any, Dict, List, Tuple

REPO = Path(__file__).resolve().parent.parent


def message_factory() -> Tuple[str, Any]:
    """Return the benchmark message's type name and (class, make(index, stamp) -> message)."""
    try:
        from tendon_actuator_msgs.msg import ActuatorState  # type: ignore[import-not-found]
    except ImportError:
        from sensor_msgs.msg import JointState

        def joint_state(index: int, stamp: Any) -> Any:
            msg = JointState()
            msg.header.stamp = stamp
            msg.header.frame_id = 'act'
            msg.position = [float(index)] + [0.5] * 19
            msg.velocity = [0.0]  # rosbags 0.11 rejects rclpy's padding after an empty float64[]
            msg.effort = [0.0]
            return msg
        return 'sensor_msgs/msg/JointState', (JointState, joint_state)

    def actuator_state(index: int, stamp: Any) -> Any:
        msg = ActuatorState()
        msg.header.stamp = stamp
        msg.header.frame_id = 'act'
        msg.name = 'act'
        msg.measured = True
        msg.mode = ActuatorState.MODE_TENSION
        msg.tension = float(index)
        msg.tension_setpoint = 100.0
        return msg
    return 'tendon_actuator_msgs/msg/ActuatorState', (ActuatorState, actuator_state)


def driver_state_depth() -> int:
    """History depth the driver's state publishers use (its STATE_QOS), 10 if unknown."""
    sys.path.insert(0, str(REPO))
    try:
        from tendon_actuator_driver.runtime.node import STATE_QOS
    except ImportError:
        return 10
    finally:
        sys.path.pop(0)
    return int(STATE_QOS.depth)


def topic_names(actuators: int) -> List[str]:
    return [f'/bench/act{i}/state' for i in range(actuators)]


def run_publisher(actuators: int, rate: float, seconds: float, depth: int) -> None:
    """Publish every topic at `rate` until `seconds` have passed; report on stdout."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    _, (msg_type, make) = message_factory()
    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
    topics = topic_names(actuators)
    publishers = [node.create_publisher(msg_type, t, qos) for t in topics]
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'the recorder never subscribed'}), flush=True)
            sys.exit(1)
        time.sleep(0.02)
    print('START', flush=True)
    clock = node.get_clock()
    period = 1.0 / rate
    start = time.monotonic()
    cpu_start = time.process_time()
    end = start + seconds
    ticks = 0
    late = 0
    while True:
        next_tick = start + ticks * period
        now = time.monotonic()
        if next_tick >= end:
            break
        if next_tick > now:
            time.sleep(next_tick - now)
        elif now - next_tick > period:
            late += 1
        stamp = clock.now().to_msg()
        for publisher in publishers:
            publisher.publish(make(ticks, stamp))
        ticks += 1
    elapsed = time.monotonic() - start
    print('END', flush=True)
    for publisher in publishers:
        publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
    print(json.dumps({
        'published': {t: ticks for t in topics}, 'elapsed': elapsed, 'late_ticks': late,
        'cpu': time.process_time() - cpu_start,
    }), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (s), from /proc/<pid>/stat."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def read_bag(bag: Path) -> Dict[str, Any]:
    """Per-topic counts and sequence gaps, log time span and reception latency of a bag."""
    from mcap.reader import make_reader

    counts: Dict[str, int] = {}
    gaps = 0
    last_sequence: Dict[str, int] = {}
    latencies: List[int] = []
    first, last = 2 ** 63, 0
    out_of_order = 0
    previous_log_time = 0
    mcap_file = next(bag.glob('*.mcap'))
    with open(mcap_file, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            topic = channel.topic
            out_of_order += message.log_time < previous_log_time  # in file order
            previous_log_time = message.log_time
            counts[topic] = counts.get(topic, 0) + 1
            previous = last_sequence.get(topic)
            if previous is not None and message.sequence != previous + 1:
                gaps += 1
            last_sequence[topic] = message.sequence
            latencies.append(message.log_time - message.publish_time)
            first = min(first, message.log_time)
            last = max(last, message.log_time)
    latencies.sort()
    import yaml
    with open(bag / 'metadata.yaml') as f:
        custom = yaml.safe_load(f)['rosbag2_bagfile_information']['custom_data'] or {}
    return {'counts': counts, 'gaps': gaps, 'first': first, 'last': last,
            'out_of_order': out_of_order,
            'recorder_dropped': json.loads(custom.get('recorder.dropped_messages', '{}')),
            'latency_p99': latencies[int(0.99 * len(latencies))] if latencies else 0,
            'latency_max': latencies[-1] if latencies else 0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--actuators', type=int, default=8)
    parser.add_argument('--rate', type=float, default=500.0, help='messages/s per actuator')
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument(
        '--publisher-depth', type=int, default=driver_state_depth(),
        help="history depth of the reliable state publishers (default: the driver's)")
    parser.add_argument('--poll-interval', type=float, default=0.005,
                        help="the recorder's --poll-interval (s)")
    parser.add_argument(
        '--stall', type=float, default=0.0,
        help='freeze the recorder (SIGSTOP) this long (s) half-way, as a descheduled'
             ' process would be')
    parser.add_argument('--keep', help='write the bag here instead of a temporary directory')
    parser.add_argument('--publisher', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        run_publisher(args.actuators, args.rate, args.seconds, args.publisher_depth)
        return

    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
    type_name, _ = message_factory()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(args.keep) if args.keep else Path(tmp) / 'bench_bag'
        recorder = subprocess.Popen(
            [sys.executable, '-m', 'tendon_actuator_driver.lab.recorder', '-o', str(bag),
             '--poll-interval', str(args.poll_interval),
             *topic_names(args.actuators)],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        publisher = subprocess.Popen(
            [sys.executable, __file__, '--publisher', '--actuators', str(args.actuators),
             '--rate', str(args.rate), '--seconds', str(args.seconds),
             '--publisher-depth', str(args.publisher_depth)],
            cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
        try:
            report, cpu, wall = _measure(args, recorder, publisher)
            # The recorder's middleware has acknowledged every message; wait until the
            # recorder has written them all (its metadata.yaml follows every chunk), then
            # stop it the way a user would.
            published_total = sum(report['published'].values())
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and _provisional_count(bag) < published_total:
                time.sleep(0.1)
            recorder.send_signal(signal.SIGINT)
            _, recorder_log = recorder.communicate(timeout=30)
        finally:
            for process in (publisher, recorder):
                if process.poll() is None:
                    process.kill()
                    process.wait()
        result = read_bag(bag)

    counts = result['counts']
    recorded_total = sum(counts.values())
    drops = {t: n - counts.get(t, 0) for t, n in report['published'].items()}
    span = max((result['last'] - result['first']) / 1e9, 1e-9)
    print(f'message type     : {type_name}'
          + ('' if 'ActuatorState' in type_name else ' (stand-in: 22 doubles, ~220 B CDR)'))
    print(f'load             : {args.actuators} topics x {args.rate:g} Hz for {args.seconds:g} s,'
          f' reliable publishers of depth {args.publisher_depth},'
          f' recorder polling every {1e3 * args.poll_interval:g} ms'
          + (f', recorder frozen {args.stall:g} s half-way' if args.stall else ''))
    print(f'published        : {published_total} messages'
          f' ({published_total / report["elapsed"]:.0f} msgs/s;'
          f' publisher CPU {100 * report["cpu"] / report["elapsed"]:.0f} % of a core)')
    print(f'recorded         : {recorded_total} messages in {span:.2f} s of log time'
          f' ({recorded_total / span:.0f} msgs/s)')
    print(f'drops            : {sum(drops.values())} (published - recorded;'
          f' per topic {sorted(set(drops.values()))})'
          + f', sequence gaps {result["gaps"]};'
          f' the recorder counted {sum(result["recorder_dropped"].values())}')
    print(f'order            : {result["out_of_order"]} messages logged earlier than the one'
          ' before them in the file')
    print(f'latency          : reception - publication p99'
          f' {result["latency_p99"] / 1e6:.1f} ms, max {result["latency_max"] / 1e6:.1f} ms')
    print(f'recorder CPU     : {cpu:.2f} s in {wall:.2f} s = {100 * cpu / wall:.1f} % of a core,'
          f' {1e6 * cpu / max(recorded_total, 1):.1f} us per message')
    print(f'load average     : {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs')
    if sum(drops.values()) or result['out_of_order'] or recorder.returncode != 0:
        if recorder.returncode != 0:
            print(recorder_log, file=sys.stderr)
        sys.exit(1)


def _measure(args: argparse.Namespace, recorder: subprocess.Popen,
             publisher: subprocess.Popen) -> Tuple[Dict[str, Any], float, float]:
    """Follow the publisher; return its report and the recorder's CPU and wall time (s)."""
    assert publisher.stdout is not None
    cpu_start = cpu_end = wall_start = wall_end = 0.0
    report: Dict[str, Any] = {}
    for line in publisher.stdout:
        if line.startswith('START'):
            cpu_start, wall_start = cpu_seconds(recorder.pid), time.monotonic()
            if args.stall:
                time.sleep(args.seconds / 2)
                recorder.send_signal(signal.SIGSTOP)
                time.sleep(args.stall)
                recorder.send_signal(signal.SIGCONT)
        elif line.startswith('END'):
            cpu_end, wall_end = cpu_seconds(recorder.pid), time.monotonic()
        elif line.startswith('{'):
            report = json.loads(line)
    publisher.wait(timeout=30)
    if 'published' not in report:
        raise SystemExit(f'publisher failed: {report}')
    return report, cpu_end - cpu_start, wall_end - wall_start


def _provisional_count(bag: Path) -> int:
    """Messages the recorder has written to disk so far, from its provisional metadata.yaml."""
    import yaml

    try:
        with open(bag / 'metadata.yaml') as f:
            return int(yaml.safe_load(f)['rosbag2_bagfile_information']['message_count'])
    except (OSError, KeyError, TypeError, ValueError):
        return 0


if __name__ == '__main__':
    main()

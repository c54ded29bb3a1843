"""`ros2 run tendon_actuator demo`: start the sim, step a setpoint, watch tension follow.

This is what a user does by hand: the sim node runs in its own process with a YAML
configuration, and a separate rclpy node publishes tension setpoints and listens to the
state topic. The demo prints tension against setpoint as it goes, then the step metrics
(rise time, overshoot, settling time, steady-state error) of each step.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64
from tendon_actuator_msgs.msg import ActuatorState

from tendon_actuator_driver.core.metrics import step_metrics
from tendon_actuator_driver.lab.experiment import default_sim_config
from tendon_actuator_driver.runtime.signals import stop_on_signal


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0] + ' Starts its own sim node (no hardware, no '
        'other node needed) and stops it at the end.',
        epilog='examples: ros2 run tendon_actuator demo; ros2 run tendon_actuator demo '
               '--steps 100 200 --hold 3')
    parser.add_argument('--config', type=Path, default=None,
                        help="the sim's parameters file (default: the package's "
                             'two_actuators.yaml)')
    parser.add_argument('--actuator', default='biceps', help='actuator to step')
    parser.add_argument('--steps', type=float, nargs='+', default=[50.0, 150.0, 300.0, 100.0],
                        help='tension setpoints (N)')
    parser.add_argument('--hold', type=float, default=2.0, help='time per setpoint (s)')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv or sys.argv)[1:])
    config = args.config or default_sim_config()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    sim = subprocess.Popen([sys.executable, '-m', 'tendon_actuator_sim.main',
                            '--ros-args', '--params-file', str(config)])
    rclpy.init()
    node = rclpy.create_node('tendon_actuator_demo')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    rows: List[tuple] = []
    name = args.actuator

    def on_state(msg: ActuatorState) -> None:
        if msg.measured:
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            rows.append((t, msg.tension_setpoint, msg.tension, msg.tendon_length))

    node.create_subscription(ActuatorState, f'{name}/state', on_state, 50)
    pub = node.create_publisher(Float64, f'{name}/tension_command', 10)
    try:
        with stop_on_signal():
            deadline = time.monotonic() + 30.0
            while not rows or pub.get_subscription_count() == 0:
                if time.monotonic() > deadline or sim.poll() is not None:
                    print('demo: the sim node did not come up', file=sys.stderr)
                    return 1
                executor.spin_once(timeout_sec=0.05)
            print(f'{"time s":>7} {"setpoint N":>11} {"tension N":>10} {"length mm":>10}',
                  flush=True)
            starts = []
            t0 = rows[-1][0]
            for target in args.steps:
                pub.publish(Float64(data=target))
                starts.append((rows[-1][0], target))
                end = time.monotonic() + args.hold
                next_print = 0.0
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.01)
                    if time.monotonic() >= next_print and rows:
                        t, sp, y, length = rows[-1]
                        bar = '#' * int(max(y, 0.0) / 5.0)
                        print(f'{t - t0:7.2f} {sp:11.1f} {y:10.1f} {length * 1e3:10.2f}  {bar}',
                              flush=True)  # live, through a pipe too
                        next_print = time.monotonic() + 0.1
            data = np.array(rows)
            print('\nstep        rise ms  overshoot %  settling ms  steady error %')
            ok = True
            for k, (ts, target) in enumerate(starts):
                t_end = starts[k + 1][0] if k + 1 < len(starts) else data[-1, 0]
                sel = (data[:, 0] >= ts - 0.2) & (data[:, 0] <= t_end)
                m = step_metrics(data[sel, 0], data[sel, 2], target, ts, t_end=t_end,
                                 steady_window=(t_end - ts - 0.5, t_end - ts),
                                 initial=float(data[sel, 2][0]))
                ok &= abs(m.steady_state_error) <= 0.02
                print(f'{target:5.0f} N  {m.rise_time * 1e3:9.0f}  {m.overshoot * 100:11.1f}  '
                      f'{m.settling_time * 1e3:11.0f}  {m.steady_state_error * 100:14.2f}')
            print('\ntension followed every setpoint within 2 %' if ok else
                  '\nsome step did not settle within 2 %')
            return 0 if ok else 1
        return 130  # stopped by Ctrl-C
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(10)
        except subprocess.TimeoutExpired:
            sim.kill()


if __name__ == '__main__':
    raise SystemExit(main())

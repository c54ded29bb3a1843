#!/usr/bin/env python3
"""Measure the command intake's way in: an in-process publisher to the command callback.

    tools/setup.sh python tools/bench_intake.py [--count 3000] [--intake FILE]

A `CommandIntake` on /ns/x/tension_command, and a reliable publisher in a context of its
own (a DDS participant of its own) in the same process, which sends `--count` setpoints
1 ms apart. Prints how many reached the callback (keep last 1: a setpoint overtaken
before the intake took it is not delivered) and the p50/p90/p99 of callback time minus
source timestamp, after the first 500. `--intake FILE` loads another command_intake.py
(e.g. an older one, `git show REV:tendon_actuator_driver/runtime/command_intake.py`),
whose callbacks may get the source timestamp as an int.

A script that prints its figures, not a test.
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--count', type=int, default=3000)
    parser.add_argument('--intake', default='', help='another command_intake.py to load')
    args = parser.parse_args()
    import rclpy
    from std_msgs.msg import Float64
    if args.intake:
        spec = importlib.util.spec_from_file_location('other_intake', args.intake)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        from tendon_actuator_driver.runtime import command_intake as module
    rclpy.init()
    parent = rclpy.create_node('bench_intake', namespace='/ns')
    delays = []

    def callback(msg, when) -> None:
        sent = when if isinstance(when, int) else when.source_ns
        delays.append(time.time_ns() - sent)
    intake = module.CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', callback)
    intake.start()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_intake_publisher', context=context)
    pub = node.create_publisher(Float64, '/ns/x/tension_command', 10)
    while pub.get_subscription_count() < 2:
        time.sleep(0.01)
    time.sleep(0.5)
    for k in range(args.count):
        pub.publish(Float64(data=float(k)))
        time.sleep(0.001)
    time.sleep(0.5)
    intake.close()
    ms = np.array(delays[500:]) / 1e6
    p50, p90, p99 = np.percentile(ms, [50, 90, 99]) if ms.size else (np.nan,) * 3
    print(f'{len(delays)} of {args.count} delivered; publish to callback p50 {p50:.3f} ms, '
          f'p90 {p90:.3f} ms, p99 {p99:.3f} ms')
    node.destroy_node()
    parent.destroy_node()
    rclpy.try_shutdown(context=context)
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

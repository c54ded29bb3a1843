#!/usr/bin/env python3
"""Time the pure core at the sim node's load: n actuators stepped at the control rate.

Prints the cost per call of Plant.step, Plant.sensors, LengthObserver.update and
TensionController.update, and of one whole control cycle, in microseconds, for each
batch size asked for. Each figure is the best of 7 runs of `--steps` calls: on a shared
host the best run is the nearest to the code's own cost (the host's load is printed).

    python3 tools/bench_core.py [--n 2 16 64] [--steps 1000]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from tendon_actuator_driver.core.controller import TensionController  # noqa: E402
from tendon_actuator_driver.core.observer import LengthObserver  # noqa: E402
from tendon_actuator_driver.core.plant import Plant, PlantParams  # noqa: E402


def _per_call(fn, steps: int) -> float:
    """Best of seven runs of `steps` calls, in microseconds per call."""
    best = float('inf')
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--n', type=int, nargs='+', default=[2, 16, 64],
                        help='actuators, one table per count (default 2 16 64)')
    parser.add_argument('--steps', type=int, default=1000, help='calls per timing run')
    args = parser.parse_args(argv)
    load = os.getloadavg()
    print(f'numpy {np.__version__}, {os.cpu_count()} cores, load average {load[0]:.1f} '
          f'{load[1]:.1f} {load[2]:.1f}')
    for n in args.n:
        _table(n, args.steps)
    return 0


def _table(n: int, steps: int, dt: float = 1e-3) -> None:
    params = PlantParams()
    plant = Plant(n, params, dt=dt, seed=0)
    observer = LengthObserver(n)
    controller = TensionController(n)
    setpoint = np.full(n, 100.0)
    enabled = np.ones(n, dtype=bool)
    duty = np.full(n, 0.2)
    s = plant.sensors()
    tension = params.load_cell_gain * (s.load_cell_v - params.load_cell_offset)

    def cycle() -> None:
        s = plant.sensors()
        y = params.load_cell_gain * (s.load_cell_v - params.load_cell_offset)
        observer.update(s.hall_angle, enabled, dt)
        u = controller.update(setpoint, y, observer.velocity, enabled, dt)
        plant.step(u)

    cycle()
    rows = [
        ('Plant.step', _per_call(lambda: plant.step(duty), steps)),
        ('Plant.sensors', _per_call(plant.sensors, steps)),
        ('LengthObserver.update', _per_call(
            lambda: observer.update(s.hall_angle, enabled, dt), steps)),
        ('TensionController.update', _per_call(
            lambda: controller.update(setpoint, tension, observer.velocity, enabled, dt),
            steps)),
        ('whole cycle', _per_call(cycle, steps)),
    ]
    print(f'n = {n} actuators, dt = {dt * 1e3:g} ms')
    for name, us in rows:
        print(f'  {name:<26} {us:8.1f} us/call')
    obs_ctl = rows[2][1] + rows[3][1]
    print(f'  {"observer + controller":<26} {obs_ctl:8.1f} us/call')


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Time the pure core at the sim node's load: n actuators stepped at the control rate.

Prints the cost per call of Plant.step, Plant.sensors, LengthObserver.update and
TensionController.update, and of one whole control cycle, in microseconds.

    python3 tools/bench_core.py [--n 64] [--steps 5000]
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
    """Best of three runs of `steps` calls, in microseconds per call."""
    best = float('inf')
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--n', type=int, default=64, help='actuators (default 64)')
    parser.add_argument('--steps', type=int, default=5000, help='calls per timing')
    args = parser.parse_args(argv)
    n, dt = args.n, 1e-3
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
        ('Plant.step', _per_call(lambda: plant.step(duty), args.steps)),
        ('Plant.sensors', _per_call(plant.sensors, args.steps)),
        ('LengthObserver.update', _per_call(
            lambda: observer.update(s.hall_angle, enabled, dt), args.steps)),
        ('TensionController.update', _per_call(
            lambda: controller.update(setpoint, tension, observer.velocity, enabled, dt),
            args.steps)),
        ('whole cycle', _per_call(cycle, args.steps)),
    ]
    print(f'n = {n} actuators, dt = {dt * 1e3:g} ms, numpy {np.__version__}')
    for name, us in rows:
        print(f'  {name:<26} {us:8.1f} us/call')
    obs_ctl = rows[2][1] + rows[3][1]
    print(f'  {"observer + controller":<26} {obs_ctl:8.1f} us/call')
    return 0


if __name__ == '__main__':
    sys.exit(main())

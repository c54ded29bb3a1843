#!/usr/bin/env python3
"""The driver's cost from 4 to 32 actuators on their CAN buses (issue 12, item 5, in part).

For each count, runs the driver's `ControlLoop` at 1 kHz over the backend the `driver`
executable builds (`canbus.parameters.from_parameters`) with emulated boards: eight
actuators per classic 1 Mbit/s bus (``can.buses``, one emulated bus and one I/O thread
each), board mode, state at 500 Hz, every actuator holding 80 N. In this process, without
the ROS executor (the node's publications are not counted). Reports, per count: this
process's CPU (the emulated boards run in it too, so it is an upper bound on the driver's),
frames per second on each bus as measured (status frames received plus command frames
sent) beside its worst-case load from the bus budget, control deadlines missed and the
wake-up lateness p50/p99.

Not measured here: setpoint latency through the node (``tools/bench_driver.py`` measures
it for one bus), and real buses.

    tools/setup.sh python tools/bench_robot_bus.py [--counts 4 8 16 32] [--seconds 3]
"""

from __future__ import annotations

import argparse
import time
from typing import Dict, List

import numpy as np

RATE = 1000.0
HOLD = 80.0
PER_BUS = 8


def values(names: List[str], buses: List[str]) -> Dict[str, object]:
    from tendon_actuator_driver.canbus.parameters import (ACTUATOR_PARAMETERS, BUS_KEYS,
                                                          BUS_PARAMETERS)
    v: Dict[str, object] = {s.name: s.default for s in BUS_PARAMETERS}
    v.update({'can.emulate': True, 'control_rate': RATE})
    for b in buses:
        v.update({f'can.{b}.{s.name}': s.default for s in BUS_KEYS})
    for i, a in enumerate(names):
        v.update({f'{a}.{s.name}': s.default for s in ACTUATOR_PARAMETERS})
        v.update({f'{a}.max_duty': 0.9, f'{a}.control_location': 'board',
                  f'{a}.state_rate': 500.0, f'{a}.bus': buses[i // PER_BUS]})
    return v


def frames(be) -> Dict[str, int]:
    """Status frames received plus setpoint frames sent, per bus, so far."""
    out = {}
    for b, x in be.buses.items():
        rx = sum(x.link_stats(i).status_frames for i in range(x.n))
        tx = sum(x.emulator.board(k).commands for k in x.node_ids) // 4  # 4 boards a frame
        out[b] = rx + tx
    return out


def run(n: int, seconds: float) -> dict:
    from bench_driver import hold_all  # the sibling benchmark's start-up, run as a script
    from tendon_actuator_driver.canbus.parameters import from_parameters
    from tendon_actuator_driver.runtime.control_loop import ControlLoop
    from tendon_actuator_driver.runtime.params import default_settings

    names = [f'act{i}' for i in range(n)]
    buses = [f'bus{k}' for k in range((n + PER_BUS - 1) // PER_BUS)]
    v = values(names, buses)
    be = from_parameters(names, v.__getitem__, buses=buses)
    be.open()
    try:
        settings = []
        for _ in names:
            s = default_settings()
            s.state_rate = 500.0
            settings.append(s)
        loop = ControlLoop(be, settings, rate=RATE)
        loop.start()
        try:
            hold_all(loop, names, HOLD, timeout=20.0)
            time.sleep(1.0)
            c = loop.counters
            cycles0, missed0 = c.cycles, c.deadlines_missed
            f0, cpu0, t0 = frames(be), time.process_time(), time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - t0
            cpu = (time.process_time() - cpu0) / wall
            f1 = frames(be)
            cycles, missed = c.cycles - cycles0, c.deadlines_missed - missed0
            late = c.lateness()[-cycles:] * 1e3
            faults = int((loop.faults != 0).sum())
        finally:
            loop.stop()
    finally:
        be.close()
    return {'n': n, 'buses': len(buses), 'cpu': cpu, 'missed': missed, 'cycles': cycles,
            'p50': float(np.percentile(late, 50)), 'p99': float(np.percentile(late, 99)),
            'fps': {b: (f1[b] - f0[b]) / wall for b in f1},
            'load': {b: x.budget.load for b, x in be.buses.items()}, 'faults': faults}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--counts', type=int, nargs='+', default=[4, 8, 16, 32])
    ap.add_argument('--seconds', type=float, default=3.0)
    args = ap.parse_args()
    print('| actuators | buses | CPU (% of one core) | frames/s per bus, measured | '
          'worst-case load per bus | deadlines missed | lateness p50 / p99 (ms) | faults |')
    print('|---|---|---|---|---|---|---|---|')
    for n in args.counts:
        r = run(n, args.seconds)
        fps = ', '.join(f'{x:.0f}' for x in r['fps'].values())
        load = ', '.join(f'{x:.0%}' for x in r['load'].values())
        print(f"| {r['n']} | {r['buses']} | {r['cpu'] * 100:.0f} | {fps} | {load} | "
              f"{r['missed']} of {r['cycles']} | {r['p50']:.2f} / {r['p99']:.2f} | "
              f"{r['faults']} |", flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

#!/usr/bin/env python3
"""How late a host-mode control loop runs on this host, against its deadline fault.

Runs the control loop in host mode over emulated boards in this process (python-can's
virtual bus), every actuator at a 100 N setpoint, and prints the share of cycles late by
more than 1, 2, 5, 10 and 20 periods, the worst share over a 500-cycle window of those
late by more than DEADLINE_GAP_PERIODS (what the deadline fault judges, README: Safety),
and whether the fault latched.

    tools/setup.sh python tools/bench_host_deadlines.py [--actuators 1] [--seconds 20]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from tendon_actuator_driver.canbus.can_backend import CanBackend
from tendon_actuator_driver.runtime.control_loop import FAULT_HOST_OVERLOAD, ControlLoop
from tendon_actuator_driver.runtime.loop_types import (DEADLINE_GAP_PERIODS, DEADLINE_SHARE,
                                                       DEADLINE_WINDOW)
from tendon_actuator_driver.runtime.params import default_settings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--actuators', type=int, default=1)
    parser.add_argument('--seconds', type=float, default=20.0)
    args = parser.parse_args()
    n = args.actuators
    settings = [replace(default_settings(), control_location='host')] * n
    be = CanBackend([f'a{i}' for i in range(n)], list(range(1, n + 1)), emulate=True,
                    locations=['host'] * n, state_rates=[500.0] * n,
                    emulator_options={'seed': 4, 'slack': [0.0] * n})
    with be:
        loop = ControlLoop(be, settings)
        loop.start()
        time.sleep(1.0)
        for i in range(n):
            loop.enable(i, True)
            loop.command(i, 100.0)
        skip = loop.counters.cycles
        time.sleep(args.seconds)
        late = loop.counters.lateness()[skip:]
        faulted = int(np.count_nonzero(loop.faults & FAULT_HOST_OVERLOAD))
        loop.stop()
    p = loop.period
    print(f'{late.size} cycles in {args.seconds:g} s ({n} actuators, host mode)')
    for k in (1, 2, 5, 10, 20):
        print(f'  late by more than {k:2d} periods: {np.mean(late > k * p) * 100:5.1f} %')
    # Lateness after the deadline: a cycle that starts more than DEADLINE_GAP_PERIODS after
    # the one before is late by about one period less.
    big = (late > (DEADLINE_GAP_PERIODS - 1) * p).astype(float)
    worst = (np.convolve(big, np.ones(DEADLINE_WINDOW), 'valid').max() / DEADLINE_WINDOW
             if big.size >= DEADLINE_WINDOW else float('nan'))
    print(f'  worst {DEADLINE_WINDOW}-cycle window late by more than {DEADLINE_GAP_PERIODS} '
          f'periods: {worst * 100:.1f} % (the fault: above {DEADLINE_SHARE:.0%})')
    print(f'  p99 lateness {np.percentile(late, 99) * 1e3:.2f} ms, max {late.max() * 1e3:.1f} ms;'
          f' FAULT_HOST_OVERLOAD latched on {faulted} of {n}')


if __name__ == '__main__':
    main()

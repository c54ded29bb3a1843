"""Benchmark: the calibration's default sweep over many slack draws and seeds.

    tools/setup.sh python test/bench_calibration_sweep.py [RUNS]

Runs the service's own sweep (`ActuatorServices._sweep`, the `SweepGuard`) on a
`ControlLoop` over the sim backend, as fast as the machine allows (tens of seconds of
wall time per run), for RUNS draws (default 20): seed k, slack 0 and 12 mm for the first
two, then uniform in 0-12 mm. Prints per run whether the sweep stopped early, any fault, each
step's peak over its steady tension, the highest tension and the fitted kff; exits 1 if
any run stopped early, faulted or reached max_tension. Not a test: it takes minutes.
"""

from __future__ import annotations

from dataclasses import replace
import logging
import sys
import time
import types

import numpy as np

from tendon_actuator_driver.core.calibration import fit_feedforward, PAPER_DUTIES, SweepGuard
from tendon_actuator_driver.runtime.control_loop import ControlLoop
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_driver.runtime.services import ActuatorServices
from tendon_actuator_sim.sim_backend import SimBackend


class _Node:
    """What `_sweep` asks of its node: the names and a logger."""

    names = ['a']

    @staticmethod
    def get_logger():
        return logging.getLogger('bench')


def run_sweep(seed: int, slack: float, duties=PAPER_DUTIES, hold: float = 2.5):
    """One default sweep; returns (why it stopped early or None, the guard, faults)."""
    backend = SimBackend(['a'], dt=1e-3, slack=[slack], seed=seed)
    loop = ControlLoop(backend, [default_settings()], real_time_factor=0.0)
    loop.on_state = lambda snap: None
    backend.open()
    loop.activate()
    loop.start()
    try:
        loop.capture(0, 0.05)
        loop.enable(0, False)
        services = types.SimpleNamespace(_node=_Node(), _watch=ActuatorServices._watch)
        s = loop.settings[0]
        guard = SweepGuard(s.max_tension, 1.0 / s.gains.kff)
        ticket = loop.begin_procedure(0, 'calibration')
        stopped = ActuatorServices._sweep(services, loop, 0, ticket, sorted(duties), hold,
                                          guard)
        loop.finish_procedure(ticket)
        return stopped, guard, int(loop.faults[0])
    finally:
        loop.stop()
        backend.close()


def main(runs: int) -> int:
    rng = np.random.default_rng(0)
    bad = 0
    limit = replace(default_settings()).max_tension
    for k in range(runs):
        slack = (0.0, 0.012)[k] if k < 2 else float(rng.uniform(0.0, 0.012))
        t0 = time.monotonic()
        stopped, g, faults = run_sweep(k, slack)
        ratios = ' '.join(f'{p / f:.2f}' for p, f in zip(g.peaks, g.tensions))
        kff = fit_feedforward(g.duties, g.tensions).kff if len(g.duties) >= 2 else np.nan
        top = max(g.peaks, default=0.0)
        bad += bool(stopped or faults or top >= limit)
        print(f'seed {k:2d} slack {slack * 1e3:4.1f} mm: stopped {stopped}, faults {faults}, '
              f'peak/steady {ratios}, highest {top:.0f} N, kff {kff:.6g} '
              f'({time.monotonic() - t0:.0f} s)', flush=True)
    print(f'{runs - bad} of {runs} runs swept every step below {limit:g} N without a fault')
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 20))

"""Robustness of a tension controller to a wrong plant model, in simulation.

    python3 -m tendon_actuator_sim.robustness [--gains tuned|wide-band] [--seed 1]

Runs the paper's closed-loop protocol (a step from 0 N at 2 s to each of 50 ... 300 N,
slack drawn per run) on the plant with one parameter off at a time while the controller
keeps the nominal gains (kff included, as if never recalibrated): spring stiffness Ke
+-50 %, motor-side inertia +-30 %, driver gain (current per duty) +-30 %, slack 0 and
12 mm, doubled sensor noise. Each case runs every setpoint over three slack draws (0, 6
and 12 mm, except the slack cases). Prints one row per case with the worst rise time,
overshoot, steady-state error and 2 % settling time over its runs, on the true tension
and through the load cell (the load cell's metrics on a 20 ms moving average: doubled
noise is 1 N RMS, half the 2 % band of a 50 N step), and PASS when every run meets the
goal: rise <= 300 ms, overshoot <= 5 %, error <= 1 %, settling <= 600 ms.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from tendon_actuator_driver.core.controller import ControllerGains, TUNED
from tendon_actuator_driver.core.metrics import step_metrics, StepMetrics
from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_sim.reproduce import CLOSED_LOOP_END, CLOSED_LOOP_STEP, run_bench, SETPOINTS

GOAL_RISE = 0.3           # s
GOAL_OVERSHOOT = 0.05     # fraction of the step
GOAL_SSE = 0.01           # fraction of the setpoint
GOAL_SETTLING = 0.6       # s, into a 2 % band
SETTLING_BAND = 0.02
LOAD_CELL_SMOOTHING = 0.02  # s
SLACKS = (0.0, 0.006, 0.012)  # m
NOISE_FIELDS = ('load_cell_noise', 'hall_noise', 'current_noise')


def cases(base: PlantParams = PlantParams()) -> List[Tuple[str, PlantParams, Sequence[float]]]:
    """(name, plant, slack draws) of every robustness case."""
    inertia = lambda f: dict(rotor_inertia=base.rotor_inertia * f,  # noqa: E731
                             gear_inertia=base.gear_inertia * f)
    r = dataclasses.replace
    return [
        ('nominal', base, SLACKS),
        ('Ke -50 %', r(base, spring_stiffness=base.spring_stiffness * 0.5), SLACKS),
        ('Ke +50 %', r(base, spring_stiffness=base.spring_stiffness * 1.5), SLACKS),
        ('inertia -30 %', r(base, **inertia(0.7)), SLACKS),
        ('inertia +30 %', r(base, **inertia(1.3)), SLACKS),
        ('driver gain -30 %', r(base, current_gain=base.current_gain * 0.7), SLACKS),
        ('driver gain +30 %', r(base, current_gain=base.current_gain * 1.3), SLACKS),
        ('slack 0 mm', base, (0.0,) * 3),
        ('slack 12 mm', base, (0.012,) * 3),
        ('noise x2', r(base, **{f: 2.0 * getattr(base, f) for f in NOISE_FIELDS}), SLACKS),
    ]


@dataclasses.dataclass
class CaseResult:
    """Worst metrics of one case over its runs, on the true tension and the load cell."""

    name: str
    true: Dict[str, float]
    load_cell: Dict[str, float]
    failures: List[str]

    @property
    def passed(self) -> bool:
        return not self.failures


def _worst(ms: Sequence[StepMetrics]) -> Dict[str, float]:
    def w(values):
        values = np.asarray(list(values), dtype=float)
        return math.inf if np.any(~np.isfinite(values)) else float(values.max())
    return {'rise': w(m.rise_time for m in ms), 'overshoot': w(m.overshoot for m in ms),
            'sse': w(m.steady_state_error for m in ms),
            'settling': w(m.settling_time for m in ms)}


def _failures(where: str, ms: Sequence[StepMetrics]) -> List[str]:
    out = []
    for m in ms:
        bad = []
        if not m.rise_time <= GOAL_RISE:
            bad.append(f'rise {m.rise_time * 1e3:.0f} ms')
        if not m.overshoot <= GOAL_OVERSHOOT:
            bad.append(f'overshoot {m.overshoot * 100:.1f} %')
        if not m.steady_state_error <= GOAL_SSE:
            bad.append(f'error {m.steady_state_error * 100:.2f} %')
        if not m.settling_time <= GOAL_SETTLING:
            bad.append(f'settling {m.settling_time * 1e3:.0f} ms')
        if bad:
            out.append(f'{where} {m.setpoint:.0f} N: ' + ', '.join(bad))
    return out


def run(gains: ControllerGains = TUNED, seed: int = 1,
        selected: Optional[Sequence[str]] = None) -> List[CaseResult]:
    """Every case (or those named in `selected`) in one batch; worst metrics per case."""
    chosen = [c for c in cases() if selected is None or c[0] in selected]
    plist: List[PlantParams] = []
    slack: List[float] = []
    targets: List[float] = []
    owner: List[int] = []
    for k, (_, p, draws) in enumerate(chosen):
        for s in draws:
            for sp in SETPOINTS:
                plist.append(p)
                slack.append(s)
                targets.append(sp)
                owner.append(k)
    tgt = np.array(targets)

    def setpoint(t: float) -> np.ndarray:
        return tgt if t >= CLOSED_LOOP_STEP - 1e-9 else np.zeros_like(tgt)

    rec = run_bench(CLOSED_LOOP_END, plist, np.array(slack), seed,
                    gains=[gains] * tgt.size, setpoint=setpoint)
    results = []
    for k, (name, _, _) in enumerate(chosen):
        cols = [j for j, o in enumerate(owner) if o == k]
        true = [step_metrics(rec.t, rec.tension[:, j], tgt[j], CLOSED_LOOP_STEP,
                             settling_band=SETTLING_BAND) for j in cols]
        lc = [step_metrics(rec.t, rec.measured[:, j], tgt[j], CLOSED_LOOP_STEP,
                           settling_band=SETTLING_BAND, smooth=LOAD_CELL_SMOOTHING)
              for j in cols]
        results.append(CaseResult(name, _worst(true), _worst(lc),
                                  _failures('true', true) + _failures('load cell', lc)))
    return results


#: The cases and runs the grid judges candidates on (the ones that fail first).
GRID_CASES = ('nominal', 'Ke -50 %', 'Ke +50 %', 'inertia -30 %', 'driver gain -30 %',
              'driver gain +30 %', 'noise x2')
#: The grid searched for WIDE_BAND: every combination of these values (162 gain sets).
GRIDS = (
    dict(kp=(0.008, 0.012, 0.018), kv=(6.0, 9.0, 12.0), ki=(0.05, 0.15),
         i_band=(10.0, 30.0), i_band_rel=(0.0,), kd=(0.0,)),
    dict(kp=(0.008, 0.012), kv=(8.0, 11.0, 14.0), ki=(0.05, 0.1, 0.2), i_band=(3.0,),
         i_band_rel=(0.05, 0.1, 0.15), kd=(0.0,)),
    dict(kp=(0.01, 0.014), kv=(14.0, 18.0, 22.0), ki=(0.07, 0.12), i_band=(3.0,),
         i_band_rel=(0.03, 0.05), kd=(0.0, 0.0002, 0.0005)),
)


def grid_search(seed: int = 1) -> List[Tuple[float, ControllerGains, Dict[str, float]]]:
    """Score every gain set of GRIDS (i_limit 0.4) on GRID_CASES, best first.

    Runs 50, 150 and 300 N from slack 0 and 12 mm, in one batch; the score is max(rise /
    0.3 s, overshoot / 5 %, error / 1 %, settling / 0.6 s) over true tension and load
    cell: <= 1 meets the goal.
    """
    import itertools
    chosen = [c for c in cases() if c[0] in GRID_CASES]
    sets = []
    for g in GRIDS:
        names = list(g)
        for values in itertools.product(*(g[n] for n in names)):
            sets.append(dataclasses.replace(TUNED, i_limit=0.4, **dict(zip(names, values))))
    plist, slack, targets, gains, owner = [], [], [], [], []
    for k, gs in enumerate(sets):
        for _, p, _ in chosen:
            for s in (0.0, 0.012):
                for sp in (50.0, 150.0, 300.0):
                    plist.append(p)
                    slack.append(s)
                    targets.append(sp)
                    gains.append(gs)
                    owner.append(k)
    tgt = np.array(targets)
    rec = run_bench(CLOSED_LOOP_END, plist, np.array(slack), seed, gains=gains,
                    setpoint=lambda t: tgt if t >= CLOSED_LOOP_STEP - 1e-9 else 0.0 * tgt)
    owner_arr = np.array(owner)
    out = []
    for k, gs in enumerate(sets):
        cols = np.flatnonzero(owner_arr == k)
        ms = [step_metrics(rec.t, rec.tension[:, j], tgt[j], CLOSED_LOOP_STEP,
                           settling_band=SETTLING_BAND) for j in cols]
        ms += [step_metrics(rec.t, rec.measured[:, j], tgt[j], CLOSED_LOOP_STEP,
                            settling_band=SETTLING_BAND, smooth=LOAD_CELL_SMOOTHING)
               for j in cols]
        w = _worst(ms)
        score = max(w['rise'] / GOAL_RISE, w['overshoot'] / GOAL_OVERSHOOT,
                    w['sse'] / GOAL_SSE, w['settling'] / GOAL_SETTLING)
        out.append((score, gs, w))
    out.sort(key=lambda r: r[0])
    return out


def table(results: Sequence[CaseResult]) -> str:
    """The results as a Markdown table, then the failing runs of each failing case."""
    head = ('| case | rise (ms) | overshoot (%) | error (%) | settling (ms) | '
            'load cell: rise | overshoot | error | settling | goal |')
    lines = [head, '|' + '---|' * 10]

    def cells(d):
        return [f'{d["rise"] * 1e3:.0f}', f'{d["overshoot"] * 100:.1f}',
                f'{d["sse"] * 100:.2f}', f'{d["settling"] * 1e3:.0f}']
    for r in results:
        lines.append('| ' + ' | '.join([r.name] + cells(r.true) + cells(r.load_cell)
                                       + ['PASS' if r.passed else 'FAIL']) + ' |')
    for r in results:
        if r.failures:
            lines.append('')
            lines.append(f'{r.name}: ' + '; '.join(r.failures[:6])
                         + (f' (+{len(r.failures) - 6} more)' if len(r.failures) > 6 else ''))
    return '\n'.join(lines)


#: The best of `grid_search` (`--grid`) over kp, kv, ki, kd and the separation band
#: (doc/science.md): a stronger integral, a higher clamp and a band that
#: grows with the setpoint, so a 30 % wrong kff is corrected; the integral still hardly
#: winds while the tendon takes up slack.
WIDE_BAND = dataclasses.replace(TUNED, kp=0.014, kv=14.0, ki=0.12, kd=0.0002, i_band=3.0,
                                i_band_rel=0.05, i_limit=0.4)
GAIN_SETS = {'tuned': TUNED, 'wide-band': WIDE_BAND}


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='robustness', description=__doc__.split('\n\n')[0])
    parser.add_argument('--gains', choices=sorted(GAIN_SETS), default='tuned')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--grid', action='store_true',
                        help='search GRIDS and print the ten best gain sets instead')
    args = parser.parse_args(argv)
    if args.grid:
        found = grid_search(args.seed)
        print(f'{len(found)} gain sets; score <= 1 meets the goal on the grid cases')
        for score, g, w in found[:10]:
            print(f'score {score:.2f}: kp {g.kp:g} kv {g.kv:g} ki {g.ki:g} kd {g.kd:g} '
                  f'i_band {g.i_band:g} i_band_rel {g.i_band_rel:g}: rise '
                  f'{w["rise"] * 1e3:.0f} ms, overshoot {w["overshoot"] * 100:.1f} %, error '
                  f'{w["sse"] * 100:.2f} %, settling {w["settling"] * 1e3:.0f} ms')
        return 0 if found[0][0] <= 1.0 else 1
    results = run(GAIN_SETS[args.gains], args.seed)
    print(f'worst over every setpoint 50-300 N and slack draw, gains {args.gains}, '
          f'seed {args.seed}')
    print(table(results))
    return 0 if all(r.passed for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())

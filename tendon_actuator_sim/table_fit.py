"""Fit the paper's unpublished quantities to its Tables 4 and 5 together, in simulation.

    python3 -m tendon_actuator_sim.table_fit [--seed 1] [--seeds 5] [--rounds 4]
        [--candidates 160]

The paper gives neither its PID gains nor several bench quantities. This searches, by
batched random search with a shrinking neighbourhood (numpy only), for the PID gains
(kp, ki, kd, shared by PID and FF-PID as the paper states) and two bench unknowns, the
driver gain (current per duty, `current_gain`) and the take-up dissipation
(`viscous_friction`, which sets how fast the spool runs through the slack), that make the
simulated protocol (steps 50 ... 300 N at 2 s, steady state 4.5-5.0 s, one slack draw per
setpoint shared by both controllers) match both tables at once: least squares over the
24 cells, rise-time residuals relative to the paper's, error residuals in percentage
points. FF-PID's kff is the open-loop fit's, which scales with the driver gain
(1/465 duty per N at the nominal 5 A). Prints the fitted values, every cell beside the
paper's with its residual, and whether the paper's finding (FF-PID's error below PID's
from 100 N up) holds on the fitted gains.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from tendon_actuator_driver.core.controller import PAPER_FF_PID, PAPER_PID
from tendon_actuator_driver.core.metrics import step_metrics
from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_driver.lab.report import PAPER_RISE_MS, PAPER_SSE_PCT
from tendon_actuator_sim.reproduce import CLOSED_LOOP_END, CLOSED_LOOP_STEP, run_bench, SETPOINTS

#: The unknowns, their starting values and search bounds (log-uniform search).
UNKNOWNS: Dict[str, Tuple[float, float, float]] = {
    'kp': (PAPER_PID.kp, 1e-4, 0.05),
    'ki': (PAPER_PID.ki, 1e-4, 0.1),
    'kd': (PAPER_PID.kd, 0.0, 0.005),
    'current_gain': (PlantParams().current_gain, 3.0, 8.0),
    'viscous_friction': (PlantParams().viscous_friction, 5e-6, 2e-4),
}
NOMINAL_SLOPE = 465.0  # N per unit duty at the nominal driver gain (doc/science.md)
#: One cell's error residual of this many percentage points weighs as a rise residual of
#: 100 % of the paper's rise time.
SSE_SCALE = 1.0


@dataclasses.dataclass
class Evaluation:
    """One candidate's cells: rise (s) and error (fraction) for PID and FF-PID.

    Over several seeds each cell is the mean over them; `rise_spread` and `sse_spread`
    hold each cell's (min, max) over the seeds (arrays of 2 x 6), None for one seed.
    """

    values: Dict[str, float]
    rise: Dict[str, np.ndarray]
    sse: Dict[str, np.ndarray]
    rise_spread: Optional[Dict[str, np.ndarray]] = None
    sse_spread: Optional[Dict[str, np.ndarray]] = None

    def residuals(self) -> np.ndarray:
        """Rise (relative) and error (points / SSE_SCALE) residuals of the 24 cells."""
        out = []
        for k, name in enumerate(('PID', 'FF-PID')):
            paper_rise = np.array([PAPER_RISE_MS[r][k] for r in SETPOINTS]) * 1e-3
            paper_sse = np.array([PAPER_SSE_PCT[r][k] for r in SETPOINTS])
            rise = np.where(np.isfinite(self.rise[name]), self.rise[name], 10.0)
            out.append((rise - paper_rise) / paper_rise)
            out.append((self.sse[name] * 100.0 - paper_sse) / SSE_SCALE)
        return np.concatenate(out)

    def cost(self) -> float:
        return float(np.sum(self.residuals() ** 2))


def evaluate(candidates: Sequence[Dict[str, float]], seed: Union[int, Sequence[int]]
             ) -> List[Evaluation]:
    """Every candidate's PID and FF-PID steps in one batch, same slack draws for all.

    `seed`: one seed, or several: each seed its own slack draws and noise, all in the
    batch; the cells are then the means over the seeds, with their spread.
    """
    seeds = [seed] if isinstance(seed, (int, np.integer)) else list(seed)
    base = PlantParams()
    m = len(SETPOINTS)
    draws = [np.random.default_rng(s).uniform(base.slack_min, base.slack_max, m)
             for s in seeds]
    plist, gains, slack, targets = [], [], [], []
    for c in candidates:
        plant = dataclasses.replace(base, current_gain=c['current_gain'],
                                    viscous_friction=c['viscous_friction'])
        kff = 1.0 / (NOMINAL_SLOPE * c['current_gain'] / base.current_gain)
        pid = dataclasses.replace(PAPER_PID, kp=c['kp'], ki=c['ki'], kd=c['kd'])
        ff = dataclasses.replace(PAPER_FF_PID, kp=c['kp'], ki=c['ki'], kd=c['kd'], kff=kff)
        for g in (pid, ff):
            for slack_draw in draws:
                plist += [plant] * m
                gains += [g] * m
                slack += list(slack_draw)
                targets += list(SETPOINTS)
    tgt = np.array(targets)
    rec = run_bench(CLOSED_LOOP_END, plist, np.array(slack), seeds[0] + 1, gains=gains,
                    setpoint=lambda t: tgt if t >= CLOSED_LOOP_STEP - 1e-9 else 0.0 * tgt)
    out = []
    ns = len(seeds)
    for k, c in enumerate(candidates):
        rise, sse, rs, ss = {}, {}, {}, {}
        for b, name in enumerate(('PID', 'FF-PID')):
            first = (2 * k + b) * ns * m
            ms = [step_metrics(rec.t, rec.tension[:, j], tgt[j], CLOSED_LOOP_STEP,
                               steady_window=(2.5, 3.0)) for j in range(first, first + ns * m)]
            r = np.array([x.rise_time for x in ms]).reshape(ns, m)
            e = np.array([x.steady_state_error for x in ms]).reshape(ns, m)
            rise[name], sse[name] = r.mean(axis=0), e.mean(axis=0)
            rs[name] = np.stack([r.min(axis=0), r.max(axis=0)])
            ss[name] = np.stack([e.min(axis=0), e.max(axis=0)])
        out.append(Evaluation(dict(c), rise, sse, rs if ns > 1 else None,
                              ss if ns > 1 else None))
    return out


def _sample(rng, centre: Dict[str, float], spread: float, n: int) -> List[Dict[str, float]]:
    """Draw `n` candidates around `centre`: log-normal steps of `spread` (kd: additive)."""
    out = []
    for _ in range(n):
        c = {}
        for name, (_, lo, hi) in UNKNOWNS.items():
            if name == 'kd':
                v = centre[name] + spread * 0.002 * rng.standard_normal()
            else:
                v = centre[name] * float(np.exp(spread * rng.standard_normal()))
            c[name] = float(min(max(v, lo), hi))
        out.append(c)
    return out


def fit(seed: Union[int, Sequence[int]] = 1, rounds: int = 4, candidates: int = 160,
        log=print) -> Tuple[Evaluation, Evaluation]:
    """(the starting point's evaluation, the best found) after `rounds` of search.

    Several seeds: the cells fitted are the means over them.
    """
    first_seed = seed if isinstance(seed, (int, np.integer)) else list(seed)[0]
    rng = np.random.default_rng(first_seed + 100)
    start = {name: v[0] for name, v in UNKNOWNS.items()}
    best = evaluate([start], seed)[0]
    first = best
    spread = 1.0
    for r in range(rounds):
        batch = evaluate(_sample(rng, best.values, spread, candidates), seed)
        top = min(batch, key=Evaluation.cost)
        if top.cost() < best.cost():
            best = top
        log(f'round {r + 1}: spread {spread:.2f}, best cost {best.cost():.3f}')
        spread *= 0.5
    return first, best


def report(first: Evaluation, best: Evaluation) -> Tuple[str, bool]:
    """The fitted values, the per-cell table with residuals, and the paper's finding."""
    lines = ['fitted: ' + ', '.join(f'{k} {v:.4g}' for k, v in best.values.items()),
             f'cost (sum of squared residuals, 24 cells): start {first.cost():.3f}, '
             f'fitted {best.cost():.3f}', '',
             '| setpoint | rise PID paper / fit (ms) | residual | rise FF-PID paper / fit | '
             'residual | error PID paper / fit (%) | residual (points) | error FF-PID '
             'paper / fit | residual |', '|' + '---|' * 9]
    res = best.residuals().reshape(4, -1)  # PID rise, PID sse, FF rise, FF sse
    for i, r in enumerate(SETPOINTS):
        cells = [f'{r:.0f} N']
        for k, name in enumerate(('PID', 'FF-PID')):
            spread = '' if best.rise_spread is None else (
                f' ({best.rise_spread[name][0][i] * 1e3:.0f}-'
                f'{best.rise_spread[name][1][i] * 1e3:.0f})')
            cells += [f'{PAPER_RISE_MS[r][k]:.0f} / {best.rise[name][i] * 1e3:.0f}{spread}',
                      f'{res[2 * k][i] * 100:+.0f} %']
        for k, name in enumerate(('PID', 'FF-PID')):
            spread = '' if best.sse_spread is None else (
                f' ({best.sse_spread[name][0][i] * 100:.2f}-'
                f'{best.sse_spread[name][1][i] * 100:.2f})')
            cells += [f'{PAPER_SSE_PCT[r][k]:.1f} / {best.sse[name][i] * 100:.2f}{spread}',
                      f'{res[2 * k + 1][i] * SSE_SCALE:+.2f}']
        lines.append('| ' + ' | '.join(cells) + ' |')
    from_100 = [i for i, r in enumerate(SETPOINTS) if r >= 100.0]
    holds = bool(all(best.sse['FF-PID'][i] < best.sse['PID'][i] for i in from_100))
    lines += ['', "the paper's finding on the fitted gains (FF-PID's error below PID's at "
              f"every setpoint from 100 N): {'HOLDS' if holds else 'DOES NOT HOLD'} ("
              + ', '.join(f'{SETPOINTS[i]:.0f} N {best.sse["FF-PID"][i] * 100:.2f}/'
                          f'{best.sse["PID"][i] * 100:.2f} %' for i in from_100) + ')']
    return '\n'.join(lines), holds


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='table_fit', description=__doc__.split('\n\n')[0])
    parser.add_argument('--seed', type=int, default=1, help='the first seed (default 1)')
    parser.add_argument('--seeds', type=int, default=5,
                        help='fit the means over seeds seed..seed+N-1 (default 5); the '
                        'table gives each cell\'s range over them in brackets')
    parser.add_argument('--rounds', type=int, default=4)
    parser.add_argument('--candidates', type=int, default=160)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error('--seeds must be at least 1')
    first, best = fit(list(range(args.seed, args.seed + args.seeds)), args.rounds,
                      args.candidates)
    text, _ = report(first, best)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())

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
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from tendon_actuator_driver.core.controller import ControllerGains, TensionController, TUNED
from tendon_actuator_driver.core.metrics import step_metrics, StepMetrics
from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_sim.reproduce import CLOSED_LOOP_END, CLOSED_LOOP_STEP, run_bench, SETPOINTS

GOAL_RISE = 0.3           # s
GOAL_OVERSHOOT = 0.05     # fraction of the step
GOAL_SSE = 0.01           # fraction of the setpoint
GOAL_SETTLING = 1.0       # s, into a 2 % band
SETTLING_BAND = 0.02
LOAD_CELL_SMOOTHING = 0.02  # s
SLACKS = (0.0, 0.006, 0.012)  # m
NOISE_FIELDS = ('load_cell_noise', 'hall_noise', 'current_noise')
SEEDS = (1, 2, 3, 4, 5)
#: Before the measured step ("warm"), the actuator holds this staircase (N, each for
#: LEARN_HOLD s, repeated to fill the learning time): what it learnt from its use.
LEARN_STAIRCASE = (100.0, 250.0, 60.0, 180.0)
LEARN_HOLD = 3.0          # s
LEARN_TIME = 12.0         # s of use before the measured step
DRIFT_TIME = 60.0         # s: the drift case's driver gain falls over this long
DRIFT = 0.2               # ... by this share


@dataclasses.dataclass(frozen=True)
class Case:
    """One row of the table: the plant (or kff) off in one way, and its slack draws."""

    name: str
    plant: PlantParams
    slacks: Sequence[float] = SLACKS
    kff_factor: float = 1.0
    """The controller's kff is the nominal one times this (a wrong calibration)."""
    drift: float = 0.0
    """The driver gain falls by this share over DRIFT_TIME before the step (and stays)."""
    setpoints: Sequence[float] = SETPOINTS


def cases(base: PlantParams = PlantParams()) -> List[Case]:
    """Every robustness case."""
    inertia = lambda f: dict(rotor_inertia=base.rotor_inertia * f,  # noqa: E731
                             gear_inertia=base.gear_inertia * f)
    r = dataclasses.replace
    return [
        Case('nominal', base),
        Case('Ke -50 %', r(base, spring_stiffness=base.spring_stiffness * 0.5)),
        Case('Ke +50 %', r(base, spring_stiffness=base.spring_stiffness * 1.5)),
        Case('inertia -30 %', r(base, **inertia(0.7))),
        Case('inertia +30 %', r(base, **inertia(1.3))),
        Case('driver gain -30 %', r(base, current_gain=base.current_gain * 0.7)),
        Case('driver gain +30 %', r(base, current_gain=base.current_gain * 1.3)),
        Case('kff -30 %', base, kff_factor=0.7),
        Case('kff +30 %', base, kff_factor=1.3),
        Case('slack 0 mm', base, (0.0,) * 3),
        Case('slack 12 mm', base, (0.012,) * 3),
        Case('noise x2', r(base, **{f: 2.0 * getattr(base, f) for f in NOISE_FIELDS})),
        Case('drift: driver gain -20 % in 60 s', base, drift=DRIFT),
    ]


@dataclasses.dataclass
class CaseResult:
    """Metrics of one case: median and worst over seeds of each seed's worst run."""

    name: str
    true: Dict[str, float]
    """Worst over seeds (of each seed's worst over setpoints and slack draws)."""
    load_cell: Dict[str, float]
    failures: List[str]
    true_median: Dict[str, float] = dataclasses.field(default_factory=dict)
    load_cell_median: Dict[str, float] = dataclasses.field(default_factory=dict)
    true_per_seed: List[Dict[str, float]] = dataclasses.field(default_factory=list)
    """Each seed's worst run on the true tension, in the order of the seeds."""

    @property
    def passed(self) -> bool:
        return not self.failures


METRIC_NAMES = ('rise', 'overshoot', 'sse', 'settling')


def _worst(ms: Sequence[StepMetrics]) -> Dict[str, float]:
    def w(values):
        values = np.asarray(list(values), dtype=float)
        return math.inf if np.any(~np.isfinite(values)) else float(values.max())
    return {'rise': w(m.rise_time for m in ms), 'overshoot': w(m.overshoot for m in ms),
            'sse': w(m.steady_state_error for m in ms),
            'settling': w(m.settling_time for m in ms)}


def _over_seeds(per_seed: Sequence[Dict[str, float]], how) -> Dict[str, float]:
    return {k: float(how([d[k] for d in per_seed])) for k in METRIC_NAMES}


def _failures(where: str, ms: Sequence[StepMetrics], seed: int) -> List[str]:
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
            out.append(f'seed {seed} {where} {m.setpoint:.0f} N: ' + ', '.join(bad))
    return out


def _staircase(t: float) -> float:
    k = int(t // LEARN_HOLD) % len(LEARN_STAIRCASE)
    return LEARN_STAIRCASE[k] if t >= 0.5 else 0.0


def _drifting(gain0: np.ndarray, drift: np.ndarray, duration: float):
    """on_step for run_bench: the driver gain falls by `drift` linearly over `duration`."""
    def on_step(plant, t: float) -> None:
        plant.set_current_gain(gain0 * (1.0 - drift * min(t / duration, 1.0)))
    return on_step


def _columns(chosen: Sequence[Case]):
    plist, slack, targets, owner = [], [], [], []
    for k, c in enumerate(chosen):
        for s in c.slacks:
            for sp in c.setpoints:
                plist.append(c.plant)
                slack.append(s)
                targets.append(sp)
                owner.append(k)
    return plist, np.array(slack), np.array(targets), owner


def run_seed(gains: Union[ControllerGains, Sequence[ControllerGains]], seed: int,
             chosen: Sequence[Case], warm: bool = True
             ) -> List[Tuple[List[StepMetrics], List[StepMetrics]]]:
    """One noise seed of `chosen` cases in one batch: (true, load cell) metrics per case.

    `gains`: one set for every case, or one per case (a grid search).

    `warm`: the controller (adaptation included) first holds the learning staircase for
    LEARN_TIME (DRIFT_TIME when a case drifts), the plant is then put back to rest with
    its slack, and the step follows; cold: the step is the controller's first.
    """
    plist, slack, tgt, owner = _columns(chosen)
    per_case = [gains] * len(chosen) if isinstance(gains, ControllerGains) else list(gains)
    glist = [dataclasses.replace(per_case[o], kff=per_case[o].kff * chosen[o].kff_factor)
             for o in owner]
    drift = np.array([chosen[o].drift for o in owner])
    gain0 = np.array([p.current_gain for p in plist])
    controller = TensionController(tgt.size, glist)
    if warm:
        learn = DRIFT_TIME if np.any(drift) else LEARN_TIME
        run_bench(learn, plist, slack, seed + 1000, controller=controller,
                  setpoint=lambda t: np.full(tgt.size, _staircase(t)),
                  on_step=_drifting(gain0, drift, learn))
        controller.reset()
    else:
        drift = np.zeros_like(drift)
    rec = run_bench(CLOSED_LOOP_END, plist, slack, seed, controller=controller,
                    setpoint=lambda t: tgt if t >= CLOSED_LOOP_STEP - 1e-9 else 0.0 * tgt,
                    on_step=_drifting(gain0 * (1.0 - drift), np.zeros_like(drift), 1.0))
    out = []
    for k in range(len(chosen)):
        cols = [j for j, o in enumerate(owner) if o == k]
        true = [step_metrics(rec.t, rec.tension[:, j], tgt[j], CLOSED_LOOP_STEP,
                             settling_band=SETTLING_BAND) for j in cols]
        lc = [step_metrics(rec.t, rec.measured[:, j], tgt[j], CLOSED_LOOP_STEP,
                           settling_band=SETTLING_BAND, smooth=LOAD_CELL_SMOOTHING)
              for j in cols]
        out.append((true, lc))
    return out


def run(gains: ControllerGains = TUNED, seeds: Sequence[int] = SEEDS,
        selected: Optional[Sequence[str]] = None, warm: bool = True,
        case_list: Optional[Sequence[Case]] = None) -> List[CaseResult]:
    """Every case (or those named in `selected`) over `seeds`; median and worst per case.

    `case_list`: these cases instead of `cases()`. The drifting case runs in a batch of
    its own (its learning lasts DRIFT_TIME).
    """
    chosen = [c for c in (cases() if case_list is None else case_list)
              if selected is None or c.name in selected]
    groups = [[c for c in chosen if not c.drift], [c for c in chosen if c.drift]]
    per: Dict[str, List[Tuple[List[StepMetrics], List[StepMetrics]]]] = {}
    for seed in seeds:
        for group in groups:
            if group:
                for c, ms in zip(group, run_seed(gains, seed, group, warm)):
                    per.setdefault(c.name, []).append(ms)
    results = []
    for c in chosen:
        runs = per[c.name]
        true = [_worst(t) for t, _ in runs]
        lc = [_worst(m) for _, m in runs]
        fails = []
        for seed, (t, m) in zip(seeds, runs):
            fails += _failures('true', t, seed) + _failures('load cell', m, seed)
        results.append(CaseResult(c.name, _over_seeds(true, max), _over_seeds(lc, max), fails,
                                  _over_seeds(true, np.median), _over_seeds(lc, np.median),
                                  true))
    return results


#: The cases the grid judges candidates on (the ones that fail first).
GRID_CASES = ('nominal', 'Ke -50 %', 'inertia -30 %', 'driver gain -30 %', 'kff +30 %',
              'slack 12 mm', 'noise x2')
#: The grid searched (`--grid`): every combination of these values, with adaptation.
GRID = dict(kp=(0.008, 0.011, 0.014), kv=(11.0, 14.0, 17.0), ki=(0.03, 0.06, 0.1),
            i_band=(3.0, 6.0), i_limit=(0.15, 0.3))


def _score(w: Dict[str, float]) -> float:
    return max(w['rise'] / GOAL_RISE, w['overshoot'] / GOAL_OVERSHOOT,
               w['sse'] / GOAL_SSE, w['settling'] / GOAL_SETTLING)


def grid_search(seed: int = 1, base: ControllerGains = TUNED
                ) -> List[Tuple[float, ControllerGains, Dict[str, float]]]:
    """Score every gain set of GRID on GRID_CASES (warm, one seed, one batch), best first.

    The score is max(rise / 0.3 s, overshoot / 5 %, error / 1 %, settling / 1 s) over
    true tension and load cell, worst run: <= 1 meets the goal.
    """
    import itertools
    names = list(GRID)
    sets = [dataclasses.replace(base, **dict(zip(names, values)))
            for values in itertools.product(*(GRID[n] for n in names))]
    chosen = [c for c in cases() if c.name in GRID_CASES]
    flat = [c for _ in sets for c in chosen]
    res = run_seed([g for g in sets for _ in chosen], seed, flat)
    out = []
    for k, gs in enumerate(sets):
        ms = [m for t, lc in res[k * len(chosen):(k + 1) * len(chosen)] for m in t + lc]
        w = _worst(ms)
        out.append((_score(w), gs, w))
    out.sort(key=lambda r: r[0])
    return out


def table(results: Sequence[CaseResult]) -> str:
    """Return a Markdown table of the results (median / worst over seeds), then failures."""
    head = ('| case | rise (ms) | overshoot (%) | error (%) | settling (ms) | '
            'load cell: rise | overshoot | error | settling | goal |')
    lines = [head, '|' + '---|' * 10]

    def cells(med, worst):
        return [f'{med["rise"] * 1e3:.0f} / {worst["rise"] * 1e3:.0f}',
                f'{med["overshoot"] * 100:.1f} / {worst["overshoot"] * 100:.1f}',
                f'{med["sse"] * 100:.2f} / {worst["sse"] * 100:.2f}',
                f'{med["settling"] * 1e3:.0f} / {worst["settling"] * 1e3:.0f}']
    for r in results:
        lines.append('| ' + ' | '.join([r.name] + cells(r.true_median, r.true)
                                       + cells(r.load_cell_median, r.load_cell)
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
#: TUNED without the online feedforward: fixed gains, for comparison.
FIXED = dataclasses.replace(TUNED, adapt_ff=0.0)
GAIN_SETS = {'tuned': TUNED, 'fixed': FIXED, 'wide-band': WIDE_BAND}


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='robustness', description=__doc__.split('\n\n')[0])
    parser.add_argument('--gains', choices=sorted(GAIN_SETS), default='tuned')
    parser.add_argument('--seeds', type=int, default=len(SEEDS),
                        help='noise seeds 1..N (default 5)')
    parser.add_argument('--cold', action='store_true',
                        help="the step is the controller's first (no learning before it)")
    parser.add_argument('--case', action='append', help='only this case (repeatable)')
    parser.add_argument('--grid', action='store_true',
                        help='search GRID and print the ten best gain sets instead')
    args = parser.parse_args(argv)
    if args.grid:
        found = grid_search(1, GAIN_SETS[args.gains])
        print(f'{len(found)} gain sets; score <= 1 meets the goal on the grid cases')
        for score, g, w in found[:10]:
            print(f'score {score:.2f}: kp {g.kp:g} kv {g.kv:g} ki {g.ki:g} '
                  f'i_band {g.i_band:g} i_limit {g.i_limit:g}: rise '
                  f'{w["rise"] * 1e3:.0f} ms, overshoot {w["overshoot"] * 100:.1f} %, error '
                  f'{w["sse"] * 100:.2f} %, settling {w["settling"] * 1e3:.0f} ms')
        return 0 if found[0][0] <= 1.0 else 1
    seeds = tuple(range(1, args.seeds + 1))
    results = run(GAIN_SETS[args.gains], seeds, args.case, warm=not args.cold)
    print(f'median / worst over seeds {seeds[0]}-{seeds[-1]} of each seed\'s worst run '
          f'(every setpoint 50-300 N and slack draw), gains {args.gains}, '
          + ('cold (first step)' if args.cold else
             f'warm (after {LEARN_TIME:g} s of use; the drift case {DRIFT_TIME:g} s)'))
    print(table(results))
    return 0 if all(r.passed for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())

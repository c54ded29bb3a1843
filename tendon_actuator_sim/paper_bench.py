"""Why the paper's rise times are 450-800 ms: bench hypotheses tested against Tables 4-5.

    python3 -m tendon_actuator_sim.paper_bench [--hypothesis NAME ...] [--base BASE]
                                               [--seed 1] [--grid]
    python3 -m tendon_actuator_sim.paper_bench --joint   (seven unknowns at once)

Our simulated bench rises in 21-222 ms (FF-PID) and 35-1007 ms (PID) where the paper's
rises in 450-680 and 580-800 ms, FF-PID 50-150 ms faster except at 50 N. Each hypothesis
below is something the paper's bench (Simulink Real-Time target, analog load cell, PWM
into a current-mode driver, 24 V supply) could have had and ours lacks, expressed as a
variant of the core plant and controller (plant parameters, the setpoint the controller
is given, the tension it measures and the bench records, the duty the driver gets, the
slack at the step, and for the '+gains' ones the PID gains). For each, a small grid over
its free parameters runs the paper's protocol (steps 50 ... 300 N at 2 s, steady state
4.5-5.0 s, PID and FF-PID sharing their feedback gains, one slack draw per setpoint
shared by both) on a base bench (BASES: `table_fit`'s fitted gains and driver, or the
paper's gains as `reproduce` runs them) and keeps the grid point of least squares (rise
residuals relative to the paper's, error residuals in points, as `table_fit`). Rise and
error are taken on the recorded tension (the load cell as the bench logs it). A
hypothesis FITS when every rise is within 25 % of the paper's, every error within 1
point, and the paper's finding holds: FF-PID rises faster than PID at 100-300 N and
slower at 50 N. None does (doc/science.md, "The paper's rise times"); CLOSEST is the
nearest point found. Prints each hypothesis's best point and its per-cell residuals.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from tendon_actuator_driver.core.controller import ControllerGains, PAPER_FF_PID, PAPER_PID
from tendon_actuator_driver.core.metrics import step_metrics
from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_driver.lab.report import PAPER_RISE_MS, PAPER_SSE_PCT
from tendon_actuator_sim.reproduce import (CLOSED_LOOP_END, CLOSED_LOOP_STEP, DT, run_bench,
                                           SETPOINTS)

NAMES = ('PID', 'FF-PID')
#: The bench every hypothesis is added to: `table_fit`'s seed-1 fit (doc/science.md section
#: 6), the PID gains and bench unknowns that reproduce Table 5 within 1.3 points but rise
#: in 16-77 ms; kff follows its driver gain (1/465 duty per N at 5 A).
TABLE_FIT = {'kp': 0.007885, 'ki': 0.006559, 'kd': 0.0, 'current_gain': 4.042,
             'viscous_friction': 1.453e-05}
#: 'reproduce': the paper's gains as `reproduce` runs them, on the default plant.
BASES = ('table-fit', 'reproduce')
RISE_TOLERANCE = 0.25   # relative
SSE_TOLERANCE = 1.0     # percentage points


@dataclasses.dataclass(frozen=True)
class Variant:
    """One bench: plant changes and what surrounds the controller (all off by default)."""

    plant: Tuple[Tuple[str, float], ...] = ()
    gains: Tuple[Tuple[str, float], ...] = ()   # feedback gains shared by PID and FF-PID
    setpoint_tau: float = 0.0      # s, first-order setpoint filter
    setpoint_rate: float = math.inf  # N/s, setpoint ramp
    measure_tau: float = 0.0       # s, first-order filter on the measured tension
    record_tau: float = 0.0        # s, first-order filter on the recorded tension only
    slack_scale: float = 1.0       # the slack draw's share left at the step (0: taut)
    hold: float = DT               # s, the duty is sampled and held at this period
    delay: float = 0.0             # s, transport delay of the duty


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """A mechanism, its free parameters with their grids, and how they make a Variant."""

    name: str
    what: str
    grid: Tuple[Tuple[str, Tuple[float, ...]], ...]

    def variant(self, values: Dict[str, float]) -> Variant:
        """The bench of this hypothesis at parameter `values` (SI units)."""
        plant, gains, other = [], [], {}
        for k, v in values.items():
            if k in _VARIANT_FIELDS:
                other[k] = v
            elif k in _GAINS:
                gains.append((k, v))
            else:
                plant.append((k, v))
        return Variant(plant=tuple(plant), gains=tuple(gains), **other)

    def points(self) -> List[Dict[str, float]]:
        """Every grid point."""
        names = [g[0] for g in self.grid]
        return [dict(zip(names, combo)) for combo in itertools.product(*(g[1] for g in
                                                                         self.grid))]


_VARIANT_FIELDS = {f.name for f in dataclasses.fields(Variant)} - {'plant', 'gains'}
_GAINS = ('kp', 'ki', 'kd')
_KP, _KI = (0.003, 0.005, 0.0079), (0.002, 0.004, 0.0066, 0.01)

HYPOTHESES: Tuple[Hypothesis, ...] = (
    Hypothesis('setpoint-filter', 'a first-order filter (tau) on the tension request',
               (('setpoint_tau', (0.1, 0.15, 0.2, 0.25, 0.3, 0.35)),)),
    Hypothesis('setpoint-ramp', 'the tension request ramped at a fixed rate (N/s)',
               (('setpoint_rate', (150.0, 250.0, 350.0, 500.0, 700.0, 1000.0)),)),
    Hypothesis('driver-lag', "a slower driver current loop (tau_m) than our 2 ms",
               (('current_lag', (0.02, 0.05, 0.1, 0.15, 0.2, 0.3)),)),
    Hypothesis('current-voltage-limit', 'a lower current limit (max duty x 5 A) and supply '
               'voltage (V; the back-EMF at speed)',
               (('max_duty', (0.25, 0.35, 0.5, 1.0)), ('supply_voltage', (6.0, 12.0, 24.0)))),
    Hypothesis('slow-loop', "the real-time target's duty update period and delay (s)",
               (('hold', (0.001, 0.01, 0.02, 0.05)), ('delay', (0.0, 0.02, 0.05, 0.1)))),
    Hypothesis('load-cell-filter', "a first-order filter (tau) on the load cell's signal",
               (('measure_tau', (0.01, 0.03, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)),)),
    Hypothesis('recording-filter', "a first-order filter (tau) on the recorded tension only "
               '(the data acquisition, not the loop)',
               (('record_tau', (0.1, 0.15, 0.2, 0.25, 0.3)),)),
    Hypothesis('recording-filter+gains', 'the recording filter with the PID gains (kp, ki) '
               'refitted', (('record_tau', (0.2, 0.25, 0.3)), ('kp', _KP), ('ki', _KI))),
    Hypothesis('load-cell-filter+gains', "the load cell's filter with the PID gains (kp, ki) "
               'refitted', (('measure_tau', (0.05, 0.1, 0.2)), ('kp', _KP), ('ki', _KI))),
    Hypothesis('taut-start', 'the tendon pre-tensioned (taut) at the step: the share of the '
               '7-12 mm slack left', (('slack_scale', (0.0, 0.1, 0.3, 0.6)),)),
    Hypothesis('taut-start+setpoint-filter', 'a taut start and a setpoint filter (tau)',
               (('slack_scale', (0.0, 0.1, 0.3)), ('setpoint_tau', (0.0, 0.1, 0.2, 0.3)))),
    Hypothesis('taut-start+recording-filter', 'a taut start and a recording filter (tau)',
               (('slack_scale', (0.0, 0.1, 0.3)), ('record_tau', (0.0, 0.1, 0.2, 0.3)))),
    Hypothesis('taut+setpoint-filter+gains', 'a taut start, a setpoint filter (tau) and the '
               'PID gains (kp, ki) refitted',
               (('slack_scale', (0.0,)), ('setpoint_tau', (0.15, 0.2, 0.25)),
                ('kp', (0.003, 0.0052, 0.0079)), ('ki', (0.002, 0.0045, 0.0066, 0.01)))),
    Hypothesis('creep', 'tendon creep: compliance (m/N above 200 N) and time constant (s)',
               (('creep_compliance', (3e-6, 1e-5, 3e-5, 6e-5)),
                ('creep_time', (0.1, 0.3, 1.0)))),
    Hypothesis('routing-friction', 'friction on the tendon routing path (Coulomb share of '
               'the load) and the take-up viscous friction (N m s/rad)',
               (('routing_friction', (0.02, 0.1, 0.2, 0.3)),
                ('viscous_friction', (2.4e-5, 1e-4, 3e-4)))),
)


#: The closest point found (doc/science.md, "The paper's rise times"): on the 'reproduce'
#: base, a taut start, a 0.2 s setpoint filter and kp 0.0079, ki 0.0045. Rises within 33 %
#: but errors up to 2.8 points off, and FF-PID faster at 50 N too: it does not fit.
CLOSEST = ('taut+setpoint-filter+gains',
           {'slack_scale': 0.0, 'setpoint_tau': 0.2, 'kp': 0.0079, 'ki': 0.0045}, 'reproduce')


def hypothesis(name: str) -> Hypothesis:
    """The hypothesis called `name`; ValueError naming the known ones otherwise."""
    for h in HYPOTHESES:
        if h.name == name:
            return h
    raise ValueError(f'unknown hypothesis {name!r}; known: '
                     + ', '.join(h.name for h in HYPOTHESES))


class BenchPath:
    """Per-column measurement filters and duty delay + sample-and-hold (run_bench's hooks).

    `recorded` holds, per control step, the tension the bench records: the loop's
    measurement (through `measure_tau`) further filtered by `record_tau`.
    """

    def __init__(self, measure_tau: np.ndarray, hold: np.ndarray, delay: np.ndarray,
                 record_tau: Optional[np.ndarray] = None):
        self._alpha = DT / (np.asarray(measure_tau, dtype=float) + DT)
        rt = np.zeros_like(self._alpha) if record_tau is None else np.asarray(record_tau)
        self._alpha_rec = DT / (rt + DT)
        self._y: Optional[np.ndarray] = None
        self._rec: Optional[np.ndarray] = None
        self.recorded: List[np.ndarray] = []
        self._hold = np.maximum(np.round(np.asarray(hold) / DT).astype(int), 1)
        self._delay = np.round(np.asarray(delay) / DT).astype(int)
        n = self._hold.size
        self._ring = np.zeros((int(self._delay.max()) + 1, n))
        self._cols = np.arange(n)
        self._out = np.zeros(n)
        self._k = 0

    def measure(self, y: np.ndarray) -> np.ndarray:
        """The load cell's signal through each column's first-order filter."""
        self._y = y.copy() if self._y is None else self._y + self._alpha * (y - self._y)
        self._rec = (self._y.copy() if self._rec is None
                     else self._rec + self._alpha_rec * (self._y - self._rec))
        self.recorded.append(self._rec)
        return self._y

    def actuate(self, u: np.ndarray) -> np.ndarray:
        """The duty delayed by each column's delay, then held for its period."""
        depth = self._ring.shape[0]
        self._ring[self._k % depth] = u
        delayed = self._ring[(self._k - self._delay) % depth, self._cols]
        fresh = self._k % self._hold == 0
        self._out = np.where(fresh, delayed, self._out)
        self._k += 1
        return self._out.copy()


@dataclasses.dataclass
class Cells:
    """One variant's Tables 4-5 cells: rise (s) and error (fraction) per controller."""

    rise: Dict[str, np.ndarray]
    sse: Dict[str, np.ndarray]

    def residuals(self) -> Dict[str, np.ndarray]:
        """'rise <name>' (relative) and 'sse <name>' (points) per setpoint."""
        out = {}
        for k, name in enumerate(NAMES):
            paper_rise = np.array([PAPER_RISE_MS[r][k] for r in SETPOINTS]) * 1e-3
            paper_sse = np.array([PAPER_SSE_PCT[r][k] for r in SETPOINTS])
            rise = np.where(np.isfinite(self.rise[name]), self.rise[name], 10.0)
            out[f'rise {name}'] = (rise - paper_rise) / paper_rise
            out[f'sse {name}'] = self.sse[name] * 100.0 - paper_sse
        return out

    def cost(self) -> float:
        """Sum of squared residuals over the 24 cells."""
        return float(sum(np.sum(v ** 2) for v in self.residuals().values()))

    def finding(self) -> bool:
        """FF-PID rises faster than PID at 100-300 N and slower at 50 N (paper 4.4)."""
        d = self.rise['PID'] - self.rise['FF-PID']
        return bool(d[0] < 0 and np.all(d[1:] > 0))

    def fits(self) -> bool:
        """Every rise within 25 %, every error within 1 point, and the finding holds."""
        res = self.residuals()
        within = all(np.all(np.abs(res[f'rise {n}']) <= RISE_TOLERANCE)
                     and np.all(np.abs(res[f'sse {n}']) <= SSE_TOLERANCE) for n in NAMES)
        return bool(within and self.finding())


Controllers = Tuple[ControllerGains, ControllerGains]


def base_bench(base: str = 'table-fit') -> Tuple[PlantParams, Controllers]:
    """The plant and the (PID, FF-PID) gains of `base`, one of BASES."""
    if base == 'reproduce':
        return PlantParams(), (PAPER_PID, PAPER_FF_PID)
    if base != 'table-fit':
        raise ValueError(f'unknown base {base!r}; known: ' + ', '.join(BASES))
    f = TABLE_FIT
    plant = dataclasses.replace(PlantParams(), current_gain=f['current_gain'],
                                viscous_friction=f['viscous_friction'])
    pid = dataclasses.replace(PAPER_PID, kp=f['kp'], ki=f['ki'], kd=f['kd'])
    kff = 1.0 / (465.0 * f['current_gain'] / PlantParams().current_gain)
    return plant, (pid, dataclasses.replace(pid, kff=kff))


def evaluate(variants: Sequence[Variant], seed: int = 1, base: str = 'table-fit'
             ) -> List[Cells]:
    """Every variant's PID and FF-PID steps in one batch, the same slack draws for all."""
    base_plant, controllers = base_bench(base)
    rng = np.random.default_rng(seed)
    m = len(SETPOINTS)
    slack_draw = rng.uniform(base_plant.slack_min, base_plant.slack_max, m)
    cols: Dict[str, list] = {k: [] for k in ('plant', 'gains', 'tau', 'rate', 'mtau',
                                             'hold', 'delay', 'rtau', 'slack')}
    for v in variants:
        plant = dataclasses.replace(base_plant, **dict(v.plant))
        for g in controllers:
            g = dataclasses.replace(g, **dict(v.gains))
            cols['plant'] += [plant] * m
            cols['gains'] += [g] * m
            for key, val in (('tau', v.setpoint_tau), ('rate', v.setpoint_rate),
                             ('mtau', v.measure_tau), ('hold', v.hold), ('delay', v.delay),
                             ('rtau', v.record_tau), ('slack', v.slack_scale)):
                cols[key] += [val] * m
    n = len(cols['gains'])
    tgt = np.tile(np.array(SETPOINTS), n // m)
    tau, rate = np.array(cols['tau']), np.array(cols['rate'])
    ramped = np.isfinite(rate)
    finite_rate = np.where(ramped, rate, 0.0)

    def setpoint(t: float) -> np.ndarray:
        s = t - CLOSED_LOOP_STEP
        if s < -1e-9:
            return 0.0 * tgt
        s = max(s, 0.0)
        r = np.where(ramped, np.minimum(tgt, finite_rate * s), tgt)
        return r * np.where(tau > 0, -np.expm1(-s / np.maximum(tau, 1e-12)), 1.0)

    path = BenchPath(np.array(cols['mtau']), np.array(cols['hold']), np.array(cols['delay']),
                     np.array(cols['rtau']))
    slack = np.tile(slack_draw, n // m) * np.array(cols['slack'])
    rec = run_bench(CLOSED_LOOP_END, cols['plant'], slack, seed + 1, gains=cols['gains'],
                    setpoint=setpoint, bench=path)
    recorded = np.array(path.recorded)
    out = []
    for i in range(len(variants)):
        rise, sse = {}, {}
        for b, name in enumerate(NAMES):
            js = range((2 * i + b) * m, (2 * i + b + 1) * m)
            ms = [step_metrics(rec.t, recorded[:, j], tgt[j], CLOSED_LOOP_STEP,
                               steady_window=(2.5, 3.0)) for j in js]
            rise[name] = np.array([x.rise_time for x in ms])
            sse[name] = np.array([x.steady_state_error for x in ms])
        out.append(Cells(rise, sse))
    return out


def search(h: Hypothesis, seed: int = 1, base: str = 'table-fit') -> Tuple[
        Dict[str, float], Cells, List[Tuple[Dict[str, float], Cells]]]:
    """The grid point of least cost, its cells, and every point's (values, cells)."""
    points = h.points()
    cells = evaluate([h.variant(p) for p in points], seed, base)
    best = min(range(len(points)), key=lambda i: cells[i].cost())
    return points[best], cells[best], list(zip(points, cells))


#: The joint search's unknowns, starting at CLOSEST (additive steps for the ones that
#: may be 0, log-normal for the rest), on a taut start and the 'reproduce' base.
JOINT_START = {'setpoint_tau': 0.2, 'record_tau': 0.0, 'kp': 0.0079, 'ki': 0.0045,
               'kd': 0.00095, 'creep_compliance': 3e-6, 'routing_friction': 0.02}
_JOINT_STEP = {'record_tau': 0.1, 'kd': 0.001, 'creep_compliance': 2e-5}


def joint_search(seed: int = 1, rounds: int = 4, candidates: int = 50, log=print
                 ) -> Tuple[Dict[str, float], Cells]:
    """Random search (shrinking neighbourhood) over JOINT_START's seven unknowns."""
    rng = np.random.default_rng(seed + 5)
    h = Hypothesis('joint', 'taut start, filters, gains, creep, routing friction', ())

    def variant(c: Dict[str, float]) -> Variant:
        return h.variant(dict(c, slack_scale=0.0))

    values = dict(JOINT_START)
    best = evaluate([variant(values)], seed, 'reproduce')[0]
    spread = 0.6
    for r in range(rounds):
        batch = []
        for _ in range(candidates):
            batch.append({k: (max(0.0, v + spread * _JOINT_STEP[k] * rng.standard_normal())
                              if k in _JOINT_STEP else
                              v * float(np.exp(spread * rng.standard_normal())))
                          for k, v in values.items()})
        cells = evaluate([variant(c) for c in batch], seed, 'reproduce')
        i = min(range(candidates), key=lambda j: cells[j].cost())
        if cells[i].cost() < best.cost():
            values, best = batch[i], cells[i]
        log(f'round {r + 1}: spread {spread:.2f}, best cost {best.cost():.3f}')
        spread *= 0.6
    return values, best


def table(values: Dict[str, float], cells: Cells) -> str:
    """Markdown: each cell beside the paper's with its residual, and the verdict."""
    res = cells.residuals()
    lines = ['| setpoint | rise PID paper / sim (ms) | res. | rise FF-PID paper / sim | res. '
             '| error PID paper / sim (%) | res. (points) | error FF-PID paper / sim | '
             'res. |', '|' + '---|' * 9]
    for i, r in enumerate(SETPOINTS):
        row = [f'{r:.0f} N']
        for k, name in enumerate(NAMES):
            row += [f'{PAPER_RISE_MS[r][k]:.0f} / {cells.rise[name][i] * 1e3:.0f}',
                    f'{res["rise " + name][i] * 100:+.0f} %']
        for k, name in enumerate(NAMES):
            row += [f'{PAPER_SSE_PCT[r][k]:.1f} / {cells.sse[name][i] * 100:.2f}',
                    f'{res["sse " + name][i]:+.2f}']
        lines.append('| ' + ' | '.join(row) + ' |')
    worst_rise = max(float(np.max(np.abs(res[f'rise {n}']))) for n in NAMES)
    worst_sse = max(float(np.max(np.abs(res[f'sse {n}']))) for n in NAMES)
    d = (cells.rise['PID'] - cells.rise['FF-PID']) * 1e3
    lines += ['', 'best point: ' + ', '.join(f'{k} {v:g}' for k, v in values.items())
              + f'; cost {cells.cost():.3f}; worst rise residual {worst_rise * 100:.0f} %, '
              f'worst error residual {worst_sse:.2f} points; PID - FF-PID rise (ms): '
              + ', '.join(f'{x:+.0f}' for x in d)
              + f"; finding {'holds' if cells.finding() else 'does not hold'}; "
              + ('FITS' if cells.fits() else 'does not fit')]
    return '\n'.join(lines)


def _span(x: np.ndarray) -> str:
    return f'{np.nanmin(x) * 1e3:.0f}-{np.nanmax(x) * 1e3:.0f}'


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: search each named hypothesis (default all) and print its table."""
    parser = argparse.ArgumentParser(prog='paper_bench', description=__doc__.split('\n\n')[0])
    parser.add_argument('--hypothesis', action='append', metavar='NAME',
                        help='one of: ' + ', '.join(h.name for h in HYPOTHESES)
                        + ' (repeatable; default: all)')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--base', choices=BASES, default='table-fit',
                        help="the bench the hypothesis is added to (default: table_fit's "
                        'fitted gains and driver)')
    parser.add_argument('--grid', action='store_true',
                        help="also print every grid point's cost and rise ranges")
    parser.add_argument('--joint', action='store_true',
                        help='instead: a joint random search over JOINT_START (~20 s)')
    args = parser.parse_args(argv)
    if args.joint:
        values, cells = joint_search(args.seed)
        print(table(values, cells))
        return 0
    try:
        chosen = [hypothesis(n) for n in args.hypothesis] if args.hypothesis else HYPOTHESES
    except ValueError as exc:
        print(f'paper_bench: {exc}', file=sys.stderr)
        return 2
    for h in chosen:
        values, cells, every = search(h, args.seed, args.base)
        print(f'## {h.name}: {h.what}\n\ngrid: '
              + '; '.join(f'{k} {list(v)}' for k, v in h.grid) + '\n')
        print(table(values, cells) + '\n')
        if args.grid:
            for p, c in every:
                print('    ' + ', '.join(f'{k} {v:g}' for k, v in p.items())
                      + f': cost {c.cost():.2f}, rise PID ' + _span(c.rise['PID'])
                      + ', FF-PID ' + _span(c.rise['FF-PID']) + ' ms')
            print()
    return 0


if __name__ == '__main__':
    sys.exit(main())

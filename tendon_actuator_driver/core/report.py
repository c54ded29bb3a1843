"""Step-response reports from recorded actuator state: steps, tables, comparisons, plots.

The pure half of the `analyze` and `experiment` executables. Input is the state of each
actuator as arrays (`ActuatorSeries`), however it was obtained: read from a bag, or
received live. Output is the paper's closed-loop figures of merit per step (Tables 4-5:
rise time, steady-state error; plus overshoot and settling time, which the paper does not
give), as terminal text, Markdown and CSV, a side-by-side comparison of two runs (PID
against FF-PID, bench against sim), the open-loop sweep's feedforward fit, and PNG plots.

Definitions are those of `core.metrics` (paper section 4.4). The steady-state value of a
step is the mean over the last `STEADY_WIDTH` s before the next setpoint change (at most
the last third of the step); for the paper's protocol, step at 2 s and release at 5 s,
that is 4.5-5.0 s, the paper's window. Times are the state's header stamps (when the
sensor was read), not reception times.

Nothing here imports rclpy; matplotlib is imported (with the Agg backend) only by the
plotting functions.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
import io
import math
import os
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from .calibration import FeedforwardFit, fit_feedforward, sweep_steady_tensions
from .metrics import find_steps, step_metrics, StepMetrics

__all__ = [
    'ActuatorSeries', 'analyze_steps', 'analyze_sweep', 'compare_steps', 'comparison_table',
    'default_steady_window', 'markdown_report', 'MODE_OPEN_LOOP', 'MODE_TENSION',
    'pair_actuators', 'pair_label', 'PAPER_RISE_MS', 'PAPER_SSE_PCT', 'plot_length', 'plot_steps',
    'plot_tension', 'RunReport', 'setpoint_signal', 'STEADY_WIDTH', 'STEP_MERGE',
    'step_table', 'StepAnalysis', 'StepPair', 'StepResult', 'steps_csv', 'summary_table',
    'sweep_table', 'SweepResult', 'Table', 'terminal_report', 'Trace', 'traces_for',
]

#: ActuatorState.mode values (tendon_actuator_msgs/msg/ActuatorState.msg).
MODE_TENSION = 1
MODE_OPEN_LOOP = 2

#: Width of the steady-state window before the next setpoint change (s).
STEADY_WIDTH = 0.5
#: Setpoint changes closer together than this (s) are one step: a ramp, the node's rate
#: limit, and such a move cut in two by a gap in the state stream (the node skips states
#: under load; 70-140 ms gaps were seen on two busy cores).
STEP_MERGE = 0.15

#: Paper Table 4, rise time 10-90 % (ms): setpoint (N) -> (PID, FF-PID).
PAPER_RISE_MS: Dict[float, Tuple[float, float]] = {
    50.0: (580, 620), 100.0: (600, 450), 150.0: (580, 500),
    200.0: (580, 530), 250.0: (800, 650), 300.0: (760, 680)}
#: Paper Table 5, steady-state error (%): setpoint (N) -> (PID, FF-PID).
PAPER_SSE_PCT: Dict[float, Tuple[float, float]] = {
    50.0: (2.0, 2.0), 100.0: (4.4, 1.1), 150.0: (6.7, 1.3),
    200.0: (8.0, 1.5), 250.0: (7.2, 1.7), 300.0: (7.1, 3.1)}

_NONE = '–'
PathLike = Union[str, 'os.PathLike[str]']


# ------------------------------------------------------------------------ data


def _array(values, dtype) -> np.ndarray:
    return np.asarray(values, dtype=dtype).reshape(-1)


@dataclass
class ActuatorSeries:
    """Every state sample of one actuator, in time order, plus its tension commands.

    Arrays are parallel, one entry per ActuatorState message; values in SI units as in
    the message (tension and setpoint N, length m, duty fraction). `log_ns` is the
    reception time (a bag's log time), needed only to line commands up with states.
    """

    name: str
    stamp_ns: np.ndarray
    """Header stamp of each sample: time of the sensor reading (ns)."""
    tension: np.ndarray
    setpoint: np.ndarray
    length: np.ndarray
    duty: np.ndarray
    mode: np.ndarray
    measured: np.ndarray
    topic: str = ''
    log_ns: Optional[np.ndarray] = None
    command_log_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Reception time of each tension command (ns)."""
    command: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Each tension command (N)."""

    def __post_init__(self) -> None:
        self.stamp_ns = _array(self.stamp_ns, np.int64)
        for name in ('tension', 'setpoint', 'length', 'duty'):
            setattr(self, name, _array(getattr(self, name), float))
        self.mode = _array(self.mode, np.int64)
        self.measured = _array(self.measured, bool)
        if self.log_ns is not None:
            self.log_ns = _array(self.log_ns, np.int64)
        self.command_log_ns = _array(self.command_log_ns, np.int64)
        self.command = _array(self.command, float)
        n = self.stamp_ns.size
        columns = [self.tension, self.setpoint, self.length, self.duty, self.mode,
                   self.measured] + ([self.log_ns] if self.log_ns is not None else [])
        if any(c.size != n for c in columns):
            raise ValueError(f'{self.name}: state arrays differ in length')
        if self.command.size != self.command_log_ns.size:
            raise ValueError(f'{self.name}: command arrays differ in length')

    def __len__(self) -> int:
        return int(self.stamp_ns.size)

    def seconds(self, t0_ns: int) -> np.ndarray:
        """Sample times in s since `t0_ns`."""
        return (self.stamp_ns - int(t0_ns)) * 1e-9

    def command_setpoint(self) -> Optional[np.ndarray]:
        """Return the tension command in force when each state sample arrived (zero-order hold).

        NaN before the first command; None when there are no commands or no reception
        times to line them up with.
        """
        if self.command.size == 0 or self.log_ns is None:
            return None
        order = np.argsort(self.command_log_ns, kind='stable')
        times, values = self.command_log_ns[order], self.command[order]
        idx = np.searchsorted(times, self.log_ns, side='right') - 1
        return np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan)


@dataclass(frozen=True)
class StepResult:
    """The metrics of one setpoint step of one actuator."""

    actuator: str
    number: int
    """1-based position among the actuator's steps (releases to 0 N not counted unless
    reported)."""
    metrics: StepMetrics
    end_time: float
    """Time of the next setpoint change, or the end of the data (s)."""
    steady_window: Tuple[float, float]
    """The steady-state window used, relative to the step (s)."""


@dataclass
class StepAnalysis:
    """Steps of one actuator, and why any step found was left out."""

    steps: List[StepResult]
    skipped: List[str]
    setpoint_source: str
    """'state' (the state's tension_setpoint) or 'command' (the command topic)."""


@dataclass(frozen=True)
class SweepResult:
    """Open-loop duty sweep of one actuator: steady tension per duty, and the fit."""

    actuator: str
    fit: FeedforwardFit


def default_steady_window(duration: float, width: float = STEADY_WIDTH) -> Tuple[float, float]:
    """Return the last `width` s (at most the last third) of a step lasting `duration` s.

    Relative to the step. For the paper's protocol, 3 s between the step and the
    release, that is (2.5, 3.0): the paper's 4.5-5.0 s.
    """
    w = min(width, duration / 3.0)
    return (duration - w, duration)


def setpoint_signal(series: ActuatorSeries, source: str = 'auto') -> Tuple[np.ndarray, str]:
    """Return the setpoint per state sample and where it came from.

    source 'state' uses the state's tension_setpoint (after the node's limits and rate
    limit: what the controller tracked); 'command' the tension command topic; 'auto' the
    state's when it holds any number, else the commands.
    """
    if source not in ('auto', 'state', 'command'):
        raise ValueError(f"setpoint source must be 'auto', 'state' or 'command', not {source!r}")
    if source == 'state' or (source == 'auto' and np.isfinite(series.setpoint).any()):
        return series.setpoint, 'state'
    commanded = series.command_setpoint()
    if commanded is None:
        if source == 'command':
            raise ValueError(f'{series.name}: no tension commands recorded')
        return series.setpoint, 'state'
    return commanded, 'command'


def analyze_steps(
    series: ActuatorSeries,
    t0_ns: int,
    *,
    steady_window: Optional[Tuple[float, float]] = None,
    min_change: float = 1.0,
    include_release: bool = False,
    settling_band: float = 0.05,
    smooth: float = 0.0,
    setpoint_source: str = 'auto',
    min_duration: float = 0.2,
    merge: float = STEP_MERGE,
) -> StepAnalysis:
    """Find the setpoint steps of one actuator and compute each one's metrics.

    :param t0_ns: time origin of the results (ns); step times are in s since then.
    :param steady_window: steady-state window relative to each step (s); None: the last
        `STEADY_WIDTH` s before the next change (`default_steady_window`).
    :param min_change: smallest setpoint change that counts as a step (N).
    :param include_release: also report steps down to 0 N (the releases between the
        steps of a protocol), whose relative error is undefined; off by default.
    :param settling_band: settling band, fraction of the step size.
    :param smooth: moving-average width applied to tension first (s); 0: none.
    :param setpoint_source: see `setpoint_signal`.
    :param min_duration: steps shorter than this (s) are too short to measure.
    :param merge: setpoint changes closer together than this (s) are one step.

    Only samples with a measurement count; a step is measured only when the actuator was
    under tension control (mode TENSION) when it came.
    """
    setpoint, source = setpoint_signal(series, setpoint_source)
    t = series.seconds(t0_ns)
    keep = series.measured & np.isfinite(series.tension) & np.isfinite(setpoint)
    t, y, r, mode = t[keep], series.tension[keep], setpoint[keep], series.mode[keep]
    order = np.argsort(t, kind='stable')
    t, y, r, mode = t[order], y[order], r[order], mode[order]
    steps: List[StepResult] = []
    skipped: List[str] = []
    number = 0
    for t_step, target, t_end in find_steps(t, r, min_change, merge):
        if not include_release and abs(target) <= min_change:
            continue
        number += 1
        what = f'{series.name}: step {number} to {target:g} N at {t_step:.2f} s'
        k = min(int(np.searchsorted(t, t_step)), t.size - 1)
        if mode[k] != MODE_TENSION:
            skipped.append(f'{what}: not under tension control (mode {int(mode[k])})')
            continue
        duration = t_end - t_step
        if duration < min_duration:
            skipped.append(f'{what}: lasts {duration:.3f} s, shorter than {min_duration:g} s')
            continue
        window = steady_window if steady_window is not None else \
            default_steady_window(duration)
        sel = (t >= t_step - 1.0) & (t <= t_end)
        try:
            m = step_metrics(t[sel], y[sel], target, t_step, t_end=t_end,
                             steady_window=window, settling_band=settling_band,
                             smooth=smooth)
        except ValueError as e:
            skipped.append(f'{what}: {e}')
            continue
        steps.append(StepResult(series.name, number, m, float(t_end),
                                (float(window[0]), float(window[1]))))
    return StepAnalysis(steps, skipped, source)


def analyze_sweep(series: ActuatorSeries, min_steps: int = 2) -> Optional[SweepResult]:
    """Find the open-loop duty sweep in a series (the node's calibrate_feedforward), if any.

    Uses the samples in open-loop mode where the duty holds still (the plateaus, not the
    ramps between them); each plateau's steady tension is the mean over its last 20 %.
    """
    d = series.duty
    still = np.zeros(d.size, bool)
    if d.size >= 3:
        flat = np.diff(d) == 0.0
        still[1:-1] = flat[:-1] & flat[1:]
    sel = (series.mode == MODE_OPEN_LOOP) & series.measured & np.isfinite(series.tension) \
        & still
    if sel.sum() < 4:
        return None
    t = series.seconds(int(series.stamp_ns[0]))[sel]
    d = d[sel]
    # The node averages the last min(0.5 s, hold / 4) of each plateau; so do we.
    edges = np.flatnonzero(np.abs(np.diff(d)) > 1e-3) + 1
    spans = [t[b - 1] - t[a] for a, b in zip(np.r_[0, edges], np.r_[edges, d.size])
             if b - a >= 2 and abs(d[a]) > 1e-3]
    span = float(np.median(spans)) if spans else 0.0
    width = min(0.5, span / 4.0) / span if span > 0 else 0.2
    duties, tensions = sweep_steady_tensions(t, d, series.tension[sel],
                                             window=(1.0 - width, 1.0))
    if len(duties) < min_steps or np.ptp(duties) <= 0.0:
        return None
    return SweepResult(series.name, fit_feedforward(duties, tensions))


# ------------------------------------------------------------------------ comparison


@dataclass(frozen=True)
class StepPair:
    """The same step in two runs: same actuator, setpoint and occurrence."""

    actuator: str
    setpoint: float
    left: Optional[StepResult]
    right: Optional[StepResult]


def pair_actuators(left: Sequence[str], right: Sequence[str]
                   ) -> List[Tuple[Optional[str], Optional[str]]]:
    """Pair the actuators of two runs: by name; two runs of one actuator each, always.

    Bench against sim may name the same actuator differently; with one actuator on each
    side there is nothing to confuse. Unmatched actuators pair with None.
    """
    common = [a for a in left if a in right]
    if not common and len(left) == 1 and len(right) == 1:
        return [(left[0], right[0])]
    pairs: List[Tuple[Optional[str], Optional[str]]] = [(a, a) for a in common]
    pairs += [(a, None) for a in left if a not in common]
    pairs += [(None, b) for b in right if b not in common]
    return pairs


def pair_label(left: Optional[str], right: Optional[str]) -> str:
    """How a pair of actuators is named in a comparison: 'a', or 'a | biceps'."""
    if left is None or right is None or left == right:
        return str(left if left is not None else right)
    return f'{left} | {right}'


def compare_steps(left: Sequence[StepResult], right: Sequence[StepResult],
                  actuator: str = '') -> List[StepPair]:
    """Pair the steps of one actuator in two runs by setpoint and occurrence.

    The k-th step to a setpoint in one run meets the k-th step to the same setpoint
    (within 0.5 N) in the other, so runs of the same protocol line up even if one missed
    a step. In the order of the left run; right-only steps follow.
    """
    def keyed(steps: Sequence[StepResult]) -> List[Tuple[Tuple[float, int], StepResult]]:
        seen: Dict[float, int] = {}
        out = []
        for s in steps:
            key = round(s.metrics.setpoint * 2.0) / 2.0
            seen[key] = seen.get(key, 0) + 1
            out.append(((key, seen[key]), s))
        return out

    right_by_key = dict(keyed(right))
    pairs = []
    for key, s in keyed(left):
        pairs.append(StepPair(actuator or s.actuator, s.metrics.setpoint, s,
                              right_by_key.pop(key, None)))
    for key, s in keyed(right):
        if key in right_by_key:
            pairs.append(StepPair(actuator or s.actuator, s.metrics.setpoint, None, s))
    return pairs


# ------------------------------------------------------------------------ tables


def _fmt(value: Optional[float], digits: int = 0, scale: float = 1.0) -> str:
    if value is None or not math.isfinite(value):
        return _NONE
    return f'{value * scale:.{digits}f}'


def _paper(table: Dict[float, Tuple[float, float]], setpoint: float, digits: int) -> str:
    ref = table.get(round(setpoint, 6))
    return _NONE if ref is None else f'{ref[0]:.{digits}f} / {ref[1]:.{digits}f}'


@dataclass
class Table:
    """A table of formatted cells, rendered as aligned text or Markdown."""

    headers: List[str]
    rows: List[List[str]]
    align: str = ''
    """One letter per column, 'l' or 'r'; default: first column left, others right."""

    def _align(self) -> str:
        return self.align or 'l' + 'r' * (len(self.headers) - 1)

    def text(self) -> str:
        """Render the table as aligned columns for the terminal."""
        cells = [self.headers] + self.rows
        widths = [max(len(r[i]) for r in cells) for i in range(len(self.headers))]
        align = self._align()

        def line(row: List[str]) -> str:
            return '  '.join(c.ljust(w) if a == 'l' else c.rjust(w)
                             for c, w, a in zip(row, widths, align)).rstrip()
        rule = '  '.join('-' * w for w in widths)
        return '\n'.join([line(self.headers), rule] + [line(r) for r in self.rows])

    def markdown(self) -> str:
        """Render the table in GitHub-flavoured Markdown."""
        align = self._align()
        rule = ['---:' if a == 'r' else '---' for a in align]

        def line(cells: List[str]) -> str:
            return '| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |'
        return '\n'.join([line(self.headers), '| ' + ' | '.join(rule) + ' |']
                         + [line(r) for r in self.rows])


def _has_paper_setpoints(steps: Sequence[StepResult]) -> bool:
    return any(round(s.metrics.setpoint, 6) in PAPER_RISE_MS for s in steps)


def step_table(steps: Sequence[StepResult], paper: bool = True) -> Table:
    """One row per step: the paper's Tables 4-5 and more, for one run.

    With `paper`, and when some setpoint is one of the paper's, two columns give the
    paper's PID / FF-PID values for that setpoint.
    """
    with_paper = paper and _has_paper_setpoints(steps)
    headers = ['actuator', 'step', 'setpoint (N)', 'at (s)', 'rise (ms)', 'overshoot (%)',
               'settling (ms)', 'steady (N)', 'error (%)']
    if with_paper:
        headers += ['paper rise PID / FF-PID (ms)', 'paper error PID / FF-PID (%)']
    rows = []
    for s in steps:
        m = s.metrics
        row = [s.actuator, str(s.number), _fmt(m.setpoint, 1), _fmt(m.start_time, 2),
               _fmt(m.rise_time, 0, 1e3), _fmt(m.overshoot, 1, 100.0),
               _fmt(m.settling_time, 0, 1e3), _fmt(m.steady_state, 1),
               _fmt(m.steady_state_error, 2, 100.0)]
        if with_paper:
            row += [_paper(PAPER_RISE_MS, m.setpoint, 0), _paper(PAPER_SSE_PCT, m.setpoint, 1)]
        rows.append(row)
    return Table(headers, rows)


_COMPARED = (
    ('rise (ms)', 'rise_time', 0, 1e3),
    ('overshoot (%)', 'overshoot', 1, 100.0),
    ('settling (ms)', 'settling_time', 0, 1e3),
    ('error (%)', 'steady_state_error', 2, 100.0),
)


def comparison_table(pairs: Sequence[StepPair], labels: Tuple[str, str]) -> Table:
    """One row per step, each metric for both runs side by side."""
    headers = ['actuator', 'setpoint (N)']
    for name, _, _, _ in _COMPARED:
        headers += [f'{name} {labels[0]}', f'{name} {labels[1]}']
    rows = []
    for p in pairs:
        row = [p.actuator, _fmt(p.setpoint, 1)]
        for _, attr, digits, scale in _COMPARED:
            for side in (p.left, p.right):
                row.append(_NONE if side is None
                           else _fmt(getattr(side.metrics, attr), digits, scale))
        rows.append(row)
    return Table(headers, rows)


def _nan_stat(values: List[float], how) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(how(finite)) if finite else math.nan


def summary_table(runs: Sequence[Tuple[str, Sequence[StepResult]]]) -> Table:
    """Per actuator (and run, when there are several): mean and worst of each metric."""
    several = len(runs) > 1
    headers = ['actuator'] + (['run'] if several else []) + [
        'steps', 'mean rise (ms)', 'worst rise (ms)', 'worst overshoot (%)',
        'mean settling (ms)', 'mean error (%)', 'worst error (%)']
    rows = []
    names: List[str] = []
    for _, steps in runs:
        for s in steps:
            if s.actuator not in names:
                names.append(s.actuator)
    for name in names:
        for label, steps in runs:
            mine = [s.metrics for s in steps if s.actuator == name]
            if not mine:
                continue
            rise = [m.rise_time for m in mine]
            err = [m.steady_state_error for m in mine]
            rows.append([name] + ([label] if several else []) + [
                str(len(mine)), _fmt(_nan_stat(rise, np.mean), 0, 1e3),
                _fmt(_nan_stat(rise, max), 0, 1e3),
                _fmt(_nan_stat([m.overshoot for m in mine], max), 1, 100.0),
                _fmt(_nan_stat([m.settling_time for m in mine], np.mean), 0, 1e3),
                _fmt(_nan_stat(err, np.mean), 2, 100.0), _fmt(_nan_stat(err, max), 2, 100.0)])
    left = 2 if several else 1
    return Table(headers, rows, 'l' * left + 'r' * (len(headers) - left))


def sweep_table(sweeps: Sequence[Tuple[str, SweepResult]]) -> Table:
    """Open-loop sweeps: steady tension per duty, and the fitted Kff (paper Fig. 11)."""
    several = len(sweeps) > 1 and len({label for label, _ in sweeps}) > 1
    headers = ['actuator'] + (['run'] if several else []) + [
        'duty (%)', 'steady tension (N)', 'slope (N)', 'Kff (duty/N)', 'R^2']
    rows = []
    for label, s in sweeps:
        f = s.fit
        tail = [_fmt(f.slope, 1), f'{f.kff:.6f}' if math.isfinite(f.kff) else _NONE,
                f'{f.r_squared:.4f}']
        rows.append([s.actuator] + ([label] if several else []) + [
            ', '.join(f'{d * 100:.0f}' for d in f.duties),
            ', '.join(f'{x:.1f}' for x in f.tensions)] + tail)
    return Table(headers, rows, 'l' * (len(headers) - 3) + 'rrr')


def steps_csv(runs: Sequence[Tuple[str, Sequence[StepResult]]]) -> str:
    """Every step of every run, one row each, full precision, in SI-derived units.

    Long format (a `run` column), so one file holds one run or a comparison alike.
    Empty cells where a metric is undefined (NaN).
    """
    out = io.StringIO()
    w = csv.writer(out, lineterminator='\n')
    w.writerow(['run', 'actuator', 'step', 'setpoint_N', 'step_time_s', 'end_time_s',
                'initial_N', 'steady_state_N', 'steady_state_error_pct', 'rise_time_ms',
                'delay_ms', 'overshoot_pct', 'peak_N', 'settling_time_ms',
                'settling_band_pct', 'steady_window_start_s', 'steady_window_end_s',
                'paper_rise_pid_ms', 'paper_rise_ffpid_ms', 'paper_error_pid_pct',
                'paper_error_ffpid_pct'])

    def num(value: Optional[float], scale: float = 1.0) -> str:
        return '' if value is None or not math.isfinite(value) else f'{value * scale:.6g}'

    for label, steps in runs:
        for s in steps:
            m = s.metrics
            rise = PAPER_RISE_MS.get(round(m.setpoint, 6), (None, None))
            sse = PAPER_SSE_PCT.get(round(m.setpoint, 6), (None, None))
            w.writerow([label, s.actuator, s.number, num(m.setpoint), num(m.start_time),
                        num(s.end_time), num(m.initial), num(m.steady_state),
                        num(m.steady_state_error, 100.0), num(m.rise_time, 1e3),
                        num(m.delay, 1e3), num(m.overshoot, 100.0), num(m.peak),
                        num(m.settling_time, 1e3), num(m.settling_band, 100.0),
                        num(s.steady_window[0]), num(s.steady_window[1]),
                        num(rise[0]), num(rise[1]), num(sse[0]), num(sse[1])])
    return out.getvalue()


# ------------------------------------------------------------------------ reports


@dataclass
class RunReport:
    """What was found in one run (one bag): the input of the reports."""

    label: str
    source: str
    """One line on where the data came from (path, messages, duration)."""
    steps: Dict[str, List[StepResult]]
    """Per actuator, its steps."""
    sweeps: List[SweepResult] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)

    def all_steps(self) -> List[StepResult]:
        return [s for steps in self.steps.values() for s in steps]


def _comparison(runs: Sequence[RunReport]) -> List[StepPair]:
    left, right = runs
    pairs: List[StepPair] = []
    for a, b in pair_actuators(list(left.steps), list(right.steps)):
        pairs += compare_steps(left.steps.get(a, []) if a else [],
                               right.steps.get(b, []) if b else [], pair_label(a, b))
    return pairs


def _summary_runs(runs: Sequence[RunReport]) -> List[Tuple[str, List[StepResult]]]:
    if len(runs) == 2:
        # Name paired actuators alike on both sides, so the summary lines them up.
        names = {}
        for a, b in pair_actuators(list(runs[0].steps), list(runs[1].steps)):
            label = pair_label(a, b)
            names[(0, a)] = names[(1, b)] = label
        return [(r.label, [StepResult(names.get((i, s.actuator), s.actuator), s.number,
                                      s.metrics, s.end_time, s.steady_window)
                           for s in r.all_steps()]) for i, r in enumerate(runs)]
    return [(r.label, r.all_steps()) for r in runs]


def _tables(runs: Sequence[RunReport], paper: bool) -> List[Tuple[str, Table]]:
    if not 1 <= len(runs) <= 2:
        raise ValueError('a report covers one run or compares two')
    tables = []
    if any(r.all_steps() for r in runs):
        if len(runs) == 1:
            tables.append(('Steps', step_table(runs[0].all_steps(), paper)))
        else:
            labels = (runs[0].label, runs[1].label)
            tables.append((f'Steps, {labels[0]} against {labels[1]}',
                           comparison_table(_comparison(runs), labels)))
        tables.append(('Per actuator', summary_table(_summary_runs(runs))))
    sweeps = [(r.label, s) for r in runs for s in r.sweeps]
    if sweeps:
        tables.append(('Open-loop duty sweep', sweep_table(sweeps)))
    return tables


DEFINITIONS = (
    'Rise time: 10 % to 90 % of the step from the value before it to the steady state. '
    'Steady state: mean tension over the last 0.5 s before the next setpoint change (for '
    "the paper's protocol, 4.5-5.0 s: 2.5-3.0 s after the step at 2 s). Error: "
    '|steady state - setpoint| / setpoint. Overshoot: peak beyond the steady state, '
    'fraction of the step. Settling: from the step until tension stays within 5 % of the '
    'step around the steady state. Times from the state header stamps.')


def terminal_report(runs: Sequence[RunReport], paper: bool = True) -> str:
    """Render the report as plain text for the terminal."""
    out = []
    for r in runs:
        out.append(f'{r.label}: {r.source}')
    for title, table in _tables(runs, paper):
        out += ['', title, table.text()]
    notes = [f'{r.label}: {n}' if len(runs) > 1 else n for r in runs for n in r.notes]
    if notes:
        out += [''] + [f'note: {n}' for n in notes]
    return '\n'.join(out) + '\n'


def markdown_report(runs: Sequence[RunReport], plots: Sequence[str] = (),
                    paper: bool = True) -> str:
    """Render the report as Markdown; `plots` are image file names beside it."""
    title = ('Step responses' if len(runs) == 1
             else f'Step responses: {runs[0].label} against {runs[1].label}')
    out = [f'# {title}', '']
    out += [f'- **{r.label}**: {r.source}' for r in runs]
    out += ['', DEFINITIONS]
    if paper and any(_has_paper_setpoints(r.all_steps()) for r in runs) and len(runs) == 1:
        out += ['', 'Paper columns: Zhao et al. 2025, Table 4 (rise time) and Table 5 '
                '(steady-state error), bench, PID / FF-PID.']
    for heading, table in _tables(runs, paper):
        out += ['', f'## {heading}', '', table.markdown()]
    notes = [f'{r.label}: {n}' if len(runs) > 1 else n for r in runs for n in r.notes]
    if notes:
        out += ['', '## Notes', ''] + [f'- {n}' for n in notes]
    if plots:
        out += ['', '## Plots', '']
        out += [f'![{os.path.splitext(os.path.basename(p))[0]}]({p})' for p in plots]
    return '\n'.join(out) + '\n'


# ------------------------------------------------------------------------ plots


@dataclass
class Trace:
    """One actuator's signals of one run, ready to plot; t in s, length in m."""

    run: str
    actuator: str
    t: np.ndarray
    setpoint: np.ndarray
    tension: np.ndarray
    length: np.ndarray
    steps: List[StepResult] = field(default_factory=list)
    offset: float = 0.0
    """Subtracted from step times to place them on `t` (s)."""


def traces_for(run: str, series: ActuatorSeries, t0_ns: int,
               steps: Sequence[StepResult], align_on_first_step: bool = False) -> Trace:
    """Make the trace of one actuator: measured samples, t since `t0_ns` (the steps' origin).

    With `align_on_first_step`, t = 0 at the first step, which lines two runs of the same
    protocol up in an overlay.
    """
    setpoint, _ = setpoint_signal(series)
    keep = series.measured & np.isfinite(series.tension)
    t = series.seconds(t0_ns)[keep]
    offset = steps[0].metrics.start_time if (align_on_first_step and steps) else 0.0
    return Trace(run, series.name, t - offset, setpoint[keep], series.tension[keep],
                 series.length[keep], list(steps), offset)


def _figure(n_panels: int, height: float = 2.6):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(max(n_panels, 1), 1, figsize=(10.0, 0.8 + height * n_panels),
                             squeeze=False, sharex=False)
    return plt, fig, [a[0] for a in axes]


def _save(plt, fig, path: PathLike) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_LEGEND = {'loc': 'center left', 'bbox_to_anchor': (1.01, 0.5), 'fontsize': 'small'}
_RUN_STYLE = ({'color': 'C0', 'linestyle': '-'}, {'color': 'C3', 'linestyle': '-'})
_SETPOINT_STYLE = ({'color': 'k', 'linestyle': '--'}, {'color': '0.5', 'linestyle': ':'})


def _panel_title(panel: Sequence[Trace]) -> str:
    names = []
    for tr in panel:
        if tr.actuator not in names:
            names.append(tr.actuator)
    return ' | '.join(names)


def _time_label(panels: Sequence[Sequence[Trace]]) -> str:
    aligned = any(tr.offset for panel in panels for tr in panel)
    return 'time from the first step (s)' if aligned else 'time (s)'


def plot_tension(panels: Sequence[Sequence[Trace]], path: PathLike) -> None:
    """Plot tension against setpoint over time, one panel per actuator, runs overlaid."""
    plt, fig, axes = _figure(len(panels))
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        for k, tr in enumerate(panel):
            suffix = f' ({tr.run})' if several else ''
            ax.plot(tr.t, tr.setpoint, label=f'setpoint{suffix}', linewidth=1.0,
                    **_SETPOINT_STYLE[k % 2])
            ax.plot(tr.t, tr.tension, label=f'tension{suffix}', linewidth=1.0,
                    **_RUN_STYLE[k % 2])
        ax.set_title(_panel_title(panel))
        ax.set_ylabel('tension (N)')
        ax.grid(True, alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1].set_xlabel(_time_label(panels))
    _save(plt, fig, path)


def plot_length(panels: Sequence[Sequence[Trace]], path: PathLike) -> None:
    """Plot the observed tendon length over time, one panel per actuator, runs overlaid."""
    plt, fig, axes = _figure(len(panels), 2.2)
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        for k, tr in enumerate(panel):
            ax.plot(tr.t, tr.length * 1e3, linewidth=1.0,
                    label=tr.run if several else 'tendon length', **_RUN_STYLE[k % 2])
        ax.set_title(_panel_title(panel))
        ax.set_ylabel('length (mm)')
        ax.grid(True, alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1].set_xlabel(_time_label(panels))
    _save(plt, fig, path)


def plot_steps(panels: Sequence[Sequence[Trace]], path: PathLike) -> None:
    """Plot each step's response from the step on, overlaid (paper Figs. 12-13)."""
    plt, fig, axes = _figure(len(panels))
    import matplotlib.cm as cm
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        setpoints = sorted({round(s.metrics.setpoint, 1) for tr in panel for s in tr.steps})
        colour = {sp: cm.viridis(i / max(len(setpoints) - 1, 1) * 0.9)
                  for i, sp in enumerate(setpoints)}
        for k, tr in enumerate(panel):
            labelled = set()
            for s in tr.steps:
                m = s.metrics
                t_step = m.start_time - tr.offset
                sel = (tr.t >= t_step - 0.2) & (tr.t <= s.end_time - tr.offset)
                key = round(m.setpoint, 1)
                label = None
                if key not in labelled:
                    labelled.add(key)
                    label = f'{m.setpoint:g} N' + (f' ({tr.run})' if several else '')
                ax.plot(tr.t[sel] - t_step, tr.tension[sel], color=colour[key],
                        linewidth=1.0, linestyle='-' if k == 0 else '--', label=label)
                ax.hlines(m.setpoint, -0.2, s.end_time - m.start_time, colors=colour[key],
                          linestyles=':', linewidth=0.8)
        ax.set_title(_panel_title(panel) + ': steps, from the step on')
        ax.set_ylabel('tension (N)')
        ax.grid(True, alpha=0.3)
        if setpoints:
            ax.legend(**_LEGEND)
    axes[-1].set_xlabel('time from the step (s)')
    _save(plt, fig, path)

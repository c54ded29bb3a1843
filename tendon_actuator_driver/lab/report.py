"""What a step-response report measures, from recorded actuator state: steps, sweeps, pairs.

The pure half of the `analyze` and `experiment` executables, with `tables` (the terminal,
Markdown and CSV report) and `plots` (PNG figures). Input is the state of each actuator
as arrays (`ActuatorSeries`), however it was obtained: read from a bag, or received live.
Output is the paper's closed-loop figures of merit per step (Tables 4-5: rise time,
steady-state error; plus overshoot and settling time, which the paper does not give), a
side-by-side pairing of two runs (PID against FF-PID, bench against sim) and the open-loop
sweep's feedforward fit.

Definitions are those of `core.metrics` (paper section 4.4). The steady-state value of a
step is the mean over the last `STEADY_WIDTH` s before the next setpoint change (at most
the last third of the step); for the paper's protocol, step at 2 s and release at 5 s,
that is 4.5-5.0 s, the paper's window. Times are the state's header stamps (when the
sensor was read), not reception times.

Nothing here imports rclpy or matplotlib.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..core.calibration import FeedforwardFit, fit_feedforward, sweep_steady_tensions
from ..core.metrics import find_steps, step_metrics, StepMetrics

__all__ = [
    'ActuatorSeries',
    'analyze_steps',
    'analyze_sweep',
    'compare_steps',
    'default_steady_window',
    'MODE_OPEN_LOOP',
    'MODE_TENSION',
    'pair_actuators',
    'pair_label',
    'PAPER_RISE_MS',
    'PAPER_SSE_PCT',
    'setpoint_signal',
    'STEADY_WIDTH',
    'STEP_MERGE',
    'StepAnalysis',
    'StepPair',
    'StepResult',
    'SweepResult',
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
    length_referenced: Optional[np.ndarray] = None
    """Whether each sample's length had a valid reference; None when not known."""

    def __post_init__(self) -> None:
        self.stamp_ns = _array(self.stamp_ns, np.int64)
        for name in ('tension', 'setpoint', 'length', 'duty'):
            setattr(self, name, _array(getattr(self, name), float))
        self.mode = _array(self.mode, np.int64)
        self.measured = _array(self.measured, bool)
        if self.log_ns is not None:
            self.log_ns = _array(self.log_ns, np.int64)
        if self.length_referenced is not None:
            self.length_referenced = _array(self.length_referenced, bool)
        self.command_log_ns = _array(self.command_log_ns, np.int64)
        self.command = _array(self.command, float)
        n = self.stamp_ns.size
        columns = [self.tension, self.setpoint, self.length, self.duty, self.mode,
                   self.measured] + [c for c in (self.log_ns, self.length_referenced)
                                     if c is not None]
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

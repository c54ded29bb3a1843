"""Feedforward calibration from an open-loop duty sweep (paper section 4.2, Fig. 11).

The steady-state tension is proportional to the duty; Kff is the inverse of the slope of
the straight line fitted through (duty, steady tension).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence, Tuple

import numpy as np

#: The paper's sweep: 8 % ... 48 % in 8 % increments.
PAPER_DUTIES: Tuple[float, ...] = (0.08, 0.16, 0.24, 0.32, 0.40, 0.48)
#: Duty ramp of the node's calibration sweep (1/s): no step excites the spring mode.
SWEEP_RAMP_RATE = 1.0


def sweep_step_time(duty: float, hold: float) -> float:
    """How long one step of the node's sweep takes (s): ramp up, hold, ramp down, rest."""
    return hold + 2.0 * duty / SWEEP_RAMP_RATE + min(hold, 1.0)


@dataclass(frozen=True)
class FeedforwardFit:
    """Straight line tension = slope * duty + intercept through a duty sweep."""

    kff: float
    """Feedforward gain, 1 / slope (duty per N); NaN when the slope is not positive."""
    slope: float
    """Steady-state tension per unit duty (N)."""
    intercept: float
    """Tension at zero duty of the fitted line (N); friction shows here."""
    r_squared: float
    """Coefficient of determination of the fit (1: every point on the line)."""
    duties: Tuple[float, ...]
    """Duty of each step (fraction)."""
    tensions: Tuple[float, ...]
    """Steady-state tension of each step (N)."""

    def good(self, min_r_squared: float = 0.99) -> bool:
        """Tell whether the slope is positive and the fit explains enough of the variance."""
        return bool(self.slope > 0.0 and np.isfinite(self.kff)
                    and self.r_squared >= min_r_squared)


def steady_state_value(t: np.ndarray, y: np.ndarray, window: Tuple[float, float]) -> float:
    """Mean of `y` over samples with window[0] <= t <= window[1] (times as in `t`)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    lo, hi = window
    sel = (t >= lo) & (t <= hi) & np.isfinite(y)
    if not sel.any():
        raise ValueError(f'no samples in window [{lo}, {hi}]')
    return float(np.mean(y[sel]))


def fit_feedforward(duties: Sequence[float], steady_tensions: Sequence[float]) -> FeedforwardFit:
    """Least-squares line through (duty, steady tension); Kff = 1 / slope."""
    d = np.asarray(duties, dtype=float).ravel()
    f = np.asarray(steady_tensions, dtype=float).ravel()
    if d.shape != f.shape:
        raise ValueError('duties and steady_tensions differ in length')
    if d.size < 2 or np.ptp(d) <= 0.0:
        raise ValueError('need at least two distinct duties')
    slope, intercept = np.polyfit(d, f, 1)
    resid = f - (slope * d + intercept)
    ss_tot = float(np.sum((f - f.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid ** 2)) / ss_tot if ss_tot > 0.0 else 0.0
    kff = 1.0 / slope if slope > 0.0 else float('nan')
    return FeedforwardFit(kff=float(kff), slope=float(slope), intercept=float(intercept),
                          r_squared=r2, duties=tuple(map(float, d)),
                          tensions=tuple(map(float, f)))


def sweep_steady_tensions(
    t: np.ndarray,
    duty: np.ndarray,
    tension: np.ndarray,
    window: Tuple[float, float] = (0.8, 1.0),
    min_change: float = 1e-3,
) -> Tuple[List[float], List[float]]:
    """Steady tension of each constant-duty stretch of a recorded staircase sweep.

    Each stretch where the duty holds a nonzero value is averaged over the fraction
    `window` of its duration (default: its last 20 %). Returns (duties, tensions), ready
    for `fit_feedforward`.
    """
    t = np.asarray(t, dtype=float)
    duty = np.asarray(duty, dtype=float)
    tension = np.asarray(tension, dtype=float)
    if not (t.shape == duty.shape == tension.shape):
        raise ValueError('t, duty and tension differ in shape')
    edges = np.flatnonzero(np.abs(np.diff(duty)) > min_change) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [t.size]))
    duties: List[float] = []
    tensions: List[float] = []
    for a, b in zip(starts, ends):
        if b - a < 2 or abs(duty[a]) <= min_change:
            continue
        t0, t1 = t[a], t[b - 1]
        span = t1 - t0
        tensions.append(steady_state_value(t[a:b], tension[a:b],
                                           (t0 + window[0] * span, t0 + window[1] * span)))
        duties.append(float(duty[a]))
    return duties, tensions

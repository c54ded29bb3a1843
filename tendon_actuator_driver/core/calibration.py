"""Feedforward calibration from an open-loop duty sweep (paper section 4.2, Fig. 11).

The steady-state tension is proportional to the duty; Kff is the inverse of the slope of
the straight line fitted through (duty, steady tension).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

#: The paper's sweep: 8 % ... 48 % in 8 % increments.
PAPER_DUTIES: Tuple[float, ...] = (0.08, 0.16, 0.24, 0.32, 0.40, 0.48)
#: Duty ramp of the node's calibration sweep (1/s). At 1 /s a ramp to 0.4 lasts half a
#: period of the ~1.3 Hz open-loop spring mode and rang the tension up to 1.9 times its
#: steady value; at 0.2 /s a ramp spans several periods and the peak stays within 10 %
#: of the steady tension on the default plant with Ke 8-24 N/mm (doc/science.md).
SWEEP_RAMP_RATE = 0.2
#: Slack take-up before the first step (fraction of full duty): free-running through the
#: slack at a step's duty, the spool hits the taut tendon at speed (~275 kg reflected at
#: the tendon) and the impact alone doubled the first steps' tension. At 0.03 the spool
#: reels in at ~20 mm/s and goes taut at a few tens of newtons.
TAKE_UP_DUTY = 0.03
#: The take-up lasts at least TAKE_UP_TIME[0] and at most TAKE_UP_TIME[1] (s); it ends
#: early once the tendon reads at least TAKE_UP_TAUT (N) steadily.
TAKE_UP_TIME = (1.0, 8.0)
TAKE_UP_TAUT = 2.0
#: A step's predicted peak is its predicted steady tension times the worst peak-to-steady
#: ratio seen so far plus 0.1, and at least SWEEP_PEAK_MARGIN times it.
SWEEP_PEAK_MARGIN = 1.2
#: A running step is cut (duty to 0 at once) when the tension reaches this fraction of
#: max_tension: open loop, nothing else would bring it down before the loop's own limit.
SWEEP_CUT = 0.95


def sweep_step_time(duty: float, hold: float) -> float:
    """How long one step of the node's sweep takes (s): ramp up, hold, ramp down, rest."""
    return hold + 2.0 * duty / SWEEP_RAMP_RATE + min(hold, 1.0)


def sweep_time(duties: Sequence[float], hold: float) -> float:
    """Longest time the node's whole sweep takes (s): the take-up, then every step."""
    return TAKE_UP_TIME[1] + sum(sweep_step_time(d, hold) for d in duties)


def take_up_duty(duties: Sequence[float]) -> float:
    """Duty of the slack take-up before a sweep of `duties`: below the smallest step."""
    return min(TAKE_UP_DUTY, 0.5 * min(duties))


class SweepGuard:
    """Keeps an open-loop sweep below `max_tension`, from what it has measured so far.

    Before each step, `refusal(duty)` predicts the step's steady tension by extrapolating
    the steps measured so far (the steeper of the least-squares slope and the last
    segment's; before any step, the take-up point and the prior slope 1 / `kff`), and its
    peak with the worst ringing seen; a step whose predicted peak exceeds `max_tension`
    is not run. While a step runs, a measured tension at `cut_level` or above cuts it.
    """

    def __init__(self, max_tension: float, prior_slope: float) -> None:
        if not (math.isfinite(max_tension) and max_tension > 0.0):
            raise ValueError(f'max_tension {max_tension!r} must be positive')
        if not (math.isfinite(prior_slope) and prior_slope > 0.0):
            raise ValueError(f'prior_slope {prior_slope!r} must be positive')
        self.max_tension = float(max_tension)
        self.prior_slope = float(prior_slope)
        self.cut_level = SWEEP_CUT * self.max_tension
        self.base: Optional[Tuple[float, float]] = None
        self.duties: List[float] = []
        self.tensions: List[float] = []
        self.peaks: List[float] = []

    def take_up(self, duty: float, steady: float) -> None:
        """Record the take-up's duty and steady tension (N)."""
        self.base = (float(duty), max(float(steady), 0.0))

    def add(self, duty: float, steady: float, peak: float) -> None:
        """Record one completed step: its duty, steady tension and peak tension (N)."""
        self.duties.append(float(duty))
        self.tensions.append(float(steady))
        self.peaks.append(float(peak))

    def ringing(self) -> float:
        """Peak-to-steady ratio assumed for the next step (-)."""
        seen = [p / f for p, f in zip(self.peaks, self.tensions) if f > 1.0]
        return max([SWEEP_PEAK_MARGIN] + [r + 0.1 for r in seen])

    def predicted_steady(self, duty: float) -> float:
        """Steady tension expected at `duty` (N), extrapolated from what was measured."""
        if not self.duties:
            d0, f0 = self.base if self.base is not None else (0.0, 0.0)
            return f0 + self.prior_slope * max(duty - d0, 0.0)
        d = list(self.duties)
        f = list(self.tensions)
        if self.base is not None and self.base[1] >= TAKE_UP_TAUT:
            d.insert(0, self.base[0])
            f.insert(0, self.base[1])
        if len(d) < 2:
            return f[-1] + self.prior_slope * (duty - d[-1])
        slope = float(np.polyfit(d, f, 1)[0])
        last = (f[-1] - f[-2]) / (d[-1] - d[-2]) if d[-1] != d[-2] else slope
        return f[-1] + max(slope, last, 0.0) * (duty - d[-1])

    def predicted_peak(self, duty: float) -> float:
        """Peak tension expected while a step to `duty` runs (N)."""
        return self.predicted_steady(duty) * self.ringing()

    def refusal(self, duty: float) -> Optional[str]:
        """Why a step to `duty` must not run, or None if it may."""
        peak = self.predicted_peak(duty)
        if peak > self.max_tension:
            return (f'duty {duty:g} would peak near {peak:.0f} N, above max_tension '
                    f'{self.max_tension:g} N ({self._basis(duty)})')
        return None

    def _basis(self, duty: float) -> str:
        """What a prediction rests on, for the operator who reads a refusal."""
        ring = self.ringing()
        why = f'steady {self.predicted_steady(duty):.0f} N x ringing {ring:.2f}'
        seen = [(p / f, d, p, f) for d, p, f in zip(self.duties, self.peaks, self.tensions)
                if f > 1.0]
        if seen and max(seen)[0] + 0.1 >= ring:
            _, d, p, f = max(seen)
            why += f', from the peak {p:.1f} N over steady {f:.1f} N at duty {d:g}'
        return why


#: What a fit needs before its kff may be adopted: this many steps ...
MIN_FIT_POINTS = 3
#: ... whose steady tensions span at least this much (N) ...
MIN_FIT_SPAN = 50.0
#: ... and a line whose intercept, the tension at zero duty, is within this fraction of
#: the largest steady tension. A larger one is a dead band (or an offset) that a pure-slope
#: feedforward cannot represent: 1 / slope would then be wrong at every tension.
MAX_INTERCEPT_FRACTION = 0.1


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
    residuals: Tuple[float, ...] = ()
    """Measured minus fitted steady tension of each step (N)."""

    @property
    def rms_residual(self) -> float:
        """Root mean square of the residuals (N)."""
        r = np.asarray(self.residuals, dtype=float)
        return float(np.sqrt(np.mean(r ** 2))) if r.size else float('nan')

    def refusal(self, min_r_squared: float = 0.99) -> Optional[str]:
        """Why this fit's kff must not be adopted, or None if it may."""
        n = len(set(self.duties))
        if n < MIN_FIT_POINTS:
            return f'{n} distinct duties: a fit needs at least {MIN_FIT_POINTS}'
        span = float(np.ptp(self.tensions))
        if span < MIN_FIT_SPAN:
            return (f'the steady tensions span {span:.1f} N: a fit needs at least '
                    f'{MIN_FIT_SPAN:g} N')
        if not (self.slope > 0.0 and np.isfinite(self.kff)):
            return f'the tension does not rise with duty (slope {self.slope:.3g} N)'
        top = float(np.max(np.abs(self.tensions)))
        if abs(self.intercept) > MAX_INTERCEPT_FRACTION * top:
            return (f'intercept {self.intercept:.1f} N is more than '
                    f'{MAX_INTERCEPT_FRACTION:.0%} of the largest steady tension '
                    f'{top:.0f} N: a dead band or an offset (tare the load cell?)')
        if not self.r_squared >= min_r_squared:
            return f'R^2 {self.r_squared:.4f} is below {min_r_squared:g}'
        return None

    def good(self, min_r_squared: float = 0.99) -> bool:
        """Tell whether the fit may be adopted (`refusal` says why not)."""
        return self.refusal(min_r_squared) is None

    def summary(self) -> str:
        """The fit in one line: kff, slope, intercept, R^2 and residuals."""
        return (f'kff = {self.kff:.6g} (slope {self.slope:.1f} N, intercept '
                f'{self.intercept:.1f} N, R^2 = {self.r_squared:.4f}, residuals RMS '
                f'{self.rms_residual:.2f} N, max {np.max(np.abs(self.residuals)):.2f} N)')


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
    """Least-squares line through (duty, steady tension); Kff = 1 / slope.

    Raises ValueError when no line can be drawn (fewer than two distinct duties, or a
    value that is not finite); `FeedforwardFit.refusal` judges whether it may be adopted.
    """
    d = np.asarray(duties, dtype=float).ravel()
    f = np.asarray(steady_tensions, dtype=float).ravel()
    if d.shape != f.shape:
        raise ValueError('duties and steady_tensions differ in length')
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(f))):
        raise ValueError('duties and steady_tensions must be finite')
    if d.size < 2 or np.ptp(d) <= 0.0:
        raise ValueError('need at least two distinct duties')
    slope, intercept = np.polyfit(d, f, 1)
    resid = f - (slope * d + intercept)
    ss_tot = float(np.sum((f - f.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid ** 2)) / ss_tot if ss_tot > 0.0 else 0.0
    kff = 1.0 / slope if slope > 0.0 else float('nan')
    return FeedforwardFit(kff=float(kff), slope=float(slope), intercept=float(intercept),
                          r_squared=r2, duties=tuple(map(float, d)),
                          tensions=tuple(map(float, f)), residuals=tuple(map(float, resid)))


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

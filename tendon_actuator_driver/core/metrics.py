"""Step-response metrics for any sampled series: simulated runs and recorded bags alike.

Definitions follow the paper (section 4.4): the rise time runs from 10 % to 90 % of the
step from the initial to the steady-state value; the steady-state value is the mean over
a window after the step (the paper: step at 2 s, mean over 4.5-5.0 s, i.e. 2.5-3.0 s after
the step); the steady-state error is relative to the setpoint. Crossing times are
interpolated linearly between samples, so they do not depend on the sample grid.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import List, Optional, Tuple

import numpy as np


@dataclass(frozen=True)
class StepMetrics:
    """How one step response went; times in s, fractions as fractions (not %)."""

    setpoint: float
    """Setpoint after the step (N)."""
    start_time: float
    """Time of the step (s)."""
    initial: float
    """Value before the step (N)."""
    steady_state: float
    """Mean value over the steady window (N)."""
    steady_state_error: float
    """|steady_state - setpoint| / |setpoint| (fraction)."""
    rise_time: float
    """From 10 % to 90 % of the step initial -> steady_state (s); NaN if not reached."""
    delay: float
    """From the step to the 10 % crossing (s); NaN if not reached."""
    overshoot: float
    """Peak beyond steady_state as a fraction of the step size (0 if none)."""
    peak: float
    """Extreme value in the step's direction between the step and t_end (N)."""
    settling_time: float
    """From the step until the value stays within the band of steady_state (s)."""
    settling_band: float
    """Band used for settling_time (fraction of the step size)."""


def _crossing(t: np.ndarray, y: np.ndarray, level: float, rising: bool) -> float:
    """First time y reaches `level` (interpolated); NaN if never."""
    hit = y >= level if rising else y <= level
    idx = np.flatnonzero(hit)
    if idx.size == 0:
        return math.nan
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    y0, y1 = y[k - 1], y[k]
    frac = (level - y0) / (y1 - y0) if y1 != y0 else 1.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def _smooth(t: np.ndarray, y: np.ndarray, width: float) -> np.ndarray:
    if width <= 0.0 or y.size < 3:
        return y
    dt = float(np.median(np.diff(t)))
    k = int(round(width / dt)) if dt > 0 else 1
    if k < 2:
        return y
    kernel = np.ones(k) / k
    pad = np.concatenate((np.full(k // 2, y[0]), y, np.full(k - 1 - k // 2, y[-1])))
    return np.convolve(pad, kernel, mode='valid')


def step_metrics(
    t: np.ndarray,
    y: np.ndarray,
    setpoint: float,
    t_step: float,
    t_end: Optional[float] = None,
    steady_window: Tuple[float, float] = (2.5, 3.0),
    initial: Optional[float] = None,
    settling_band: float = 0.05,
    smooth: float = 0.0,
) -> StepMetrics:
    """Metrics of the response `y(t)` to a step to `setpoint` at `t_step`.

    steady_window is relative to the step. `initial` is the value before the step (by
    default the mean over the 0.1 s before it, or the first sample). `t_end` bounds the
    response (default: end of series). `smooth` (s) applies a centred moving average first,
    for noisy recorded signals; 0 leaves the data as is.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.shape != y.shape or t.ndim != 1:
        raise ValueError('t and y must be 1-D arrays of equal length')
    y = _smooth(t, y, smooth)
    t_end = float(t[-1]) if t_end is None else float(t_end)
    if initial is None:
        before = (t >= t_step - 0.1) & (t < t_step)
        initial = float(np.mean(y[before])) if before.any() else float(y[0])
    w0, w1 = steady_window
    sel = (t >= t_step + w0) & (t <= min(t_step + w1, t_end))
    if not sel.any():
        raise ValueError(f'no samples in the steady window {t_step + w0}..{t_step + w1} s')
    ss = float(np.mean(y[sel]))
    err = abs(ss - setpoint) / abs(setpoint) if setpoint != 0 else abs(ss - setpoint)
    span = ss - initial
    resp = (t >= t_step) & (t <= t_end)
    tr, yr = t[resp], y[resp]
    nan = math.nan
    if span == 0.0 or tr.size == 0:
        return StepMetrics(float(setpoint), float(t_step), initial, ss, err, nan, nan, 0.0,
                           ss, nan, settling_band)
    up = span > 0
    t10 = _crossing(tr, yr, initial + 0.1 * span, up)
    t90 = _crossing(tr, yr, initial + 0.9 * span, up)
    peak = float(yr.max() if up else yr.min())
    overshoot = max(0.0, (peak - ss) / span)
    outside = np.flatnonzero(np.abs(yr - ss) > settling_band * abs(span))
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] + 1 < tr.size:
        settle = float(tr[outside[-1] + 1] - t_step)
    else:
        settle = nan
    return StepMetrics(
        setpoint=float(setpoint), start_time=float(t_step), initial=initial,
        steady_state=ss, steady_state_error=err, rise_time=t90 - t10,
        delay=t10 - t_step, overshoot=overshoot, peak=peak, settling_time=settle,
        settling_band=settling_band)


def find_steps(
    t: np.ndarray,
    setpoint: np.ndarray,
    min_change: float = 1.0,
    merge: float = 0.05,
) -> List[Tuple[float, float, float]]:
    """Setpoint steps in a series: a list of (t_step, value, t_end).

    Changes of the setpoint closer together than `merge` (s) form one step (a
    rate-limited ramp, a burst of commands) that starts at the first change and settles
    on the last value; a step counts when its net change exceeds `min_change`. t_end is
    the time of the next step, or the end of the series.
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(setpoint, dtype=float)
    if t.shape != r.shape or t.ndim != 1:
        raise ValueError('t and setpoint must be 1-D arrays of equal length')
    if t.size < 2:
        return []
    moves = np.flatnonzero(np.diff(r) != 0.0) + 1
    groups: List[Tuple[int, int]] = []
    for k in moves:
        if groups and t[k] - t[groups[-1][1]] <= merge:
            groups[-1] = (groups[-1][0], int(k))
        else:
            groups.append((int(k), int(k)))
    groups = [(a, b) for a, b in groups if abs(r[b] - r[a - 1]) > min_change]
    steps = []
    for j, (a, b) in enumerate(groups):
        t_end = float(t[groups[j + 1][0]]) if j + 1 < len(groups) else float(t[-1])
        steps.append((float(t[a]), float(r[b]), t_end))
    return steps

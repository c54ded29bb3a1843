"""Feedforward PID tension controller (paper section 3.2), batched over actuators.

    u = Kp*e + I + D + Kff*r - Kv*v,    e = r - y,    dI/dt = Ki*e

With `adapt_ff` 1, Kff is the calibrated value times an online estimate (core/adaptation.py,
bounded by `adapt_range` and `adapt_rate`), each change of which the integral gives up, so
the output stays continuous; `kff_used` is the feedforward in effect.

r: tension setpoint (N), y: measured tension (N), v: tendon velocity (m/s, positive when
reeling in), u: duty (signed fraction). The paper's controller is the first four terms;
`kv` adds damping on the spool's velocity from the Hall angle (0 leaves the paper's law).

* D acts on the measurement, -Kd * dy/dt, through a first-order filter of time constant
  `d_filter`: it equals Kd * de/dt while the setpoint holds, and a setpoint step causes no
  derivative kick.
* The integral is held in duty units, so changing Ki does not bump the output; it is
  clamped to +-`i_limit`, frozen while the output saturates in the error's direction
  (anti-windup), and softly separated: its rate is Ki*e / (1 + (e/i_band)^2), full for
  small errors and falling off as i_band^2/e for large ones, so it barely winds up while
  the tendon takes up slack yet never stops for a residual error larger than i_band.
* Disabled actuators get exactly 0 and their state is cleared; on the enable edge the
  derivative filter starts from the current measurement (no kick from stale memory) and
  the integral from zero, or from the value that makes the first output equal `track`.
* `set_gains` is bumpless: the integral absorbs the change of the other terms (and of
  its own clamp), so the next output equals the last one for unchanged inputs. What the
  clamp cannot take goes into a transfer term that fades with time constant
  TRANSFER_TAU, so even a large change of `kff` or `i_limit` reaches the duty gradually.
  The output is the sum of the terms and `transfer`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import Optional, Sequence, Union

import numpy as np

from .adaptation import FeedforwardAdapter


@dataclass
class ControllerGains:
    """Gains of one actuator's tension controller."""

    kp: float = 0.0
    """Proportional gain (duty per N)."""
    ki: float = 0.0
    """Integral gain (duty per N s)."""
    kd: float = 0.0
    """Derivative gain on the measured tension (duty s per N)."""
    kff: float = 0.0
    """Feedforward gain (duty per N of setpoint): the inverse slope of Fig. 11."""
    kv: float = 0.0
    """Velocity damping on the tendon velocity (duty per m/s); 0: none."""
    d_filter: float = 0.01
    """Time constant of the derivative's low-pass filter (s)."""
    i_limit: float = 0.3
    """Clamp of the integral's contribution (duty)."""
    i_band: float = math.inf
    """Soft integral separation (N): rate Ki*e / (1 + (e/i_band)^2); inf: plain integral."""
    i_band_rel: float = 0.0
    """Part of the separation band that scales with the setpoint (fraction of |r|): the
    band is i_band + i_band_rel * |r|, so the integral runs at full rate on the few per
    cent of error a wrong kff leaves at any tension, and still not while the tendon
    takes up slack or the tension rises (errors near r). 0: the band is i_band alone."""
    adapt_ff: float = 0.0
    """1: adapt the feedforward online (core/adaptation.py), kff is then the calibrated
    value the estimate starts from and is bounded around; 0: kff as given."""
    adapt_range: float = 0.5
    """Bound of the adapted feedforward: within kff * (1 +- adapt_range) (fraction)."""
    adapt_rate: float = 0.1
    """Largest rate of change of the adapted feedforward (fraction of kff per second)."""


#: The paper's PID as our simulated bench reproduces it (doc/science.md): Kp*465 N/duty
#: ~ 2.4 and a modest integral, so a few percent of error are still decaying 2.5-3 s after
#: the step, and a derivative on the filtered load cell that damps the 1.3 Hz mode.
PAPER_PID = ControllerGains(kp=0.0052, ki=0.0045, kd=0.00095, kff=0.0, kv=0.0,
                            d_filter=0.005, i_limit=1.0)
#: The same feedback plus the feedforward of the open-loop fit (section 4.4, Fig. 11):
#: 1/465 duty per N is what the default plant's 8-48 % sweep from slack gives.
PAPER_FF_PID = ControllerGains(kp=0.0052, ki=0.0045, kd=0.00095, kff=1.0 / 465.0, kv=0.0,
                               d_filter=0.005, i_limit=1.0)
#: Ours, the node's default: feedforward adapted online (core/adaptation.py), tension
#: feedback, velocity damping on the Hall angle's tendon velocity for a near-critically
#: damped mode, and a softly separated, clamped integral for the friction's residual.
#: Chosen by `robustness --grid` (doc/science.md, section 2) for the whole table.
TUNED = ControllerGains(kp=0.02, ki=0.04, kd=0.0, kff=1.0 / 465.0, kv=19.0,
                        d_filter=0.01, i_limit=0.3, i_band=3.0, adapt_ff=1.0)

GAIN_NAMES = tuple(f.name for f in fields(ControllerGains))
"""The field names of ControllerGains."""
_GAIN_NAMES = GAIN_NAMES
#: Time constant (s) over which the part of a gain change the integral cannot absorb
#: fades into the output: 0.3 duty then moves the duty by < 0.001 per 1 ms cycle.
TRANSFER_TAU = 0.5
#: The feedforward estimate is updated every this many steps, over their time.
ADAPT_EVERY = 10


def _check_gains(values: dict) -> None:
    for name, value in values.items():
        v = float(value)
        if math.isnan(v) or v < 0.0:
            raise ValueError(f'{name} must be a non-negative number, got {value}')
        if name in ('i_band', 'duty_limit') and v == 0.0:
            raise ValueError(f'{name} must be positive, got {value}')
        if name != 'i_band' and math.isinf(v):
            raise ValueError(f'{name} must be finite, got {value}')
        if name == 'adapt_ff' and v not in (0.0, 1.0):
            raise ValueError(f'adapt_ff must be 0 or 1, got {value}')
        if name == 'adapt_range' and v >= 1.0:
            raise ValueError(f'adapt_range must be below 1, got {value}')


class TensionController:
    """Feedforward PID for a batch of `n` actuators, all state held as arrays."""

    def __init__(
        self,
        n: int,
        gains: Union[ControllerGains, Sequence[ControllerGains]] = TUNED,
        duty_limit: Union[float, np.ndarray] = 1.0,
    ) -> None:
        if n < 1:
            raise ValueError(f'n must be at least 1, got {n}')
        self.n = int(n)
        glist = [gains] * n if isinstance(gains, ControllerGains) else list(gains)
        if len(glist) != n:
            raise ValueError(f'got {len(glist)} ControllerGains for {n} actuators')
        for g in glist:
            _check_gains({name: getattr(g, name) for name in _GAIN_NAMES})
        for name in _GAIN_NAMES:
            setattr(self, name, np.array([float(getattr(g, name)) for g in glist]))
        self.duty_limit = np.broadcast_to(np.asarray(duty_limit, dtype=float),
                                          (n,)).copy()
        if not np.all(self.duty_limit > 0.0):
            raise ValueError(f'duty_limit must be positive, got {duty_limit}')
        z = np.zeros(n)
        self.p_term = z.copy()
        self.i_term = z.copy()
        self.d_term = z.copy()
        self.ff_term = z.copy()
        self.damping_term = z.copy()
        self.output = z.copy()
        self.transfer = z.copy()
        self._raw = z.copy()  # the output before the duty limit
        """Bumpless-transfer duty left over from gain changes; fades with TRANSFER_TAU."""
        self._y_prev = z.copy()
        self._deriv = z.copy()            # filtered -dy/dt (N/s)
        self._enabled = np.zeros(n, dtype=bool)
        self._last_e = z.copy()
        self._last_r = z.copy()
        self._last_v = z.copy()
        self._dt = None
        self._one = np.ones(n)
        self.adapter = FeedforwardAdapter(n)
        """The online feedforward estimate (used where adapt_ff is 1)."""
        self._adapt_count = 0
        self._derive()

    def _derive(self) -> None:
        """Arrays derived from the gains, computed when they change, not every step."""
        self._neg_kv = -self.kv
        self._neg_duty_limit = -self.duty_limit
        self._neg_i_limit = -self.i_limit
        # The separation band's setpoint part, skipped when no actuator has one.
        self._band_rel = bool(np.any(self.i_band_rel != 0.0))
        self._adapt_on = self.adapt_ff != 0.0
        self._adapting = bool(np.any(self._adapt_on))
        self.adapter.ratio = np.clip(np.where(self.adapt_ff != 0.0, self.adapter.ratio, 1.0),
                                     1.0 - self.adapt_range, 1.0 + self.adapt_range)
        self._dt = None  # and those that depend on dt too, at the next update

    def _derive_dt(self, dt: float) -> None:
        self._dt = dt
        self._tau_dt = self.d_filter + dt
        self._ki_dt = self.ki * dt
        # As arrays: a Python float operand costs numpy a conversion on every call.
        self._transfer_keep = np.full(self.n, math.exp(-dt / TRANSFER_TAU))

    def gains(self, index: int) -> ControllerGains:
        """Return the gains of actuator `index`."""
        return ControllerGains(**{name: float(getattr(self, name)[index])
                                  for name in _GAIN_NAMES})

    def set_gains(self, index: int, **changes: float) -> None:
        """Change actuator `index`'s gains (names of ControllerGains); bumpless."""
        unknown = set(changes) - set(_GAIN_NAMES) - {'duty_limit'}
        if unknown:
            raise ValueError(f"unknown gain(s): {', '.join(sorted(unknown))}")
        _check_gains(changes)
        j = int(index)
        if 'duty_limit' in changes and self._enabled[j]:
            # The output is what was sent, clamped to the old limit: keep it there under a
            # new limit too, and let the transfer term fade the difference in.
            # Through the transfer term the unclamped output becomes what was sent (under
            # the new limit), however far beyond either limit it was.
            old, new = self.duty_limit[j], float(changes['duty_limit'])
            sent = min(max(self._raw[j], -old), old)
            self.transfer[j] += min(max(sent, -new), new) - self._raw[j]
        before = (self.kp[j] * self._last_e[j] + self.kff_used[j] * self._last_r[j]
                  - self.kv[j] * self._last_v[j] + self.kd[j] * self._deriv[j])
        if 'kff' in changes and float(changes['kff']) != self.kff[j]:
            self.adapter.seed(j)  # a new calibration: the estimate starts from it
        for name, value in changes.items():
            getattr(self, name)[j] = float(value)
        self._derive()
        after = (self.kp[j] * self._last_e[j] + self.kff_used[j] * self._last_r[j]
                 - self.kv[j] * self._last_v[j] + self.kd[j] * self._deriv[j])
        if self._enabled[j]:
            lim = self.i_limit[j]
            held = self.i_term[j] + before - after
            self.i_term[j] = min(max(held, -lim), lim)
            self.transfer[j] += held - self.i_term[j]

    @property
    def kff_used(self) -> np.ndarray:
        """The feedforward in use (duty per N): kff, times the estimate where adapting."""
        return self.kff * self.adapter.ratio if self._adapting else self.kff

    def update(
        self,
        setpoint: np.ndarray,
        measured: np.ndarray,
        velocity: np.ndarray,
        enabled: np.ndarray,
        dt: float,
        track: Optional[np.ndarray] = None,
    ) -> np.ndarray:
        """One control step of length `dt` (s); returns the duty per actuator.

        The duty is saturated to +-duty_limit and exactly 0 where not `enabled`. `track`
        (optional) is the duty each actuator was getting before it was enabled: on the
        enable edge the integral starts where the output continues from it (within the
        integral's clamp). The term attributes hold this step's contributions, 0 where
        not enabled.
        """
        r = np.asarray(setpoint, dtype=float)
        y = np.asarray(measured, dtype=float)
        v = np.asarray(velocity, dtype=float)
        en = np.asarray(enabled, dtype=bool)
        if dt != self._dt:
            self._derive_dt(dt)
        # At a few actuators numpy's cost is per call, not per element: the law below is
        # as few calls as it allows, with what depends only on gains and dt derived when
        # they change (_derive), count_nonzero for any() (a quarter of its cost), and no
        # operation reordered (the results are the same to the last bit).
        rising = en > self._enabled   # enabled now, not before
        any_rising = np.count_nonzero(rising) > 0
        if any_rising:
            self._y_prev[rising] = y[rising]
            self._deriv[rising] = 0.0
            self.i_term[rising] = 0.0
            self.transfer[rising] = 0.0
        e = r - y
        # Filtered derivative of -y (backward Euler of Kd s / (1 + tau s)): no kick.
        deriv = self.d_filter * self._deriv
        deriv -= y - self._y_prev
        deriv /= self._tau_dt
        self._deriv = deriv
        self._y_prev = y.copy()
        self.p_term = self.kp * e
        self.ff_term = self.kff * self.adapter.ratio * r if self._adapting else self.kff * r
        self.d_term = self.kd * deriv
        self.damping_term = self._neg_kv * v
        rest = self.p_term + self.ff_term
        rest += self.d_term
        rest += self.damping_term
        lim = self.duty_limit
        if any_rising:
            if track is not None:
                want = np.asarray(track, dtype=float) - rest
                self.i_term[rising] = want[rising]
        # Anti-windup: integrate unless the output saturates in the error's direction,
        # u >= lim with e > 0 or u <= -lim with e < 0, that is sign(e) * u >= lim (lim > 0).
        self.transfer = self.transfer * self._transfer_keep
        rest += self.transfer
        i_old = self.i_term
        windup = np.sign(e) * (rest + i_old) >= lim
        # Soft integral separation: the rate falls off as (i_band / e)^2 for large errors.
        band = self.i_band + self.i_band_rel * np.abs(r) if self._band_rel else self.i_band
        q = e / band
        q *= q
        q += self._one
        grow = self._ki_dt * e
        grow /= q
        grow[windup] = 0.0
        grow += i_old
        self.i_term = np.minimum(np.maximum(grow, self._neg_i_limit, out=grow), self.i_limit,
                                 out=grow)
        self._raw = rest + self.i_term
        u = np.minimum(np.maximum(self._raw, self._neg_duty_limit), lim)
        if self._adapting:
            self._adapt(r, y, en, np.abs(self._raw) > lim, dt)
        if np.count_nonzero(en) < self.n:
            off = ~en
            u[off] = 0.0
            for arr in (self.i_term, self.transfer, self._raw, self._deriv, self.p_term,
                        self.ff_term, self.d_term, self.damping_term):
                arr[off] = 0.0
        self._enabled = en.copy()
        self._last_e = e
        self._last_r = r.copy()
        self._last_v = v.copy()
        self.output = u
        return u.copy()

    def _adapt(self, r: np.ndarray, y: np.ndarray, en: np.ndarray, saturated: np.ndarray,
               dt: float) -> None:
        """Update the feedforward estimate; the integral gives up what the feedforward takes.

        The change of the feedforward term comes out of the integral (what its clamp cannot
        take, out of the transfer term), so the output is continuous.
        """
        # Every ADAPT_EVERY steps (over their time): the estimate moves slowly, and its
        # ~35 numpy calls would otherwise double the cost of a step.
        self._adapt_count += 1
        if self._adapt_count < ADAPT_EVERY:
            return
        self._adapt_count = 0
        x = self.kff * r
        target = self.ff_term + self.i_term
        target += self.p_term
        delta = self.adapter.update(x, target, r, y, en & self._adapt_on, saturated,
                                    self.adapt_range, self.adapt_rate, dt * ADAPT_EVERY)
        if np.count_nonzero(delta):
            held = self.i_term - delta * x
            self.i_term = np.minimum(np.maximum(held, self._neg_i_limit), self.i_limit)
            self.transfer += held - self.i_term

    def reset(self, mask: Optional[np.ndarray] = None) -> None:
        """Clear the state of the actuators in `mask` (all when None); gains are kept."""
        sel = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        for arr in (self.p_term, self.i_term, self.transfer, self._raw, self.d_term, self.ff_term,
                    self.damping_term, self.output, self._y_prev, self._deriv, self._last_e,
                    self._last_r, self._last_v):
            arr[sel] = 0.0
        self._enabled[sel] = False

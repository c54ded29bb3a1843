"""Online estimate of the feedforward slope (duty per N), batched over actuators.

The feedforward `kff * r` is right only on the bench it was calibrated on: a driver whose
gain drifts, a spool whose radius grows, a motor that warms all change the duty a tension
needs, and the integral then carries the difference, slowly (it is softly separated) and
only for the setpoint at hand. `FeedforwardAdapter` estimates, while an actuator holds a
tension, the ratio rho of the duty the loop settled on to the calibrated feedforward,

    h = kff_cal * rho * r + I + P        (the output less its transient terms)
    h ~ rho_true * (kff_cal * r)         (quasi-steady: the integral holds the rest)

by scalar recursive least squares with exponential forgetting (time constant
`FORGET_TIME`), the regressor x = kff_cal * r and the target z = h. The controller then
uses `kff_cal * rho` as its feedforward and takes each change of it out of the integral,
so the output does not move: the integral's work is handed to the feedforward, and the
next step starts from the right duty.

Bounded: rho stays within 1 +- `adapt_range` and moves at most `adapt_rate` per second.
Frozen (no update, estimate held) unless the actuator is in closed-loop tension control
with a setpoint of at least MIN_SETPOINT, taut (the measured tension above TAUT_SHARE of
the setpoint), not saturated, and quasi-steady (error within STEADY_BAND N plus
STEADY_SHARE of the setpoint); the host's procedures (pretension, the calibration sweep,
tare) drive in duty mode, where the controller is not closing, so they freeze it too.
`confidence` is 1 - P (P: the RLS covariance of rho, 1 at the start): 0 before any
update, near 1 after a few forgetting times of steady tension.
"""

from __future__ import annotations

import math

import numpy as np

#: Forgetting time constant of the least squares (s): data older than this weigh 1/e.
FORGET_TIME = 2.0
#: Smallest setpoint the estimate learns at (N): the friction's dead band dominates below.
MIN_SETPOINT = 20.0
#: The tendon counts as taut when the measured tension exceeds this share of the setpoint.
TAUT_SHARE = 0.5
#: Quasi-steady: |error| below STEADY_BAND + STEADY_SHARE * setpoint (N).
STEADY_BAND = 2.0
STEADY_SHARE = 0.03
#: Covariance at the start and after a reseed (rho's variance, dimensionless).
P_START = 1.0


class FeedforwardAdapter:
    """RLS estimate of the feedforward ratio rho = kff_true / kff_cal for `n` actuators."""

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self.ratio = np.ones(self.n)
        """Current estimate of rho (the feedforward used is kff_cal * ratio)."""
        self.p = np.full(self.n, P_START)
        """RLS covariance of rho."""
        self.frozen = np.ones(self.n, dtype=bool)
        """True where the last step did not update the estimate."""
        self._dt = None

    @property
    def confidence(self) -> np.ndarray:
        """1 - covariance, in [0, 1]: 0 before any update."""
        return np.clip(1.0 - self.p / P_START, 0.0, 1.0)

    def seed(self, index: int) -> None:
        """Restart actuator `index` from its calibrated value (rho = 1, no confidence)."""
        self.ratio[index] = 1.0
        self.p[index] = P_START

    def update(self, regressor: np.ndarray, target: np.ndarray, setpoint: np.ndarray,
               measured: np.ndarray, active: np.ndarray, saturated: np.ndarray,
               adapt_range: np.ndarray, adapt_rate: np.ndarray, dt: float) -> np.ndarray:
        """One step of length `dt` (s); returns the change of rho (0 where frozen).

        `regressor`: kff_cal * r (duty); `target`: the output less its transient terms
        (duty); `active`: adaptation on and the actuator closing the loop; `saturated`:
        the output was clipped this step.
        """
        if dt != self._dt:
            self._dt = dt
            self._lam = math.exp(-dt / FORGET_TIME)
            self._zeros = np.zeros(self.n)
        # At a few actuators numpy's cost is per call: np.minimum/np.maximum for np.clip,
        # masks multiplied in, and the cheap test first (nothing active: nothing to do).
        learn = active > saturated
        if not np.count_nonzero(learn):
            self.frozen = ~learn
            return self._zeros
        r = setpoint
        learn &= r >= MIN_SETPOINT
        learn &= measured > TAUT_SHARE * r
        learn &= np.abs(r - measured) < STEADY_BAND + STEADY_SHARE * r
        learn &= regressor > 0.0
        self.frozen = ~learn
        if not np.count_nonzero(learn):
            return self._zeros
        x = regressor * learn
        px = self.p * x
        gain = px / (self._lam + x * px)
        wanted = self.ratio + gain * (target - self.ratio * x)
        p_new = np.minimum((self.p - gain * px) / self._lam, P_START)
        self.p = np.where(learn, p_new, self.p)
        step = adapt_rate * dt
        moved = np.minimum(np.maximum(wanted, self.ratio - step), self.ratio + step)
        moved = np.minimum(np.maximum(moved, 1.0 - adapt_range), 1.0 + adapt_range)
        delta = (moved - self.ratio) * learn
        self.ratio = self.ratio + delta
        return delta

"""Tendon length observer (paper section 3.3), batched over actuators, and its calibrations.

The Hall sensor reads the spool angle in [0, 2*pi) only. The observer accumulates

    phi_k = phi_{k-1} + dphi_k,

choosing dphi_k as the raw difference shifted by the multiple of 2*pi that brings it
nearest to the motion the current velocity predicts over the time since the last valid
reading. That covers the discontinuity point (DP) crossed in either direction: the
paper's forward case, dphi = phi_s,k + (2*pi - phi_s,k-1), and its mirror image. A reading
that jitters across the DP with noise differs from its predecessor by nearly 2*pi and is
brought back to a small step, so noise at the boundary cannot fake a turn. The rule holds
as long as the spool turns less than half a turn between valid readings beyond what the
velocity predicts (at 1 kHz, any speed below ~3000 rad/s).

Length, with the radius correction Ks linear in the cumulative angle:

    Lt = Lt0 + rs * phi * Ks(phi),    Ks(phi) = 1 + ks_slope * phi.

This form is exact for an effective radius growing linearly as the tendon winds on,
r(phi) = rs + a*phi, with ks_slope = a / (2*rs): the integral of r dphi.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Union

import numpy as np

TWO_PI = 2.0 * math.pi

ArrayOrFloat = Union[float, np.ndarray]


def unwrap_angle(hall_angle: np.ndarray) -> np.ndarray:
    """Cumulative angle (rad) of a single-turn angle series, 0 at its first sample.

    For recorded data: each step is taken as the nearest of its 2*pi aliases.
    """
    a = np.asarray(hall_angle, dtype=float)
    if a.size == 0:
        return a.copy()
    d = np.diff(a)
    d -= TWO_PI * np.rint(d / TWO_PI)
    return np.concatenate(([0.0], np.cumsum(d)))


class LengthObserver:
    """Cumulative spool angle, tendon length and velocity for `n` actuators."""

    def __init__(
        self,
        n: int,
        spool_radius: ArrayOrFloat = 0.004,
        ks_slope: ArrayOrFloat = 0.0,
        initial_length: ArrayOrFloat = 0.0,
        velocity_filter: ArrayOrFloat = 0.005,
    ) -> None:
        if n < 1:
            raise ValueError(f'n must be at least 1, got {n}')
        self.n = int(n)

        def arr(x: ArrayOrFloat) -> np.ndarray:
            return np.broadcast_to(np.asarray(x, dtype=float), (self.n,)).copy()

        self.spool_radius = arr(spool_radius)
        """Nominal spool radius rs (m), per actuator."""
        self.ks_slope = arr(ks_slope)
        """Slope of the radius correction Ks = 1 + ks_slope * phi (1/rad)."""
        self.initial_length = arr(initial_length)
        """Lt0: the length at cumulative angle 0 (m)."""
        self.velocity_filter = arr(velocity_filter)
        """Time constant of the velocity's low-pass filter (s)."""
        z = np.zeros(self.n)
        self.cumulative_angle = z.copy()
        """Cumulative spool angle since the first valid reading (rad)."""
        self.angular_velocity = z.copy()
        """Filtered spool angular velocity (rad/s)."""
        self.initialised = np.zeros(self.n, dtype=bool)
        """True once a valid reading has arrived."""
        self._prev = z.copy()
        self._prev_multi = z.copy()
        self._elapsed = z.copy()
        # Constants as arrays: a Python float operand costs numpy a conversion per call.
        self._two_pi = np.full(self.n, TWO_PI)
        self._tiny = np.full(self.n, 1e-12)

    @property
    def since_reading(self) -> np.ndarray:
        """Time since each actuator's last valid reading, as of the last update (s)."""
        return self._elapsed.copy()

    @property
    def length(self) -> np.ndarray:
        """Observed tendon length Lt (m)."""
        phi = self.cumulative_angle
        return self.initial_length + self.spool_radius * phi * (1.0 + self.ks_slope * phi)

    @property
    def velocity(self) -> np.ndarray:
        """Observed tendon velocity dLt/dt (m/s), positive when reeling in."""
        phi = self.cumulative_angle
        return self.spool_radius * (1.0 + 2.0 * self.ks_slope * phi) * self.angular_velocity

    def update(self, hall_angle: np.ndarray, valid: np.ndarray, dt: float,
               multi_turn: Optional[np.ndarray] = None,
               counted: Optional[np.ndarray] = None) -> None:
        """Take one reading per actuator, `dt` (s) after the previous call.

        Invalid readings are skipped (angle and velocity held); the first valid reading
        of an actuator initialises it at cumulative angle 0. Optional: where `counted`,
        `multi_turn` is the angle a device counted itself, turns included (rad), and the
        step is its exact difference, not unwrapped.
        """
        a = np.asarray(hall_angle, dtype=float)
        ok = np.asarray(valid, dtype=bool)
        self._elapsed += dt
        # Every actuator valid and initialised (the usual step): the masks below select
        # everything, and their np.where (each costs as much as the arithmetic at a few
        # actuators) are skipped; the results are the same.
        steady = np.count_nonzero(ok & self.initialised) == self.n
        if steady:
            first = run = None
        else:
            first = ok > self.initialised    # valid now, not initialised before
            run = ok & self.initialised
        elapsed = self._elapsed
        raw = a - self._prev
        two_pi = self._two_pi
        step = raw - two_pi * np.rint((raw - self.angular_velocity * elapsed) / two_pi)
        if counted is not None and multi_turn is not None:
            exact = np.asarray(counted, dtype=bool) & ok
            if np.count_nonzero(exact):
                m = np.where(exact, np.asarray(multi_turn, dtype=float), 0.0)
                step = np.where(exact & run if run is not None else exact,
                                m - self._prev_multi, step)
                self._prev_multi = np.where(exact, m, self._prev_multi)
        if run is not None:
            step = np.where(run, step, 0.0)
        self.cumulative_angle += step
        # Backward-Euler low-pass of the rate over the time since the last reading.
        tau = self.velocity_filter
        rate = step / np.maximum(elapsed, self._tiny)
        w = self.angular_velocity
        new_w = w + elapsed / (tau + elapsed) * (rate - w)
        if run is None:
            self.angular_velocity = new_w
            self._prev = a.copy()
            self._elapsed = np.zeros(self.n)
            return
        self.angular_velocity = np.where(run, new_w, w)
        self._prev = np.where(ok, a, self._prev)
        self._elapsed = np.where(ok, 0.0, elapsed)
        if first.any():
            self.initialised |= first
            self.cumulative_angle[first] = 0.0
            self.angular_velocity[first] = 0.0

    def set_reference(self, index: int, length: float) -> None:
        """Declare actuator `index`'s length now to be `length` (m); the angle is kept."""
        j = int(index)
        phi = self.cumulative_angle[j]
        self.initial_length[j] = length - self.spool_radius[j] * phi * (
            1.0 + self.ks_slope[j] * phi)

    def reset(self, mask: Optional[np.ndarray] = None) -> None:
        """Forget the angle of the actuators in `mask` (all when None).

        The next valid reading starts them at cumulative angle 0 again; radius, ks_slope
        and initial_length are configuration and are kept.
        """
        sel = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.initialised[sel] = False
        self.cumulative_angle[sel] = 0.0
        self.angular_velocity[sel] = 0.0
        self._prev[sel] = 0.0
        self._elapsed[sel] = 0.0


@dataclass(frozen=True)
class KsFit:
    """Result of `calibrate_ks`."""

    ks_slope: float
    """Slope of Ks(phi) = 1 + ks_slope * phi (1/rad)."""
    spool_radius: float
    """Spool radius rs (m): as given, or fitted when asked."""
    initial_length: float
    """Lt0 (m): as given, or fitted when not given."""
    rms_residual: float
    """RMS of reference minus model over the samples used (m)."""


def calibrate_ks(
    cumulative_angle: np.ndarray,
    reference_length: np.ndarray,
    spool_radius: float = 0.004,
    initial_length: Optional[float] = None,
    fit_radius: bool = False,
) -> KsFit:
    """Fit the radius correction from a run against a reference length (draw-wire).

    Least squares of reference = Lt0 + rs*phi + (rs*ks_slope)*phi**2 over the samples
    given (use only samples where the tendon is taut). Lt0 is fitted when
    `initial_length` is None; rs is fitted too when `fit_radius`, which also absorbs a
    tendon stretch proportional to the length.
    """
    phi = np.asarray(cumulative_angle, dtype=float).ravel()
    ref = np.asarray(reference_length, dtype=float).ravel()
    if phi.shape != ref.shape:
        raise ValueError('cumulative_angle and reference_length differ in length')
    if phi.size < 3 or np.ptp(phi) <= 0.0:
        raise ValueError('need at least 3 samples spanning a range of angles')
    cols = []
    y = ref.copy()
    if initial_length is None:
        cols.append(np.ones_like(phi))
    else:
        y -= initial_length
    if fit_radius:
        cols.append(phi)
    else:
        y -= spool_radius * phi
    cols.append(phi * phi)
    design = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    k = 0
    lt0 = float(initial_length) if initial_length is not None else float(coef[k])
    k += initial_length is None
    rs = float(coef[k]) if fit_radius else float(spool_radius)
    k += fit_radius
    ks = float(coef[k]) / rs
    model = lt0 + rs * phi * (1.0 + ks * phi)
    rms = float(np.sqrt(np.mean((ref - model) ** 2)))
    return KsFit(ks_slope=ks, spool_radius=rs, initial_length=lt0, rms_residual=rms)


def calibrate_initial_length(
    cumulative_angle: np.ndarray,
    reference_length: np.ndarray,
    spool_radius: float = 0.004,
    ks_slope: float = 0.0,
) -> float:
    """Lt0 that best matches a reference length (m), radius model fixed (least squares).

    With a single sample this is the length at a reference mark.
    """
    phi = np.asarray(cumulative_angle, dtype=float).ravel()
    ref = np.asarray(reference_length, dtype=float).ravel()
    if phi.shape != ref.shape or phi.size == 0:
        raise ValueError('need matching, non-empty angle and reference series')
    return float(np.mean(ref - spool_radius * phi * (1.0 + ks_slope * phi)))

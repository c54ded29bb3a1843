"""Plant model of the tendon actuator on the paper's spring bench, batched over actuators.

The six equations of the paper's section 3.1 (SPEC.md, "Plant model"), in motor-shaft
coordinates, with the bench departures the paper names (section 4.4) added on top:

1. driver current lag            tau_m * di/dt + i = Ki * u        (u: duty, the command)
2. motor torque                  Tm = Kt * i
3. motor speed                   Im * dw/dt = Tm - Tl
4. gearbox                       Tg = (Tl - Ig * dw/dt) * eta_g * i_g
5. spool                         Ft = Tg / r
6. spring load                   Ft = Ke * Lt

Eliminating the gearbox input torque Tl between 3 and 4 gives one equation of motion,

    (Im + Ig) * dw/dt = Kt * i - Ft * r / (eta_g * i_g) - friction,

and the spool turns at w / i_g. Departures, each a field of `PlantParams` with its value
and reason:

* slack: the tendon is taut only once the spool has reeled in `slack` (random per run);
  before that the motor spins against friction and inertia alone.
* tendon and structure compliance in series with the bench spring, and a little
  structural damping, acting only while the tendon is taut.
* tendon creep above `creep_threshold` (Kelvin-Voigt element: recoverable, bounded).
* friction: viscous and Coulomb at the motor shaft, plus routing friction on the guide
  pulley proportional to the tendon's torque (capstan-like).
* the effective spool radius grows linearly with the angle wound on,
  r(phi) = r0 + a * phi, so the tendon reeled in is L(phi) = r0 * phi + a * phi**2 / 2.
* the current-mode driver cannot hold its current once back-EMF uses up the supply
  voltage (matters only while the spool free-runs in the slack region).
* sensors: load-cell gain, offset, per-run offset drift and noise; a single-turn Hall
  angle with quantisation and noise; current noise; a common sensor latency.

Integration, at the control period dt (1 ms by default): the current lag is solved
exactly for a duty held over the step, and the motor torque uses the current averaged over
the step; the mechanics advance by semi-implicit (symplectic) Euler, with viscous
friction implicit and Coulomb friction as an implicit velocity projection (the motor sticks
when friction can stop it within the step), so it is stable at any dt far below the
mode period. Stable is not converged: where the spool sticks after a step depends on the
step, and with little viscous friction that moves steady errors by up to a point at 1 ms
(doc/science.md), so `substeps` integrates each dt in that many steps (the duty held, the
sensors still read at dt); the simulations that report figures use SIM_SUBSTEPS.

The spring's far end is fixed (the bench) unless the plant is built with `far_end=True`:
then it moves with the robot, and each `step` is given that motion, the change of the
tendon's path length since the start and its rate (from a model of the robot,
tendon_actuator_sim/robot.py). The stretch of tendon and spring is then the length reeled
in plus the path's lengthening, less slack and creep; stiffness (spring and tendon in
series), damping and everything on the spool's side are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import List, Optional, Sequence, Union

import numpy as np

TWO_PI = 2.0 * math.pi

_NOISE_BLOCK = 512  # steps of sensor noise drawn at once: one RNG call per block


@dataclass(frozen=True)
class PlantParams:
    """Physical and sensor parameters of one actuator on the spring bench (SI units).

    The first group is the paper's (Tables 2 and 3); every other value is an assumption,
    documented where it is declared with the reason for its value (and in doc/science.md).
    """

    # --- from the paper --------------------------------------------------------------
    kt: float = 22.78e-3
    """Motor torque constant Kt (N m/A); also its back-EMF constant (V s/rad). Paper."""
    rotor_inertia: float = 9.13e-7
    """Motor rotor inertia Im (kg m^2): 9.13 g cm^2. Paper."""
    gear_inertia: float = 9.1e-6
    """Gearbox inertia Ig at the motor side (kg m^2): 91 g cm^2. Paper."""
    gear_ratio: float = 21.0
    """Planetary gear ratio i_g. Paper."""
    gear_efficiency: float = 0.88
    """Gearbox efficiency eta_g, applied in both directions as the paper's model does."""
    spool_radius: float = 0.004
    """Effective spool radius r0 at the start of a run (m). Paper: 4 mm."""
    spring_stiffness: float = 16e3
    """Bench load spring Ke (N/m): 16 N/mm, relaxed at the start. Paper."""
    supply_voltage: float = 24.0
    """Driver supply voltage (V). Paper: rated voltage 24 V."""

    # --- drive: assumptions ------------------------------------------------------------
    current_lag: float = 0.002
    """Driver current-loop time constant tau_m (s). Assumed 2 ms: a PWM-input
    current-mode driver filters its PWM command and closes its current loop at a few
    hundred Hz; anything well under the 1.3 Hz mechanics' period behaves the same."""
    current_gain: float = 5.0
    """Ki, motor current per unit duty (A). Assumed 5 A at full duty: 5 A at 24 V is the
    actuator's 120-130 W rating, so full duty is the rated current. Then 350 N (3.3 A at
    ~105 N/A) needs ~0.67 duty and the paper's 8-48 % sweep spans ~40-250 N, the range of
    its closed-loop tests, with headroom left for feedback above the feedforward."""
    max_duty: float = 1.0
    """Largest duty magnitude the driver accepts (fraction); larger commands clip."""
    winding_resistance: float = 1.0
    """Motor winding resistance (ohm). Assumed 1 ohm, typical of a ~20 mm 24 V slotless
    motor; with back-EMF it caps the free-running speed in the slack region (~950 rad/s
    at 2.4 A) and plays no part once the tendon is taut."""

    # --- friction and compliance: assumptions ------------------------------------------
    viscous_friction: float = 2.4e-5
    """Viscous friction at the motor shaft (N m s/rad), gearbox grease and bearings.
    Assumed so that it alone gives the taut open-loop mode a damping ratio of 0.15 (0.17
    with the structural damping): lightly damped, as SPEC.md says the bench is. It also
    sets how fast the spool free-runs in the slack region (time constant (Im+Ig)/b ~ 0.4 s),
    and so the 100-500 ms delays."""
    coulomb_friction: float = 1.0e-3
    """Coulomb friction at the motor shaft (N m). Assumed 1 mN m (~4 % of the torque at
    1 A): small slotless motor plus a planetary stage; it is a +-4.6 N dead band in
    tension and what makes open-loop steady states scatter by a few newtons."""
    routing_friction: float = 0.02
    """Friction on the tendon's routing (guide pulley, spool flange) as a fraction of the
    tendon's torque at the motor (-). Assumed 2 %: the paper's single-pulley routing is
    chosen for low friction; it adds a tension-proportional dead band."""
    tendon_stiffness: float = 2.0e6
    """Stiffness of the tendon and structure in series with the spring (N/m). Assumed
    2000 N/mm: a short (~50 mm), ~1 mm UHMWPE tendon plus the frame; it stretches
    0.15 mm at 300 N, which the observer neglects as the paper does."""
    tendon_damping: float = 100.0
    """Structural damping of tendon and spring while taut (N s/m). Assumed 100 N s/m:
    damping ratio ~0.03 of the taut mode, a minor share next to the motor's friction."""
    creep_threshold: float = 200.0
    """Tension above which the tendon creeps (N). Paper: responses change above ~200 N."""
    creep_compliance: float = 3.0e-6
    """Creep elongation per newton above the threshold, at equilibrium (m/N). Assumed
    3 um/N: 0.3 mm at 300 N, about 1.5 % of the spring's extension then."""
    creep_time: float = 1.0
    """Creep time constant (s). Assumed 1 s: visible within a 3 s step as in Fig. 12."""
    radius_growth: float = 0.3e-3 / TWO_PI
    """Growth of the effective spool radius per radian wound on (m/rad). Assumed 0.3 mm
    per turn: the tendon partly stacks in the narrow spool; +7.5 % radius per turn. The
    observer's Ks is then exactly linear: Ks(phi) = 1 + a / (2 r0) * phi."""
    slack_min: float = 0.007
    """Smallest initial slack drawn when a run's slack is not given (m)."""
    slack_max: float = 0.012
    """Largest initial slack drawn (m). 7-12 mm, uniform: hand pre-tensioning is
    imprecise; with this range the spool takes 100-500 ms to take the slack up over the
    paper's 8-48 % duties, its measured delays, and the observer over-reads ~10 mm
    at the start, the paper's Fig. 14 observation."""

    # --- sensors: assumptions ------------------------------------------------------------
    load_cell_gain: float = 100.0
    """True load-cell characteristic, tension = gain * (volts - offset) (N/V). Assumed
    100 N/V: 350 N is 3.5 V above the offset, inside a 5 V amplifier's swing."""
    load_cell_offset: float = 0.5
    """Load-cell amplifier output at zero tension (V). Assumed 0.5 V, keeping the
    amplifier off its rail at zero load."""
    load_cell_offset_sigma: float = 0.001
    """Per-run random drift of the load-cell offset (V, standard deviation). Assumed
    1 mV = 0.1 N: zero drift of a bridge amplifier between tares."""
    load_cell_noise: float = 0.005
    """Load-cell noise (V RMS, white at the sample rate). Assumed 5 mV = 0.5 N, the
    figure SPEC.md's controller study used."""
    hall_bits: int = 12
    """Hall-angle resolution (bits per turn). Assumed 12 bits, typical of 3D Hall
    sensors' angle output: 1.53 mrad, 6 um of tendon."""
    hall_noise: float = 0.002
    """Hall-angle noise before quantisation (rad RMS). Assumed 2 mrad (0.11 deg)."""
    current_noise: float = 0.01
    """Motor-current measurement noise (A RMS). Assumed 10 mA."""
    latency: float = 0.002
    """Latency of every sensor reading (s), rounded to whole steps. Assumed 2 ms: ADC
    conversion, amplifier filtering and one CAN frame."""
    hall_zero: Optional[float] = None
    """Hall reading at the start of a run (rad); None: uniform at random, as a magnet's
    mounting angle is arbitrary."""


@dataclass
class PlantSensors:
    """One sensor reading of every actuator, as the hardware would deliver it."""

    load_cell_v: np.ndarray
    """Load-cell amplifier output (V)."""
    hall_angle: np.ndarray
    """Single-turn spool angle, quantised, in [0, 2*pi) (rad)."""
    motor_current: np.ndarray
    """Measured motor current (A)."""


_POSITIVE = ('kt', 'rotor_inertia', 'gear_inertia', 'gear_ratio', 'gear_efficiency',
             'spool_radius', 'spring_stiffness', 'supply_voltage', 'current_lag',
             'current_gain', 'max_duty', 'winding_resistance', 'tendon_stiffness',
             'creep_time', 'load_cell_gain')
_NON_NEGATIVE = ('viscous_friction', 'coulomb_friction', 'routing_friction', 'tendon_damping',
                 'creep_compliance', 'load_cell_offset_sigma', 'load_cell_noise',
                 'hall_noise', 'current_noise', 'latency')


def _validate(p: PlantParams) -> None:
    for name in _POSITIVE:
        if not getattr(p, name) > 0.0:
            raise ValueError(f'PlantParams.{name} must be positive, got {getattr(p, name)}')
    for name in _NON_NEGATIVE:
        if not getattr(p, name) >= 0.0:
            raise ValueError(f'PlantParams.{name} must be >= 0, got {getattr(p, name)}')
    if p.gear_efficiency > 1.0:
        raise ValueError(f'PlantParams.gear_efficiency must be <= 1, got {p.gear_efficiency}')
    if int(p.hall_bits) != p.hall_bits or not 1 <= p.hall_bits <= 24:
        raise ValueError(f'PlantParams.hall_bits must be an integer 1..24, got {p.hall_bits}')
    if p.slack_max < p.slack_min:
        raise ValueError('PlantParams.slack_max must be >= slack_min')


def _column(plist: List[PlantParams], name: str) -> np.ndarray:
    return np.array([float(getattr(p, name)) for p in plist], dtype=float)


class Plant:
    """A batch of `n` actuators on spring benches, stepped together at a fixed `dt`.

    All state is held as arrays of length n. `step(duty)` holds each duty for one `dt`;
    `sensors()` returns what the hardware would report at the current time (noise,
    offsets, quantisation, latency); the read-only properties give the true state.
    """

    def __init__(
        self,
        n: int,
        params: Union[PlantParams, Sequence[PlantParams]] = PlantParams(),
        dt: float = 1e-3,
        seed: Optional[int] = None,
        slack: Union[np.ndarray, float, None] = None,
        far_end: bool = False,
        substeps: int = 1,
    ) -> None:
        if n < 1:
            raise ValueError(f'n must be at least 1, got {n}')
        if not dt > 0.0:
            raise ValueError(f'dt must be positive, got {dt}')
        if isinstance(params, PlantParams):
            plist = [params] * n
        else:
            plist = list(params)
            if len(plist) != n:
                raise ValueError(f'got {len(plist)} PlantParams for {n} actuators')
        for p in plist:
            _validate(p)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f'substeps must be a positive integer, got {substeps}')
        self.n = int(n)
        self.dt = float(dt)
        self.substeps = int(substeps)
        """Integration steps per `dt` (the duty and the sensors stay at dt)."""
        h = self.dt / self.substeps  # the integration step
        self.params: List[PlantParams] = plist
        self._rng = np.random.default_rng(seed)
        col = {f.name: _column(plist, f.name) for f in fields(PlantParams)
               if f.name != 'hall_zero'}
        self._col = col

        # Derived constants, per actuator.
        inertia = col['rotor_inertia'] + col['gear_inertia']
        damp = 1.0 + h * col['viscous_friction'] / inertia
        self._w_gain = h / inertia / damp          # rad/s per N m of net torque
        self._w_keep = 1.0 / damp                   # implicit viscous decay per step
        self._w_stop = self._w_gain * self._w_keep  # rad/s one step of friction takes off
        self._kt = col['kt']
        self._ki = col['current_gain']
        self._max_duty = col['max_duty']
        self._neg_max_duty = -self._max_duty
        self._v_over_r = col['supply_voltage'] / col['winding_resistance']
        self._neg_v_over_r = -self._v_over_r
        self._emf_over_r = col['kt'] / col['winding_resistance']
        tau = col['current_lag']
        self._i_decay = np.exp(-h / tau)
        self._i_avg = tau / h * (1.0 - self._i_decay)   # mean of the decay over a step
        self._load_per_n = 1.0 / (col['gear_efficiency'] * col['gear_ratio'])
        self._tc0 = col['coulomb_friction']
        self._mu = col['routing_friction']
        self._dt_over_ig = h / col['gear_ratio']
        self._inv_ig = 1.0 / col['gear_ratio']
        self._r0 = col['spool_radius']
        self._a = col['radius_growth']
        self._half_a = 0.5 * col['radius_growth']
        self._r_min = 0.5 * col['spool_radius']
        self.far_end = bool(far_end)
        self._k_series = 1.0 / (1.0 / col['spring_stiffness'] + 1.0 / col['tendon_stiffness'])
        self._spring_share = self._k_series / col['spring_stiffness']
        self._far_x = np.zeros(self.n)
        self._far_v = np.zeros(self.n)
        self._c_tendon = col['tendon_damping']
        self._creep_f0 = col['creep_threshold']
        self._creep_c = col['creep_compliance']
        self._creep_keep = np.exp(-h / col['creep_time'])
        self._lc_gain = col['load_cell_gain']
        self._lc_noise = col['load_cell_noise']
        self._hall_levels = np.exp2(col['hall_bits'])
        self._hall_scale = self._hall_levels / TWO_PI
        self._hall_noise = col['hall_noise']
        self._i_noise = col['current_noise']
        self._lag_steps = np.rint(col['latency'] / dt).astype(np.intp)
        self._depth = int(self._lag_steps.max()) + 1
        # One latency for all (the usual case): the delayed reading is one row of the delay
        # line, a view; else each actuator's column is gathered from its own row.
        self._lag = int(self._lag_steps[0]) if (self._lag_steps == self._lag_steps[0]).all() \
            else None
        self._cols = np.arange(self.n)
        # The sensors as one (3, n) block, rows load cell, Hall, current: reading =
        # sensed / _sense_div + _sense_offset + noise (each row's form, with 1 and 0
        # where a row has no gain or offset).
        self._sense_div = np.stack([self._lc_gain, np.ones(self.n), np.ones(self.n)])
        self._noise_scale = np.stack([self._lc_noise, self._hall_noise, self._i_noise])
        self._zero = np.zeros(self.n)

        # State. The delay line holds the sensed quantities (tension, spool angle,
        # current) of the last `_depth` steps, row k % _depth being step k's; the present
        # state is that row (views `_tension`, `_phi`, `_i`), so a step writes its
        # results straight into the line and nothing is copied.
        z = np.zeros(self.n)
        self._buf = np.zeros((self._depth, 3, self.n))
        self._rows = [tuple(self._buf[r]) for r in range(self._depth)]
        self._tension, self._phi, self._i = self._rows[0]
        self._omega = z.copy()
        self._creep = z.copy()
        self._slack = z.copy()
        self._r_eff = self._r0.copy()
        self._lc_offset = col['load_cell_offset'].copy()
        drawn = self._rng.random(self.n) * TWO_PI
        self._hall_zero = np.array([drawn[j] if p.hall_zero is None else p.hall_zero % TWO_PI
                                    for j, p in enumerate(plist)])
        self._sense_offset = np.stack([self._lc_offset, self._hall_zero, z])
        self._noise = np.zeros((_NOISE_BLOCK, 3, self.n))
        self._k = 0
        self.t = 0.0
        self.reset(slack=slack)

    # ------------------------------------------------------------------ lifecycle
    def reset(self, mask: Optional[np.ndarray] = None,
              slack: Union[np.ndarray, float, None] = None) -> None:
        """Put the actuators in `mask` (all when None) back to rest, spring relaxed.

        `slack` is each one's new initial slack (m), negative for a pre-tension; None
        draws it uniformly from the params' slack_min..slack_max. The load-cell offset
        drift is drawn anew; the magnet's zero stays. `t` restarts only when mask is None.
        """
        sel = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if sel.shape != (self.n,):
            raise ValueError(f'mask must have shape ({self.n},), got {sel.shape}')
        m = int(sel.sum())
        if slack is None:
            lo, hi = self._col['slack_min'][sel], self._col['slack_max'][sel]
            new_slack = lo + (hi - lo) * self._rng.random(m)
        else:
            new_slack = np.broadcast_to(np.asarray(slack, dtype=float), (self.n,))[sel]
        for arr in (self._i, self._omega, self._phi, self._creep):
            arr[sel] = 0.0
        self._creeping = bool(np.any(self._creep != 0.0))
        self._slack[sel] = new_slack
        self._r_eff[sel] = self._r0[sel]
        # A negative slack is a pre-tension: the tendon starts stretched.
        self._tension[sel] = self._k_series[sel] * np.maximum(-new_slack, 0.0)
        self._lc_offset[sel] = (self._col['load_cell_offset'][sel]
                                + self._col['load_cell_offset_sigma'][sel]
                                * self._rng.standard_normal(m))
        self._sense_offset[0] = self._lc_offset
        # The whole delay line: the sensors report the rest state until it has passed.
        self._buf[:, 0, sel] = self._tension[sel]
        self._buf[:, 1:, sel] = 0.0
        if mask is None:
            self.t = 0.0
            self._k = 0
            self._tension, self._phi, self._i = self._rows[0]
            self._refill_noise()

    def _refill_noise(self) -> None:
        # Drawn as unit normals, then scaled by each sensor's RMS noise once per block.
        self._rng.standard_normal(out=self._noise)
        self._noise *= self._noise_scale

    # ------------------------------------------------------------------ dynamics
    def step(self, duty: np.ndarray, far_end_length: Optional[np.ndarray] = None,
             far_end_velocity: Optional[np.ndarray] = None) -> None:
        """Hold `duty` (signed fraction per actuator, clipped to +-max_duty) for one dt.

        On a plant built with `far_end=True`, `far_end_length` is the change of each
        tendon's path length since the start (m, positive when the robot pulls the tendon
        out) and `far_end_velocity` its rate (m/s), both required; on the bench plant both
        must be None.
        """
        if self.far_end:
            if far_end_length is None or far_end_velocity is None:
                raise ValueError('a far-end plant needs far_end_length and far_end_velocity')
            # asarray, not broadcast_to: this runs every step, and broadcast_to costs 15 us.
            far_x = np.asarray(far_end_length, dtype=float)
            far_v = np.asarray(far_end_velocity, dtype=float)
            if far_x.shape != (self.n,) or far_v.shape != (self.n,):
                raise ValueError(f'far_end_length and far_end_velocity need shape ({self.n},), '
                                 f'got {far_x.shape} and {far_v.shape}')
            # Copied: the caller may hand views of arrays it changes later (MuJoCo's data).
            self._far_x[:] = far_x
            self._far_v[:] = far_v
        elif far_end_length is not None or far_end_velocity is not None:
            raise ValueError('far_end_length/far_end_velocity need a plant built with '
                             'far_end=True')
        # Numpy's cost at a few actuators is per call, not per element: each line below is
        # as few ufunc calls as the equation allows, with per-actuator constants (negated
        # limits too) derived once in __init__, and array operands rather than Python
        # floats (_zero: a float operand costs a conversion per call). No operation is
        # reordered, which would change the last bit of the results.
        u = np.minimum(np.maximum(np.asarray(duty, dtype=float), self._neg_max_duty),
                       self._max_duty)
        tension0, phi0, i0 = self._tension, self._phi, self._i  # the state at step k
        self._k += 1
        tension, phi, current = self._rows[self._k % self._depth]  # step k + 1's row
        if self.substeps == 1:
            self._advance(u, tension0, phi0, i0, tension, phi, current)
        else:
            # Substeps: the duty held, the intermediate states in scratch arrays.
            t0, p0, c0 = tension0.copy(), phi0.copy(), i0.copy()
            for _ in range(self.substeps - 1):
                t1, p1, c1 = np.empty(self.n), np.empty(self.n), np.empty(self.n)
                self._advance(u, t0, p0, c0, t1, p1, c1)
                t0, p0, c0 = t1, p1, c1
            self._advance(u, t0, p0, c0, tension, phi, current)
        self._tension, self._phi, self._i = tension, phi, current

        self.t = self._k * self.dt
        if self._k % _NOISE_BLOCK == 0:
            self._refill_noise()

    def _advance(self, u: np.ndarray, tension0: np.ndarray, phi0: np.ndarray,
                 i0: np.ndarray, tension: np.ndarray, phi: np.ndarray,
                 current: np.ndarray) -> None:
        """One integration step from (tension0, phi0, i0) into (tension, phi, current)."""
        omega = self._omega
        # Eq. 1 with the driver's voltage limit: R i + Kt w must stay within +-V.
        emf = self._emf_over_r * omega
        i_target = np.minimum(np.maximum(self._ki * u, self._neg_v_over_r - emf),
                              self._v_over_r - emf)
        di = i0 - i_target
        i_mean = i_target + di * self._i_avg
        np.add(i_target, di * self._i_decay, out=current)
        # Eqs. 2-5: torque balance at the motor shaft, load from the tendon's tension.
        load = tension0 * self._r_eff * self._load_per_n
        coulomb = self._tc0 + self._mu * load
        w_free = (omega + self._w_gain * (self._kt * i_mean - load)) * self._w_keep
        # Coulomb friction, implicit: stick when it can stop the motor within this step.
        stop = np.abs(w_free) - self._w_stop * coulomb
        omega = self._omega = np.copysign(np.maximum(stop, self._zero), w_free)
        np.add(phi0, omega * self._dt_over_ig, out=phi)
        # Creep: first-order towards its equilibrium elongation, solved exactly. Until a
        # tension first exceeds the threshold the creep is exactly 0 and stays so: skipped.
        excess = tension0 - self._creep_f0
        if self._creeping or np.count_nonzero(excess <= self._zero) < self.n:
            self._creeping = True
            creep_eq = self._creep_c * np.maximum(excess, self._zero)
            self._creep = creep_eq + (self._creep - creep_eq) * self._creep_keep
        # Eq. 6 with slack, series compliance, winding radius and structural damping.
        self._r_eff = np.maximum(self._r0 + self._a * phi, self._r_min)
        stretch = phi * (self._r0 + self._half_a * phi)
        stretch -= self._slack
        stretch -= self._creep
        rate = self._r_eff * omega
        rate *= self._inv_ig
        if self.far_end:
            stretch += self._far_x
            rate += self._far_v
        force = self._k_series * stretch
        force += self._c_tendon * rate
        # Taut: the force, never pushing; slack: none (NaN stays the slack case's 0 too).
        np.maximum(force, self._zero, out=tension)
        tension[~(stretch > self._zero)] = 0.0

    def sensors(self) -> PlantSensors:
        """Return what the sensors report now: delayed by `latency`, with noise and offsets."""
        if self._lag is not None:
            sensed = self._buf[(self._k - self._lag) % self._depth]
        else:
            rows = (self._k - self._lag_steps) % self._depth
            sensed = self._buf[rows, :, self._cols].T
        # Rows load cell (V), Hall (rad, before quantisation) and current (A), computed as
        # one block: offset + value / gain + noise, as each reads.
        out = sensed / self._sense_div
        out += self._sense_offset
        out += self._noise[self._k % _NOISE_BLOCK]
        hall = out[1]
        np.multiply(hall, self._hall_scale, out=hall)
        np.floor(hall, out=hall)
        np.mod(hall, self._hall_levels, out=hall)
        np.divide(hall, self._hall_scale, out=hall)
        return PlantSensors(load_cell_v=out[0], hall_angle=hall, motor_current=out[2])

    # ------------------------------------------------------------------ true state
    @property
    def tension(self) -> np.ndarray:
        """Tendon tension as it truly is, without sensor effects (N)."""
        return self._tension.copy()

    @property
    def tendon_length(self) -> np.ndarray:
        """Tendon reeled in by the spool since the start (m): L(phi) = r0 phi + a phi^2/2."""
        return self._phi * (self._r0 + self._half_a * self._phi)

    @property
    def load_displacement(self) -> np.ndarray:
        """Displacement of the spring's end since the start (m): the draw-wire reading.

        On a far-end plant: how far the robot's end moved towards the spool, that is minus
        the path's change of length (m).
        """
        if self.far_end:
            return -self._far_x.copy()
        stretch = self.tendon_length - self._slack - self._creep
        return np.maximum(stretch, 0.0) * self._spring_share

    @property
    def spool_angle(self) -> np.ndarray:
        """Cumulative spool angle since the start (rad)."""
        return self._phi.copy()

    @property
    def spool_velocity(self) -> np.ndarray:
        """Spool angular velocity (rad/s)."""
        return self._omega * self._inv_ig

    @property
    def motor_current(self) -> np.ndarray:
        """True motor current (A)."""
        return self._i.copy()

    @property
    def creep(self) -> np.ndarray:
        """Creep elongation of the tendon (m)."""
        return self._creep.copy()

    @property
    def slack(self) -> np.ndarray:
        """Initial slack of this run (m); negative for a pre-tension."""
        return self._slack.copy()

    @property
    def load_cell_offset(self) -> np.ndarray:
        """True load-cell offset of this run (V), nominal plus drift."""
        return self._lc_offset.copy()

    @property
    def hall_zero(self) -> np.ndarray:
        """Hall reading (before noise) at spool angle zero (rad)."""
        return self._hall_zero.copy()

    def set_current_gain(self, current_gain: np.ndarray) -> None:
        """Change each driver's gain (A per unit duty) from the next step on: a drift."""
        gain = np.broadcast_to(np.asarray(current_gain, dtype=float), (self.n,))
        if not np.all(gain > 0.0):
            raise ValueError(f'current_gain must be positive, got {current_gain}')
        self._ki = gain.copy()

    def tension_per_ampere(self) -> np.ndarray:
        """Return the static tension per ampere at the current radius, friction aside (N/A)."""
        return self._kt / (self._r_eff * self._load_per_n)

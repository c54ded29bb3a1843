"""Auto-tuning: identify the taut actuator from a short experiment, then design its gains.

The reduced model, in the observer's tendon coordinates while the tendon is taut:

    M x'' = G u(t - tau) - y - c x' - Fc sgn(x') + b,    y = k x

u: duty (fraction), y: tension (N), x: tendon length as the length observer reports it
(m), x' its velocity (m/s). G is the steady gain (N of tension per unit duty, the inverse
of the ideal Kff), M the reflected mass (kg), c the viscous damping (N s/m), k the
stiffness of spring and tendon in series (N/m), Fc the Coulomb friction as a tension
(N), b a bias (N, load-cell zero error, the friction's asymmetry), tau the delay from
duty to measured response (s: driver current lag plus sensor latency). Friction aside it
is the second-order model

    Y(s) / U(s) = G w0^2 / (s^2 + 2 zeta w0 s + w0^2) e^(-s tau),
    w0 = sqrt(k / M),    zeta = c / (2 sqrt(k M)).

Identification (`fit_plant`) needs duty, tension, length and velocity sampled while the
tendon is taut and the setpoint moves (closed-loop data: with a constant setpoint the
duty is a fixed combination of tension and velocity and the plant cannot be told apart
from the controller). k is the slope of the straight line through (length, tension).
The other parameters come from linear least squares on the equation of motion weighted
by modulating functions phi(s) = sin^2(pi s / T) over sliding windows of length T,
integrated by parts so that no derivative of a measured signal is ever taken:

    int phi y = G int phi u_tau - M int phi'' x + c int phi' x - Fc int phi sgn(x')
                + b int phi.

The delay is the one, on a 1 ms grid refined by a parabola, with the smallest residual.
The sampled duty's velocity-damping term is rebuilt from the length first (see
`fit_plant`): its noise, sampled at 200 Hz, would otherwise bias the gain low.

Design (`design_gains`): Kff = 1/G, so that the loop needs feedback only for the
dynamics and the friction; with it the closed loop is

    M x'' + (c + G Kv) x' + k (1 + G Kp) x = G (Kff + Kp) r + G I,

so G Kp sets the loop's frequency w0 sqrt(1 + G Kp) and Kv its damping ratio. A grid of
(G Kp, damping ratio, integral gain) candidates is simulated at once, as one batch, with
the real `TensionController` on the fitted model (delay, friction, the observer's
velocity filter, the setpoint rate limit and the duty limit included) for the step the
request names, with the fitted friction and with half and 1.6 times as much; the
gentlest candidate (smallest Kp, but G Kp >= 1 so that feedback at least halves what
feedforward and friction leave) whose rise time, overshoot and steady error meet the
request with margins in every case is proposed, with its predicted metrics.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from .controller import ControllerGains, TensionController, TUNED
from .metrics import step_metrics, StepMetrics

#: The length observer's velocity filter time constant (s), LengthObserver's default.
VELOCITY_FILTER = 0.005
#: Measured responses are smoothed over this long before their metrics (s): the load
#: cell's 0.5 N noise would otherwise count as overshoot.
MEASURED_SMOOTHING = 0.02


@dataclass(frozen=True)
class PlantFit:
    """The reduced model of one taut actuator, as fitted (SI units)."""

    gain: float
    """G: steady tension per unit duty, friction aside (N)."""
    mass: float
    """M: inertia of motor and gearbox reflected to the tendon (kg)."""
    damping: float
    """c: viscous damping at the tendon (N s/m)."""
    stiffness: float
    """k: stiffness of the load and tendon in series, in observed length (N/m)."""
    friction: float
    """Fc: Coulomb friction as a tension (N)."""
    bias: float
    """b: constant offset of the force balance (N)."""
    delay: float
    """tau: delay from duty to measured response (s)."""
    residual: float
    """RMS equation error relative to the RMS weighted tension (fraction)."""
    samples: int
    """Number of samples the fit used."""

    @property
    def natural_frequency(self) -> float:
        """w0 = sqrt(k / M) (rad/s)."""
        return math.sqrt(self.stiffness / self.mass)

    @property
    def damping_ratio(self) -> float:
        """Damping ratio zeta = c / (2 sqrt(k M)) of the open-loop mode."""
        return self.damping / (2.0 * math.sqrt(self.stiffness * self.mass))

    @property
    def kff(self) -> float:
        """The feedforward gain this fit implies, 1 / G (duty per N)."""
        return 1.0 / self.gain

    def describe(self) -> List[str]:
        """Lines that tell a person what was fitted."""
        w0 = self.natural_frequency
        return [
            f'steady gain G     {self.gain:9.1f} N per unit duty (kff = 1/G = '
            f'{self.kff:.6g} duty/N)',
            f'taut mode         {w0:9.2f} rad/s ({w0 / (2 * math.pi):.2f} Hz), damping ratio '
            f'{self.damping_ratio:.3f}',
            f'reflected mass M  {self.mass:9.1f} kg',
            f'stiffness k       {self.stiffness / 1e3:9.2f} kN/m (N/mm)',
            f'damping c         {self.damping:9.1f} N s/m',
            f'friction Fc       {self.friction:9.2f} N (Coulomb, as tension); bias '
            f'{self.bias:+.2f} N',
            f'delay tau         {self.delay * 1e3:9.1f} ms',
            f'fit residual      {self.residual * 100:9.2f} % over {self.samples} samples',
        ]


def _modulated(x: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Sliding weighted integrals sum_j x[i + j] kernel[j] (kernel holds the weights)."""
    return np.convolve(x, kernel[::-1], mode='valid')


def _fit_at_delay(t, duty, tension, length, sign, dt, n_win, tau, taut):
    """Least squares of the modulated equation of motion for one delay; (theta, residual)."""
    shifted = np.interp(t - tau, t, duty, left=duty[0])
    s = np.arange(n_win + 1) * dt
    w = math.pi / (n_win * dt)
    trap = np.full(n_win + 1, dt)
    trap[0] = trap[-1] = 0.5 * dt
    phi = np.sin(w * s) ** 2 * trap
    dphi = w * np.sin(2.0 * w * s) * trap
    ddphi = 2.0 * w * w * np.cos(2.0 * w * s) * trap
    x = length - np.mean(length)
    a = np.column_stack([
        _modulated(shifted, phi),
        -_modulated(x, ddphi),
        _modulated(x, dphi),
        -_modulated(sign, phi),
        np.full(t.size - n_win, float(np.sum(phi))),
    ])
    rhs = _modulated(tension, phi)
    # Keep windows wholly taut and clear of the delay's extrapolated start.
    ok = _modulated(taut.astype(float), np.ones(n_win + 1)) > n_win + 0.5
    ok[:int(math.ceil(tau / dt)) + 1] = False
    if np.count_nonzero(ok) < 10:
        raise ValueError('too few taut samples to fit the plant')
    theta, *_ = np.linalg.lstsq(a[ok], rhs[ok], rcond=None)
    resid = rhs[ok] - a[ok] @ theta
    return theta, float(np.sqrt(np.mean(resid ** 2)) / np.sqrt(np.mean(rhs[ok] ** 2)))


def _smooth_damping(t: np.ndarray, duty: np.ndarray, damping: np.ndarray,
                    length: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """The duty with its damping term rebuilt from the length's central difference.

    Low-passed like the observer's velocity, so it lags as the controller's input did.
    """
    vv = float(np.dot(velocity, velocity))
    kv = -float(np.dot(damping, velocity)) / vv if vv > 0.0 else 0.0
    if kv == 0.0:
        return duty
    rate = np.gradient(length, t)
    dt = float(np.median(np.diff(t)))
    keep = VELOCITY_FILTER / (VELOCITY_FILTER + dt)
    # Backward-Euler low-pass, y[i] = keep * y[i-1] + (1 - keep) * x[i], as a recursion.
    smooth = np.empty_like(rate)
    acc = rate[0]
    for i, x in enumerate(rate):
        acc = keep * acc + (1.0 - keep) * x
        smooth[i] = acc
    return duty - damping - kv * smooth


def fit_plant(
    t: np.ndarray,
    duty: np.ndarray,
    tension: np.ndarray,
    length: np.ndarray,
    velocity: np.ndarray,
    window: float = 0.15,
    max_delay: float = 0.02,
    friction_speed: float = 0.003,
    min_tension: float = 3.0,
    damping_term: Optional[np.ndarray] = None,
) -> PlantFit:
    """Fit the reduced model to samples of one actuator (any sample rate, ~200 Hz or more).

    `t` (s), `duty` (fraction), `tension` (N), `length` (m), `velocity` (m/s), as the
    state topic reports them. `window` is the modulating functions' length (s), about a
    fifth of the mode's period; delays from 0 to `max_delay` (s) are tried.
    `friction_speed` (m/s) smooths the friction's sign; samples below `min_tension` (N)
    count as slack and are left out.

    `damping_term` (duty, the state's field of that name), when given, is rebuilt from
    the length before fitting: the sampled one carries the velocity's noise (Kv times a
    few mm/s from the Hall angle), which the plant averages over every control cycle but
    a 200 Hz sample cannot, and noise in a least-squares regressor biases the gain low
    (by ~2-6 % here). Kv is recovered from damping_term / velocity itself.
    """
    columns = [t, duty, tension, length, velocity]
    if damping_term is not None:
        columns.append(damping_term)
    arrays = [np.asarray(a, dtype=float).ravel() for a in columns]
    t = arrays[0]
    if not all(a.shape == t.shape for a in arrays):
        raise ValueError('t, duty, tension, length and velocity differ in length')
    good = np.all([np.isfinite(a) for a in arrays], axis=0)
    arrays = [a[good] for a in arrays]
    t = arrays[0]
    if t.size < 20 or np.any(np.diff(t) <= 0.0):
        raise ValueError('need at least 20 samples at increasing times')
    dt = float(np.median(np.diff(t)))
    # Resample on a uniform grid: the modulating integrals assume one.
    grid = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt)) + 1)
    duty, tension, length, velocity = (np.interp(grid, t, a) for a in arrays[1:5])
    t = grid
    if damping_term is not None:
        duty = _smooth_damping(t, duty, np.interp(grid, arrays[0], arrays[5]), length,
                               velocity)
    n_win = max(4, int(round(window / dt)))
    if t.size < 3 * n_win:
        raise ValueError(f'need at least {3 * window:g} s of data, got {t[-1] - t[0]:.3f} s')
    taut = tension > min_tension
    if np.count_nonzero(taut) < 2 * n_win:
        raise ValueError('the tendon was not taut: pre-tension it before identifying')
    stiffness, _ = np.polyfit(length[taut], tension[taut], 1)
    if not stiffness > 0.0:
        raise ValueError(f'tension does not grow with length (slope {stiffness:.4g} N/m): '
                         'is the tendon taut, and the length observer working?')
    sign = np.tanh(velocity / friction_speed)

    delays = np.arange(0.0, max_delay + 0.5e-3, 1e-3)
    results = [_fit_at_delay(t, duty, tension, length, sign, dt, n_win, d, taut)
               for d in delays]
    errors = np.array([r for _, r in results])
    j = int(np.argmin(errors))
    tau = float(delays[j])
    if 0 < j < len(delays) - 1:
        e0, e1, e2 = errors[j - 1:j + 2]
        curve = e0 - 2.0 * e1 + e2
        if curve > 0.0:
            tau += 0.5 * (e0 - e2) / curve * 1e-3
            tau = float(np.clip(tau, delays[j - 1], delays[j + 1]))
    theta, residual = _fit_at_delay(t, duty, tension, length, sign, dt, n_win, tau, taut)
    gain, mass, damping, friction, bias = (float(v) for v in theta)
    if not (gain > 0.0 and mass > 0.0):
        raise ValueError(f'implausible fit (G = {gain:.4g} N, M = {mass:.4g} kg): the data '
                         'do not excite the plant; step the setpoint while identifying')
    return PlantFit(gain=gain, mass=mass, damping=damping, stiffness=float(stiffness),
                    friction=max(friction, 0.0),
                    bias=bias, delay=tau, residual=residual, samples=int(t.size))


class FittedPlantSim:
    """The fitted model stepped in time, for a batch of `n` copies (all state as arrays).

    Semi-implicit Euler like `core.plant.Plant`: viscous damping implicit, Coulomb
    friction as an implicit velocity projection (it sticks when it can stop the motion
    within the step); the duty reaches the plant `delay` later (whole steps); the
    velocity it reports is low-passed like the length observer's.
    """

    def __init__(self, fit: PlantFit, n: int, dt: float, tension: float = 0.0,
                 duty: Optional[float] = None,
                 friction: Optional[np.ndarray] = None) -> None:
        """Start at rest at `tension` (N), with `duty` in the delay line.

        `duty` defaults to the duty that holds that tension; `friction` (N) per copy
        replaces the fit's.
        """
        self.fit = fit
        self.n = int(n)
        self.dt = float(dt)
        self.friction = np.broadcast_to(
            np.asarray(fit.friction if friction is None else friction, dtype=float),
            (self.n,)).copy()
        """Coulomb friction of each copy (N)."""
        self._lag = max(0, int(round(fit.delay / dt)))
        held = (tension - fit.bias) / fit.gain if duty is None else duty
        self._queue = np.full((self._lag + 1, self.n), float(held))
        self._k = 0
        self.x = np.full(self.n, tension / fit.stiffness)
        self.v = np.zeros(self.n)
        self.velocity = np.zeros(self.n)
        """Observed (filtered) tendon velocity (m/s)."""

    @property
    def tension(self) -> np.ndarray:
        """Tension now (N)."""
        return np.maximum(self.fit.stiffness * self.x, 0.0)

    def step(self, duty: np.ndarray) -> None:
        """Apply `duty` (delayed by the fit's delay) for one dt."""
        f, dt = self.fit, self.dt
        self._queue[self._k % self._queue.shape[0]] = duty
        self._k += 1
        u = self._queue[self._k % self._queue.shape[0]]
        keep = 1.0 / (1.0 + dt * f.damping / f.mass)
        v_free = (self.v + dt / f.mass * (f.gain * u - self.tension + f.bias)) * keep
        stop = np.abs(v_free) - dt / f.mass * self.friction * keep
        self.v = np.copysign(np.maximum(stop, 0.0), v_free)
        self.x = self.x + self.v * dt
        self.velocity += dt / (VELOCITY_FILTER + dt) * (self.v - self.velocity)


def step_timing(rise_time: float) -> Tuple[float, Tuple[float, float]]:
    """Length of a verification step and its steady-state window (both s after the step)."""
    duration = max(2.0, 8.0 * rise_time)
    return duration, (duration - 0.5, duration)


def simulate_step(
    fit: PlantFit,
    gains: Sequence[ControllerGains],
    initial: float,
    setpoint: float,
    duration: float,
    dt: float = 1e-3,
    duty_limit: float = 0.9,
    setpoint_rate: float = 5000.0,
    settle: float = 0.2,
    friction: Optional[np.ndarray] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """Step each set of `gains` from `initial` to `setpoint` (N) on the fitted model.

    The loop is the node's: the real TensionController, the rate-limited setpoint, the
    duty limit. It starts in equilibrium at `initial`, holds it for `settle` s, then
    steps. `friction` (N), one per gain set, replaces the fit's. Returns t (s, the step
    at t = 0) and the tension, one row per gain set.
    """
    n = len(gains)
    ctl = TensionController(n, list(gains), duty_limit=duty_limit)
    sim = FittedPlantSim(fit, n, dt, initial, friction=friction)
    hold = (initial - fit.bias) / fit.gain
    steps_before = int(round(settle / dt))
    total = steps_before + int(round(duration / dt)) + 1
    r = np.full(n, float(initial))
    on = np.ones(n, dtype=bool)
    out = np.empty((total, n))
    track = np.full(n, hold)
    for k in range(total):
        if k >= steps_before:
            r = r + np.clip(setpoint - r, -setpoint_rate * dt, setpoint_rate * dt)
        y = sim.tension
        out[k] = y
        u = ctl.update(r, y, sim.velocity, on, dt, track=track if k == 0 else None)
        sim.step(u)
    t = (np.arange(total) - steps_before) * dt
    return t, out.T


def metrics_of(t: np.ndarray, y: np.ndarray, setpoint: float, initial: float,
               rise_time: float, smooth: float = 0.0) -> StepMetrics:
    """Step metrics of one response (step at t = 0) with the window of `step_timing`."""
    duration, window = step_timing(rise_time)
    return step_metrics(t, y, setpoint, 0.0, t_end=duration, steady_window=window,
                        initial=initial, smooth=smooth)


def measure_step(t: np.ndarray, y: np.ndarray, setpoint: float, t_step: float,
                 rise_time: float) -> Tuple[StepMetrics, float]:
    """Metrics of a measured step at `t_step` (s) and the overshoot its noise alone shows.

    The tension is smoothed over MEASURED_SMOOTHING first and its initial value is the
    mean over the 0.2 s before the step. The noise floor is four standard deviations of
    the smoothed tension over the steady window, as a fraction of the step (the largest
    of a few hundred samples of noise alone reaches ~3): below it an overshoot cannot be
    told from none.
    """
    t = np.asarray(t, dtype=float) - t_step
    y = np.asarray(y, dtype=float)
    before = (t < 0.0) & (t >= -0.2)
    if not before.any():
        raise ValueError('no samples before the step')
    initial = float(np.mean(y[before]))
    m = metrics_of(t, y, setpoint, initial, rise_time, smooth=MEASURED_SMOOTHING)
    _, (w0, w1) = step_timing(rise_time)
    ys = _moving_average(t, y, MEASURED_SMOOTHING)
    steady = (t >= w0) & (t <= w1)
    span = abs(m.steady_state - initial)
    floor = 4.0 * float(np.std(ys[steady])) / span if span > 0 and steady.any() else 0.0
    return m, floor


def _moving_average(t: np.ndarray, y: np.ndarray, width: float) -> np.ndarray:
    """Centred moving average over `width` (s), as step_metrics' `smooth` does it."""
    dt = float(np.median(np.diff(t)))
    k = int(round(width / dt)) if dt > 0 else 1
    if k < 2:
        return y
    pad = np.concatenate((np.full(k // 2, y[0]), y, np.full(k - 1 - k // 2, y[-1])))
    return np.convolve(pad, np.ones(k) / k, mode='valid')


@dataclass(frozen=True)
class Request:
    """What the tuned loop must do: a step from `initial` to `setpoint` (N)."""

    rise_time: float
    """Largest 10-90 % rise time (s)."""
    overshoot: float
    """Largest overshoot (fraction of the step)."""
    setpoint: float = 150.0
    """Tension after the step (N)."""
    initial: float = 20.0
    """Tension before the step, the pre-tension (N)."""
    max_error: float = 0.05
    """Largest steady-state error (fraction of the setpoint)."""

    def __post_init__(self) -> None:
        if not (self.rise_time > 0.0 and math.isfinite(self.rise_time)):
            raise ValueError(f'rise time must be positive, got {self.rise_time}')
        if not 0.0 <= self.overshoot < 1.0:
            raise ValueError(f'overshoot must be a fraction in [0, 1), got {self.overshoot}')
        if not 0.0 <= self.initial < self.setpoint:
            raise ValueError(f'need 0 <= initial < setpoint, got {self.initial} and '
                             f'{self.setpoint}')
        if not self.max_error > 0.0:
            raise ValueError(f'max_error must be positive, got {self.max_error}')

    def met_by(self, m: StepMetrics, noise_floor: float = 0.0) -> bool:
        """Tell whether a step with metrics `m` meets the request.

        `noise_floor` (fraction of the step) is the overshoot that noise alone shows on a
        measured response (`measure_step`); an overshoot within it of the request passes.
        """
        return bool(m.rise_time <= self.rise_time
                    and m.overshoot <= self.overshoot + noise_floor
                    and m.steady_state_error <= self.max_error)


@dataclass(frozen=True)
class Design:
    """Proposed gains and what the fitted model predicts of them."""

    gains: ControllerGains
    predicted: StepMetrics
    meets: bool
    """True when the prediction meets the request with the design margins."""
    loop_frequency: float
    """Closed-loop natural frequency w0 sqrt(1 + G Kp) (rad/s)."""
    loop_damping: float
    """Closed-loop damping ratio (c + G Kv) / (2 sqrt(M k (1 + G Kp)))."""
    candidates: int
    feasible: int


def _rule(fit: PlantFit, loop_gain: float, zeta: float, ki_factor: float,
          base: ControllerGains) -> Tuple[ControllerGains, float]:
    """Gains for G Kp = loop_gain and closed-loop damping ratio zeta; and w_loop."""
    g, m, k = fit.gain, fit.mass, fit.stiffness
    kp = loop_gain / g
    w_loop = fit.natural_frequency * math.sqrt(1.0 + loop_gain)
    kv = max(0.0, (2.0 * zeta * math.sqrt(m * k * (1.0 + loop_gain)) - fit.damping) / g)
    # The integral removes the friction's and the feedforward's residual. G Ki is the rate
    # (1/s) at which it closes a residual error; a fraction of the loop's frequency keeps
    # it out of the step itself (the soft separation does the rest), independent of Kp so
    # that a gentle loop still reaches the setpoint.
    ki = ki_factor * w_loop / g
    return replace(base, kp=float(kp), ki=float(ki), kd=0.0, kff=1.0 / g,
                   kv=float(kv)), float(w_loop)


def design_gains(
    fit: PlantFit,
    request: Request,
    base: ControllerGains = TUNED,
    dt: float = 1e-3,
    duty_limit: float = 0.9,
    setpoint_rate: float = 5000.0,
    rise_margin: float = 0.2,
    overshoot_margin: float = 0.5,
    loop_gains: Optional[Sequence[float]] = None,
    zetas: Sequence[float] = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.25, 1.4),
    ki_factors: Sequence[float] = (0.35, 0.7, 1.4),
    friction_factors: Sequence[float] = (0.5, 1.0, 1.6),
) -> Design:
    """Propose kp, ki, kff, kv (kd = 0) for `request` on the fitted plant.

    Every candidate of the grid (G Kp in `loop_gains`, damping ratio in `zetas`, integral
    in `ki_factors` of the rule) is simulated with `simulate_step` on the fit with its
    friction scaled by each of `friction_factors`: friction is the least certain part of
    the fit and grows with tension, and it decides how the last few newtons go. Feasible:
    in the worst of these, a rise time at most (1 - rise_margin) of the request, an
    overshoot at most overshoot_margin of it (plus 0.2 %), a steady error at most half
    the request's. Of the feasible the one with the smallest Kp is proposed (of its
    variants the one with the most margin on all three together); when none is feasible,
    the one closest to the request (`meets` is then False). The predicted metrics are
    those of the fit as it is. `base` gives d_filter, i_limit and i_band, which the
    design keeps.
    """
    if loop_gains is None:
        loop_gains = np.geomspace(1.0, 40.0, 33)
    combos = [(p, z, q) for p in loop_gains for z in zetas for q in ki_factors]
    designed = [_rule(fit, p, z, q, base) for p, z, q in combos]
    duration, _ = step_timing(request.rise_time)
    factors = [1.0] + [f for f in friction_factors if f != 1.0]
    gains = [g for g, _ in designed]
    # One batch: every candidate under every friction at once.
    t, y = simulate_step(fit, gains * len(factors), request.initial, request.setpoint,
                         duration, dt=dt, duty_limit=duty_limit, setpoint_rate=setpoint_rate,
                         friction=np.repeat([f * fit.friction for f in factors], len(gains)))
    metrics = [metrics_of(t, row, request.setpoint, request.initial, request.rise_time)
               for row in y]
    scenarios = [metrics[j * len(gains):(j + 1) * len(gains)] for j in range(len(factors))]
    predicted = scenarios[0]
    if 1.0 not in friction_factors:
        scenarios = scenarios[1:]

    def worst(i: int, field: str) -> float:
        values = [getattr(sc[i], field) for sc in scenarios]
        return math.inf if any(math.isnan(v) for v in values) else max(values)

    tr_max = (1.0 - rise_margin) * request.rise_time
    os_max = overshoot_margin * request.overshoot + 0.002
    err_max = 0.5 * request.max_error

    def usage(i: int) -> Tuple[float, float, float]:
        return (worst(i, 'rise_time') / tr_max, worst(i, 'overshoot') / os_max,
                worst(i, 'steady_state_error') / err_max)

    ok = [i for i in range(len(combos)) if max(usage(i)) <= 1.0]
    if ok:
        # The gentlest loop that meets the request; of its variants, the one with the
        # most margin on rise time, overshoot and steady error together.
        p_min = min(combos[i][0] for i in ok)
        best = min((i for i in ok if combos[i][0] == p_min), key=lambda i: sum(usage(i)))
    else:
        def miss(i: int) -> float:
            tr, os_, err = usage(i)
            return (max(min(tr, 10.0) - 1.0, 0.0) + 10.0 * max(os_ - 1.0, 0.0)
                    + 10.0 * max(err - 1.0, 0.0))
        best = min(range(len(combos)), key=miss)
    gains, w_loop = designed[best]
    p, zeta, _ = combos[best]
    damping = (fit.damping + fit.gain * gains.kv) / (
        2.0 * math.sqrt(fit.mass * fit.stiffness * (1.0 + p)))
    return Design(gains=gains, predicted=predicted[best], meets=bool(ok),
                  loop_frequency=w_loop, loop_damping=damping, candidates=len(combos),
                  feasible=len(ok))


def predict(fit: PlantFit, gains: ControllerGains, request: Request, dt: float = 1e-3,
            duty_limit: float = 0.9, setpoint_rate: float = 5000.0) -> StepMetrics:
    """Predicted metrics of `gains` for the request's step on the fitted model."""
    duration, _ = step_timing(request.rise_time)
    t, y = simulate_step(fit, [gains], request.initial, request.setpoint, duration, dt=dt,
                         duty_limit=duty_limit, setpoint_rate=setpoint_rate)
    return metrics_of(t, y[0], request.setpoint, request.initial, request.rise_time)


def identification_setpoints(initial: float, setpoint: float, duration: float,
                             seed: int = 7) -> List[Tuple[float, float]]:
    """A setpoint sequence that excites the plant over the range of the step.

    Returns (hold time s, setpoint N) pairs, alternating between the lower and upper
    halves of [initial + 10 % of the span, setpoint], each held 0.2-0.4 s, until
    `duration` (s). Seeded, so an identification is repeatable.
    """
    rng = np.random.default_rng(seed)
    span = setpoint - initial
    lo = initial + 0.1 * span
    mid = initial + 0.55 * span
    out: List[Tuple[float, float]] = []
    total = 0.0
    high = True
    while total < duration - 1e-9:
        hold = min(float(rng.uniform(0.2, 0.4)), duration - total)
        level = float(rng.uniform(mid, setpoint) if high else rng.uniform(lo, mid))
        out.append((hold, level))
        total += hold
        high = not high
    return out


__all__ = ['Design', 'FittedPlantSim', 'MEASURED_SMOOTHING', 'PlantFit', 'Request',
           'VELOCITY_FILTER', 'design_gains', 'fit_plant', 'identification_setpoints',
           'measure_step', 'metrics_of', 'predict', 'simulate_step', 'step_timing']

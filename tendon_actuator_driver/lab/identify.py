"""`ros2 run tendon_actuator identify BAG --out plant.yaml`: a twin fitted to a bench run.

    identify BAG [--actuator A] [--out FILE] [--plot FILE.png] [--dt DT]
             [--load-cell-gain GAIN]

Reads one actuator's states from a bag (`recorder`'s, or `ros2 bag record -s mcap` of
the same topics) holding an open-loop run: duty steps and holds, for example the
feedforward calibration sweep followed by a few duty steps up and down, from rest with
the tendon slack. The recorded duty is what the motor got, so the run is simulated open
loop: `core.plant.Plant` is driven by the recorded duty (held from each state's stamp to
the next, at the plant's step `--dt`), and the plant's parameters are fitted by
least squares (Levenberg-Marquardt, numpy only) on the recorded tension:

* ``spring_stiffness`` (N/m): the stiffness the tension sees, spring and tendon in
  series (``tendon_stiffness``, 2000 N/mm next to a 16 N/mm spring, changes it by under
  1 % and is held at its default); from the taut mode's ringing.
* ``current_gain`` (A per unit duty): the driver's gain; from the steady tensions.
* ``viscous_friction`` (N m s/rad): the damping of the ringing and the free-running
  speed while slack.
* ``coulomb_friction`` (N m): the dead band, from the steady tensions after steps up and
  down.
* ``slack`` (m): the run's initial slack, from the delay before the first tension.
* ``load_cell_noise`` (V RMS): not fitted by simulation but from the residual of the
  steady stretches (the last half of each duty hold), in newtons over the load cell's
  gain (N/V, `--load-cell-gain`, the driver's ``load_cell_gain``).

Every other parameter keeps its `PlantParams` default. Writes the parameter YAML the
sim reads (``<actuator>.sim.plant_file``, tendon_actuator_sim.sim_backend) and prints the
fit: each value against its default, the residual RMS and its share of the median duty
step's tension change. Exit status: 0 on a fit, 1 when the run has nothing to fit (no
duty change, no tension change, no steady stretch), 2 when the bag cannot be read or the
file or plot cannot be written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from ..core.plant import Plant, PlantParams

#: Fitted by simulation, in this order; each is searched in log space except slack.
FITTED = ('spring_stiffness', 'current_gain', 'viscous_friction', 'coulomb_friction',
          'slack')
#: What a plant file holds: PlantParams fields, plus the run's slack.
FILE_KEY = 'tendon_actuator_plant'
_SLACK_SCALE = 0.01   # m: slack is searched linearly, in centimetres
_MIN_STEP_N = 5.0     # a duty step whose tension changes less is not a step


class IdentifyError(Exception):
    """A run that cannot be fitted: no duty change, no tension, too short."""


@dataclasses.dataclass
class Run:
    """One actuator's open-loop run, as recorded: stamps (s from the first), duty, tension."""

    name: str
    t: np.ndarray
    duty: np.ndarray
    tension: np.ndarray


@dataclasses.dataclass
class Fit:
    """The identified plant and how well it reproduces the run."""

    params: PlantParams
    slack: float
    load_cell_noise_n: float
    """Load-cell noise in newtons RMS (the residual's spread over the steady stretches)."""
    simulated: np.ndarray
    """The fitted plant's true tension at the run's stamps, sensor latency included (N)."""
    rms: float
    """RMS of the recorded minus the simulated tension over the run (N)."""
    step: float
    """Median tension change of the run's duty steps, in the recorded tension (N)."""
    iterations: int

    def values(self) -> Dict[str, float]:
        """Every identified value by its name, load_cell_noise in V."""
        out = {n: float(getattr(self.params, n)) for n in FITTED if n != 'slack'}
        out['slack'] = self.slack
        out['load_cell_noise'] = float(self.params.load_cell_noise)
        return out


# ------------------------------------------------------------------ the run
def run_from_series(series, dt: float = 1e-3) -> Run:
    """The measured samples of an `ActuatorSeries`, stamps from the first, sorted."""
    measured = np.asarray(series.measured, dtype=bool)
    t_ns = np.asarray(series.stamp_ns, dtype=np.int64)[measured]
    duty = np.asarray(series.duty, dtype=float)[measured]
    tension = np.asarray(series.tension, dtype=float)[measured]
    ok = np.isfinite(duty) & np.isfinite(tension)
    t_ns, duty, tension = t_ns[ok], duty[ok], tension[ok]
    if t_ns.size < 10:
        raise IdentifyError(f'{series.name}: {t_ns.size} measured samples; a run needs '
                            'a few seconds of states')
    order = np.argsort(t_ns, kind='stable')
    t = (t_ns[order] - t_ns[order[0]]) * 1e-9
    run = Run(series.name, t, duty[order], tension[order])
    if np.ptp(run.duty) < 1e-6:
        raise IdentifyError(f'{series.name}: the duty never changes; identify needs an '
                            'open-loop run of duty steps (for example the feedforward '
                            'calibration sweep)')
    if np.ptp(run.tension) < 2 * _MIN_STEP_N:
        raise IdentifyError(f'{series.name}: the tension never changes by more than '
                            f'{2 * _MIN_STEP_N:.0f} N; nothing to fit')
    if run.t[-1] < 20 * dt:
        raise IdentifyError(f'{series.name}: the run lasts {run.t[-1]:.3f} s')
    return run


def duty_grid(run: Run, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return the duty on the plant's step grid, and the step index of each sample.

    Each state's duty is held from its stamp until the next state's.
    """
    steps = int(round(run.t[-1] / dt)) + 1
    k = np.rint(run.t / dt).astype(np.intp)
    j = np.searchsorted(k, np.arange(steps), side='right') - 1
    return run.duty[np.maximum(j, 0)], k


def holds(run: Run) -> List[Tuple[int, int]]:
    """Return the (first, end) sample ranges of constant duty, 4 samples or longer."""
    change = np.flatnonzero(np.abs(np.diff(run.duty)) > 1e-9) + 1
    edges = np.concatenate(([0], change, [run.t.size]))
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b - a >= 4]


def typical_step(run: Run) -> float:
    """Median change of the settled tension (last quarter of each hold) between holds.

    The median, so that a sweep's one drop back to rest does not stand for its steps.
    """
    levels = [float(np.mean(run.tension[b - max((b - a) // 4, 1):b])) for a, b in holds(run)]
    jumps = np.abs(np.diff(levels))
    jumps = jumps[jumps >= _MIN_STEP_N]
    if jumps.size == 0:
        raise IdentifyError(f'{run.name}: no duty step changes the tension by '
                            f'{_MIN_STEP_N:.0f} N or more')
    return float(np.median(jumps))


# ------------------------------------------------------------------ simulation
def _params_of(z: np.ndarray, base: PlantParams) -> Tuple[PlantParams, float]:
    values = {n: float(math.exp(v)) for n, v in zip(FITTED, z) if n != 'slack'}
    return dataclasses.replace(base, **values), float(z[FITTED.index('slack')] * _SLACK_SCALE)


def _z_of(params: PlantParams, slack: float) -> np.ndarray:
    return np.array([slack / _SLACK_SCALE if n == 'slack' else math.log(getattr(params, n))
                     for n in FITTED])


def simulate(params: Sequence[PlantParams], slack: Sequence[float], duty: np.ndarray,
             k: np.ndarray, dt: float) -> np.ndarray:
    """The true tension of each plant at sample steps `k`, delayed by its sensor latency.

    One row per parameter set, all simulated together as one batch, noiseless.
    """
    n = len(params)
    plant = Plant(n, list(params), dt=dt, seed=0, slack=np.asarray(slack, dtype=float))
    trace = np.empty((duty.size, n))
    trace[0] = plant.tension
    u = np.empty(n)
    for j in range(1, duty.size):
        u.fill(duty[j - 1])
        plant.step(u)
        trace[j] = plant.tension
    lag = np.array([int(round(p.latency / dt)) for p in params])
    rows = np.maximum(k[None, :] - lag[:, None], 0)
    return trace[rows, np.arange(n)[:, None]]


def fit_run(run: Run, base: PlantParams = PlantParams(), dt: float = 1e-3,
            slack0: Optional[float] = None, load_cell_gain: float = 100.0,
            iterations: int = 30, tolerance: float = 1e-4) -> Fit:
    """Fit FITTED to the run by Levenberg-Marquardt, starting from `base`.

    Stops when an iteration lowers the squared residual by less than `tolerance` of it.
    Each iteration simulates its three trial steps and their Jacobians as one batch.
    """
    duty, k = duty_grid(run, dt)
    slack0 = 0.5 * (base.slack_min + base.slack_max) if slack0 is None else slack0
    z = _z_of(base, slack0)
    m = z.size
    h = 0.01

    def evaluate(points: List[np.ndarray]) -> List[Tuple[np.ndarray, np.ndarray]]:
        """Residual and central-difference Jacobian at each point, all in one batch."""
        zs = [zz + d for zz in points for d in [np.zeros(m)] + [h * e for e in np.eye(m)]
              + [-h * e for e in np.eye(m)]]
        sets = [_params_of(zz, base) for zz in zs]
        res = simulate([p for p, _ in sets], [s for _, s in sets], duty, k, dt) - run.tension
        out = []
        for i in range(len(points)):
            block = res[i * (2 * m + 1):(i + 1) * (2 * m + 1)]
            out.append((block[0], ((block[1:m + 1] - block[m + 1:]) / (2 * h)).T))
        return out

    (r, jac), = evaluate([z])
    cost = float(r @ r)
    lam = 1e-2
    it = 0
    for it in range(1, iterations + 1):
        jtj = jac.T @ jac
        g = jac.T @ r
        trials = []
        for lt in (lam * 0.1, lam, lam * 10.0):
            a = jtj + lt * np.diag(np.diag(jtj) + 1e-12)
            step = -np.linalg.lstsq(a, g, rcond=None)[0]
            scale = max(1.0, float(np.max(np.abs(step))) / 0.5)  # at most x1.65 a step
            trials.append((lt, z + step / scale))
        results = evaluate([zz for _, zz in trials])
        costs = [float(rr @ rr) for rr, _ in results]
        best = int(np.argmin(costs))
        if costs[best] < cost:
            gain = (cost - costs[best]) / cost
            lam, z = trials[best]
            (r, jac), cost = results[best], costs[best]
            if gain < tolerance:
                break
        else:
            lam *= 100.0
            if lam > 1e8:
                break
    params, slack = _params_of(z, base)
    simulated = r + run.tension
    noise_n = steady_noise(run, simulated)
    params = dataclasses.replace(params, load_cell_noise=noise_n / load_cell_gain)
    return Fit(params, slack, noise_n, simulated, float(np.sqrt(np.mean(r * r))),
               typical_step(run), it)


def steady_noise(run: Run, simulated: np.ndarray) -> float:
    """Pooled spread (N RMS) of recorded minus simulated tension over steady stretches.

    A steady stretch: the last half of a duty hold, where the simulated tension moves
    less than 0.5 N; each stretch's own mean is removed (an offset is not noise).
    """
    parts = []
    for a, b in holds(run):
        s = slice(a + (b - a) // 2, b)
        if b - a >= 20 and np.ptp(simulated[s]) < 0.5:
            d = run.tension[s] - simulated[s]
            parts.append(d - d.mean())
    if not parts:
        raise IdentifyError(f'{run.name}: no steady stretch (a duty held until the '
                            'tension settles) to measure the load-cell noise on')
    return float(np.sqrt(np.mean(np.concatenate(parts) ** 2)))


# ------------------------------------------------------------------ the model check
#: The fit's misfit (the residual beyond the load cell's noise) above this share of the
#: median step means the bench is outside the model's structure: warn.
MISFIT_SHARE = 0.015
#: A hold's first TRANSIENT_TIME (s) after its duty change is its transient part.
TRANSIENT_TIME = 0.6


def model_check(run: Run, fit: Fit) -> List[str]:
    """Return warnings when the fit cannot explain the run.

    Each says the residual's structure and which identified values to distrust; none when
    the residual is the load cell's noise.
    """
    r = run.tension - fit.simulated
    misfit = math.sqrt(max(fit.rms ** 2 - fit.load_cell_noise_n ** 2, 0.0))
    if misfit <= MISFIT_SHARE * fit.step:
        return []
    transient, steady, means = [], [], []
    for a, b in holds(run):
        cut = a + int(np.searchsorted(run.t[a:b], run.t[a] + TRANSIENT_TIME))
        transient.append(r[a:cut])
        if b - cut >= 10:
            steady.append(r[cut:b])
            means.append(float(np.mean(r[cut:b])))
    tr = np.concatenate(transient) if transient else np.zeros(1)
    st = np.concatenate(steady) if steady else np.zeros(1)
    rms_tr, rms_st = float(np.sqrt(np.mean(tr ** 2))), float(np.sqrt(np.mean(st ** 2)))
    bias = float(np.sqrt(np.mean(np.square(means)))) if means else 0.0
    # The residual's dominant frequency (Hann-windowed spectrum, above 0.3 Hz).
    dt = float(np.median(np.diff(run.t))) if run.t.size > 1 else 1e-3
    spec = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(r.size)))
    freq = np.fft.rfftfreq(r.size, dt)
    band = freq > 0.3
    peak = float(freq[band][np.argmax(spec[band])]) if np.any(band) else math.nan
    out = [f"the fit leaves {misfit:.2f} N RMS beyond the load cell's noise "
           f'({100 * misfit / fit.step:.1f} % of the median step): the bench is outside '
           "the model's structure, and the values below absorb what it lacks"]
    if rms_tr >= rms_st:
        out.append(f'the residual is mostly transient ({rms_tr:.2f} N RMS in the first '
                   f'{TRANSIENT_TIME:g} s after each duty change against {rms_st:.2f} N '
                   f'after), ringing at {peak:.2f} Hz: distrust spring_stiffness and '
                   'viscous_friction (the taut mode\'s frequency and damping), and '
                   'coulomb_friction, which absorbs dissipation the model lacks')
    else:
        out.append(f'the residual is mostly in the steady holds ({rms_st:.2f} N RMS, '
                   f'hold means {bias:.2f} N RMS, against {rms_tr:.2f} N in the '
                   'transients): distrust current_gain and coulomb_friction (the steady '
                   'tensions and the dead band)')
    return out


# ------------------------------------------------------------------ the file
def plant_document(fit: Fit, actuator: str, source: str,
                   warnings: Sequence[str] = ()) -> dict:
    """The plant file's contents: the fitted fields, the slack, and the fit's figures."""
    values = fit.values()
    params = {n: values[n] for n in values if n != 'slack'}
    return {FILE_KEY: {
        'actuator': actuator,
        'source': source,
        'params': params,
        'slack': values['slack'],
        'fit': {'rms_residual_n': round(fit.rms, 4), 'median_step_n': round(fit.step, 3),
                'rms_share_of_step': round(fit.rms / fit.step, 5),
                'load_cell_noise_n': round(fit.load_cell_noise_n, 4),
                'iterations': fit.iterations, 'warnings': list(warnings)},
    }}


def write_plant_file(path: Path, document: dict) -> None:
    text = ('# Plant parameters identified by `identify` from a bench run (SI units).\n'
            '# The sim reads this file as <actuator>.sim.plant_file: `params` replace the\n'
            "# plant's defaults; `slack` is the start's slack unless <actuator>.sim.slack\n"
            '# is given.\n' + yaml.safe_dump(document, sort_keys=False))
    path.write_text(text, encoding='utf-8')


def plot_fit(path: Path, run: Run, fit: Fit, dpi: int = 110) -> None:
    """Bag against fitted sim: tension traces and duty above, their difference below."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6), sharex=True,
                                      gridspec_kw={'height_ratios': [3, 1]})
    top.plot(run.t, run.tension, lw=0.8, color='0.3', label='bag (measured)')
    top.plot(run.t, fit.simulated, lw=1.0, color='tab:red', label='fitted sim')
    top.set_ylabel('tension (N)')
    duty_ax = top.twinx()
    duty_ax.step(run.t, run.duty, where='post', lw=0.8, color='tab:blue', alpha=0.5)
    duty_ax.set_ylabel('duty', color='tab:blue')
    top.legend(loc='upper left')
    top.set_title(f'{run.name}: bag vs fitted sim, RMS {fit.rms:.2f} N = '
                  f'{100 * fit.rms / fit.step:.2f} % of the median step ({fit.step:.0f} N)')
    bottom.plot(run.t, run.tension - fit.simulated, lw=0.6, color='0.3')
    bottom.set_ylabel('bag - sim (N)')
    bottom.set_xlabel('time (s)')
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


# ------------------------------------------------------------------ command line
def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='identify', description='Fit the plant to an open-loop bench run in a bag and '
        'write the parameter YAML the sim reads (<actuator>.sim.plant_file).',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='Needs a bag of one actuator run open loop from rest, for example the duty '
        'sweep.\nexamples:\n'
        '  ros2 run tendon_actuator experiment --protocol sweep --record bags/sweep\n'
        '  ros2 run tendon_actuator identify bags/sweep --out plant.yaml --plot fit.png\n'
        'then, in the params file: <actuator>: {sim: {plant_file: plant.yaml}}\n'
        'exit status: 0 a fit, 1 nothing to fit, 2 the bag cannot be read')
    parser.add_argument('bag', type=Path, help='bag directory or .mcap file')
    parser.add_argument('--actuator', default='',
                        help='the actuator to fit (default: the only one in the bag)')
    parser.add_argument('--out', type=Path, default=Path('plant.yaml'),
                        help='parameter YAML to write (default plant.yaml)')
    parser.add_argument('--plot', type=Path, default=None,
                        help='also draw bag vs fitted sim into this PNG')
    parser.add_argument('--dt', type=float, default=1e-3,
                        help="the plant's step (s): the driver's control period (1 ms)")
    parser.add_argument('--load-cell-gain', type=float, default=PlantParams().load_cell_gain,
                        help="the driver's load_cell_gain (N/V), to express the noise "
                        'in volts (default %(default)s)')
    return parser.parse_args(list(argv)[1:])


def main(argv: Optional[List[str]] = None) -> int:
    args = parse_args(sys.argv if argv is None else argv)
    from .analyze import BagError, read_bag
    try:
        if not args.dt > 0 or not args.load_cell_gain > 0:
            raise IdentifyError('--dt and --load-cell-gain must be positive')
        bag = read_bag(args.bag, [args.actuator] if args.actuator else ())
        if not bag.series:
            raise BagError(f'{args.bag}: no actuator {args.actuator!r}')
        if len(bag.series) > 1:
            raise IdentifyError(f'{len(bag.series)} actuators in the bag '
                                f'({", ".join(sorted(bag.series))}); choose one with '
                                '--actuator')
        name, series = next(iter(bag.series.items()))
        run = run_from_series(series, args.dt)
        fit = fit_run(run, dt=args.dt, load_cell_gain=args.load_cell_gain)
    except BagError as e:
        print(f'identify: {e}', file=sys.stderr)
        return 2
    except IdentifyError as e:
        print(f'identify: {e}', file=sys.stderr)
        return 1
    try:
        warnings = model_check(run, fit)
        write_plant_file(args.out, plant_document(fit, name, str(args.bag), warnings))
    except OSError as e:
        print(f'identify: cannot write {args.out} ({e.strerror or e})', file=sys.stderr)
        return 2
    default = PlantParams()
    print(f'{name}: {run.t.size} samples over {run.t[-1]:.1f} s, {fit.iterations} '
          'iterations')
    for key, value in fit.values().items():
        ref = 0.5 * (default.slack_min + default.slack_max) if key == 'slack' \
            else getattr(default, key)
        print(f'  {key:18s} {value:12.6g}   (default {ref:.6g}, x{value / ref:.3f})')
    print(f'  residual RMS {fit.rms:.3f} N = {100 * fit.rms / fit.step:.2f} % of the median '
          f'step ({fit.step:.1f} N); load-cell noise {fit.load_cell_noise_n:.3f} N RMS')
    for w in warnings:
        print(f'identify: warning: {w}', file=sys.stderr)
    print(f'wrote {args.out}')
    if args.plot is not None:
        try:
            plot_fit(args.plot, run, fit)
        except (OSError, ValueError) as e:
            print(f'identify: cannot draw {args.plot} ({e})', file=sys.stderr)
            return 2
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Reproduce the paper's bench protocols in simulation, faster than real time.

    python3 -m tendon_actuator_sim.reproduce [--out out/reproduce] [--seed 1]

Runs, on the plant model with every bench departure and sensor noise on:

* the open-loop duty sweep 8 ... 48 % (paper Figs. 10-11): steady tension per duty, the
  feedforward fit and the response delay from slack;
* PID and FF-PID tension steps 50 ... 300 N (Figs. 12-13, Tables 4-5), with the paper's
  gains as our bench reproduces them and Kff from the sweep, plus our TUNED controller
  over several random slack draws per setpoint;
* the length observer against the draw-wire (true load displacement) for a run starting
  taut and one starting slack (Fig. 14), with Ks calibrated on a separate run.

Every run uses the node's own pipeline: load-cell volts through the nominal calibration,
the Hall angle through `LengthObserver`, `TensionController` at 1 kHz. Writes results.md
(tables side by side with the paper's Tables 4 and 5, and each done-when criterion with
PASS/FAIL) and PNG figures into --out; exits 0 when every criterion passes.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Callable, Dict, List, Optional, Protocol, Sequence, Tuple, Union

import numpy as np

from tendon_actuator_driver.core.calibration import (FeedforwardFit, fit_feedforward,
                                                     PAPER_DUTIES, steady_state_value)
from tendon_actuator_driver.core.controller import (ControllerGains, PAPER_FF_PID, PAPER_PID,
                                                    TensionController, TUNED)
from tendon_actuator_driver.core.metrics import step_metrics, StepMetrics
from tendon_actuator_driver.core.observer import calibrate_ks, KsFit, LengthObserver
from tendon_actuator_driver.core.plant import Plant, PlantParams
from tendon_actuator_driver.lab.report import PAPER_RISE_MS, PAPER_SSE_PCT

DT = 1e-3
#: Plant integration steps per control period in every figure-reporting simulation: the
#: step at which halving it changes no reported figure by more than 0.1 point or 2 ms
#: (doc/science.md; test/test_convergence.py).
SIM_SUBSTEPS = 8
SETPOINTS: Tuple[float, ...] = (50.0, 100.0, 150.0, 200.0, 250.0, 300.0)

OPEN_LOOP_STEP = 2.5      # s, paper section 4.2
OPEN_LOOP_END = 8.0       # s; steady state: mean over the last second
CLOSED_LOOP_STEP = 2.0    # s, paper section 4.3
CLOSED_LOOP_END = 5.0     # s; steady state: mean over 4.5-5.0 s
DELAY_LEVEL = 0.05        # response delay: first reaching 5 % of the steady tension
TAUT_LEVEL = 3.0          # N measured: the node's sign that the tendon is taut


class BenchHooks(Protocol):
    """What a bench adds around the controller: a sensor path and an actuation path."""

    def measure(self, y: np.ndarray) -> np.ndarray:
        """The tension the controller sees, from the calibrated reading `y` (N)."""

    def actuate(self, u: np.ndarray) -> np.ndarray:
        """The duty the driver gets, from the controller's output `u`."""


@dataclasses.dataclass
class Record:
    """Time series of one batch run; 2-D arrays are (samples, actuators)."""

    t: np.ndarray
    tension: np.ndarray
    measured: np.ndarray
    duty: np.ndarray
    setpoint: np.ndarray
    length: np.ndarray
    angle: np.ndarray
    load_displacement: np.ndarray
    taut_reference_length: np.ndarray


def run_bench(
    duration: float,
    params: Union[PlantParams, Sequence[PlantParams]],
    slack: np.ndarray,
    seed: int,
    *,
    gains: Optional[Sequence[ControllerGains]] = None,
    setpoint: Optional[Callable[[float], np.ndarray]] = None,
    duty: Optional[Callable[[float], np.ndarray]] = None,
    spool_radius: float = 0.004,
    ks_slope: float = 0.0,
    bench: Optional[BenchHooks] = None,
    controller: Optional[TensionController] = None,
    on_step: Optional[Callable[[Plant, float], None]] = None,
    substeps: Optional[int] = None,
) -> Record:
    """Run a batch of benches (one per entry of `slack`) for `duration` seconds.

    Closed loop when `gains` and `setpoint(t)` are given, open loop on `duty(t)`
    otherwise. `params` is one plant for every bench or one per bench; the load cell is
    read through the first's nominal calibration, as a node configured for the nominal
    actuator would. Samples are taken at each sensor reading, before the step. Besides the
    observer as configured, a twin observer re-references its length to 0 when the
    measured tension first exceeds TAUT_LEVEL (what a node does on taut detection).
    `controller` (closed loop): run this controller instead of a new one of `gains`
    (its state, the feedforward estimate included, carries over from a previous run);
    `on_step(plant, t)` is called before each step (a drifting plant). `substeps`: the
    plant's integration steps per control period (default SIM_SUBSTEPS).
    `bench` (closed loop only; default none) filters the measured tension before the
    controller and the duty after it (`tendon_actuator_sim.paper_bench`'s hypotheses).
    """
    slack = np.asarray(slack, dtype=float)
    n = slack.size
    plant = Plant(n, params, dt=DT, seed=seed, slack=slack,
                  substeps=SIM_SUBSTEPS if substeps is None else substeps)
    nominal = params if isinstance(params, PlantParams) else params[0]
    observer = LengthObserver(n, spool_radius=spool_radius, ks_slope=ks_slope)
    twin = LengthObserver(n, spool_radius=spool_radius, ks_slope=ks_slope)
    if controller is None and gains is not None:
        controller = TensionController(n, list(gains))
    steps = int(round(duration / DT))
    shape = (steps, n)
    rec = Record(t=np.zeros(steps), **{f.name: np.zeros(shape)
                                       for f in dataclasses.fields(Record) if f.name != 't'})
    valid = np.ones(n, dtype=bool)
    taut = np.zeros(n, dtype=bool)
    zeros = np.zeros(n)
    for k in range(steps):
        t = plant.t
        s = plant.sensors()
        y = nominal.load_cell_gain * (s.load_cell_v - nominal.load_cell_offset)
        observer.update(s.hall_angle, valid, DT)
        twin.update(s.hall_angle, valid, DT)
        newly = (y > TAUT_LEVEL) & ~taut
        for j in np.flatnonzero(newly):
            twin.set_reference(int(j), 0.0)
        taut |= newly
        if controller is not None:
            r = setpoint(t)
            if bench is not None:
                u = bench.actuate(controller.update(r, bench.measure(y), observer.velocity,
                                                    valid, DT))
            else:
                u = controller.update(r, y, observer.velocity, valid, DT)
        else:
            r = zeros
            u = duty(t)
        rec.t[k] = t
        rec.tension[k] = plant.tension
        rec.measured[k] = y
        rec.duty[k] = u
        rec.setpoint[k] = r
        rec.length[k] = observer.length
        rec.angle[k] = observer.cumulative_angle
        rec.load_displacement[k] = plant.load_displacement
        rec.taut_reference_length[k] = np.where(taut, twin.length, np.nan)
        if on_step is not None:
            on_step(plant, t)
        plant.step(u)
    return rec


# ---------------------------------------------------------------------------- protocols
@dataclasses.dataclass
class OpenLoopResult:
    duties: Tuple[float, ...]
    steady: List[float]
    delays: List[float]
    fit: FeedforwardFit
    record: Record


def open_loop(params: PlantParams, seed: int) -> OpenLoopResult:
    """Paper section 4.2: one run per duty from rest, duty step at 2.5 s."""
    rng = np.random.default_rng(seed)
    duties = np.array(PAPER_DUTIES)
    slack = rng.uniform(params.slack_min, params.slack_max, duties.size)

    def duty(t: float) -> np.ndarray:
        return duties if t >= OPEN_LOOP_STEP - 1e-9 else np.zeros_like(duties)

    rec = run_bench(OPEN_LOOP_END, params, slack, seed + 1, duty=duty)
    steady, delays = [], []
    for j in range(duties.size):
        ss = steady_state_value(rec.t, rec.tension[:, j],
                                (OPEN_LOOP_END - 1.0, OPEN_LOOP_END))
        after = (rec.t >= OPEN_LOOP_STEP) & (rec.tension[:, j] >= DELAY_LEVEL * ss)
        hit = np.flatnonzero(after)
        steady.append(ss)
        delays.append(float(rec.t[hit[0]] - OPEN_LOOP_STEP) if hit.size else float('nan'))
    fit = fit_feedforward(duties, steady)
    return OpenLoopResult(tuple(duties), steady, delays, fit, rec)


@dataclasses.dataclass
class ClosedLoopResult:
    metrics: Dict[str, List[List[StepMetrics]]]   # name -> per setpoint -> per draw
    records: Dict[str, Record]
    gains: Dict[str, ControllerGains]


def closed_loop(params: PlantParams, seed: int, kff: float, repeats: int) -> ClosedLoopResult:
    """Paper sections 4.3-4.4: steps 50 ... 300 N at 2 s, all controllers in one batch.

    PID, FF-PID and the first TUNED draw share each setpoint's slack; TUNED runs
    `repeats` draws of slack and noise per setpoint.
    """
    rng = np.random.default_rng(seed)
    sp = np.array(SETPOINTS)
    m = sp.size
    gains = {
        'PID': PAPER_PID,
        'FF-PID': dataclasses.replace(PAPER_FF_PID, kff=kff),
        'TUNED': dataclasses.replace(TUNED, kff=kff),
    }
    base_slack = rng.uniform(params.slack_min, params.slack_max, m)
    extra = rng.uniform(params.slack_min, params.slack_max, m * (repeats - 1))
    slack = np.concatenate([base_slack, base_slack, base_slack, extra])
    glist = [gains['PID']] * m + [gains['FF-PID']] * m + [gains['TUNED']] * (m * repeats)
    targets = np.tile(sp, 2 + repeats)

    def setpoint(t: float) -> np.ndarray:
        return targets if t >= CLOSED_LOOP_STEP - 1e-9 else np.zeros_like(targets)

    rec = run_bench(CLOSED_LOOP_END, params, slack, seed + 1, gains=glist, setpoint=setpoint)
    metrics: Dict[str, List[List[StepMetrics]]] = {name: [[] for _ in sp] for name in gains}
    for j in range(targets.size):
        block = j // m
        name = ('PID', 'FF-PID')[block] if block < 2 else 'TUNED'
        metrics[name][j % m].append(step_metrics(
            rec.t, rec.tension[:, j], targets[j], CLOSED_LOOP_STEP,
            steady_window=(2.5, 3.0)))
    records = {name: _columns(rec, slice(i * m, (i + 1) * m))
               for i, name in enumerate(('PID', 'FF-PID', 'TUNED'))}
    return ClosedLoopResult(metrics, records, gains)


def _columns(rec: Record, cols: slice) -> Record:
    return Record(**{f.name: (getattr(rec, f.name) if f.name == 't'
                              else getattr(rec, f.name)[:, cols])
                     for f in dataclasses.fields(Record)})


@dataclasses.dataclass
class ObserverResult:
    ks: KsFit
    rms_taut_start: float
    overestimate_slack_start: float
    slack: float
    rms_slack_start_rereferenced: float
    record: Record


def _staircase(start: float, hold: float) -> Callable[[float], np.ndarray]:
    levels = np.array(SETPOINTS)

    def setpoint(t: float) -> np.ndarray:
        k = int((t - start) // hold) if t >= start else -1
        return np.full(2, 0.0 if k < 0 else levels[min(k, levels.size - 1)])
    return setpoint


def calibrate_observer(params: PlantParams, seed: int, kff: float = TUNED.kff) -> KsFit:
    """Ks from a taut 50 ... 300 N staircase against the draw-wire, as a bench would."""
    gains = [dataclasses.replace(TUNED, kff=kff)] * 2
    cal = run_bench(8.0, params, np.zeros(2), seed, gains=gains,
                    setpoint=_staircase(0.5, 1.2))
    taut = cal.tension[:, 0] > 5.0
    return calibrate_ks(cal.angle[taut, 0], cal.load_displacement[taut, 0],
                        spool_radius=0.004, initial_length=0.0, fit_radius=False)


def observer_test(params: PlantParams, seed: int, kff: float) -> ObserverResult:
    """Paper section 4.5: tension stepped 50 ... 300 N, observer against the draw-wire."""
    gains = [dataclasses.replace(TUNED, kff=kff)] * 2
    ks = calibrate_observer(params, seed, kff)
    # Test runs: #1 starts taut, #2 starts slack.
    rng = np.random.default_rng(seed + 7)
    slack = float(rng.uniform(params.slack_min, params.slack_max))
    rec = run_bench(14.0, params, np.array([0.0, slack]), seed + 1, gains=gains,
                    setpoint=_staircase(1.0, 2.0), spool_radius=ks.spool_radius,
                    ks_slope=ks.ks_slope)
    err = rec.length - rec.load_displacement
    taut0 = rec.tension[:, 0] > 1.0
    rms0 = float(np.sqrt(np.mean(err[taut0, 0] ** 2)))
    taut1 = rec.tension[:, 1] > 1.0
    first = int(np.flatnonzero(taut1)[0])
    over = float(err[first, 1])
    err_ref = rec.taut_reference_length[:, 1] - rec.load_displacement[:, 1]
    ok = taut1 & np.isfinite(err_ref)
    rms1 = float(np.sqrt(np.mean(err_ref[ok] ** 2)))
    return ObserverResult(ks, rms0, over, slack, rms1, rec)


# ---------------------------------------------------------------------------- report
def _worst(ms: List[StepMetrics], attr: str) -> float:
    return float(max(getattr(m, attr) for m in ms))


def evaluate(ol: OpenLoopResult, cl: ClosedLoopResult, ob: ObserverResult
             ) -> List[Tuple[str, bool, str]]:
    """Each done-when criterion: (statement, passed, what was measured)."""
    out = []
    delays = np.array(ol.delays)
    ok = ol.fit.r_squared >= 0.99 and bool(np.all((delays >= 0.1) & (delays <= 0.5)))
    out.append(('open loop: steady tension proportional to duty (R^2 >= 0.99), response '
                'delay from slack within 100-500 ms', ok,
                f'R^2 = {ol.fit.r_squared:.4f}; delays {delays.min() * 1e3:.0f}-'
                f'{delays.max() * 1e3:.0f} ms'))
    pid = [_worst(x, 'steady_state_error') for x in cl.metrics['PID']]
    ff = [_worst(x, 'steady_state_error') for x in cl.metrics['FF-PID']]
    ok = all(f < p for r, p, f in zip(SETPOINTS, pid, ff) if r >= 100.0)
    out.append(('PID vs FF-PID: FF-PID has the lower steady-state error at every setpoint '
                'from 100 N up', ok,
                ', '.join(f'{r:.0f} N {p * 100:.1f}/{f * 100:.1f} %'
                          for r, p, f in zip(SETPOINTS, pid, ff) if r >= 100.0)))
    ok = (ob.rms_taut_start < 0.5e-3 and ob.rms_slack_start_rereferenced < 0.5e-3
          and ob.overestimate_slack_start >= 2e-3)
    out.append(('observer: length error < 0.5 mm RMS once taut; early over-estimate when '
                'the run starts slack', ok,
                f'RMS {ob.rms_taut_start * 1e3:.3f} mm (taut start), '
                f'{ob.rms_slack_start_rereferenced * 1e3:.3f} mm (slack start, referenced '
                f'at taut); over-estimate {ob.overestimate_slack_start * 1e3:.1f} mm when '
                f'the slack run goes taut (slack {ob.slack * 1e3:.1f} mm)'))
    rows = []
    ok = True
    for i, r in enumerate(SETPOINTS):
        ms = cl.metrics['TUNED'][i]
        rise, sse, osh = (_worst(ms, 'rise_time'), _worst(ms, 'steady_state_error'),
                          _worst(ms, 'overshoot'))
        prise, psse = PAPER_RISE_MS[r][1] * 1e-3, PAPER_SSE_PCT[r][1] * 1e-2
        good = (rise <= 0.3 and sse <= 0.01 and osh <= 0.05 and rise < prise and sse < psse)
        ok &= good
        rows.append(f'{r:.0f} N {rise * 1e3:.0f} ms/{sse * 100:.2f} %/{osh * 100:.1f} %')
    out.append(("TUNED in simulation, at every setpoint 50-300 N with noise: rise <= 300 ms, "
                'steady-state error <= 1.0 %, overshoot <= 5 %, and rise and error below the '
                "paper's bench FF-PID figures (a simulation against bench measurements, not "
                f"a bench comparison; worst of {len(cl.metrics['TUNED'][0])} slack draws)",
                ok, '; '.join(rows)))
    return out


def write_results(path: str, params: PlantParams, seed: int, ol: OpenLoopResult,
                  cl: ClosedLoopResult, ob: ObserverResult,
                  criteria: List[Tuple[str, bool, str]], timing: Tuple[float, float]) -> str:
    """Write results.md; return its text."""
    def g(gains: ControllerGains) -> str:
        return ', '.join(f'{f.name}={getattr(gains, f.name):.6g}'
                         for f in dataclasses.fields(ControllerGains))

    lines = ['# Reproduction of Zhao et al. 2025, section 4, in simulation', '',
             f'Seed {seed}, control period {DT * 1e3:g} ms, sensor noise on (load cell '
             f'{params.load_cell_noise * params.load_cell_gain:.2f} N RMS, Hall '
             f'{params.hall_bits} bit + {params.hall_noise * 1e3:.1f} mrad), latency '
             f'{params.latency * 1e3:g} ms, slack {params.slack_min * 1e3:g}-'
             f'{params.slack_max * 1e3:g} mm per run. Metrics on the true tension (the '
             "bench's reference). Simulated "
             f'{timing[0]:.0f} s in {timing[1]:.1f} s of wall time '
             f'({timing[0] / timing[1]:.0f}x real time).', '',
             '## Done when', '']
    for text, ok, detail in criteria:
        lines.append(f"- **{'PASS' if ok else 'FAIL'}** {text}: {detail}")
    lines += ['', '## Open loop (Figs. 10-11)', '',
              '| duty | steady tension (N) | response delay (ms) |', '|---|---|---|']
    for d, ss, dl in zip(ol.duties, ol.steady, ol.delays):
        lines.append(f'| {d * 100:.0f} % | {ss:.1f} | {dl * 1e3:.0f} |')
    f = ol.fit
    lines += ['', f'Fit: tension = {f.slope:.1f} N x duty + {f.intercept:.2f} N, '
              f'R^2 = {f.r_squared:.4f}, Kff = 1/slope = {f.kff:.6f} duty/N '
              f'(1/{f.slope:.0f}); used by FF-PID and TUNED below.', '']
    lines += ['## Table 4: rise time 10-90 % (ms)', '',
              '| setpoint | paper PID | paper FF-PID | sim PID | sim FF-PID | '
              'sim TUNED (worst) |', '|---|---|---|---|---|---|']
    for i, r in enumerate(SETPOINTS):
        p, q = PAPER_RISE_MS[r]
        sim = [_worst(cl.metrics[n][i], 'rise_time') * 1e3 for n in ('PID', 'FF-PID', 'TUNED')]
        lines.append(f'| {r:.0f} N | {p:.0f} | {q:.0f} | {sim[0]:.0f} | {sim[1]:.0f} | '
                     f'{sim[2]:.0f} |')
    lines += ['', '## Table 5: steady-state error, mean over 4.5-5.0 s (%)', '',
              '| setpoint | paper PID | paper FF-PID | sim PID | sim FF-PID | '
              'sim TUNED (worst) |', '|---|---|---|---|---|---|']
    for i, r in enumerate(SETPOINTS):
        p, q = PAPER_SSE_PCT[r]
        sim = [_worst(cl.metrics[n][i], 'steady_state_error') * 100
               for n in ('PID', 'FF-PID', 'TUNED')]
        lines.append(f'| {r:.0f} N | {p:.1f} | {q:.1f} | {sim[0]:.2f} | {sim[1]:.2f} | '
                     f'{sim[2]:.2f} |')
    lines += ['', '## Overshoot and response delay (sim; the paper gives neither)', '',
              '| setpoint | PID overshoot | FF-PID overshoot | TUNED overshoot (worst) | '
              'PID delay | FF-PID delay | TUNED delay (worst) |',
              '|---|---|---|---|---|---|---|']
    for i, r in enumerate(SETPOINTS):
        o = [_worst(cl.metrics[n][i], 'overshoot') * 100 for n in ('PID', 'FF-PID', 'TUNED')]
        d = [_worst(cl.metrics[n][i], 'delay') * 1e3 for n in ('PID', 'FF-PID', 'TUNED')]
        lines.append(f'| {r:.0f} N | {o[0]:.1f} % | {o[1]:.1f} % | {o[2]:.1f} % | '
                     f'{d[0]:.0f} ms | {d[1]:.0f} ms | {d[2]:.0f} ms |')
    lines += ['', 'Gains:', '']
    for name, gains in cl.gains.items():
        lines.append(f'- {name}: {g(gains)}')
    k = ob.ks
    lines += ['', '## Observer (Fig. 14)', '',
              f'Ks calibrated on a separate taut run against the draw-wire: rs = '
              f'{k.spool_radius * 1e3:.4f} mm, ks_slope = {k.ks_slope:.3e} /rad (true '
              f'radius growth gives {params.radius_growth / (2 * params.spool_radius):.3e}), '
              f'fit residual {k.rms_residual * 1e3:.3f} mm RMS.', '',
              f'- run #1, starts taut: error {ob.rms_taut_start * 1e3:.3f} mm RMS while taut',
              f'- run #2, starts with {ob.slack * 1e3:.1f} mm of slack: the observer reads '
              f'{ob.overestimate_slack_start * 1e3:.1f} mm when the load starts to move '
              "(the paper's early over-estimate); referenced to 0 at taut detection "
              f'(measured tension > {TAUT_LEVEL:g} N) the error is '
              f'{ob.rms_slack_start_rereferenced * 1e3:.3f} mm RMS', '']
    text = '\n'.join(lines)
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(text)
    return text


def write_plots(out: str, ol: OpenLoopResult, cl: ClosedLoopResult, ob: ObserverResult
                ) -> List[str]:
    """PNG figures in the paper's numbering; returns the file names."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(os.path.join(out, name), dpi=110)
        plt.close(fig)
        names.append(name)

    rec = ol.record
    fig, ax = plt.subplots(figsize=(7, 4))
    for j, d in enumerate(ol.duties):
        ax.plot(rec.t, rec.tension[:, j], label=f'{d * 100:.0f} %')
    ax.set(xlabel='time (s)', ylabel='tension (N)',
           title='Fig. 10 (sim): open-loop duty steps at 2.5 s')
    ax.legend(title='duty')
    ax.grid(alpha=0.3)
    save(fig, 'fig10_open_loop.png')

    fig, ax = plt.subplots(figsize=(5, 4))
    d = np.array(ol.duties)
    ax.plot(d * 100, ol.steady, 'o', label='steady state')
    ax.plot(d * 100, ol.fit.slope * d + ol.fit.intercept, '-',
            label=f'fit, R$^2$ = {ol.fit.r_squared:.4f}')
    ax.set(xlabel='duty (%)', ylabel='steady-state tension (N)',
           title='Fig. 11 (sim): steady tension vs duty')
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, 'fig11_steady_state.png')

    for name, fname, title in (('PID', 'fig12_pid.png', 'Fig. 12 (sim): PID'),
                               ('FF-PID', 'fig13_ff_pid.png', 'Fig. 13 (sim): FF-PID'),
                               ('TUNED', 'fig_tuned.png', 'TUNED (ours)')):
        r = cl.records[name]
        fig, ax = plt.subplots(figsize=(7, 4))
        for j, s in enumerate(SETPOINTS):
            line, = ax.plot(r.t, r.tension[:, j], label=f'{s:.0f} N')
            ax.plot(r.t, r.setpoint[:, j], ':', color=line.get_color(), lw=0.8)
        ax.set(xlabel='time (s)', ylabel='tension (N)', title=f'{title}: steps at 2 s')
        ax.legend(title='setpoint', fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, fname)

    r = ob.record
    fig, axes = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    for j, (ax, label) in enumerate(zip(axes, ('#1: starts taut', '#2: starts slack'))):
        ax.plot(r.t, r.load_displacement[:, j] * 1e3, label='draw-wire (true)')
        ax.plot(r.t, r.length[:, j] * 1e3, '--', label='observer')
        if j == 1:
            ax.plot(r.t, r.taut_reference_length[:, j] * 1e3, ':',
                    label='observer, referenced at taut')
        ax.set(ylabel='length change (mm)', title=f'Fig. 14 (sim) test {label}')
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel('time (s)')
    save(fig, 'fig14_observer.png')
    return names


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run every protocol, write results.md and the PNGs; 0 when every criterion passes."""
    parser = argparse.ArgumentParser(
        prog='reproduce', description="Reproduce the paper's bench protocols in simulation "
        '(no node or hardware needed): writes results.md, the table beside the paper\'s '
        'Tables 4-5, and the figures.',
        epilog='example: ros2 run tendon_actuator reproduce --out out/reproduce')
    parser.add_argument('--out', default=os.path.join('out', 'reproduce'),
                        help='output directory (default: out/reproduce)')
    parser.add_argument('--seed', type=int, default=1, help='random seed (default: 1)')
    parser.add_argument('--repeats', type=int, default=5,
                        help='slack draws per setpoint for TUNED (default: 5)')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    parser.add_argument('--substeps', type=int, default=SIM_SUBSTEPS,
                        help=f'plant integration steps per 1 ms (default: {SIM_SUBSTEPS})')
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error('--repeats must be at least 1')
    if args.substeps < 1:
        parser.error('--substeps must be at least 1')
    module = sys.modules[__name__]
    kept, module.SIM_SUBSTEPS = module.SIM_SUBSTEPS, args.substeps
    try:
        return _run(args)
    finally:
        module.SIM_SUBSTEPS = kept


def _run(args: argparse.Namespace) -> int:
    """Do main's work on its parsed arguments."""
    os.makedirs(args.out, exist_ok=True)
    params = PlantParams()
    wall = time.perf_counter()
    ol = open_loop(params, args.seed)
    cl = closed_loop(params, args.seed + 100, ol.fit.kff, args.repeats)
    ob = observer_test(params, args.seed + 200, ol.fit.kff)
    wall = time.perf_counter() - wall
    simulated = (OPEN_LOOP_END * len(ol.duties)
                 + CLOSED_LOOP_END * len(SETPOINTS) * (2 + args.repeats) + 8.0 * 2 + 14.0 * 2)
    criteria = evaluate(ol, cl, ob)
    text = write_results(os.path.join(args.out, 'results.md'), params, args.seed, ol, cl, ob,
                         criteria, (simulated, wall))
    if not args.no_plots:
        write_plots(args.out, ol, cl, ob)
    print(text)
    print(f"\nwrote {os.path.join(args.out, 'results.md')}"
          + ('' if args.no_plots else ' and PNG figures'))
    return 0 if all(ok for _, ok, _ in criteria) else 1


if __name__ == '__main__':
    sys.exit(main())

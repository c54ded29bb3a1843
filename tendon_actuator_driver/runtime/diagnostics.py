"""The node's per-actuator diagnostics: one DiagnosticStatus per actuator.

Level and message say the one thing an operator needs first (a fault, the loop stopped,
inactive, the watchdog, no reading yet, an unreferenced length, or the mode); the values
carry every counter, as diagnostic_updater's example reports them.
"""

from __future__ import annotations

import time
from typing import Dict, List, Optional, Sequence

import numpy as np

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .command_age import CLOCK_AHEAD_LIMIT_NS
from .loop_types import ADAPTATION_NAMES
from .control_loop import (MODE_DISABLED, MODE_NAMES, MODE_TENSION, NO_REFERENCE,
                           ControlLoop, LoopSnapshot, describe_faults)

_LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
           'error': DiagnosticStatus.ERROR}

#: Control deadlines: over this fraction of the recent cycles late, WARN; over
#: DEADLINE_ERROR, or the latest cycle this many periods late, ERROR.
DEADLINE_WINDOW = 1000
DEADLINE_MIN_CYCLES = 200
"""Fewer recent cycles than this (just started) tell nothing yet."""
DEADLINE_WARN = 0.05
DEADLINE_ERROR = 0.5
BEHIND_PERIODS = 50

#: A simulated backend's achieved real-time factor over the last second, as a fraction of
#: the one asked for (sim.real_time_factor): below REAL_TIME_WARN, WARN; below
#: REAL_TIME_ERROR, ERROR.
REAL_TIME_WARN = 0.95
REAL_TIME_ERROR = 0.5


def real_time_health(achieved: Optional[float], target: float) -> tuple:
    """(level, message) of a sim that reached `achieved` x real time, asked for `target`.

    `achieved` None (not measured yet) or `target` 0 (as fast as it goes): ok.
    """
    if achieved is None or not target > 0.0:
        return 'ok', ''
    share = achieved / target
    if share < REAL_TIME_WARN:
        level = 'error' if share < REAL_TIME_ERROR else 'warn'
        return level, (f'simulation behind real time: {achieved:.2f}x over the last second '
                       f'(asked {target:g}x)')
    return 'ok', ''


def real_time_status(node_name: str, loop: ControlLoop) -> Optional[DiagnosticStatus]:
    """The simulation's own status, `<node>: simulation`; None for hardware.

    A simulated backend catches up after a late cycle, so what counts is the simulated
    time it keeps: its achieved real-time factor over the last second
    (`backend.real_time()`). A status of its own, beside the actuators', since it is the
    whole simulation that is behind, and an actuator's own state (a watchdog trip, an
    unreferenced length) is still said in its status.
    """
    meter = getattr(loop.backend, 'real_time', None)
    if not loop.backend.simulated or meter is None:
        return None
    achieved = meter()
    level, message = real_time_health(achieved, loop.real_time_factor)
    values = {'real-time factor, last 1 s': 'not measured yet' if achieved is None
              else f'{achieved:.3f}',
              'real-time factor asked (sim.real_time_factor)': f'{loop.real_time_factor:g}'}
    return DiagnosticStatus(
        level=_LEVELS[level], name=f'{node_name}: simulation',
        message=message or ('keeping real time' if loop.real_time_factor > 0 else
                            'as fast as it goes'),
        hardware_id='simulation',
        values=[KeyValue(key=k, value=v) for k, v in values.items()])


def deadline_health(loop: ControlLoop) -> tuple:
    """(level, message, missed fraction) of the loop's recent control deadlines."""
    late = loop.counters.lateness()[-DEADLINE_WINDOW:]
    if late.size < DEADLINE_MIN_CYCLES or loop.backend.simulated:  # real_time_status
        return 'ok', '', 0.0
    period = loop.period / (loop.real_time_factor or 1.0)
    missed = float(np.mean(late > period))
    if missed > DEADLINE_ERROR or late[-1] > BEHIND_PERIODS * period:
        return 'error', (f'control loop far behind: {missed:.0%} of the last {late.size} '
                         f'cycles late, the latest by {late[-1] * 1e3:.0f} ms'), missed
    if missed > DEADLINE_WARN:
        return 'warn', (f'control deadlines missed: {missed:.0%} of the last {late.size} '
                        'cycles'), missed
    return 'ok', '', missed


def actuator_statuses(node_name: str, names: Sequence[str], kind: str, loop: ControlLoop,
                      snap: Optional[LoopSnapshot], extra: List[Dict[str, str]],
                      last_refusal: Sequence[str], states_published: int,
                      states_dropped: int, clock_refused: Sequence[int] = ()
                      ) -> List[DiagnosticStatus]:
    """One status per actuator of `loop`; `extra`: the backend's own values per actuator.

    `clock_refused`: per actuator, the commands refused because their publisher's
    clock was ahead (`command_age.judge`).
    """
    c = loop.counters
    running = loop.running
    deadlines = deadline_health(loop) if running else ('ok', '', 0.0)
    statuses = []
    for i, name in enumerate(names):
        faults = int(loop.faults[i])
        tripped = bool(loop.watchdog_tripped[i])
        if loop.error is not None:
            level, message = 'error', f'control loop stopped: {loop.error!r}'
        elif faults:
            level, message = 'error', f'fault: {describe_faults(faults)}'
        elif not running:
            level, message = 'warn', 'inactive: control loop not running'
        elif deadlines[0] != 'ok':
            level, message = deadlines[0], deadlines[1]
        elif tripped:
            level, message = 'warn', 'command watchdog tripped: no tension command'
        elif snap is not None and not snap.measured[i]:
            level, message = 'warn', 'no sensor reading yet'
        elif loop.length_status[i].startswith('unreferenced: ') and \
                loop.length_status[i] != NO_REFERENCE:
            level, message = 'warn', f'length {loop.length_status[i]}'
        else:
            mode = int(loop.modes[i])
            level, message = 'ok', {MODE_TENSION: 'enabled', MODE_DISABLED: 'disabled'}.get(
                mode, f'{MODE_NAMES.get(mode, mode)} running')
        values = {
            'backend': kind,
            'mode': str(int(loop.modes[i])),
            'last stop': loop.safety.stop_reason[i],
            'faults': describe_faults(faults),
            'setpoints refused': str(int(c.setpoints_refused[i])),
            'stale commands': str(int(c.stale_commands[i])),
            'commands refused, publisher clock ahead': str(
                clock_refused[i] if i < len(clock_refused) else 0),
            'last refusal': last_refusal[i],
            'watchdog trips': str(int(c.watchdog_trips[i])),
            'faults latched': str(int(c.faults_latched[i])),
            'length': loop.length_status[i],
            'control deadlines missed': str(c.deadlines_missed),
            'control deadlines missed, recent (%)': f'{deadlines[2] * 100:.1f}',
            'host-mode deadline check': ('off: simulated time' if loop.backend.simulated
                                         else loop.deadlines.describe()),
            'host stalls': str(c.host_stalls),
            'longest stall (s)': f'{c.longest_stall:.3f}',
            'control loop scheduling': loop.priority_error or (
                f'SCHED_FIFO {loop.priority}' if loop.priority else 'normal'),
            'state messages published': str(states_published),
            'state messages dropped': str(states_dropped),
            'control cycles': str(c.cycles),
            'max cycle time (s)': f'{c.max_cycle_time:.6f}',
        }
        if snap is not None:
            values['tension (N)'] = f'{snap.tension[i]:.3f}'
            values['setpoint (N)'] = f'{snap.setpoint[i]:.3f}'
            values['kff estimate (duty/N)'] = f'{snap.kff_estimate[i]:.6g}'
            values['adaptation confidence'] = f'{snap.adaptation_confidence[i]:.3f}'
            values['adaptation'] = ADAPTATION_NAMES[int(snap.adaptation[i])]
        if i < len(extra):
            values.update(extra[i])
        statuses.append(DiagnosticStatus(
            level=_LEVELS[level], name=f'{node_name}: {name}', message=message,
            hardware_id=name,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()]))
    simulation = real_time_status(node_name, loop) if running else None
    if simulation is not None:
        statuses.append(simulation)   # after the actuators' (the node zips those)
    return statuses


#: A publisher whose latest source timestamp is this much before its receipt (ns) is
#: reported: its clock is behind, or its messages are delayed.
CLOCK_BEHIND_WARN_NS = 500_000_000


def command_status(node_name: str, streams: Sequence, recent: float) -> DiagnosticStatus:
    """The command intake's status: per topic, what it took, merged and dropped, and clocks.

    `streams` are the intake's `_CommandStream`s (those that had a message); a drop, or
    a publisher heard, within
    the last `recent` seconds counts. WARN names the topic and publisher of a recent drop
    and of a publisher whose clock is off (its latest source timestamp more than
    CLOCK_AHEAD_LIMIT_NS after, or CLOCK_BEHIND_WARN_NS before, its receipt).
    """
    now = time.monotonic()
    values: Dict[str, str] = {}
    notes: List[str] = []
    for s in streams:
        t = s.topic
        if not (s.delivered or s.copies or s.dropped):
            continue  # a topic nobody has sent to: nothing to say (a robot has many)
        values[f'{t}: commands taken'] = str(s.delivered)
        values[f'{t}: copies merged'] = str(s.copies)
        values[f'{t}: commands dropped'] = str(s.dropped)
        values[f'{t}: last dropped'] = s.last_dropped
        if now - s.dropped_at < recent:
            notes.append(f'{t}: commands dropped ({s.last_dropped})')
        heard = [p for p in s.publishers() if now - p.heard < recent]
        values[f'{t}: publishers heard'] = str(len(heard))
        if not heard:
            continue
        worst = max(heard, key=lambda p: abs(p.offset_ns))
        values[f'{t}: largest clock offset (s)'] = f'{worst.offset_ns * 1e-9:+.3f} ({worst.gid})'
        if worst.offset_ns > CLOCK_AHEAD_LIMIT_NS:
            notes.append(f'{t}: publisher {worst.gid} clock '
                         f'{worst.offset_ns * 1e-9:.3f} s ahead of this host')
        elif worst.offset_ns < -CLOCK_BEHIND_WARN_NS:
            notes.append(f'{t}: publisher {worst.gid} stamps '
                         f'{-worst.offset_ns * 1e-9:.3f} s before receipt (clock behind, '
                         'or delayed)')
    return DiagnosticStatus(
        level=DiagnosticStatus.WARN if notes else DiagnosticStatus.OK,
        name=f'{node_name}: commands', hardware_id='commands', message='; '.join(notes),
        values=[KeyValue(key=k, value=v) for k, v in values.items()])


def bus_statuses(node_name: str, reports: List[Dict[str, str]]) -> List[DiagnosticStatus]:
    """One status per bus of a multi-bus backend, from its `bus_diagnostics()` entries.

    Each entry holds 'level' (ok, warn, error), 'message' and 'bus' (its name), then the
    values shown: load, error counters, state.
    """
    out = []
    for r in reports:
        values = {k: v for k, v in r.items() if k not in ('level', 'message')}
        out.append(DiagnosticStatus(
            level=_LEVELS[r['level']], name=f"{node_name}: bus {r['bus']}",
            message=r['message'], hardware_id=f"bus {r['bus']}",
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()]))
    return out

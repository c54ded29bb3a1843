"""The node's per-actuator diagnostics: one DiagnosticStatus per actuator.

Level and message say the one thing an operator needs first (a fault, the loop stopped,
inactive, the watchdog, no reading yet, an unreferenced length, or the mode); the values
carry every counter, as diagnostic_updater's example reports them.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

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


def deadline_health(loop: ControlLoop) -> tuple:
    """(level, message, missed fraction) of the loop's recent control deadlines."""
    late = loop.counters.lateness()[-DEADLINE_WINDOW:]
    if late.size < DEADLINE_MIN_CYCLES or loop.backend.simulated:  # a sim catches up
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
                      states_dropped: int) -> List[DiagnosticStatus]:
    """One status per actuator of `loop`; `extra`: the backend's own values per actuator."""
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
        if i < len(extra):
            values.update(extra[i])
        statuses.append(DiagnosticStatus(
            level=_LEVELS[level], name=f'{node_name}: {name}', message=message,
            hardware_id=name,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()]))
    return statuses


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

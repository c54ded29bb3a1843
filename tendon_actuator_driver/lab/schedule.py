"""The bench protocols as schedules of setpoints: pure, no ROS (paper section 4)."""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import List, Sequence

PAPER_SETPOINTS = (50.0, 100.0, 150.0, 200.0, 250.0, 300.0)
#: The paper's closed-loop timing: 0 N until the step at 2 s, held until 5 s.
PAPER_HOLD = 3.0
PAPER_REST = 2.0
#: Lead-in at 0 N before the first step when --rest is 0 (a baseline for the metrics).
MIN_LEAD_IN = 1.0


@dataclass(frozen=True)
class Phase:
    """Hold one setpoint: ramp to it (if ramping), then hold it for `duration` s."""

    setpoint: float
    duration: float
    label: str


def step_schedule(setpoints: Sequence[float], hold: float, rest: float) -> List[Phase]:
    """Return the phases of a step protocol.

    Rest at 0 N, then each setpoint held, with a rest at 0 N after each one when `rest` >
    0 (a staircase otherwise), ending at 0 N.
    """
    if hold <= 0:
        raise ValueError(f'hold must be positive, got {hold}')
    if rest < 0:
        raise ValueError(f'rest must not be negative, got {rest}')
    n = len(setpoints)
    phases = [Phase(0.0, rest if rest > 0 else MIN_LEAD_IN, 'rest')]
    for k, sp in enumerate(setpoints, 1):
        phases.append(Phase(float(sp), hold, f'step {k}/{n}'))
        if rest > 0:
            phases.append(Phase(0.0, rest, 'rest'))
    if rest == 0:
        phases.append(Phase(0.0, MIN_LEAD_IN, 'rest'))
    return phases


def schedule_duration(phases: Sequence[Phase], ramp: float) -> float:
    """Return the total time of the phases (s), ramps included, starting from 0 N."""
    total, value = 0.0, 0.0
    for p in phases:
        total += p.duration + (abs(p.setpoint - value) / ramp if ramp > 0 else 0.0)
        value = p.setpoint
    return total


def ramp_value(start: float, target: float, rate: float, elapsed: float) -> float:
    """Return the setpoint `elapsed` s into a ramp from `start` to `target` at `rate` N/s."""
    if rate <= 0 or elapsed * rate >= abs(target - start):
        return target
    return start + math.copysign(elapsed * rate, target - start)

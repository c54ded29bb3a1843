"""What the control loop is configured with and what it reports: settings, snapshots, counters.

Plain data (numpy arrays), no rclpy: the node reads them, the parameter table builds
`ActuatorSettings`, the tests construct them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import threading
from typing import Callable, Dict, Optional

import numpy as np

from ..core.controller import ControllerGains, TUNED
from ..core.safety import Ticket
from .backend import SensorSample

#: Hardware limit of the actuator (paper: maximum tension 350 N).
HARDWARE_MAX_TENSION = 350.0

TIMEOUT_ACTIONS = ('hold', 'zero', 'disable')
CONTROL_LOCATIONS = ('board', 'host')
SETPOINT_ACTIONS = ('ramp', 'cut')
#: Fastest the spool turns (rad/s): the motor's free-running ~950 rad/s (plant.py, back-EMF
#: at 24 V) through the 21:1 gearbox is 45 rad/s; with a margin for the model's errors.
MAX_SPOOL_SPEED = 60.0

# Slack take-up: a velocity loop on the observed tendon speed. The reflected mass is
# large (the paper's inertias give ~240 kg at the tendon), so a gentle proportional
# gain with an integral for the friction, and a small duty ceiling so a tendon that
# never goes taut cannot be hauled hard.
PRETENSION_KP = 4.0     # duty per m/s
PRETENSION_KI = 20.0    # duty per m
PRETENSION_DUTY = 0.1   # largest duty while reeling in
NO_REFERENCE = 'unreferenced: no reference set'
#: A gap between cycles this many periods long (and at least 20 ms) counts as a host stall.
STALL_GAP_PERIODS = 20
#: ActuatorState.ADAPTATION_*: the online feedforward estimate's state.
ADAPTATION_OFF, ADAPTATION_LEARNING, ADAPTATION_FROZEN, ADAPTATION_UNKNOWN = 0, 1, 2, 3
ADAPTATION_NAMES = ('off', 'learning', 'frozen', 'not reported by the device')
#: Time constant of the tension that a lowered over-tension level follows down (s).
TENSION_FILTER = 0.02
#: Host mode's deadline check (README: Safety): a cycle that starts more than
#: DEADLINE_GAP_PERIODS periods after the one before is late (the controller's time step
#: is clamped there: its integral and derivative no longer see the time that passed).
#: More than DEADLINE_SHARE of the last DEADLINE_WINDOW cycles late faults every actuator
#: the host drives (FAULT_HOST_OVERLOAD) until the share is back under it.
DEADLINE_GAP_PERIODS = 5
DEADLINE_WINDOW = 500
DEADLINE_SHARE = 0.05


class DeadlineWatch:
    """How many of the last `window` control cycles came late (a ring of flags)."""

    def __init__(self, window: int = DEADLINE_WINDOW, share: float = DEADLINE_SHARE) -> None:
        self.window = window
        self.share = share
        self.late = 0
        """Late cycles among the last `window`."""
        self._ring = np.zeros(window, dtype=bool)
        self._k = 0

    def record(self, late: bool) -> bool:
        """Count one cycle; True while more than `share` of the window is late."""
        k = self._k % self.window
        self.late += int(late) - int(self._ring[k])
        self._ring[k] = late
        self._k += 1
        return self.overloaded

    @property
    def overloaded(self) -> bool:
        """More than `share` of the last `window` cycles came late."""
        return self.late > self.share * self.window

    def describe(self) -> str:
        """The check's figures, for diagnostics."""
        return (f'{self.late} of the last {min(self._k, self.window)} cycles late by more '
                f'than {DEADLINE_GAP_PERIODS} periods (fault above {self.share:.0%} of '
                f'{self.window})')


@dataclass(eq=False)
class Capture:
    """One caller's request for readings, served by the loop cycle by cycle."""

    index: int
    t_end: float
    pick: Optional[Callable[[SensorSample, int], float]]
    ticket: Optional[Ticket]
    rows: list = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    cancelled: Optional[str] = None
    """Why it ended early (its procedure cancelled, the loop stopped), if it did."""


@dataclass
class ActuatorSettings:
    """Everything the loop needs to know about one actuator (SI units)."""

    gains: ControllerGains = field(default_factory=lambda: TUNED)
    max_tension: float = 300.0
    """Largest setpoint accepted (N); at most HARDWARE_MAX_TENSION."""
    tension_fault_margin: float = 20.0
    """Measured tension above max_tension + margin latches an over-tension fault (N)."""
    max_duty: float = 0.9
    """Largest duty magnitude ever sent to the motor driver (fraction)."""
    max_setpoint_rate: float = 5000.0
    """Rate limit applied to setpoint changes (N/s)."""
    spool_radius: float = 0.004
    ks_slope: float = 0.0
    initial_length: float = 0.0
    load_cell_gain: float = 100.0
    """Tension per volt of the load-cell amplifier (N/V)."""
    load_cell_offset: float = 0.0
    """Amplifier output at zero tension (V)."""
    load_cell_range: tuple = (-0.1, 5.1)
    """Physical range of the amplifier output (V); outside it the reading is a fault."""
    command_timeout: float = 0.0
    """Watchdog on tension commands (s); 0 disables it."""
    timeout_action: str = 'hold'
    """What the watchdog does: 'hold' the last setpoint, ramp to 'zero' N, or 'disable'."""
    state_rate: float = 100.0
    """State publication rate (Hz, loop time)."""
    pretension_tension: float = 5.0
    """Tension at which slack counts as taken up (N)."""
    pretension_speed: float = 0.005
    """Tendon speed while reeling in slack (m/s); the jolt on going taut grows with it."""
    pretension_timeout: float = 10.0
    """Give up taking up slack after this long (s)."""
    pretension_on_enable: bool = False
    """Take up slack before closed-loop control every time the actuator is enabled."""
    command_max_age: float = 0.5
    """A command sent longer ago than this (source timestamp) is refused as stale (s);
    0 accepts any age."""
    tare_max_correction: float = 10.0
    """Largest change of the zero (N) that tare accepts without an explicit override."""
    control_location: str = 'board'
    """'board': the device closes the tension loop (a backend with board_control), the
    loop streams setpoints; 'host': this loop closes it and sends duty."""
    board_setpoint_hold: float = 0.5
    """Board mode: how long the board holds the last setpoint when setpoints stop (s); a
    host stall shorter than this does not disturb the tension."""
    board_setpoint_action: str = 'ramp'
    """Board mode, after the hold: 'ramp' to 0 N at board_setpoint_ramp then cut, or 'cut'."""
    board_setpoint_ramp: float = 100.0
    """Board mode: ramp rate to 0 N when setpoints stop (N/s)."""


@dataclass
class LoopSnapshot:
    """A consistent copy of the loop's state after one cycle (arrays of length n)."""

    stamp_ns: int
    measured: np.ndarray
    mode: np.ndarray
    faults: np.ndarray
    watchdog_tripped: np.ndarray
    tension: np.ndarray
    setpoint: np.ndarray
    command: np.ndarray
    duty: np.ndarray
    motor_current: np.ndarray
    spool_angle: np.ndarray
    spool_angle_raw: np.ndarray
    length: np.ndarray
    velocity: np.ndarray
    length_referenced: np.ndarray
    p_term: np.ndarray
    i_term: np.ndarray
    d_term: np.ndarray
    ff_term: np.ndarray
    damping_term: np.ndarray
    kff_estimate: np.ndarray
    """The feedforward gain in use (duty/N): the adapted one where adapt_ff is 1."""
    adaptation_confidence: np.ndarray
    """The estimate's confidence, 0..1 (NaN where the device does not report it)."""
    adaptation: np.ndarray
    """ADAPTATION_* per actuator."""
    due: np.ndarray
    """True for each actuator whose state is due for publication at this cycle."""


@dataclass
class Counters:
    """Per-actuator event counters (arrays) and loop-wide timing figures."""

    setpoints_refused: np.ndarray
    watchdog_trips: np.ndarray
    faults_latched: np.ndarray
    stale_commands: np.ndarray
    deadlines_missed: int = 0
    host_stalls: int = 0
    """Gaps between cycles of STALL_GAP_PERIODS or more (hardware)."""
    longest_stall: float = 0.0
    """The longest gap between two cycles (s)."""
    cycles: int = 0
    max_cycle_time: float = 0.0
    wakeup_lateness: np.ndarray = field(default_factory=lambda: np.zeros(20000))
    """Ring of the most recent cycle start delays after their deadline (s)."""
    _wakeups: int = 0

    def record_wakeup(self, late: float) -> None:
        self.wakeup_lateness[self._wakeups % self.wakeup_lateness.size] = late
        self._wakeups += 1

    def lateness(self) -> np.ndarray:
        """The recorded wake-up delays, oldest first (s)."""
        ring = self.wakeup_lateness
        k = self._wakeups
        return ring[:k].copy() if k <= ring.size else np.roll(ring, -(k % ring.size))


def adaptation_report(controller) -> Dict[str, np.ndarray]:
    """A TensionController's adapted feedforward: estimate, confidence, ADAPTATION_*.

    The form backends put in SensorSample.control_terms (keys 'kff', 'confidence',
    'adaptation') for a board's own controller.
    """
    a = controller.adapter
    state = np.where(controller.adapt_ff != 0.0,
                     np.where(a.frozen, ADAPTATION_FROZEN, ADAPTATION_LEARNING),
                     ADAPTATION_OFF)
    return {'kff': controller.kff_used.copy(), 'confidence': a.confidence.copy(),
            'adaptation': state.astype(np.uint8)}


#: The snapshot's names of the terms a board reports (SensorSample.control_terms).
_TERM_NAMES = {'p_term': 'p', 'i_term': 'i', 'd_term': 'd', 'ff_term': 'ff',
               'damping_term': 'damping', 'kff_estimate': 'kff',
               'adaptation_confidence': 'confidence', 'adaptation': 'adaptation'}
_UNREPORTED = {'kff': math.nan, 'confidence': math.nan, 'adaptation': ADAPTATION_UNKNOWN}


def control_terms(controller, board: np.ndarray,
                  sample: SensorSample) -> Dict[str, np.ndarray]:
    """Return the controller's terms and adaptation: the host loop's, or the board's.

    Where the board closes the loop its own report (SensorSample.control_terms) is used;
    an adaptation it does not report reads NaN and ADAPTATION_UNKNOWN, terms it does not
    report the host controller's (as before the adaptation was reported).
    """
    c = controller
    ours = {'p_term': c.p_term.copy(), 'i_term': c.i_term + c.transfer,
            'd_term': c.d_term.copy(), 'ff_term': c.ff_term.copy(),
            'damping_term': c.damping_term.copy()}
    adapt = adaptation_report(c)
    ours.update(kff_estimate=adapt['kff'], adaptation_confidence=adapt['confidence'],
                adaptation=adapt['adaptation'])
    if not board.any():
        return ours
    terms = sample.control_terms or {}
    out = {}
    for k, v in ours.items():
        key = _TERM_NAMES[k]
        theirs = terms.get(key, _UNREPORTED.get(key, v))
        out[k] = np.where(board, theirs, v).astype(v.dtype)
    return out


def board_settings(s: ActuatorSettings) -> Dict[str, float]:
    """Return what a board-mode device needs to run the loop as this loop would.

    SI names of the protocol's SETTINGS: the controller's gains and limits, the load cell,
    the spool, the setpoint rate limit and the setpoint watchdog.
    """
    out = {k: float(v) for k, v in vars(s.gains).items()}
    out.update(duty_limit=min(abs(s.max_duty), 1.0), max_setpoint_rate=s.max_setpoint_rate,
               load_cell_gain=s.load_cell_gain, load_cell_offset=s.load_cell_offset,
               spool_radius=s.spool_radius, ks_slope=s.ks_slope,
               setpoint_hold=s.board_setpoint_hold,
               setpoint_action=1.0 if s.board_setpoint_action == 'ramp' else 0.0,
               setpoint_ramp=s.board_setpoint_ramp)
    return out

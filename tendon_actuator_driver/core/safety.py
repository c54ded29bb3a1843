"""The safety state machine of every actuator: who may drive the motor, and when.

One explicit machine per actuator, in the manner of CiA 402's power drive states and
ODrive's axis states. Its states are the `mode` of ActuatorState:

    DISABLED    motor unpowered; the only state from which driving may begin
    TENSION     closed-loop tension control (entered only by `enable`)
    OPEN_LOOP   procedure: the feedforward calibration's duty sweep
    PRETENSION  procedure: reeling in slack until the tendon is taut
    TARE        procedure: measuring the load cell's offset, motor unpowered
    FAULT       a latched fault: motor unpowered until `clear_fault`, then DISABLED

Rules, each enforced here and nowhere else:

* A tension command never changes the state. Only `enable` enters TENSION, and only
  from DISABLED, with no fault, in an active node, after the first sensor reading.
* A procedure starts only from DISABLED (pretension also from TENSION, slack),
  with no fault, in an active node; it is handed a `Ticket`.
* Every stop (disable, emergency stop, a latched fault, a watchdog that disables,
  deactivation) ends the running procedure at once: its ticket goes stale, and the
  procedure's next action is refused with the reason. A stale ticket can never drive.
* `clear_fault` leaves the actuator DISABLED: driving again needs a new `enable`.
* A request is bound to the stops of its actuator as they were when it arrived (`stops`,
  passed back as `since`): a stop between its arrival and its start refuses it with what
  stopped it, however long it was queued. Enabling on activation is such a request,
  bound to the stops seen when activation began: an operator's `enable false` answered
  meanwhile wins.

The machine holds no time and does no I/O: the control loop feeds it events under its
lock and asks it who may drive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

MODE_DISABLED = 0
MODE_TENSION = 1
MODE_OPEN_LOOP = 2
MODE_FAULT = 3
MODE_PRETENSION = 4
MODE_TARE = 5

MODE_NAMES = {MODE_DISABLED: 'disabled', MODE_TENSION: 'tension control',
              MODE_OPEN_LOOP: 'calibration sweep', MODE_FAULT: 'fault',
              MODE_PRETENSION: 'pretension', MODE_TARE: 'tare'}
#: The procedures and the mode each runs in.
PROCEDURES = {'calibration': MODE_OPEN_LOOP, 'pretension': MODE_PRETENSION,
              'tare': MODE_TARE}
#: Modes in which the motor may be powered.
DRIVING_MODES = (MODE_TENSION, MODE_OPEN_LOOP, MODE_PRETENSION)
#: The same as a table indexed by mode (`np.isin` costs ~30 us a call; this ~1 us).
_DRIVES = np.isin(np.arange(max(MODE_NAMES) + 1), DRIVING_MODES)
#: Where each procedure may start from.
_START_MODES = {'calibration': (MODE_DISABLED,),
                'pretension': (MODE_DISABLED, MODE_TENSION),
                'tare': (MODE_DISABLED,)}

FAULT_OVER_TENSION = 1
FAULT_SENSOR_RANGE = 2
FAULT_COMMS_TIMEOUT = 4
FAULT_DEVICE = 8
FAULT_EMERGENCY_STOP = 16
FAULT_HOST_STALL = 32
FAULT_HOST_OVERLOAD = 64

FAULT_NAMES = {
    FAULT_OVER_TENSION: 'over-tension',
    FAULT_SENSOR_RANGE: 'sensor reading out of range',
    FAULT_COMMS_TIMEOUT: 'no sensor data (comms timeout)',
    FAULT_DEVICE: 'device fault',
    FAULT_EMERGENCY_STOP: 'emergency stop',
    FAULT_HOST_STALL: 'host stalled while driving',
    FAULT_HOST_OVERLOAD: 'host mode missed its control deadlines',
}


def describe_faults(bits: int) -> str:
    """Human-readable list of the fault bits set in `bits`."""
    return ', '.join(name for bit, name in FAULT_NAMES.items() if bits & bit) or 'none'


class Refused(Exception):
    """An event the state machine does not take; the message says why."""


@dataclass(frozen=True)
class Ticket:
    """The right to run one procedure on one actuator, until the next stop."""

    index: int
    kind: str
    epoch: int


class SafetyStateMachine:
    """The state of `n` actuators, changed only through the events below."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.mode = np.full(n, MODE_DISABLED, dtype=np.uint8)
        self.faults = np.zeros(n, dtype=np.uint32)
        self.active = False
        """True while the node is active (lifecycle): nothing drives otherwise."""
        self.epoch = np.zeros(n, dtype=np.int64)
        """Counts the stops of each actuator: a ticket of an older epoch is stale."""
        self.stop_reason = ['not enabled'] * n
        """What ended driving or the last procedure, for refusals and diagnostics."""
        self.stops = np.zeros(n, dtype=np.int64)
        """Counts the stops of each actuator alone (not procedure starts and ends)."""

    # ------------------------------------------------------------- queries
    def driving(self) -> np.ndarray:
        """Which motors may be powered now."""
        return (_DRIVES[self.mode] & (self.faults == 0)) & self.active

    def valid(self, ticket: Ticket) -> bool:
        """True while `ticket`'s procedure may go on."""
        i = ticket.index
        return (self.active and int(self.epoch[i]) == ticket.epoch
                and int(self.mode[i]) == PROCEDURES[ticket.kind])

    def stopped_since(self, i: int, since: Optional[int]) -> Optional[str]:
        """What stopped actuator `i` after its stop count was `since`, or None."""
        if since is None or int(self.stops[i]) == since:
            return None
        return f'cancelled before it started: {self.stop_reason[i]}'

    def check(self, ticket: Ticket) -> None:
        """Raise Refused, with what stopped it, unless `ticket` is still valid."""
        if not self.valid(ticket):
            raise Refused(f'{ticket.kind} cancelled: {self.stop_reason[ticket.index]}')

    # ------------------------------------------------------------- events
    def activate(self) -> None:
        """The node became active: actuators may be enabled (none is, yet)."""
        self.active = True

    def deactivate(self, reason: str = 'node deactivated') -> None:
        """The node stops being active: every actuator stops."""
        self.active = False
        for i in range(self.n):
            self._stop(i, reason)

    def enable(self, i: int, measured: bool, since: Optional[int] = None) -> None:
        """Enter closed-loop tension control; Refused unless DISABLED and ready.

        `since`: the stop count the request was bound to (see `stops`); a stop after it
        refuses the request.
        """
        self.admit(i, since)
        mode = int(self.mode[i])
        if mode == MODE_TENSION:
            return
        if not self.active:
            raise Refused('the node is not active: activate it first')
        if self.faults[i]:
            raise Refused(f'cannot enable with a latched fault: '
                          f'{describe_faults(int(self.faults[i]))}; call clear_fault')
        if mode != MODE_DISABLED:
            raise Refused(f'{MODE_NAMES[mode]} is running: disable to cancel it first')
        if not measured:
            raise Refused('cannot enable before the first sensor reading')
        self.mode[i] = MODE_TENSION

    def disable(self, i: int, reason: str = 'disabled') -> None:
        """Stop driving and end any procedure; a fault stays latched."""
        self._stop(i, reason)

    def latch(self, i: int, bit: int) -> bool:
        """Latch fault `bit`: stop at once. True when the bit was new."""
        new = not self.faults[i] & bit
        self.faults[i] |= bit
        if new or self.mode[i] != MODE_FAULT:
            self._stop(i, f'fault: {describe_faults(int(self.faults[i]))}')
        return bool(new)

    def clear_fault(self, i: int, still: int = 0, since: Optional[int] = None) -> None:
        """Clear the latched faults, into DISABLED; Refused while a cause persists."""
        self.admit(i, since)
        if not self.faults[i]:
            return
        if still:
            raise Refused(f'fault still present: {describe_faults(still)}')
        self.faults[i] = 0
        self.mode[i] = MODE_DISABLED
        self.stop_reason[i] = 'fault cleared; enable to drive'

    def watchdog_disable(self, i: int) -> None:
        """The command watchdog fired with timeout_action 'disable'."""
        if self.mode[i] == MODE_TENSION:
            self._stop(i, 'command watchdog: no tension command within command_timeout')

    def begin(self, i: int, kind: str, since: Optional[int] = None) -> Ticket:
        """Start procedure `kind`; Refused unless its preconditions hold (`since`: enable)."""
        self.admit(i, since)
        mode = int(self.mode[i])
        if not self.active:
            raise Refused('the node is not active: activate it first')
        if self.faults[i]:
            raise Refused(f'latched fault: {describe_faults(int(self.faults[i]))}; '
                          'call clear_fault')
        if mode not in _START_MODES[kind]:
            allowed = ' or '.join(MODE_NAMES[m] for m in _START_MODES[kind])
            raise Refused(f'{kind} needs the actuator {allowed}, it is in '
                          f'{MODE_NAMES[mode]}')
        self.epoch[i] += 1
        self.mode[i] = PROCEDURES[kind]
        return Ticket(i, kind, int(self.epoch[i]))

    def finish(self, ticket: Ticket, into_tension: bool = False,
               reason: Optional[str] = None) -> None:
        """End a procedure that ran its course: into TENSION (pretension) or DISABLED."""
        if not self.valid(ticket):
            return
        i = ticket.index
        self.epoch[i] += 1
        self.mode[i] = MODE_TENSION if into_tension else MODE_DISABLED
        self.stop_reason[i] = reason or f'{ticket.kind} finished'

    # ------------------------------------------------------------- inside
    def admit(self, i: int, since: Optional[int]) -> None:
        """Refused with what stopped actuator `i` if it stopped after `since`."""
        reason = self.stopped_since(i, since)
        if reason is not None:
            raise Refused(reason)

    def _stop(self, i: int, reason: str) -> None:
        self.stops[i] += 1
        self.epoch[i] += 1
        self.stop_reason[i] = reason
        self.mode[i] = MODE_FAULT if self.faults[i] else MODE_DISABLED


__all__ = ['DRIVING_MODES', 'FAULT_COMMS_TIMEOUT', 'FAULT_DEVICE', 'FAULT_EMERGENCY_STOP',
           'FAULT_HOST_OVERLOAD', 'FAULT_HOST_STALL', 'FAULT_NAMES', 'FAULT_OVER_TENSION',
           'FAULT_SENSOR_RANGE', 'MODE_DISABLED', 'MODE_FAULT', 'MODE_NAMES', 'MODE_OPEN_LOOP',
           'MODE_PRETENSION', 'MODE_TARE', 'MODE_TENSION', 'PROCEDURES', 'Refused',
           'SafetyStateMachine', 'Ticket', 'describe_faults']

"""The procedures a caller asks of the control loop, beside commands and enable.

Slack take-up (pretension), the calibration's open-loop drive, the length reference
(set, restored from the store, persisted) and captures of readings for the services
(tare, calibration). `Procedures` is a part of `ControlLoop` (its base class): it works
on the loop's state under the loop's lock, and the loop's cycle runs its per-cycle
parts (`_pretension`, `_apply_restore`, `_serve_captures`).
"""

from __future__ import annotations

import math
from typing import Callable, Dict, Optional

import numpy as np

from ..core.safety import MODE_PRETENSION, Refused, Ticket
from .backend import SensorSample
from .length_store import StoredLength
from .length_store import check as check_stored
from .loop_types import Capture, PRETENSION_DUTY, PRETENSION_KI, PRETENSION_KP


class Procedures:
    """Pretension, calibration drive, length references and captures of a ControlLoop."""

    def stops(self, index: int) -> int:
        """How many stops actuator `index` has had: a request binds itself to this."""
        return int(self.safety.stops[index])

    def stopped_since(self, index: int, since: int) -> Optional[str]:
        """What stopped actuator `index` after its stop count was `since`, or None."""
        return self.safety.stopped_since(index, since)

    def start_pretension(self, index: int, since: Optional[int] = None) -> Optional[str]:
        """Reel in slack gently until the load cell sees pretension_tension, then hold it.

        Only for a slack tendon (below pretension_tension), with no fault, from disabled
        or tension control. On going taut the length reference is set to the actuator's
        `initial_length` and closed-loop control holds the pretension. Returns why not,
        if it cannot start (a stop after `since` included); `pretension_result(index)`
        tells how it ended.
        """
        with self._lock:
            try:
                self.safety.admit(index, since)
                self._pretension_preconditions(index)
                self._begin_pretension(index, since)
            except Refused as e:
                return str(e)
        return None

    def _pretension_preconditions(self, index: int) -> None:
        if not self._measured[index] or not self.observer.initialised[index]:
            raise Refused('no sensor reading yet')
        taut = self.settings[index].pretension_tension
        if self._tension[index] >= taut:
            raise Refused(f'the tendon is already taut: {self._tension[index]:.1f} N, at or '
                          f'above pretension_tension {taut:g} N; relax it first (disable, '
                          'or command 0 N)')

    def _begin_pretension(self, index: int, since: Optional[int] = None) -> None:
        self._pt_ticket[index] = self.safety.begin(index, 'pretension', since)
        self._pt_start[index] = self._t
        self._pt_integral[index] = 0.0
        self._pt_result[index] = None

    def pretension_result(self, index: int) -> Optional[str]:
        """None while taking up slack (or never asked); else 'ok: ...' or the failure."""
        ticket = self._pt_ticket[index]
        if self._pt_result[index] is None and ticket is not None \
                and not self.safety.valid(ticket):
            return f'failed: pretension cancelled: {self.safety.stop_reason[index]}'
        return self._pt_result[index]

    def _pretension(self, duty: np.ndarray, dt: float) -> np.ndarray:
        """Velocity control at pretension_speed for actuators taking up slack."""
        active = self._mode == MODE_PRETENSION
        if not active.any():
            return duty
        for i in np.flatnonzero(active):
            i = int(i)
            s = self.settings[i]
            ticket = self._pt_ticket[i]
            if self._tension[i] >= s.pretension_tension:
                self.observer.set_reference(i, s.initial_length)
                self._referenced[i] = True
                self._restore.pop(i, None)
                self.length_status[i] = (f'referenced by pretension at '
                                         f'{self._tension[i]:.1f} N')
                self._pt_result[i] = (f'ok: taut at {self._tension[i]:.1f} N after '
                                      f'{self._t - self._pt_start[i]:.2f} s; length set to '
                                      f'{s.initial_length:.4f} m')
                self._command[i] = s.pretension_tension
                self._command_time[i] = math.inf  # its own setpoint: no stream to watch
                self.safety.finish(ticket, into_tension=True,
                                   reason='pretension done: holding the pretension')
                self._follow_modes()
            elif self._t - self._pt_start[i] > s.pretension_timeout:
                self._pt_result[i] = (f'failed: no tension after {s.pretension_timeout:g} s '
                                      'of reeling in')
                self.safety.finish(ticket, reason='pretension timed out')
        active = self._mode == MODE_PRETENSION
        error = self._pt_speed - self.observer.velocity
        self._pt_integral = np.where(active, self._pt_integral + PRETENSION_KI * error * dt, 0.0)
        self._pt_integral = np.clip(self._pt_integral, 0.0, PRETENSION_DUTY)
        reel = np.clip(PRETENSION_KP * error + self._pt_integral, 0.0, PRETENSION_DUTY)
        return np.where(active, reel, duty)

    def begin_procedure(self, index: int, kind: str, since: Optional[int] = None) -> Ticket:
        """Start a procedure ('calibration' or 'tare'); raises Refused with the reason.

        Both need the actuator disabled, with no fault, in an active loop (the evidence
        that the tendon may be tared is the tare service's to judge), and no stop after
        `since`, the request's stop count on arrival. Every stop cancels the procedure:
        its ticket goes stale.
        """
        with self._lock:
            ticket = self.safety.begin(index, kind, since)
            if kind == 'calibration':
                self._open_loop_duty[index] = 0.0
                self._open_loop_target[index] = 0.0
            return ticket

    def finish_procedure(self, ticket: Ticket, reason: Optional[str] = None) -> None:
        """End a procedure into DISABLED (a stale ticket changes nothing)."""
        with self._lock:
            self.safety.finish(ticket, reason=reason)

    def procedure_valid(self, ticket: Ticket) -> bool:
        """True while the procedure of `ticket` may go on."""
        return self.safety.valid(ticket)

    def set_open_loop(self, ticket: Ticket, duty: float, ramp_rate: float = math.inf) -> None:
        """Drive the calibration's actuator open loop towards `duty`, at most `ramp_rate`/s.

        Raises Refused if the procedure was cancelled (a stop, a fault, deactivation):
        a cancelled sweep never drives again. A finite ramp keeps the lightly damped
        motor-and-spring mode from ringing up to twice the steady tension.
        """
        if not math.isfinite(duty) or not ramp_rate > 0.0:
            raise ValueError(f'duty {duty!r} must be finite and ramp_rate positive')
        if ticket.kind != 'calibration':
            raise Refused(f'open-loop duty needs a calibration ticket, not {ticket.kind}')
        with self._lock:
            self.safety.check(ticket)
            index = ticket.index
            self._open_loop_target[index] = float(duty)
            self._open_loop_rate[index] = ramp_rate

    def unpowered_for(self, index: int) -> float:
        """How long actuator `index`'s motor has been unpowered (s of loop time)."""
        return self._t - float(self._last_driven[index])

    def set_length_reference(self, index: int, length: float) -> Optional[str]:
        """Declare the current tendon length of actuator `index` (m)."""
        if not math.isfinite(length):
            return f'length {length!r} is not finite'
        if not self.observer.initialised[index]:
            return 'no spool angle reading yet'
        with self._lock:
            self.observer.set_reference(index, float(length))
            self._referenced[index] = True
            self._restore.pop(index, None)
            self.length_status[index] = 'referenced by set_length_reference'
        return None

    def restore_length(self, index: int, entry: StoredLength, tolerance: float) -> None:
        """Restore a saved length reference at the first reading, if it is consistent."""
        with self._lock:
            self._restore[index] = (entry, tolerance)
            if self.observer.initialised[index] and self._sample is not None:
                self._apply_restore(index, float(self._sample.hall_angle[index]))

    def refuse_length_store(self, reason: str) -> None:
        """Say why no length could be restored (e.g. the store failed its checksum)."""
        for i in range(self.n):
            if not self._referenced[i]:
                self.length_status[i] = f'unreferenced: {reason}'

    def stored_lengths(self) -> Dict[str, StoredLength]:
        """What to persist: every referenced actuator's angle, reading and length."""
        with self._lock:
            sample = self._sample
            if sample is None:
                return {}
            ob = self.observer
            return {self.names[i]: StoredLength(float(ob.cumulative_angle[i]),
                                                float(sample.hall_angle[i]),
                                                float(ob.length[i]))
                    for i in range(self.n)
                    if self._referenced[i] and ob.initialised[i]
                    and 0.0 <= sample.hall_angle[i] < 2 * math.pi
                    and math.isfinite(ob.cumulative_angle[i]) and math.isfinite(ob.length[i])}

    def _apply_restore(self, index: int, reading: float) -> None:
        entry, tolerance = self._restore.pop(index)
        ok, offset, reason = check_stored(entry, reading, tolerance)
        if ok:
            ob = self.observer
            ob.cumulative_angle[index] = entry.cumulative_angle
            ob.set_reference(index, entry.length)
            ob.cumulative_angle[index] = entry.cumulative_angle + offset
            self._referenced[index] = True
            self.length_status[index] = reason
        else:
            self.length_status[index] = f'unreferenced: {reason}'

    def mean_load_cell_v(self, index: int, duration: float) -> float:
        """Average raw load-cell voltage of one actuator over `duration` of loop time."""
        samples = self.capture(index, duration, lambda s, i: s.load_cell_v[i])
        values = np.array([v for _, v in samples])
        if values.size == 0 or not np.all(np.isfinite(values)):
            raise RuntimeError('no valid load-cell readings')
        return float(values.mean())

    def capture(self, index: int, duration: float,
                pick: Callable[[SensorSample, int], float] = None,
                timeout: Optional[float] = None, ticket: Optional[Ticket] = None) -> list:
        """Collect (t, value) of one actuator for `duration` seconds of loop time.

        Blocks the caller (not the loop); `pick` chooses the value (default: tension).
        With a `ticket`, raises Refused as soon as its procedure is cancelled (any stop,
        an emergency stop included); any capture raises Refused when the loop stops.
        """
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f'capture duration {duration!r} must be finite and >= 0')
        entry = Capture(index, self._t + duration, pick, ticket)
        with self._lock:
            if not self.safety.active:
                raise Refused('the control loop is not running')
            if ticket is not None:
                self.safety.check(ticket)
            self._captures.append(entry)
        wall = timeout if timeout is not None else 10.0 + duration / max(
            self.real_time_factor if self.real_time_factor > 0 else 1.0, 1e-3) * 2.0
        if not entry.done.wait(wall):
            with self._lock:
                if entry in self._captures:
                    self._captures.remove(entry)
            raise TimeoutError(f'capture of {duration} s did not finish in {wall:.1f} s')
        if entry.cancelled is not None:
            raise Refused(entry.cancelled)
        return entry.rows

    def _cancel_captures(self, all_of_them: bool = False) -> None:
        """End the captures of cancelled procedures (every capture when `all_of_them`)."""
        for entry in list(self._captures):
            ticket = entry.ticket
            if all_of_them or (ticket is not None and not self.safety.valid(ticket)):
                reason = self.safety.stop_reason[entry.index]
                entry.cancelled = (f'{ticket.kind} cancelled: {reason}' if ticket is not None
                                   else f'stopped: {reason}')
                self._captures.remove(entry)
                entry.done.set()

    def _serve_captures(self, sample: SensorSample) -> None:
        for entry in list(self._captures):
            i = entry.index
            value = self._tension[i] if entry.pick is None else entry.pick(sample, i)
            entry.rows.append((self._t, value))
            if self._t >= entry.t_end - 1e-12:
                self._captures.remove(entry)
                entry.done.set()

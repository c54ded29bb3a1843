"""What an actuator board runs at its loop rate in board mode: one implementation, shared.

`BoardLaw` is the board's side of protocol v2 for `n` actuators: the load cell in newtons,
the turn-counting `LengthObserver`, the setpoint rate limit, the setpoint watchdog (hold,
then ramp to zero or cut) and the `TensionController`, the very classes the host mode
runs. The CAN board emulator (`canbus.emulator`) and the sim backend both step it, so the
two behave alike by construction, and a firmware implements what it does from
``doc/can_protocol.md`` (section "Board-side control").

Per actuator it takes either a tension setpoint (the board closes the loop) or a duty
(the host drives: pretension, the calibration's open loop), whichever came last.
"""

from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np

from ..core.controller import ControllerGains, GAIN_NAMES, TensionController
from ..core.observer import LengthObserver, TWO_PI

#: Setpoint-watchdog states of a tension-mode actuator.
SP_FRESH, SP_RAMPING, SP_CUT = 0, 1, 2


class BoardLaw:
    """Board-side tension control of `n` actuators, batched as the core classes are."""

    def __init__(self, n: int, gains: Optional[ControllerGains] = None) -> None:
        self.n = n
        zero = ControllerGains(kp=0.0, ki=0.0, kd=0.0, kff=0.0, kv=0.0, i_limit=0.0)
        self.controller = TensionController(n, gains or zero, duty_limit=1.0)
        self.observer = LengthObserver(n)
        self.load_cell_gain = np.full(n, 100.0)
        self.load_cell_offset = np.zeros(n)
        self.rate_limit = np.full(n, 5000.0)
        """Setpoint rate limit (N/s)."""
        self.duty_limit = np.ones(n)
        self.hold = np.zeros(n)
        """Setpoint watchdog: setpoints may stop this long before the action (s)."""
        self.ramp_on_timeout = np.zeros(n, dtype=bool)
        """True: ramp the setpoint to 0 N after the hold, then cut; False: cut."""
        self.timeout_ramp = np.full(n, 100.0)
        """Ramp rate of the timeout action (N/s)."""
        z = np.zeros(n)
        self.tension_mode = np.zeros(n, dtype=bool)
        self.enable = np.zeros(n, dtype=bool)
        self.target = z.copy()
        self.duty_command = z.copy()
        self.last_command = np.full(n, -math.inf)
        self.setpoint = z.copy()
        """The rate-limited setpoint the controller follows (N)."""
        self.tension = np.full(n, math.nan)
        self.sp_state = np.zeros(n, dtype=np.int8)
        self.output = z.copy()
        self.limited = np.zeros(n, dtype=bool)
        self._was_closing = np.zeros(n, dtype=bool)
        self._origin = z.copy()
        self._was_closed = False
        self._zero = np.zeros(n)  # an array operand: a Python float costs a conversion

    # ----------------------------------------------------------------- configuration
    def configure(self, index: int, values: Dict[str, float]) -> None:
        """Apply settings (names of protocol `SETTINGS`, SI units); gains bumplessly."""
        gains = {k: v for k, v in values.items() if k in GAIN_NAMES}
        if 'duty_limit' in values:
            self.duty_limit[index] = float(values['duty_limit'])
            gains['duty_limit'] = max(float(values['duty_limit']), 1e-9)
        if gains:
            self.controller.set_gains(index, **gains)
        simple = {'load_cell_gain': self.load_cell_gain,
                  'load_cell_offset': self.load_cell_offset,
                  'max_setpoint_rate': self.rate_limit, 'setpoint_hold': self.hold,
                  'setpoint_ramp': self.timeout_ramp}
        for k, arr in simple.items():
            if k in values:
                arr[index] = float(values[k])
        if 'setpoint_action' in values:
            self.ramp_on_timeout[index] = float(values['setpoint_action']) == 1.0
        if 'spool_radius' in values:
            self.observer.spool_radius[index] = float(values['spool_radius'])
        if 'ks_slope' in values:
            self.observer.ks_slope[index] = float(values['ks_slope'])

    # ----------------------------------------------------------------- commands
    def command_tension(self, index: int, tension: float, enable: bool, now: float) -> None:
        """A tension setpoint (N) arrived for actuator `index` at `now` (s)."""
        self.tension_mode[index] = True
        self.target[index] = max(float(tension), 0.0)
        self.enable[index] = bool(enable)
        self.last_command[index] = now
        self.sp_state[index] = SP_FRESH

    def command_duty(self, index: int, duty: float, enable: bool, now: float) -> None:
        """A duty (signed fraction) arrived for actuator `index` at `now` (s)."""
        self.tension_mode[index] = False
        self.duty_command[index] = float(duty)
        self.enable[index] = bool(enable)
        self.last_command[index] = now
        self.sp_state[index] = SP_FRESH

    def command_all(self, tension: np.ndarray, duty: np.ndarray, duty_mode: np.ndarray,
                    enable: np.ndarray, now: float) -> None:
        """Every actuator's command at once (arrays of n), arrived at `now` (s).

        Actuator i gets `command_duty(i, duty[i], enable[i], now)` where `duty_mode[i]`,
        else `command_tension(i, tension[i], enable[i], now)`; one call instead of n.
        """
        dm = np.asarray(duty_mode, dtype=bool)
        self.tension_mode = ~dm
        self.target = np.where(dm, self.target, np.maximum(np.asarray(tension, dtype=float),
                                                           0.0))
        self.duty_command = np.where(dm, np.asarray(duty, dtype=float), self.duty_command)
        self.enable = np.array(enable, dtype=bool)
        self.last_command[:] = now
        self.sp_state[:] = SP_FRESH

    def reset(self, index: int) -> None:
        """Power-on state of one actuator: no command, no turns counted."""
        mask = np.zeros(self.n, dtype=bool)
        mask[index] = True
        self.controller.reset(mask)
        self.controller.adapter.seed(index)  # the estimate is in the board's RAM
        self.observer.reset(mask)
        self.tension_mode[index] = False
        self.enable[index] = False
        self.target[index] = self.duty_command[index] = self.setpoint[index] = 0.0
        self.last_command[index] = -math.inf
        self.sp_state[index] = SP_FRESH
        self._was_closing[index] = False
        self._origin[index] = 0.0

    # ----------------------------------------------------------------- one loop step
    @property
    def multi_turn_angle(self) -> np.ndarray:
        """The board's multi-turn spool angle (rad).

        The first reading plus the turns counted since; its whole turns go in the status
        frame.
        """
        return self._origin + self.observer.cumulative_angle

    def whole_turns(self) -> np.ndarray:
        """floor(multi-turn angle / 2 pi), per actuator (0 before the first reading)."""
        return np.floor(self.multi_turn_angle / TWO_PI).astype(np.int64)

    def step(self, load_cell_v: np.ndarray, hall_angle: np.ndarray, valid: np.ndarray,
             allowed: np.ndarray, duty_alive: np.ndarray, now: float, dt: float) -> np.ndarray:
        """One loop step of length `dt` (s) at board time `now`; returns the duty to apply.

        `allowed`: the board may drive (configured, no fault, booted); `duty_alive`: a duty
        command arrived within WATCHDOG_TIMEOUT_MS (it gates duty mode only; tension mode
        has the setpoint watchdog).
        """
        # At a few actuators numpy's cost is per call: a mask that selects all or none
        # skips its np.where (the result is the same), and `count_nonzero` stands for any().
        n = self.n
        ok = np.asarray(valid, dtype=bool)
        all_ok = np.count_nonzero(ok) == n
        first = ok > self.observer.initialised   # valid now, not initialised before
        self.observer.update(hall_angle, ok, dt)
        if np.count_nonzero(first):
            self._origin[first] = np.asarray(hall_angle, dtype=float)[first]
        y = self.load_cell_gain * (np.asarray(load_cell_v, dtype=float) - self.load_cell_offset)
        self.tension = y if all_ok else np.where(ok, y, self.tension)
        if not (np.count_nonzero(self.enable) or np.count_nonzero(self._was_closing)
                or self._was_closed):
            # Nothing drives, nor did: only the turns are counted (the rest is at rest).
            self.setpoint[:] = 0.0
            self.limited[:] = False
            self.output = np.zeros(n)
            return self.output.copy()

        # Setpoint watchdog (tension mode): hold, then ramp to zero or cut.
        tm = self.tension_mode & self.enable
        late = tm & (now - self.last_command > self.hold) & (self.sp_state == SP_FRESH)
        if np.count_nonzero(late):
            self.sp_state = np.where(late, np.where(self.ramp_on_timeout, SP_RAMPING, SP_CUT),
                                     self.sp_state)
        ramping = tm & (self.sp_state == SP_RAMPING)
        any_ramping = np.count_nonzero(ramping) > 0
        if any_ramping:
            done = ramping & (self.setpoint <= 0.0)
            self.sp_state = np.where(done, SP_CUT, self.sp_state)
        all_tension = np.count_nonzero(self.tension_mode) == n
        alive = self.sp_state != SP_CUT
        if not all_tension:
            alive = np.where(self.tension_mode, alive, duty_alive)
        on = allowed & self.enable & alive
        closing = on & self.tension_mode
        # Entering tension control is bumpless: the setpoint starts at the tension.
        entering = closing > self._was_closing
        if np.count_nonzero(entering):
            start = np.where(np.isfinite(self.tension), self.tension, 0.0).clip(0.0, None)
            self.setpoint = np.where(entering, start, self.setpoint)
        if any_ramping:
            target = np.where(ramping, 0.0, self.target)
            rate = np.where(ramping, np.minimum(self.timeout_ramp, self.rate_limit),
                            self.rate_limit) * dt
        else:
            target, rate = self.target, self.rate_limit * dt
        # The rate-limited setpoint: np.minimum/np.maximum, which np.clip is (at a
        # quarter of np.clip's cost).
        moved = self.setpoint + np.minimum(np.maximum(target - self.setpoint, -rate), rate)
        self.setpoint = moved if np.count_nonzero(closing) == n else \
            np.where(closing, moved, 0.0)
        # A zero setpoint means relax: no duty, no integral against a slack tendon.
        closed = closing & (self.setpoint > self._zero)
        if not all_ok:
            closed &= ok
        measured = self.tension if all_ok else np.where(ok, self.tension, self.setpoint)
        any_closed = np.count_nonzero(closed) > 0
        if any_closed or self._was_closed:
            duty = self.controller.update(self.setpoint, measured, self.observer.velocity,
                                          closed, dt)
        else:  # nothing closes, nor did: its state is clear already (it costs ~0.1 ms)
            duty = np.zeros(n)
        self._was_closed = any_closed
        if not all_tension:
            duty = np.where(self.tension_mode, duty, self.duty_command)
        lim = self.duty_limit
        self.limited = on & (np.abs(duty) > lim)
        duty = np.minimum(np.maximum(duty, -lim), lim)
        if np.count_nonzero(on) < n:
            duty = np.where(on, duty, 0.0)
        self._was_closing = closing
        self.output = duty
        return duty.copy()

    @property
    def watchdog(self) -> np.ndarray:
        """The watchdog of each actuator's mode has fired (tension: hold expired)."""
        return self.tension_mode & (self.sp_state != SP_FRESH)

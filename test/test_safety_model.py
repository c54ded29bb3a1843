"""Model-based test of the safety state machine and the control loop (Hypothesis).

Random sequences of every event a client, the lifecycle or the host can cause (enable,
disable, emergency stops, fault clearing, commands good, bad and stale, procedures and
their steps, parameter changes, deactivation, host stalls) run against a real
ControlLoop over the plant model. After every event and every cycle the invariants of
README's Safety section must hold:

* the duty is non-zero only after an explicit drive request (enable, or a procedure
  start) that followed the last stop of that actuator;
* no refused or stale command ever reaches the loop's command, nor the duty;
* the duty never exceeds max_duty; every call answers; the loop never dies.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

hypothesis = pytest.importorskip('hypothesis')
from hypothesis import HealthCheck, settings, strategies as st  # noqa: E402
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule  # noqa: E402

from tendon_actuator_driver.runtime.control_loop import (  # noqa: E402
    DRIVING_MODES, MODE_DISABLED, MODE_FAULT, MODE_PRETENSION, MODE_TENSION, ControlLoop,
    Refused)
from tendon_actuator_driver.runtime.params import default_settings  # noqa: E402
from tendon_actuator_sim.sim_backend import SimBackend  # noqa: E402

N = 2
actuator = st.integers(0, N - 1)
# Mostly good setpoints, so that sequences reach driving states; the bad ones all occur.
setpoints = st.one_of(
    st.floats(1.0, 300.0), st.floats(1.0, 300.0), st.floats(1.0, 300.0),
    st.floats(-50.0, 0.0), st.floats(300.0, 1e308),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 300.0, 300.0001]))


class SafetyModel(RuleBasedStateMachine):
    """The loop under test, and what the operator is entitled to expect of it."""

    def __init__(self) -> None:
        super().__init__()
        backend = SimBackend([f'a{i}' for i in range(N)], dt=0.001, seed=5, slack=[0.0, 0.004])
        backend.open()
        base = replace(default_settings(), command_timeout=0.03, timeout_action='disable')
        self.loop = ControlLoop(backend, [base] * N)
        self.loop.on_state = lambda snap: None
        self.loop.activate()  # as the node's activation does; `deactivate` is a rule
        self.loop.step()
        self.armed = [False] * N
        """An explicit drive request was accepted since the actuator's last stop."""
        self.accepted = [0.0] * N
        """The newest accepted command: the only one the loop may hold."""
        self.tickets = [None] * N

    # ------------------------------------------------------------- the operator
    def _stopped(self, i: int) -> None:
        self.armed[i] = False

    @rule()
    def activate(self) -> None:
        self.loop.activate()

    @rule()
    def deactivate(self) -> None:
        self.loop.stop('deactivated by the test')
        for i in range(N):
            self._stopped(i)

    @rule(i=actuator, on=st.booleans())
    def enable(self, i, on) -> None:
        loop = self.loop
        mode, faults = int(loop.modes[i]), int(loop.faults[i])
        expected = (not on or mode == MODE_TENSION
                    or (loop.safety.active and faults == 0 and mode == MODE_DISABLED))
        reason = loop.enable(i, on)
        assert (reason is None) == expected, (on, mode, faults, loop.safety.active, reason)
        if not on:
            self._stopped(i)
        elif reason is None:
            if mode != MODE_TENSION:
                self.accepted[i] = 0.0  # enabling never resumes an old command
            self.armed[i] = True

    @rule(i=st.one_of(st.none(), actuator))
    def emergency_stop(self, i) -> None:
        self.loop.emergency_stop(i)
        for k in (range(N) if i is None else [i]):
            self._stopped(k)
            assert self.loop.modes[k] == MODE_FAULT

    @rule(i=actuator)
    def clear_fault(self, i) -> None:
        faulted = bool(self.loop.faults[i])
        reason = self.loop.clear_fault(i)
        if reason is None and faulted:
            # Out of a fault only into DISABLED: driving again needs an enable.
            assert self.loop.modes[i] == MODE_DISABLED and self.loop.faults[i] == 0

    @rule(i=actuator, value=setpoints,
          age=st.sampled_from([0.0, 0.0, 0.0, 0.01, 0.01, 0.4, 0.6, 5.0]))
    def command(self, i, value, age) -> None:
        loop = self.loop
        sent_ns = 0 if age == 0.0 else time.time_ns() - int(age * 1e9)
        ok = (math.isfinite(value) and 0.0 <= value <= loop.settings[i].max_tension
              and age < loop.settings[i].command_max_age and loop.safety.active)
        reason = loop.command(i, value, sent_ns)
        assert (reason is None) == ok, (value, age, reason)
        if ok:
            self.accepted[i] = value

    @rule(i=actuator, kind=st.sampled_from(['calibration', 'tare']))
    def begin_procedure(self, i, kind) -> None:
        try:
            self.tickets[i] = self.loop.begin_procedure(i, kind)
        except Refused:
            return
        self.armed[i] = kind == 'calibration'

    @rule(i=actuator)
    def pretension(self, i) -> None:
        if self.loop.start_pretension(i) is None:
            self.armed[i] = True

    @rule(i=actuator, duty=st.floats(-0.5, 0.5))
    def open_loop(self, i, duty) -> None:
        ticket = self.tickets[i]
        if ticket is None:
            return
        valid = self.loop.procedure_valid(ticket) and ticket.kind == 'calibration'
        try:
            self.loop.set_open_loop(ticket, duty, 10.0)
        except Refused:
            assert not valid
        else:
            assert valid

    @rule(i=actuator)
    def finish_procedure(self, i) -> None:
        if self.tickets[i] is not None:
            self.loop.finish_procedure(self.tickets[i])
            if self.loop.modes[i] == MODE_DISABLED:
                self._stopped(i)

    @rule(i=actuator, change=st.sampled_from([
        ('kff', 0.0), ('kff', 0.005), ('i_limit', 0.0), ('i_limit', 0.3), ('kp', 0.02),
        ('max_duty', 0.05), ('max_duty', 0.9), ('max_tension', 50.0),
        ('max_tension', 300.0), ('timeout_action', 'hold'), ('timeout_action', 'disable'),
        ('command_timeout', 0.0), ('command_timeout', 0.03)]))
    def set_parameter(self, i, change) -> None:
        key, value = change
        s = self.loop.settings[i]
        if key in ('kff', 'i_limit', 'kp'):
            s = replace(s, gains=replace(s.gains, **{key: value}))
        else:
            s = replace(s, **{key: value})
        self.loop.apply_settings(i, s)
        if key == 'max_tension':
            self.accepted[i] = min(self.accepted[i], value)

    @rule(gap=st.sampled_from([0.03, 0.2, 0.6, 2.0]))
    def host_stall(self, gap) -> None:
        driving = self.loop.safety.driving()
        self.loop._gap = gap  # as the hardware loop measures it after a stall
        self._cycle()
        if gap >= self.loop.stall_limit:
            assert not self.loop.safety.driving()[driving].any()

    @rule(cycles=st.sampled_from([1, 2, 5, 20, 40, 80]))
    def run(self, cycles) -> None:
        for _ in range(cycles):
            self._cycle()

    # ------------------------------------------------------------- the checks
    def _cycle(self) -> None:
        before = self.loop.modes
        self.loop.step()
        assert self.loop.error is None
        for i in range(N):
            if before[i] == MODE_PRETENSION and self.loop.modes[i] == MODE_TENSION:
                # Taut: the pretension routine holds its own setpoint.
                self.accepted[i] = self.loop.settings[i].pretension_tension
            if self.loop.modes[i] not in DRIVING_MODES or self.loop.faults[i]:
                self._stopped(i)  # a stop the loop made itself: a fault, the watchdog
        self.check_duty()

    def check_duty(self) -> None:
        """The duty each cycle computed and sent (events act from the next cycle)."""
        loop = self.loop
        duty = loop._duty
        for i in range(N):
            if duty[i] != 0.0:
                assert self.armed[i], f'actuator {i} driven ({duty[i]}) without a request'
                assert loop.modes[i] in DRIVING_MODES and loop.faults[i] == 0
            assert abs(duty[i]) <= loop.settings[i].max_duty + 1e-12

    @invariant()
    def only_accepted_commands(self) -> None:
        np.testing.assert_array_equal(self.loop._command, self.accepted)

    @invariant()
    def counters_consistent(self) -> None:
        c = self.loop.counters
        assert np.all(c.stale_commands <= c.setpoints_refused)


TestSafetyModel = SafetyModel.TestCase
TestSafetyModel.settings = settings(max_examples=300, stateful_step_count=50, deadline=None,
                                    suppress_health_check=[HealthCheck.too_slow])

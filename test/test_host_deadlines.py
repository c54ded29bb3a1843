"""Host mode under load: a loop that cannot keep its deadlines faults what it drives.

Reproduction: under a CPU hog (load 6.6-7.2) host mode lost control with no fault: the
true tension swung 0-196 N for a 150 N command. The loop here runs over the plant model
as hardware would (its time is its clock's), stepped by hand with a fake clock whose
cycles come late where the test says: no real hog, no timing in the assertions.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from tendon_actuator_driver.runtime.control_loop import (
    DEADLINE_GAP_PERIODS, FAULT_HOST_OVERLOAD, MODE_FAULT, MODE_TENSION, ControlLoop)
from tendon_actuator_driver.runtime.loop_types import (DEADLINE_SHARE, DEADLINE_WINDOW,
                                                       DeadlineWatch)
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_sim.sim_backend import SimBackend


class FakeClock:
    """Monotonic time that the test advances: one period a cycle, or more when late."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def hardware_loop():
    """A host-mode actuator (a) and a board-mode one (b), the plant model as hardware."""
    backend = SimBackend(['a', 'b'], dt=0.001, seed=2, slack=[0.0, 0.0])
    backend.simulated = False  # its deadlines are real: the loop's time is its clock's
    backend.open()
    base = default_settings()
    loop = ControlLoop(backend, [replace(base, control_location='host'),
                                 replace(base, control_location='board')])
    loop.clock = clock = FakeClock()
    loop.activate()
    return loop, clock


def run(loop, clock, cycles, late_every=0, late_periods=DEADLINE_GAP_PERIODS + 1):
    for k in range(cycles):
        late = late_every and k % late_every == late_every - 1
        clock.now += loop.period * (late_periods if late else 1.0)
        loop.step()


@pytest.mark.parametrize('late_every, faults', [
    (0, False),                                  # on time
    (round(1 / DEADLINE_SHARE) + 5, False),      # under the share: no fault
    (round(1 / DEADLINE_SHARE) - 5, True),       # over it: the host-mode actuator faults
])
def test_host_mode_faults_when_it_misses_too_many_deadlines(late_every, faults):
    loop, clock = hardware_loop()
    run(loop, clock, 50)
    for i in (0, 1):
        assert loop.enable(i, True) is None and loop.command(i, 50.0) is None
    run(loop, clock, 2 * DEADLINE_WINDOW, late_every)
    host, board = 0, 1
    if not faults:
        assert loop.modes[host] == MODE_TENSION and loop.faults[host] == 0
        return
    assert loop.faults[host] & FAULT_HOST_OVERLOAD and loop.modes[host] == MODE_FAULT
    assert loop._duty[host] == 0.0
    assert 'host mode missed its control deadlines' in loop.safety.stop_reason[host]
    assert 'cycles late' in loop.deadlines.describe()
    # The board closes b's loop itself: late host cycles do not take its control away.
    assert loop.modes[board] == MODE_TENSION and loop.faults[board] == 0
    # The fault holds while the loop is still late, and clears once it is on time again.
    assert 'still present' in loop.clear_fault(host)
    run(loop, clock, DEADLINE_WINDOW)
    assert loop.clear_fault(host) is None
    assert loop.modes[host] != MODE_TENSION  # out of a fault only into DISABLED


def test_a_loop_that_is_late_while_nothing_drives_faults_nothing_until_enabled():
    loop, clock = hardware_loop()
    run(loop, clock, DEADLINE_WINDOW, late_every=2)  # a hog: every other cycle late
    assert loop.faults[0] == 0
    assert loop.enable(0, True) is None
    run(loop, clock, 1, late_every=2)
    assert loop.faults[0] & FAULT_HOST_OVERLOAD  # at its first cycle: never driven late


def test_the_deadline_watch_counts_a_sliding_window():
    watch = DeadlineWatch(window=10, share=0.2)
    assert not any(watch.record(k >= 8) for k in range(10))  # 2 of 10: at the share
    assert watch.record(True)  # 3 of the last 10
    for _ in range(10):
        watch.record(False)
    assert watch.late == 0 and not watch.overloaded

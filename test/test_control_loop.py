"""The control loop's safety and bookkeeping, over the plant and over scripted sensors."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from tendon_actuator_driver.runtime.backend import Backend, SensorSample
from tendon_actuator_driver.runtime.control_loop import (
    FAULT_COMMS_TIMEOUT, FAULT_EMERGENCY_STOP, FAULT_OVER_TENSION, FAULT_SENSOR_RANGE,
    MODE_DISABLED, MODE_FAULT, MODE_TENSION, ActuatorSettings, ControlLoop, Refused)
from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_sim.sim_backend import SimBackend

GAIN = PlantParams().load_cell_gain
OFFSET = PlantParams().load_cell_offset


class ScriptedBackend(Backend):
    """Sensors set by the test; every duty written is kept."""

    simulated = True

    def __init__(self, n: int = 1) -> None:
        super().__init__([f'a{i}' for i in range(n)])
        self.tension = np.zeros(n)
        self.hall = np.full(n, 1.0)
        self.valid = np.ones(n, dtype=bool)
        self.load_cell_v = None
        self.written = []

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def read(self) -> SensorSample:
        v = self.tension / GAIN + OFFSET if self.load_cell_v is None else self.load_cell_v
        return SensorSample(0.0, np.array(v, dtype=float), self.hall.copy(),
                            np.zeros(self.n), self.valid.copy())

    def write(self, duty, enable) -> None:
        self.written.append(np.array(duty))


def make_loop(backend, **changes) -> ControlLoop:
    settings = replace(default_settings(), **changes)
    loop = ControlLoop(backend, [settings] * backend.n)
    loop.activate()
    loop.on_state = lambda snap: None
    return loop


def run(loop: ControlLoop, seconds: float) -> None:
    for _ in range(int(round(seconds / loop.period))):
        loop.step()


@pytest.fixture
def sim_loop():
    backend = SimBackend(['a', 'b'], dt=1e-3, slack=[0.0, 0.0], seed=1)
    backend.open()
    loop = make_loop(backend)
    run(loop, 0.01)
    yield loop
    backend.close()


@pytest.mark.parametrize('value, words', [
    (math.nan, 'not a finite'), (math.inf, 'not a finite'), (-1.0, 'negative'),
    (300.5, 'above max_tension'), ('12', 'not a finite'),
])
def test_bad_setpoints_are_refused_counted_and_never_forwarded(sim_loop, value, words):
    assert sim_loop.enable(0, True) is None
    assert sim_loop.command(0, 80.0) is None
    reason = sim_loop.command(0, value)
    assert reason is not None and words in reason
    assert sim_loop.counters.setpoints_refused[0] == 1
    run(sim_loop, 0.05)
    assert sim_loop.snapshot().command[0] == 80.0


def test_duty_never_exceeds_its_limit_whatever_the_gains(sim_loop):
    sim_loop.apply_settings(0, replace(default_settings(), max_duty=0.3,
                                       gains=replace(default_settings().gains, kp=1.0,
                                                     ki=100.0, kff=0.1)))
    # What reaches the motor: the plant's input, whether the board (default) or the host
    # closes the loop.
    written = []
    plant = sim_loop.backend.plant
    original = plant.step
    plant.step = lambda duty: (written.append(np.array(duty)), original(duty))
    sim_loop.enable(0, True)
    for target in (300.0, 0.0, 250.0):
        sim_loop.command(0, target)
        run(sim_loop, 0.3)
    duty = np.array(written)
    assert np.max(np.abs(duty[:, 0])) <= 0.3 + 1e-12
    assert np.max(np.abs(duty[:, 0])) == pytest.approx(0.3)  # it did saturate
    assert np.all(duty[:, 1] == 0.0)  # the disabled one never moved


def test_state_before_first_reading_says_so():
    backend = ScriptedBackend()
    backend.valid[:] = False
    loop = make_loop(backend)
    run(loop, 0.01)
    snap = loop.snapshot()
    assert not snap.measured[0]
    assert math.isnan(snap.tension[0]) and math.isnan(snap.length[0])
    assert loop.enable(0, True) == 'cannot enable before the first sensor reading'
    assert loop.faults[0] == 0


def test_over_tension_latches_until_cleared():
    backend = ScriptedBackend()
    loop = make_loop(backend, max_tension=100.0, tension_fault_margin=10.0)
    run(loop, 0.01)
    loop.enable(0, True)
    loop.command(0, 50.0)
    backend.tension[:] = 111.0
    run(loop, 0.01)
    assert loop.faults[0] == FAULT_OVER_TENSION and loop.modes[0] == MODE_FAULT
    assert np.all(np.array(backend.written[-5:]) == 0.0)
    assert 'still present' in loop.clear_fault(0)
    backend.tension[:] = 20.0
    run(loop, 0.01)
    assert loop.modes[0] == MODE_FAULT  # latched, not self-clearing
    assert loop.clear_fault(0) is None
    assert loop.modes[0] == MODE_DISABLED and loop.faults[0] == 0
    assert loop.counters.faults_latched[0] == 1


@pytest.mark.parametrize('field, value', [
    ('load_cell_v', [np.nan]), ('load_cell_v', [9.0]), ('hall', [7.0]), ('hall', [-0.1]),
])
def test_sensor_out_of_physical_range_latches(field, value):
    backend = ScriptedBackend()
    loop = make_loop(backend)
    run(loop, 0.01)
    loop.enable(0, True)
    setattr(backend, field, np.array(value))
    run(loop, 0.005)
    assert loop.faults[0] & FAULT_SENSOR_RANGE
    assert backend.written[-1][0] == 0.0


def test_lost_sensor_data_latches_comms_fault():
    backend = ScriptedBackend()
    loop = make_loop(backend)
    run(loop, 0.01)
    loop.enable(0, True)
    backend.valid[:] = False
    run(loop, 0.005)
    assert loop.faults[0] & FAULT_COMMS_TIMEOUT
    assert backend.written[-1][0] == 0.0


def test_emergency_stop_all(sim_loop):
    for i in range(2):
        sim_loop.enable(i, True)
        sim_loop.command(i, 60.0)
    run(sim_loop, 0.2)
    sim_loop.emergency_stop()
    run(sim_loop, 0.01)
    assert np.all(sim_loop.faults == FAULT_EMERGENCY_STOP)
    assert np.all(sim_loop.snapshot().duty == 0.0)
    assert 'latched fault' in sim_loop.enable(0, True)
    assert sim_loop.clear_fault(0) is None and sim_loop.enable(0, True) is None


@pytest.mark.parametrize('action', ['hold', 'zero', 'disable'])
def test_watchdog_applies_its_action(sim_loop, action):
    sim_loop.apply_settings(0, replace(default_settings(), command_timeout=0.2,
                                       timeout_action=action))
    sim_loop.enable(0, True)
    sim_loop.command(0, 100.0)
    run(sim_loop, 0.19)
    assert not sim_loop.watchdog_tripped[0]
    run(sim_loop, 0.05)
    assert sim_loop.watchdog_tripped[0] and sim_loop.counters.watchdog_trips[0] == 1
    run(sim_loop, 0.3)
    snap = sim_loop.snapshot()
    if action == 'hold':
        assert snap.setpoint[0] == pytest.approx(100.0) and snap.mode[0] == MODE_TENSION
    elif action == 'zero':
        assert snap.setpoint[0] == pytest.approx(0.0) and snap.mode[0] == MODE_TENSION
    else:
        assert snap.mode[0] == MODE_DISABLED and snap.duty[0] == 0.0
    # A fresh command clears the trip; after 'disable' it does not drive again: only an
    # explicit enable does.
    sim_loop.command(0, 90.0)
    run(sim_loop, 0.01)
    assert not sim_loop.watchdog_tripped[0]
    if action == 'disable':
        assert sim_loop.modes[0] == MODE_DISABLED and sim_loop.snapshot().duty[0] == 0.0
        assert sim_loop.enable(0, True) is None
    assert sim_loop.modes[0] == MODE_TENSION


@pytest.mark.parametrize('location', ['board', 'host'])
def test_gain_change_is_bumpless(sim_loop, location):
    sim_loop.apply_settings(0, replace(sim_loop.settings[0], control_location=location))
    applied = []
    plant = sim_loop.backend.plant
    original = plant.step
    plant.step = lambda duty: (applied.append(float(duty[0])), original(duty))
    sim_loop.enable(0, True)
    sim_loop.command(0, 120.0)
    run(sim_loop, 1.0)
    before, snap0 = applied[-1], sim_loop.snapshot()
    s = sim_loop.settings[0]
    sim_loop.apply_settings(0, replace(s, gains=replace(s.gains, kp=s.gains.kp * 3,
                                                        ki=s.gains.ki * 2)))
    run(sim_loop, 0.001)
    snap1 = sim_loop.snapshot()
    # Bumpless: the duty moves only as the new law moves it for this cycle's change of
    # input (the load cell's noise times the tripled kp, the Hall's through kv).
    moved = (s.gains.kp * 3 * ((snap1.setpoint - snap1.tension) - (snap0.setpoint - snap0.tension))
             - s.gains.kv * (snap1.velocity - snap0.velocity))[0]
    assert abs(applied[-1] - before - moved) < 0.01
    if location == 'board':  # the gains reached the board's own controller
        assert sim_loop.backend.law.controller.kp[0] == pytest.approx(s.gains.kp * 3)


def test_stop_leaves_motors_unpowered(sim_loop):
    sim_loop.enable(0, True)
    sim_loop.command(0, 100.0)
    run(sim_loop, 0.3)
    assert sim_loop.snapshot().duty[0] != 0.0
    written = []
    sim_loop.backend.write = lambda duty, enable: written.append((np.array(duty), enable))
    sim_loop.stop()
    duty, enable = written[-1]
    assert np.all(duty == 0.0) and not np.any(enable)
    assert sim_loop.modes[0] == MODE_DISABLED


def test_settings_reject_beyond_hardware():
    loop = make_loop(ScriptedBackend(), max_tension=1000.0)
    assert loop.check_setpoint(0, 349.0) is None
    assert 'above max_tension' in loop.check_setpoint(0, 351.0)


def test_actuator_settings_defaults_are_safe():
    s = ActuatorSettings()
    assert s.max_tension <= 350.0 and 0.0 < s.max_duty <= 1.0


def test_loop_thread_takes_its_realtime_priority():
    import os
    import time
    backend = ScriptedBackend()
    loop = ControlLoop(backend, [default_settings()], priority=10)
    loop.start()
    try:
        deadline = time.monotonic() + 2.0
        while loop.counters.cycles < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        if loop.priority_error is not None:
            pytest.skip(loop.priority_error)  # not allowed here: said, not silently ignored
        assert os.sched_getscheduler(loop._thread.native_id) == os.SCHED_FIFO
        assert os.sched_getparam(loop._thread.native_id).sched_priority == 10
    finally:
        loop.stop()


# ------------------------------------------------------------ found by the safety review

def test_clear_fault_clears_only_the_faults_it_was_asked_about(sim_loop):
    sim_loop.emergency_stop(0)
    seen = int(sim_loop.faults[0])
    sim_loop._latch(0, FAULT_OVER_TENSION)  # latched while the clear was on its way
    reason = sim_loop.clear_fault(0, seen)
    assert reason is not None and 'over-tension' in reason
    assert sim_loop.faults[0] & FAULT_EMERGENCY_STOP and sim_loop.modes[0] == MODE_FAULT
    assert sim_loop.clear_fault(0, int(sim_loop.faults[0])) is None


def test_a_bad_hall_reading_faults_but_leaves_the_observer_usable():
    backend = ScriptedBackend()
    loop = make_loop(backend)
    run(loop, 0.01)
    assert loop.set_length_reference(0, 0.3) is None
    backend.hall[0] = math.nan
    run(loop, 0.002)
    assert loop.faults[0] & FAULT_SENSOR_RANGE
    backend.hall[0] = 1.0
    run(loop, 0.01)
    snap = loop.snapshot()
    assert math.isfinite(snap.length[0]) and math.isfinite(snap.spool_angle[0])
    assert all(math.isfinite(e.cumulative_angle) for e in loop.stored_lengths().values())
    assert loop.clear_fault(0) is None and loop.enable(0, True) is None


def test_raising_max_duty_after_a_clamp_is_bumpless(sim_loop):
    s = sim_loop.settings[0]
    sim_loop.apply_settings(0, replace(s, max_duty=0.2))
    sim_loop.enable(0, True)
    sim_loop.command(0, 150.0)
    run(sim_loop, 1.0)
    before = sim_loop.snapshot().duty[0]
    assert before == pytest.approx(0.2)  # clamped: 150 N needs about 0.32
    sim_loop.apply_settings(0, replace(s, max_duty=0.9))
    duties = []
    for _ in range(20):
        run(sim_loop, 0.001)
        duties.append(sim_loop.snapshot().duty[0])
    # Each cycle moves by the velocity damping's quantisation noise (kv times the Hall
    # steps, ~0.03); without bumpless transfer it would jump to the unclamped ~0.74.
    assert abs(np.mean(duties) - before) < 0.05, duties
    run(sim_loop, 2.0)
    assert sim_loop.snapshot().duty[0] > 0.25  # and the new limit does take effect


def test_a_sweep_above_max_tension_ends_before_the_fault(sim_loop):
    ticket = sim_loop.begin_procedure(0, 'calibration')
    sim_loop.set_open_loop(ticket, 0.4, 1.0)
    s = sim_loop.settings[0]
    # A wide margin: once the motor is cut, the lightly damped tendon rings on for a while.
    sim_loop.apply_settings(0, replace(s, max_tension=80.0, tension_fault_margin=50.0))
    run(sim_loop, 1.5)
    assert sim_loop.modes[0] == MODE_DISABLED and sim_loop.faults[0] == 0
    with pytest.raises(Refused, match='above max_tension'):
        sim_loop.set_open_loop(ticket, 0.1)


def test_calibration_starts_only_disabled(sim_loop):
    sim_loop.enable(0, True)
    with pytest.raises(Refused, match='disabled'):
        sim_loop.begin_procedure(0, 'calibration')


class StallingBackend(ScriptedBackend):
    """A backend whose read blocks once for `block` s, or raises once."""

    simulated = False

    def __init__(self) -> None:
        super().__init__()
        self.block = 0.0
        self.fail = False

    def read(self):
        if self.fail:
            self.fail = False
            raise OSError('the transport died')
        if self.block:
            time.sleep(self.block)
            self.block = 0.0
        return super().read()


def wait_for(predicate, timeout=3.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline
        time.sleep(0.005)


def test_never_two_loop_threads():
    backend = StallingBackend()
    loop = ControlLoop(backend, [default_settings()])
    loop.start()
    wait_for(lambda: loop.counters.cycles > 5)
    backend.block = 2.5
    time.sleep(0.05)
    loop.stop()  # gives up waiting after 2 s: the thread is still in its read
    try:
        loop.start()
    except RuntimeError:
        pass  # refused while the old thread lives: fine too
    time.sleep(1.0)
    names = [t.name for t in threading.enumerate()]
    assert names.count('control_loop') <= 1
    loop.stop()
    wait_for(lambda: 'control_loop' not in [t.name for t in threading.enumerate()])


def test_a_dead_loop_leaves_nothing_enabled():
    backend = StallingBackend()
    loop = ControlLoop(backend, [default_settings()])
    loop.start()
    wait_for(lambda: loop.counters.cycles > 5)
    backend.fail = True
    wait_for(lambda: not loop.running)
    assert isinstance(loop.error, OSError)
    assert 'not active' in loop.enable(0, True)
    with pytest.raises(Refused):
        loop.begin_procedure(0, 'tare')


class StampedBackend(ScriptedBackend):
    """Readings with the time each was taken: a stalled link delivers a late one."""

    def __init__(self) -> None:
        super().__init__(1)
        self.reading_time = 0.0

    def read(self) -> SensorSample:
        s = super().read()
        s.reading_time = np.array([self.reading_time])
        return s


@pytest.mark.parametrize('gap, step, refused', [
    (0.001, 0.03, None),             # 30 rad/s over 1 ms: a fast but physical spool
    (0.080, 3.0, 'reading gap'),     # 80 ms: at 60 rad/s it may have turned 0.8 turn
    (0.001, 0.5, 'implies 500'),     # half a radian in a millisecond: not a spool
])
def test_host_observer_refuses_what_it_cannot_unwrap(gap, step, refused):
    be = StampedBackend()
    loop = make_loop(be, control_location='host')
    for k in range(20):  # a still spool, read every millisecond
        be.reading_time = k * 0.001
        loop.step()
    assert loop.set_length_reference(0, 0.25) is None
    assert loop.snapshot().length_referenced[0]
    be.reading_time += gap
    be.hall = (be.hall + step) % (2 * math.pi)
    loop.step()
    snap = loop.snapshot()
    if refused is None:
        assert snap.length_referenced[0]
        assert snap.spool_angle[0] == pytest.approx(step)
    else:
        # Never silently wrong: unreferenced, and the reason says why.
        assert not snap.length_referenced[0]
        assert refused in loop.length_status[0] and 'unreferenced' in loop.length_status[0]


@pytest.mark.parametrize('late_periods, level', [
    ([0.1] * 1000, 'ok'),                 # on time
    ([0.1] * 900 + [3.0] * 100, 'warn'),  # 10 % late
    ([3.0] * 600 + [0.1] * 400, 'error'),  # most of them late
    ([0.1] * 999 + [80.0], 'error'),      # fallen far behind just now
])
def test_diagnostics_warn_on_missed_deadlines(late_periods, level):
    from tendon_actuator_driver.runtime.diagnostics import deadline_health
    be = ScriptedBackend()
    be.simulated = False  # hardware: its deadlines are real
    loop = make_loop(be)
    for x in late_periods:
        loop.counters.record_wakeup(x * loop.period)
    got, message, missed = deadline_health(loop)
    assert got == level, message
    if level != 'ok':
        assert 'cycles' in message

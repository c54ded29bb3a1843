"""Board mode and protocol v2 against the emulated boards on python-can's virtual bus."""

import time
import uuid
from dataclasses import replace

import numpy as np
import pytest

from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.canbus.can_backend import CanBackend
from tendon_actuator_driver.canbus.emulator import ActuatorBoardEmulator
from tendon_actuator_driver.core.errors import ConfigurationError
from tendon_actuator_driver.runtime.control_loop import ControlLoop
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_sim.sim_backend import SimBackend

IDS = [1, 2]
NAMES = ['a', 'b']


def wait_until(predicate, timeout=3.0, what='condition'):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.005)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


@pytest.fixture
def bench():
    made = []

    def make(**emulator):
        channel = f'board_{uuid.uuid4().hex}'
        emu = ActuatorBoardEmulator(IDS, channel=channel, seed=0, **emulator).start()
        be = CanBackend(NAMES, IDS, interface='virtual', channel=channel,
                        locations=['board'] * 2, state_rates=[500.0] * 2)
        be.open()
        made.append((emu, be))
        return emu, be
    yield make
    for emu, be in made:
        be.close()
        emu.close()


def test_over_budget_configuration_is_refused_naming_load_and_remedy():
    with pytest.raises(ConfigurationError) as e:
        CanBackend([f'm{k}' for k in range(8)], list(range(1, 9)), interface='virtual',
                   channel='unused', locations=['host'] * 8)
    assert '137%' in str(e.value) and 'state_rate' in str(e.value)
    # The eight-actuator arm of config/eight_actuators.yaml fits in board mode.
    CanBackend([f'm{k}' for k in range(8)], list(range(1, 9)), interface='virtual',
               channel='unused', locations=['board'] * 8, state_rates=[200.0] * 2 + [100.0] * 6)


def test_identity_mismatch_refuses_the_board(bench):
    emu, be = bench(protocol=1)
    wait_until(lambda: be.diagnostics()[0]['board refused'] != '', what='refusal')
    assert 'protocol 1' in be.diagnostics()[0]['board refused']
    assert be.read().device_faults[0] & p.DeviceFault.CONFIG_REFUSED
    assert not emu.board(1).configured


def test_wrong_sign_convention_refuses_the_board(bench):
    emu, be = bench(conventions=p.Convention.HALL_REEL_IN | p.Convention.DUTY_REELS_IN)
    wait_until(lambda: be.diagnostics()[0]['board refused'] != '', what='refusal')
    assert 'sign conventions' in be.diagnostics()[0]['board refused']
    assert not emu.board(1).configured


def test_lost_duty_limit_never_leaves_the_power_on_limit(bench):
    channel = f'board_{uuid.uuid4().hex}'
    emu = ActuatorBoardEmulator(IDS, channel=channel, seed=0).start()
    emu.drop_config(1, p.ConfigKey.DUTY_LIMIT, 1)
    be = CanBackend(NAMES, IDS, interface='virtual', channel=channel,
                    settings={'duty_limit': 0.4})
    try:
        be.open()
        wait_until(lambda: be.board_configured(0), what='configured after the retry')
        b = emu.board(1)
        assert b.commits_refused >= 1  # the first COMMIT counted one setting too few
        assert b.config['DUTY_LIMIT'] == pytest.approx(0.4)
    finally:
        be.close()
        emu.close()


def test_refused_duty_limit_disables_with_the_reason(bench):
    emu, be = bench(config_ranges={p.ConfigKey.DUTY_LIMIT: (0.0, 0.5, 1.0)})
    be.configure_actuator(0, {'duty_limit': 0.9})
    wait_until(lambda: 'DUTY_LIMIT' in be.diagnostics()[0]['board refused'], what='refusal')
    assert be.read().device_faults[0] & p.DeviceFault.CONFIG_REFUSED
    assert emu.board(1).config['DUTY_LIMIT'] == 1.0 or not emu.board(1).enabled


def test_lost_clear_is_repeated(bench):
    emu, be = bench()
    wait_until(lambda: be.board_configured(0), what='configured')
    emu.raise_fault(1, p.DeviceFault.OVERTEMPERATURE)
    wait_until(lambda: be.read().device_faults[0] != 0, what='fault seen')
    emu.drop_config(1, p.ConfigKey.CLEAR_FAULTS, 1)
    assert be.clear_faults(0, timeout=1.0)
    assert emu.board(1).faults == 0 and be.link_stats(0).clears_sent >= 2


def test_reset_seen_only_in_the_heartbeat_counts(bench):
    emu, be = bench()
    wait_until(lambda: be.board_configured(0), what='configured')
    time.sleep(0.3)
    emu.reset_board(1, keep_config=True)
    wait_until(lambda: be.link_stats(0).board_resets == 1, what='reset counted')
    time.sleep(0.3)
    assert be.link_stats(0).board_resets == 1


@pytest.mark.parametrize('fd', [False, True], ids=['classic', 'fd'])
def test_board_mode_matches_the_sim_step_response(fd):
    """Driver (board mode) + CAN (classic or FD) + emulator and the sim: same 150 N step."""
    settings = [replace(default_settings(), control_location='board')]
    sim = SimBackend(['a'], dt=1e-3, slack=[0.0], seed=4)
    sim.open()
    loop = ControlLoop(sim, settings)
    loop.activate()
    for _ in range(100):
        loop.step()
    assert loop.enable(0, True) is None and loop.command(0, 150.0) is None
    sim_t = []
    for _ in range(3000):
        loop.step()
        sim_t.append(sim.plant.tension[0])
    be = CanBackend(['a'], [1], emulate=True, locations=['board'], state_rates=[500.0],
                    emulator_options={'seed': 4, 'slack': [0.0]}, fd=fd)
    with be:
        loop = ControlLoop(be, settings)
        loop.start()
        try:
            wait_until(lambda: be.board_configured(0), what='configured')
            time.sleep(0.1)
            assert loop.enable(0, True) is None and loop.command(0, 150.0) is None
            t0 = time.monotonic()
            can_t = []
            while time.monotonic() - t0 < 3.0:
                can_t.append((time.monotonic() - t0, be.emulator.plant.tension[0]))
                time.sleep(0.01)
        finally:
            loop.stop()
        # On an FD bus the commands went as SETPOINT_FD, the status as FD STATUS.
        assert be.emulator.board(1).config['FRAME_FORMAT'] == (1.0 if fd else 0.0)
        assert be.link_stats(0).classic_status == 0
    can_t = np.array(can_t)
    sim_t = np.array(sim_t)
    for t in (1.0, 2.0, 2.9):
        want = sim_t[int(t * 1000)]
        got = can_t[np.argmin(np.abs(can_t[:, 0] - t)), 1]
        assert got == pytest.approx(want, rel=0.02), t


def test_the_sims_boards_take_settings_between_loop_steps_never_during_one():
    """A gain change waits for the board's loop step in progress, as a board's CONFIG does.

    Reproduction (CI, board-mode sim): `ros2 param set` runs on the node's parameter
    thread while the loop thread steps the sim's boards; a change that landed inside a
    step lost its bumpless transfer and the duty jumped by the feedforward's change.
    """
    import threading
    sim = SimBackend(['a'], dt=1e-3, slack=[0.0], seed=4)
    sim.open()
    loop = ControlLoop(sim, [replace(default_settings(), control_location='board')])
    loop.activate()
    for _ in range(20):
        loop.step()
    inside, release, calling = threading.Event(), threading.Event(), threading.Event()
    step = sim.law.step

    def slow_step(*args):
        inside.set()
        assert release.wait(5.0)
        return step(*args)

    sim.law.step = slow_step
    reader = threading.Thread(target=sim.read)
    reader.start()
    assert inside.wait(5.0)

    def configure():
        calling.set()
        sim.configure_actuator(0, {'kff': 0.002})

    writer = threading.Thread(target=configure)
    writer.start()
    try:
        assert calling.wait(5.0)
        writer.join(0.2)
        assert writer.is_alive(), 'the settings landed inside a loop step'
    finally:
        release.set()
    reader.join(5.0)
    writer.join(5.0)
    assert not writer.is_alive() and sim.law.controller.kff[0] == 0.002


@pytest.mark.parametrize('action', ['ramp', 'cut'])
def test_setpoint_watchdog_holds_then_acts(bench, action):
    emu, be = bench()
    be.configure_actuator(0, {'kp': 0.008, 'ki': 0.03, 'kff': 1 / 465, 'kv': 14.0,
                              'i_limit': 0.15, 'i_band': 3.0, 'load_cell_offset': 0.5,
                              'setpoint_hold': 0.3, 'setpoint_ramp': 200.0,
                              'setpoint_action': 1.0 if action == 'ramp' else 0.0})
    wait_until(lambda: be.board_configured(0), what='configured')
    on = np.array([True, False])

    def stream(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            be.write_commands(np.array([100.0, 0.0]), np.zeros(2), np.zeros(2, bool), on)
            time.sleep(0.002)
    stream(2.0)
    held = emu.plant.tension[0]
    assert held == pytest.approx(100.0, abs=8.0)
    time.sleep(0.2)  # a host stall shorter than the hold: nothing changes
    b = emu.board(1)
    assert b.enabled and not b.watchdog and b.setpoint == pytest.approx(100.0)
    assert emu.plant.tension[0] == pytest.approx(held, abs=3.0)
    time.sleep(0.25)  # past the hold
    b = emu.board(1)
    assert b.watchdog
    if action == 'ramp':
        assert b.enabled and b.setpoint < 100.0
        wait_until(lambda: not emu.board(1).enabled, 2.0, 'cut once at 0 N')
    else:
        assert not b.enabled
    stream(0.05)  # setpoints again: it drives again, no stale ramp left
    assert emu.board(1).enabled and not emu.board(1).watchdog


def test_the_boards_law_takes_every_command_at_once_as_one_at_a_time():
    """BoardLaw.command_all (the sim's path) leaves the law as n single commands do."""
    from tendon_actuator_driver.runtime.board_law import BoardLaw
    tension = np.array([30.0, -5.0, 12.0, 40.0])
    duty = np.array([0.1, -0.2, 0.3, 0.0])
    duty_mode = np.array([False, False, True, True])
    enable = np.array([True, True, True, False])
    one, batch = BoardLaw(4), BoardLaw(4)
    for law in (one, batch):   # an earlier command of the other kind
        law.command_duty(0, 0.05, True, 0.5)
        law.command_tension(2, 25.0, True, 0.5)
    for i in range(4):
        if duty_mode[i]:
            one.command_duty(i, duty[i], enable[i], 1.0)
        else:
            one.command_tension(i, tension[i], enable[i], 1.0)
    batch.command_all(tension, duty, duty_mode, enable, 1.0)
    for name in ('tension_mode', 'target', 'duty_command', 'enable', 'last_command',
                 'sp_state'):
        np.testing.assert_array_equal(getattr(batch, name), getattr(one, name), err_msg=name)
    assert batch.target[1] == 0.0 and batch.duty_command[0] == 0.05  # clamped; kept

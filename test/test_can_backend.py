"""CanBackend against the board emulator on python-can's virtual bus, faults injected."""

import itertools
import threading
import time
from typing import Callable, List

import can
import numpy as np
import pytest

from tendon_actuator_driver.canbus.can_backend import (LINK_TIMEOUT, LINK_UP, CanBackend)
from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.canbus.emulator import ActuatorBoardEmulator
from tendon_actuator_driver.canbus.fault_injection import FaultInjectingBus
from tendon_actuator_driver.core.errors import BusError, ConfigurationError

IDS = [1, 2, 3, 4]
NAMES = ["a", "b", "c", "d"]
# This machine's scheduler stalls every process for 50-190 ms now and then (measured:
# even a bare sleep loop sees it), so the tests give the links room; the timeout test waits
# for a real one all the same.
TIMEOUT = 0.5
WATCHDOG = 0.3
_channels = itertools.count()


def wait_until(predicate: Callable[[], bool], timeout: float = 2.0,
               what: str = "condition") -> None:
    """Poll `predicate` until it holds; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.002)


class Loop:
    """A stand-in for the control loop: read, then write the duty set here, at ~1 kHz."""

    def __init__(self, backend: CanBackend, duty: float = 0.0, enable: bool = False) -> None:
        self.backend = backend
        self.duty = np.full(backend.n, duty)
        self.enable = np.full(backend.n, enable)
        self.sample = None
        self.cycles = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sample = self.backend.read()
            self.backend.write(self.duty.copy(), self.enable.copy())
            self.cycles += 1
            self._stop.wait(0.001)

    def __enter__(self) -> "Loop":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.fixture
def channel():
    return f"test_can_backend_{next(_channels)}"


@pytest.fixture
def emulator(channel):
    emu = ActuatorBoardEmulator(IDS, channel=channel, seed=0)
    emu.start()
    yield emu
    emu.close()


@pytest.fixture
def make_backend(channel):
    """Factory of opened backends that are always closed afterwards."""
    made: List[CanBackend] = []

    def make(**kwargs) -> CanBackend:
        kwargs.setdefault("interface", "virtual")
        kwargs.setdefault("channel", channel)
        kwargs.setdefault("status_timeout", TIMEOUT)
        kwargs.setdefault("reconnect_delay", 0.02)
        kwargs.setdefault("settings", {"watchdog_timeout": WATCHDOG})
        be = CanBackend(NAMES, IDS, **kwargs)
        made.append(be)
        be.open()
        return be
    yield make
    for be in made:
        be.close()


@pytest.fixture
def flaky(channel):
    """A bus factory whose buses fail on demand; `flaky.buses[-1]` is the current one."""
    class Factory:
        def __init__(self):
            self.buses: List[FaultInjectingBus] = []
            self.calls: List[float] = []
            self.refuse = 0

        def __call__(self):
            self.calls.append(time.monotonic())
            if self.refuse > 0:
                self.refuse -= 1
                raise can.CanInitializationError("injected: adapter unplugged")
            bus = FaultInjectingBus(can.Bus(channel=channel, interface="virtual",
                                            ignore_config=True))
            self.buses.append(bus)
            return bus
    return Factory()


def all_up(be: CanBackend) -> bool:
    s = be.read()
    return bool(s.valid.all()) and all(be.board_configured(i) for i in range(be.n))


# ------------------------------------------------------------------ end to end

def test_drives_the_emulated_boards_end_to_end(emulator, make_backend):
    be = make_backend()
    with Loop(be) as loop:
        wait_until(lambda: all_up(be), what="every board up and configured")
        # At rest the readings are the plant's, through the ADC and the codec.
        sample = be.read()
        np.testing.assert_allclose(sample.load_cell_v, emulator.plant.load_cell_offset,
                                   atol=0.03)
        wrapped = np.angle(np.exp(1j * (sample.hall_angle - emulator.plant.hall_zero)))
        np.testing.assert_allclose(wrapped, 0.0, atol=0.02)
        np.testing.assert_allclose(sample.motor_current, 0.0, atol=0.05)
        assert (sample.device_faults == 0).all()
        assert not any(emulator.board(k).enabled for k in IDS)

        loop.duty[:], loop.enable[:] = 0.3, True
        wait_until(lambda: (emulator.plant.tension > 30.0).all(), 3.0, "tension rising")
        for k in IDS:
            b = emulator.board(k)
            assert b.enabled and b.configured and b.applied_duty == pytest.approx(0.3, abs=1e-3)
        wait_until(lambda: ((be.read().load_cell_v - 0.5) * 100.0 > 30.0).all(), 1.0,
                   "measured tension rising")
        sample = be.read()
        assert ((sample.hall_angle >= 0) & (sample.hall_angle < 2 * np.pi)).all()
        np.testing.assert_allclose(sample.motor_current, 1.5, atol=0.2)  # 5 A at full duty
        assert sample.valid.all() and loop.cycles > 20
    for i in range(be.n):
        s = be.link_stats(i)
        assert s.status_frames > 50 and s.status_lost == 0 and s.malformed == 0
    d = be.diagnostics()[0]
    assert d["can link"] == "up" and d["board configured"] == "true"
    assert d["device faults"] == "0x00000000"
    assert be.bus_stats().unknown == 0


def test_emulate_option_needs_no_bus(make_backend):
    be = make_backend(emulate=True, interface="socketcan", channel="can0",
                      emulator_options={"seed": 1})
    assert be.interface == "virtual" and be.emulator is not None
    with Loop(be, duty=0.2, enable=True):
        wait_until(lambda: all_up(be), what="emulated boards up")
        wait_until(lambda: be.emulator.board(1).enabled, what="board 1 enabled")
    be.close()
    assert not be.emulator.running


def test_control_loop_holds_tension_over_the_emulated_bus():
    from tendon_actuator_driver.runtime.control_loop import ControlLoop
    from tendon_actuator_driver.runtime.params import default_settings
    be = CanBackend(NAMES, IDS, emulate=True, emulator_options={"seed": 3})
    assert be.status_timeout == 0.5  # lenient on a shared host
    with be:
        loop = ControlLoop(be, [default_settings() for _ in NAMES])
        loop.start()
        try:
            wait_until(lambda: loop.last_sample is not None and loop.last_sample.valid.all(),
                       what="first readings")
            targets = [100.0, 130.0, 160.0, 190.0]
            for i, t in enumerate(targets):
                assert loop.enable(i, True) is None
                assert loop.command(i, t) is None
            wait_until(lambda: np.allclose(be.emulator.plant.tension, targets, rtol=0.05),
                       5.0, "tension at the setpoints")
            assert (loop.faults == 0).all()
        finally:
            loop.stop()
        wait_until(lambda: not any(be.emulator.board(k).enabled for k in IDS), 1.0,
                   "motors off after the loop stopped")


def test_unconfigured_board_refuses_to_enable(emulator, channel):
    with can.Bus(channel=channel, interface="virtual", ignore_config=True) as bus:
        for counter in range(30):
            f = p.make_duty_command(0, [0.5] * 4, [True] * 4, counter)
            bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data,
                                 is_extended_id=False))
            time.sleep(0.002)
        b = emulator.board(1)
        assert b.commanded_enable and not b.configured and not b.enabled
        assert b.applied_duty == 0.0


# ------------------------------------------------------------------ item 4: faults

def test_status_timeout_latches_and_commands_zero(emulator, make_backend):
    be = make_backend()
    with Loop(be, duty=0.3, enable=True) as loop:
        wait_until(lambda: emulator.board(2).enabled, what="board 2 enabled")
        emulator.mute(2)
        wait_until(lambda: be.link_state(1) == LINK_TIMEOUT, 2.0, "timeout of node 2")
        sample = be.read()
        assert not sample.valid[1] and sample.valid[[0, 2, 3]].all()
        assert sample.device_faults[1] & p.DeviceFault.COMM_TIMEOUT
        # Node 2 still hears: the driver now commands it zero, disabled.
        wait_until(lambda: not emulator.board(2).commanded_enable, 0.5, "zero command")
        assert emulator.board(2).applied_duty == 0.0 and not emulator.board(2).enabled
        assert emulator.board(1).enabled
        # Status back: the latch holds while the loop still asks for duty...
        emulator.mute(2, False)
        wait_until(lambda: be.link_state(1) == LINK_UP, 1.0, "status back")
        frames = be.link_stats(1).status_frames
        wait_until(lambda: be.link_stats(1).status_frames > frames + 20, what="more status")
        assert not be.read().valid[1] and not emulator.board(2).commanded_enable
        # ...and releases once the loop commands zero.
        loop.duty[1] = 0.0
        wait_until(lambda: be.read().valid[1], 1.0, "latch released")
        assert be.read().device_faults[1] == 0
        loop.duty[1] = 0.3
        wait_until(lambda: emulator.board(2).enabled, 1.0, "board 2 enabled again")
    assert be.link_stats(1).timeouts == 1
    assert "timeout" not in be.diagnostics()[1]["can link"]


def test_lost_status_frames_are_counted(emulator, make_backend):
    be = make_backend()
    wait_until(lambda: all_up(be), what="boards up")
    before = be.link_stats(0).status_frames
    emulator.drop_status(1, 7)
    wait_until(lambda: be.link_stats(0).status_frames > before + 20, what="more status")
    assert be.link_stats(0).status_lost == 7
    assert be.link_stats(1).status_lost == 0
    assert be.link_stats(0).timeouts == 0
    assert be.diagnostics()[0]["status frames lost"] == "7"


def test_malformed_and_unknown_frames_are_ignored_and_counted(emulator, make_backend):
    be = make_backend()
    wait_until(lambda: all_up(be), what="boards up")
    emulator.garble(3, 3, "short")
    wait_until(lambda: be.link_stats(2).malformed == 3, what="3 short frames")
    emulator.garble(3, 2, "reserved")
    wait_until(lambda: be.link_stats(2).malformed == 5, what="2 frames with reserved bits")
    emulator.send_raw(0x183, is_remote_frame=True)
    emulator.send_raw(0x583, bytes.fromhex("01 07 00 00 00 00 00 00"))  # no such result
    wait_until(lambda: be.link_stats(2).malformed == 7, what="remote and bad ack")
    emulator.send_raw(0x7FF, bytes(8))                       # not ours
    emulator.send_raw(0x183, bytes(8), is_extended_id=True)  # extended id
    emulator.send_raw(0x189, bytes(8))                       # a board we do not drive
    emulator.send_raw(0x101, bytes(8))                       # another master's command
    wait_until(lambda: be.bus_stats().unknown == 3, what="3 unknown frames")
    assert be.bus_stats().driver_frames == 1  # a driver's frame: ours echoed, or another's
    s = be.read()
    assert s.valid.all()
    assert be.link_stats(2).status_lost == 5  # the garbled ones, from the counter
    assert sum(be.link_stats(i).malformed for i in range(4)) == 7
    d = be.diagnostics()[2]
    assert d["malformed frames"] == "7" and d["unknown frames (bus)"] == "3"


@pytest.mark.parametrize("boot_time", [0.0, 0.8])
def test_board_reset_gets_its_configuration_again(emulator, make_backend, boot_time):
    be = make_backend()
    be.configure_actuator(2, {"duty_limit": 0.5, "watchdog_timeout": 0.08})
    with Loop(be, duty=0.8, enable=True):
        wait_until(lambda: emulator.board(3).config["DUTY_LIMIT"] == 0.5
                   and emulator.board(3).enabled, what="settings applied")
        assert emulator.board(3).applied_duty == 0.5
        emulator.reset_board(3, boot_time=boot_time)
        assert emulator.board(3).config["DUTY_LIMIT"] == 1.0  # lost
        if boot_time > TIMEOUT:
            wait_until(lambda: be.link_state(2) == LINK_TIMEOUT, 2.0, "silent board timed out")
        wait_until(lambda: emulator.board(3).configured, 2.0, "reconfigured")
        b = emulator.board(3)
        assert b.config["DUTY_LIMIT"] == 0.5 and b.config["WATCHDOG_TIMEOUT_MS"] == \
            pytest.approx(80.0)
        assert b.resets == 1
        wait_until(lambda: be.board_configured(2), what="driver sees it configured")
    if boot_time == 0.0:
        assert be.link_stats(2).board_resets == 1
        assert be.link_stats(2).timeouts == 0
    assert be.link_stats(2).config_pushes >= 2


def test_device_fault_reaches_diagnostics_and_clears(emulator, make_backend):
    be = make_backend()
    with Loop(be, duty=0.2, enable=True):
        wait_until(lambda: emulator.board(4).enabled, what="board 4 enabled")
        emulator.raise_fault(4, p.DeviceFault.OVERCURRENT)
        wait_until(lambda: be.read().device_faults[3] == p.DeviceFault.OVERCURRENT,
                   what="fault reported")
        assert not emulator.board(4).enabled and emulator.board(4).applied_duty == 0.0
        d = be.diagnostics()[3]
        assert d["device faults"] == "0x00000001 OVERCURRENT"
        assert "FAULT" in d["board flags"]
        assert be.read().valid[3]  # the readings themselves are still good
        assert be.clear_faults(3)
        assert be.read().device_faults[3] == 0
        wait_until(lambda: emulator.board(4).enabled, what="board 4 enabled again")
        # A fault whose cause remains cannot be cleared.
        emulator.raise_fault(4, p.DeviceFault.OVERTEMPERATURE, persistent=True)
        wait_until(lambda: be.read().device_faults[3] != 0, what="second fault")
        assert not be.clear_faults(3, timeout=0.1)
        assert be.read().device_faults[3] == p.DeviceFault.OVERTEMPERATURE
        emulator.remove_fault_cause(4, p.DeviceFault.OVERTEMPERATURE)
        assert be.clear_faults(3)
    s = be.link_stats(3)
    assert s.last_fault == p.DeviceFault.OVERTEMPERATURE and s.fault_frames >= 2
    assert be.diagnostics()[3]["last device fault"] == "0x00000002 OVERTEMPERATURE"


def test_board_watchdog_cuts_the_motor_when_commands_stop(emulator, make_backend):
    be = make_backend(settings={"watchdog_timeout": 0.05})
    loop = Loop(be, duty=0.3, enable=True)
    with loop:
        wait_until(lambda: emulator.board(1).enabled
                   and emulator.board(1).config["WATCHDOG_TIMEOUT_MS"] == 50.0,
                   what="board 1 enabled")
    stopped = time.monotonic()
    wait_until(lambda: not emulator.board(1).enabled, 1.0, "watchdog")
    assert time.monotonic() - stopped < 0.05 + 0.3  # the 50 ms watchdog, and a host stall
    b = emulator.board(1)
    assert b.watchdog and b.applied_duty == 0.0 and b.watchdog_trips >= 1
    wait_until(lambda: "WATCHDOG" in be.diagnostics()[0]["board flags"], what="flag seen")


@pytest.mark.parametrize("failure", ["send", "recv", "bus-off state", "bus-off frame"])
def test_bus_error_reopens_the_bus_and_reconfigures(emulator, make_backend, flaky, channel,
                                                    failure):
    be = make_backend(bus_factory=flaky)
    with Loop(be, duty=0.2, enable=True):
        wait_until(lambda: all_up(be), what="boards up")
        commits = emulator.board(1).commits
        bus = flaky.buses[-1]
        if failure == "send":
            bus.fail_next_send()
        elif failure == "recv":
            bus.fail_next_recv()
        elif failure == "bus-off state":
            bus.state = can.BusState.ERROR
        else:
            with can.Bus(channel=channel, interface="virtual", ignore_config=True) as other:
                other.send(can.Message(arbitration_id=0x040, is_error_frame=True,
                                       data=bytes(8), is_extended_id=False))
        wait_until(lambda: be.bus_stats().reconnects == 1, 1.0, "reopened")
        assert len(flaky.buses) == 2 and flaky.buses[0]._is_shutdown
        wait_until(lambda: emulator.board(1).commits > commits, 1.0, "configuration resent")
        wait_until(lambda: all_up(be), what="boards up again")
    st = be.bus_stats()
    assert st.errors == 1 and st.last_error
    assert be.diagnostics()[0]["bus reconnects"] == "1"
    assert all(be.link_stats(i).timeouts == 0 for i in range(4))  # back within the timeout


def test_reopen_backs_off_while_the_bus_stays_down(emulator, make_backend, flaky):
    be = make_backend(bus_factory=flaky, reconnect_delay=0.02, reconnect_max_delay=0.4)
    with Loop(be):
        wait_until(lambda: all_up(be), what="boards up")
        flaky.refuse = 4
        flaky.buses[-1].fail_next_recv()
        wait_until(lambda: len(flaky.buses) == 2, 3.0, "bus back")
        attempts = np.diff(flaky.calls[1:])  # the first call was open()
        assert len(flaky.calls) == 1 + 5
        # 20, 40, 80, 160, then capped at 400 ms
        np.testing.assert_array_less([0.04 * 0.9, 0.08 * 0.9, 0.16 * 0.9, 0.32 * 0.9], attempts)
        assert be.bus_stats().errors == 1 + 4
        assert "reopen failed" in be.bus_stats().last_error
        wait_until(lambda: all_up(be), what="boards up again")
        # A board heard: the next failure starts again from the shortest wait.
        t = time.monotonic()
        flaky.buses[-1].fail_next_send()
        wait_until(lambda: len(flaky.buses) == 3, 1.0, "reopened quickly")
        # 20 ms, and a host stall; without the reset it would be the capped 400 ms.
        assert flaky.calls[-1] - t < 0.3


def test_write_while_the_bus_is_down_sends_nothing(emulator, make_backend, flaky):
    be = make_backend(bus_factory=flaky, reconnect_delay=0.2)
    wait_until(lambda: all_up(be), what="boards up")
    flaky.buses[-1].fail_next_recv()
    wait_until(lambda: be.bus_state == "reopening", what="bus dropped")
    be.write(np.full(4, 0.5), np.ones(4, dtype=bool))
    assert be.bus_stats().tx_dropped >= 1


# ------------------------------------------------------------------ lifecycle and args

def test_close_commands_zero_and_is_idempotent(emulator, make_backend):
    be = make_backend()
    with Loop(be, duty=0.3, enable=True):
        wait_until(lambda: emulator.board(1).enabled, what="board 1 enabled")
    be.close()
    wait_until(lambda: not emulator.board(1).commanded_enable, 0.5, "zero on close")
    assert emulator.board(1).commanded_duty == 0.0
    be.close()
    s = be.read()
    assert not s.valid.any()
    be.write(np.zeros(4), np.zeros(4, dtype=bool))  # harmless after close


def test_context_manager(emulator, channel):
    with CanBackend(NAMES, IDS, interface="virtual", channel=channel) as be:
        wait_until(lambda: all_up(be), what="boards up")
    assert be.bus_state == "closed"


@pytest.mark.parametrize("kwargs", [
    {"node_ids": [1, 2, 3]},
    {"node_ids": [1, 2, 3, 3]},
    {"node_ids": [0, 1, 2, 3]},
    {"node_ids": [1, 2, 3, 64]},
    {"status_timeout": 0.0},
    {"reconnect_delay": 1.0, "reconnect_max_delay": 0.5},
    {"settings": {"duty_limit": 2.0}},
    {"settings": {"no_such_setting": 1.0}},
    {"interface": ""},
])
def test_bad_configuration_is_refused(kwargs):
    kwargs = {"node_ids": IDS, "interface": "virtual", **kwargs}
    with pytest.raises(ConfigurationError):
        CanBackend(NAMES, **kwargs)


def test_configure_actuator_checks_settings(channel):
    be = CanBackend(NAMES, IDS, interface="virtual", channel=channel)
    with pytest.raises(ConfigurationError):
        be.configure_actuator(0, {"current_limit": -1.0})
    with pytest.raises(ConfigurationError):
        be.configure_actuator(0, {"duty": 0.5})
    be.configure_actuator(0, {"current_limit": 4.0})  # before open: kept for connection


def test_unknown_interface_is_a_bus_error():
    be = CanBackend(NAMES, IDS, interface="no_such_interface", channel="x")
    with pytest.raises(BusError, match="no_such_interface"):
        be.open()
    be.close()


def test_from_parameters_builds_the_backend_a_node_describes():
    from tendon_actuator_driver.canbus.parameters import (
        ACTUATOR_PARAMETERS, BUS_PARAMETERS, from_parameters)
    values = {prm.name: prm.default for prm in BUS_PARAMETERS}
    for a in NAMES:
        values.update({f"{a}.{prm.name}": prm.default for prm in ACTUATOR_PARAMETERS})
        values[f"{a}.max_duty"] = 0.9
        values[f"{a}.control_location"] = "board"
        values[f"{a}.state_rate"] = 200.0
    values.update({"can.emulate": True, "b.node_id": 7, "c.board_watchdog_timeout": 0.2,
                   "control_rate": 1000.0, "d.control_location": "host"})
    be = from_parameters(NAMES, values.__getitem__)
    assert be.node_ids == [1, 7, 3, 4] and be.emulate and be.status_timeout == 0.5
    with be:
        wait_until(lambda: all_up(be), what="boards up")
        b = be.emulator.board(3)
        # The status follows the state rate in board mode, the control rate in host mode.
        assert b.config["STATUS_PERIOD_US"] == pytest.approx(5000.0)
        assert be.emulator.board(4).config["STATUS_PERIOD_US"] == pytest.approx(1000.0)
        assert b.config["DUTY_LIMIT"] == pytest.approx(0.9)
        assert b.config["WATCHDOG_TIMEOUT_MS"] == pytest.approx(200.0)
        assert be.emulator.board(7).config["WATCHDOG_TIMEOUT_MS"] == pytest.approx(500.0)

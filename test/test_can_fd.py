"""CAN FD: the FD frames' bytes against cantools, the FD bus budget, FD buses end to end.

The end-to-end tests run the backend against the emulated boards on python-can's virtual
bus opened with ``fd=True`` (FD frames of 8 and 32 bytes pass through it as on a real FD
bus); the bus load is computed, never timed. A board-mode step on an FD bus, against the
sim, is test_board_mode.py's step test with ``fd=True``.
"""

import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.canbus.can_backend import CanBackend
from tendon_actuator_driver.canbus.parameters import (ACTUATOR_PARAMETERS, BUS_KEYS,
                                                      BUS_PARAMETERS, from_parameters)
from tendon_actuator_driver.core.errors import ConfigurationError

DBC = Path(__file__).resolve().parents[1] / "tendon_actuator_driver" / "data" / \
    "tendon_actuator.dbc"


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC), strict=True)


def wait_until(predicate, timeout=5.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.005)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


# ------------------------------------------------------------------ exact bytes

def test_setpoint_fd_exact_bytes():
    f = p.make_setpoint_fd(0, [150.0, 0.0, 150.0], [0.0, 0.5, 0.0], [False, True, False],
                           [True, True, False], 0x107)
    assert f.arbitration_id == 0x120 and f.fd and len(f.data) == 32
    # slot 0: 1500 | enable<<12; slot 1 at bit 14: 1024 | enable<<26 | mode<<27; slot 2 at
    # bit 28: 1500, disabled; counter 0x07 (wrapped) at bit 224 = byte 28.
    assert f.data == bytes.fromhex("DC 15 00 CD 5D" + " 00" * 23 + " 07 00 00 00")
    f = p.make_setpoint_fd(3, [0.0] * 16, [-1.0] * 16, [True] * 16, [True] * 16, 0)
    assert f.arbitration_id == 0x123
    word = int.from_bytes(f.data, "little")
    assert all((word >> (14 * s)) & 0x3FFF == 0x3000 | 0x801 for s in range(16))


def test_status_group_exact_bytes():
    s3 = p.make_status(3, 0x1234, 0x2ABC, -150, p.StatusFlag.ENABLED | p.StatusFlag.CONFIGURED,
                       0x3E, turns=5)
    f = p.make_status_group(0, [None, None, s3, None])
    assert f.arbitration_id == 0x1C0 and f.fd
    # Slot 2 is STATUS of node 3 ("34 12 BC 2A 6A 5F 90 F8") with bit 31 set: the slot
    # holds a status. Empty slots are zero.
    assert f.data == bytes(16) + bytes.fromhex("34 12 BC AA 6A 5F 90 F8") + bytes(8)
    got = p.decode(f.arbitration_id, f.data)
    assert got.statuses[:2] == (None, None) and got.statuses[3] is None
    assert got.statuses[2] == p.parse_status(3, s3.data)
    with pytest.raises(ValueError, match="node 2"):
        p.make_status_group(0, [None, s3])


@pytest.mark.parametrize("arbitration_id, data, words", [
    (0x120, bytes(24), "24 data bytes, expected 32"),
    (0x120, bytes(29) + b"\x01\x00\x00", "reserved bits"),
    (0x120, (0x2800).to_bytes(32, "little"), "-2048"),  # duty mode, count 0x800
    (0x1C0, bytes(24), "24 data bytes"),
    (0x1C1, bytes(8) + b"\x01" + bytes(23), "empty slot 1 is not zero"),
    # Group 15's slot 3 would be node 64: there is no such board (ids 1..63).
    (0x1CF, bytes(24) + (1 << 31).to_bytes(8, "little"), "node 64, above 63"),
])
def test_malformed_fd_frames(arbitration_id, data, words):
    with pytest.raises(p.MalformedFrameError, match=words):
        p.decode(arbitration_id, data)


def test_setpoint_fd_round_trip_and_saturation():
    rng = np.random.default_rng(3)
    t = rng.uniform(-10, 500, 16)
    d = rng.uniform(-1.2, 1.2, 16)
    m = rng.random(16) < 0.5
    e = rng.random(16) < 0.5
    cmd = p.decode(*[(f.arbitration_id, f.data) for f in
                     [p.make_setpoint_fd(1, t, d, m, e, 9)]][0])
    assert cmd.group == 1 and cmd.counter == 9 and cmd.enable == tuple(e)
    for s in range(16):
        if m[s]:
            assert cmd.duty(s) == p.counts_to_duty(p.duty_to_counts(d[s]))
        else:
            assert cmd.tension(s) == pytest.approx(min(max(round(t[s] * 10), 0), 4095) / 10)
    with pytest.raises(ValueError):
        p.make_setpoint_fd(4, [0.0], [0.0], [False], [False], 0)
    with pytest.raises(ValueError):
        p.make_setpoint_fd(0, [0.0] * 17, [0.0] * 17, [False] * 17, [False] * 17, 0)


def test_fd_identifiers_and_groups():
    assert [p.classify(0x120 + g) for g in range(4)] == [
        (p.FrameKind.SETPOINT_FD, g) for g in range(4)]
    assert [p.classify(0x1C0 + g) for g in range(16)] == [
        (p.FrameKind.STATUS_GROUP, g) for g in range(16)]
    assert p.classify(0x124) is None and p.classify(0x1D0) is None
    assert [p.fd_group_of(k) for k in (1, 16, 17, 63)] == [(0, 0), (0, 15), (1, 0), (3, 14)]


# ------------------------------------------------------------------ against the DBC

def _raw(db, frame):
    return db.decode_message(frame.arbitration_id, frame.data, decode_choices=False,
                             scaling=False)


def test_dbc_marks_the_fd_frames(db):
    fd = {m.name: m for m in db.messages if m.is_fd}
    assert set(fd) == {"SETPOINT_FD_G0", "STATUS_GROUP_G0", "STATUS_GROUP_G1"}
    assert fd["SETPOINT_FD_G0"].frame_id == 0x120 and fd["SETPOINT_FD_G0"].length == 32
    assert [fd[f"STATUS_GROUP_G{g}"].frame_id for g in (0, 1)] == [0x1C0, 0x1C1]
    assert all(m.length == 32 for m in fd.values())
    assert all(m.length == 8 for m in db.messages if not m.is_fd)


def test_setpoint_fd_matches_dbc(db):
    rng = np.random.default_rng(5)
    for _ in range(200):
        t, d = rng.uniform(0, 420, 16), rng.uniform(-1.05, 1.05, 16)
        m, e = rng.random(16) < 0.5, rng.random(16) < 0.5
        counter = int(rng.integers(0, 256))
        frame = p.make_setpoint_fd(0, t, d, m, e, counter)
        raw = _raw(db, frame)
        mine = p.decode(frame.arbitration_id, frame.data)
        assert raw["Counter"] == mine.counter == counter
        for s in range(16):
            assert raw[f"Value{s}"] == mine.values[s]
            assert raw[f"Enable{s}"] == int(e[s]) == int(mine.enable[s])
            assert raw[f"DutyMode{s}"] == int(m[s]) == int(mine.duty_mode[s])
            want = (p.duty_to_counts(d[s]) & 0xFFF if m[s] else p.tension_to_counts(t[s]))
            assert mine.values[s] == want
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_status_group_matches_dbc(db):
    rng = np.random.default_rng(6)
    for _ in range(200):
        g = int(rng.integers(0, 2))
        slots, want = [], []
        for s in range(4):
            if rng.random() < 0.25:
                slots.append(None)
                want.append(None)
                continue
            vals = (int(rng.integers(0, 65536)), int(rng.integers(0, 16384)),
                    int(rng.integers(-2047, 2048)), int(rng.integers(0, 64)),
                    int(rng.integers(0, 64)), bool(rng.random() < 0.5),
                    int(rng.integers(0, 256)))
            lc, hall, cur, flags, counter, herr, turns = vals
            slots.append(p.make_status(4 * g + s + 1, lc, hall, cur, flags, counter,
                                       hall_error=herr, turns=turns))
            want.append(vals)
        frame = p.make_status_group(g, slots)
        raw = _raw(db, frame)
        mine = p.decode(frame.arbitration_id, frame.data)
        for s in range(4):
            if want[s] is None:
                assert raw[f"Valid{s}"] == 0 and mine.statuses[s] is None
                continue
            lc, hall, cur, flags, counter, herr, turns = want[s]
            st = mine.statuses[s]
            assert raw[f"Valid{s}"] == 1 and st.node_id == 4 * g + s + 1
            assert (raw[f"LoadCell{s}"], raw[f"HallAngle{s}"], raw[f"MotorCurrent{s}"],
                    raw[f"Counter{s}"], raw[f"HallError{s}"], raw[f"Turns{s}"]) == (
                lc, hall, cur, counter, int(herr), turns)
            assert (st.load_cell_counts, st.hall_counts, st.current_counts, st.counter,
                    st.hall_error, st.turns, int(st.flags)) == (lc, hall, cur, counter, herr,
                                                                turns, flags)
            bits = sum(raw[f"Flag{n}{s}"] << i for i, n in enumerate(
                ["Enabled", "Watchdog", "Fault", "Configured", "Limit", "Tension"]))
            assert bits == flags
        phys = db.decode_message(frame.arbitration_id, frame.data)
        for s, st in enumerate(mine.statuses):
            if st is not None:
                assert phys[f"LoadCell{s}"] == pytest.approx(st.load_cell_v, rel=1e-12)
                assert phys[f"MotorCurrent{s}"] == pytest.approx(st.motor_current, rel=1e-12)
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_frame_format_key_is_in_the_dbc(db):
    cfg = db.get_message_by_name("CONFIG_N1")
    assert cfg.get_signal_by_name("Key").choices[7] == "FRAME_FORMAT"
    assert p.check_config_value(p.ConfigKey.FRAME_FORMAT, 2.0) == p.ConfigResult.OK
    assert p.check_config_value(p.ConfigKey.FRAME_FORMAT, 1.5) == p.ConfigResult.OUT_OF_RANGE


# ------------------------------------------------------------------ FD bus budget

def test_fd_frame_bits():
    # doc/can_protocol.md, "CAN FD": 34 bits at the nominal rate; the data phase ESI, DLC,
    # data, worst-case dynamic stuffing, stuff count, CRC and its fixed stuff bits.
    assert p.fd_frame_bits_worst_case(8) == (34, 5 + 64 + 17 + 27)
    assert p.fd_frame_bits_worst_case(16) == (34, 5 + 128 + 33 + 27)  # CRC-17 up to 16 B
    assert p.fd_frame_bits_worst_case(20) == (34, 5 + 160 + 41 + 32)  # CRC-21 above
    assert p.fd_frame_bits_worst_case(32) == (34, 358)
    assert p.fd_frame_time(8) == pytest.approx(56.6e-6)
    assert p.fd_frame_time(32) == pytest.approx(105.6e-6)
    assert p.fd_frame_time(32, 500e3, 2e6) == pytest.approx(34 / 500e3 + 358 / 2e6)
    with pytest.raises(ValueError, match="12, 16"):
        p.fd_frame_bits_worst_case(9)


def _budget(n, rate, loc, **fd):
    return p.bus_budget([p.ActuatorTraffic(k, loc, p.status_rate(loc, rate, 1000.0))
                         for k in range(1, n + 1)], 1000.0, **fd)


def test_sixteen_actuators_at_1khz_on_one_fd_bus():
    """The issue's goal, as doc/can_protocol.md computes it: at most 70 % worst case."""
    group = _budget(16, 1000.0, p.BOARD, fd=True, group_status=True)
    assert group.frames_per_s == {"duty": 0.0, "setpoint": 250.0, "status": 4000.0,
                                  "control": 160.0, "heartbeat": 160.0, "fault": 160.0}
    assert group.load == pytest.approx(4250 * 105.6e-6 + 480 * 135e-6)  # 51.4 %
    assert group.load <= 0.70
    host = _budget(16, 1000.0, p.HOST, fd=True, group_status=True)
    assert host.frames_per_s["setpoint"] == 1000.0  # one SETPOINT_FD for all sixteen
    assert host.load == pytest.approx(5000 * 105.6e-6 + 320 * 135e-6)  # 57.1 %
    # One STATUS frame per board: each costs 34 us at 1 Mbit/s whatever its data.
    per_board = _budget(16, 1000.0, p.BOARD, fd=True)
    assert per_board.load == pytest.approx(250 * 105.6e-6 + 16000 * 56.6e-6 + 480 * 135e-6)
    assert per_board.load > 0.9
    assert _budget(16, 500.0, p.BOARD, fd=True).load == pytest.approx(0.544)
    # The rest of the document's table.
    assert _budget(32, 500.0, p.BOARD, fd=True, group_status=True).load == pytest.approx(
        0.6048)
    assert _budget(8, 1000.0, p.BOARD, fd=True).load == pytest.approx(0.5116)
    # The classic bus holds four of these at 1 kHz, and not five.
    assert _budget(4, 1000.0, p.BOARD).load < 0.7 < _budget(5, 1000.0, p.BOARD).load


def test_the_budget_prints(capsys):
    from tendon_actuator_driver.canbus.protocol.__main__ import main
    assert main(["--fd", "--actuators", "16", "--state-rate", "1000", "--status",
                 "group"]) == 0
    out = capsys.readouterr().out
    assert "5 Mbit/s data" in out and "FD 32 B" in out
    assert out.strip().splitlines()[-1].split()[-1] == "51.36"


def test_over_budget_fd_bus_is_refused_naming_the_rates():
    with pytest.raises(ConfigurationError, match=r"FD \(5 Mbit/s data\) is above 100 %"):
        CanBackend([f"m{k}" for k in range(20)], list(range(1, 21)), interface="virtual",
                   channel="unused", fd=True, locations=["board"] * 20)
    with pytest.raises(ConfigurationError, match="needs an FD bus"):
        CanBackend(["a"], [1], interface="virtual", channel="unused", group_status=True)


# ------------------------------------------------------------------ FD buses end to end

@pytest.fixture
def fd_backend():
    made = []

    def make(n, group_status=False, rate=1000.0, **kw):
        be = CanBackend([f"a{k}" for k in range(n)], list(range(1, n + 1)), emulate=True,
                        fd=True, group_status=group_status, locations=["board"] * n,
                        state_rates=[rate] * n, emulator_options={"seed": 1}, **kw)
        be.open()
        made.append(be)
        wait_until(lambda: all(be.board_configured(i) for i in range(n)), 10.0,
                   "every board configured")
        return be
    yield make
    for be in made:
        be.close()


def _hold(be, n, seconds, tension=0.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        be.write_commands(np.full(n, tension), np.zeros(n), np.zeros(n, bool),
                          np.ones(n, bool))
        time.sleep(0.002)


def test_sixteen_emulated_actuators_report_state_on_one_fd_bus(fd_backend):
    be = fd_backend(16, group_status=True)
    assert be._bus.protocol == can.CanProtocol.CAN_FD  # python-can opened it with fd=True
    before = [be.link_stats(i).status_frames for i in range(16)]
    end = time.monotonic() + 10.0
    while time.monotonic() < end and not all(
            be.link_stats(i).status_frames - before[i] >= 500 for i in range(16)):
        _hold(be, 16, 0.05, tension=5.0)
    s = be.read()
    assert s.valid.all() and np.isfinite(s.load_cell_v).all()
    stats = [be.link_stats(i) for i in range(16)]
    # Every board's state keeps coming (500 frames each), none malformed, none classic.
    assert all(st.status_frames - b0 >= 500 for st, b0 in zip(stats, before)), stats
    assert all(st.malformed == 0 and st.classic_status == 0 for st in stats)
    emu = be.emulator
    for k in (1, 16):
        b = emu.board(k)
        assert b.config["FRAME_FORMAT"] == 2.0 and b.commands > 10
        assert b.malformed_commands == 0 and b.commanded_enable
        assert b.target == pytest.approx(5.0, abs=0.05)  # what its slot of SETPOINT_FD said
    assert be.budget.fd and be.budget.load == pytest.approx(0.5136)
    # On the wire: STATUS_GROUP frames only (no per-board STATUS), each one FD with all
    # four slots of its group sampled at once (one frame per group per period).
    sniff = can.Bus(interface="virtual", channel=be.channel, ignore_config=True)
    try:
        seen = []
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            m = sniff.recv(0.05)
            if m is not None and p.classify(m.arbitration_id)[0] in (
                    p.FrameKind.STATUS, p.FrameKind.STATUS_GROUP):
                seen.append(m)
    finally:
        sniff.shutdown()
    assert seen and all(m.arbitration_id in range(0x1C0, 0x1C4) for m in seen)
    assert all(m.is_fd and m.bitrate_switch and len(m.data) == 32 for m in seen)
    assert all(None not in p.decode(m.arbitration_id, m.data).statuses for m in seen)


def test_one_status_frame_per_board_on_an_fd_bus(fd_backend):
    be = fd_backend(16, rate=500.0)
    _hold(be, 16, 0.5)
    assert be.read().valid.all()
    assert be.emulator.board(7).config["FRAME_FORMAT"] == 1.0
    assert all(be.link_stats(i).status_frames > 100 for i in range(16))
    assert all(be.link_stats(i).classic_status == 0 for i in range(16))


def test_garbled_fd_frames_are_counted_as_malformed(fd_backend):
    be = fd_backend(4, rate=500.0)
    be.emulator.garble(2, 3, "short")  # an FD STATUS of 5 bytes
    be.emulator.garble(3, 2, "reserved")
    wait_until(lambda: be.link_stats(1).malformed == 3 and be.link_stats(2).malformed == 2,
               what="the garbled FD status frames counted")
    assert be.link_stats(0).malformed == 0
    grouped = fd_backend(4, group_status=True)
    grouped.emulator.garble(4, 2)  # spoils the group's frame twice: 24 bytes, not 32
    wait_until(lambda: all(grouped.link_stats(i).malformed == 2 for i in range(4)),
               what="each board of the group counting the two short STATUS_GROUP")
    _hold(grouped, 4, 0.1)
    assert grouped.read().valid.all()


def test_a_classic_status_on_an_fd_bus_is_taken_and_counted(fd_backend):
    be = fd_backend(2, rate=500.0)
    frame = p.make_status(1, 1000, 2000, 0, p.StatusFlag.CONFIGURED, 5)
    n0 = be.link_stats(0).status_frames
    be.emulator.send_raw(frame.arbitration_id, frame.data)  # classic format
    wait_until(lambda: be.link_stats(0).classic_status == 1, what="the classic STATUS")
    assert be.link_stats(0).status_frames > n0 and be.link_stats(0).malformed == 0
    assert be.link_stats(1).classic_status == 0


def test_an_fd_frame_on_a_classic_bus_is_malformed_and_not_taken():
    be = CanBackend(["a", "b"], [1, 2], emulate=True, locations=["board"] * 2,
                    state_rates=[500.0] * 2)
    with be:
        wait_until(lambda: be.board_configured(0) and be.board_configured(1))
        frame = p.make_status(1, 1000, 2000, 0, p.StatusFlag.CONFIGURED, 5)
        be.emulator.send_raw(frame.arbitration_id, frame.data, is_fd=True)
        group = p.make_status_group(0, [frame])
        be.emulator.send_raw(group.arbitration_id, group.data, is_fd=True)
        wait_until(lambda: be.link_stats(0).malformed == 2, what="both FD frames refused")
        assert be.link_stats(1).malformed == 1  # the group frame addressed it too
        # And a classic board does not take an FD command.
        cmd = p.make_setpoint_fd(0, [100.0] * 2, [0.0] * 2, [False] * 2, [True] * 2, 0)
        raw = can.Bus(interface="virtual", channel=be.channel, ignore_config=True)
        try:
            raw.send(can.Message(arbitration_id=cmd.arbitration_id, data=cmd.data,
                                 is_fd=True, is_extended_id=False))
            wait_until(lambda: be.emulator.fd_frames_ignored >= 1, what="ignored")
        finally:
            raw.shutdown()
        assert be.emulator.board(1).setpoint == 0.0


# ------------------------------------------------------------------ parameters

def _values(names, bus, **over):
    v = {s.name: s.default for s in BUS_PARAMETERS}
    v.update({f"can.{bus}.{s.name}": s.default for s in BUS_KEYS})
    v.update({f"{a}.{s.name}": s.default for a in names for s in ACTUATOR_PARAMETERS})
    v.update({f"{a}.bus": bus for a in names})
    v.update({f"{a}.max_duty": 1.0 for a in names})
    v.update({f"{a}.control_location": "board" for a in names})
    v.update({f"{a}.state_rate": 1000.0 for a in names})
    v.update({"control_rate": 1000.0, f"can.{bus}.interface": "virtual"})
    v.update(over)
    return v


def test_an_fd_bus_from_parameters():
    names = [f"m{k}" for k in range(16)]
    v = _values(names, "hand", **{"can.hand.fd": True, "can.hand.fd_status": "group",
                                  "can.hand.data_bitrate": 4_000_000})
    be = from_parameters(names, v.__getitem__, buses=["hand"])
    part = be.buses["hand"]
    assert part.fd and part.group_status and part.data_bitrate == 4_000_000
    assert part.budget.data_bitrate == 4e6 and part.budget.load < 0.7
    v["can.hand.fd_status"] = "every"
    with pytest.raises(ConfigurationError, match="fd_status must be one of board, group"):
        from_parameters(names, v.__getitem__, buses=["hand"])
    v["can.hand.fd"] = False  # the same sixteen on a classic bus: refused, over budget
    with pytest.raises(ConfigurationError, match="worst-case CAN bus load"):
        from_parameters(names, v.__getitem__, buses=["hand"])


def test_a_one_actuator_board_refuses_group_status_and_the_driver_says_why():
    be = CanBackend(["a"], [1], emulate=True, fd=True, group_status=True, locations=["board"],
                    emulator_options={"config_ranges": {p.ConfigKey.FRAME_FORMAT:
                                                        (0.0, 1.0, 0.0)}})
    with be:
        wait_until(lambda: be.diagnostics()[0]["board refused"], what="the refusal")
        why = be.diagnostics()[0]["board refused"]
        assert "FRAME_FORMAT = 2: OUT_OF_RANGE" in why
        assert be.read().device_faults[0] & p.DeviceFault.CONFIG_REFUSED

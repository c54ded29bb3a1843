"""The CAN codec: exact bytes, and agreement with an independent decoder of the DBC."""

import math
import struct
from pathlib import Path

import cantools
import numpy as np
import pytest

from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.core.errors import ConfigurationError

DBC = Path(__file__).resolve().parents[1] / "tendon_actuator_driver" / "data" / \
    "tendon_actuator.dbc"
DBC_NODES = range(1, 9)
DBC_GROUPS = range(0, 2)


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC), strict=True)


# ------------------------------------------------------------------ exact bytes

@pytest.mark.parametrize("frame, arbitration_id, data", [
    (p.make_duty_command(0, [0.5, -0.25, 1.0, 0.0], [True, False, True, False], 0x2A),
     0x100, "00 04 E0 FF 07 00 05 2A"),
    (p.make_duty_command(1, [-1.0], [True], 0x1FF),  # counter wraps, missing slots off
     0x101, "01 08 00 00 00 00 01 FF"),
    (p.make_status(3, 0x1234, 0x2ABC, -150, p.StatusFlag.ENABLED | p.StatusFlag.CONFIGURED,
                   0x3E, turns=5), 0x183, "34 12 BC 2A 6A 5F 90 F8"),
    (p.make_status(63, 0xFFFF, 0x3FFF, 2047, 0x3F, 64, hall_error=True, turns=-1),
     0x1BF, "FF FF FF 7F FF F7 FF 03"),  # counter 64 wraps to 0, turns -1 to 255
    (p.make_setpoint_command(0, [150.0, 0.0, 0.0, 500.0], [0.0, 0.5, 0.0, 0.0],
                             [False, True, False, False], [True, True, False, True], 0x12A),
     0x110, "DC 05 40 00 F0 FF 2B 2A"),  # 500 N saturates at 409.5, the counter wraps
    (p.make_control_terms(2, 0.5, -0.25, 0.0, -0.125, 0.25), 0x282,
     "00 04 E0 00 00 F0 00 02"),
    (p.make_control_terms(2, 0.5, -0.25, 0.0, -0.125, 0.25, p.ADAPTATION_FROZEN), 0x282,
     "00 04 E0 00 00 F0 00 22"),
    (p.make_identity(4, 2, 1, 3, 7, 0x5A000004), 0x744, "02 01 03 07 04 00 00 5A"),
    (p.make_config(2, p.ConfigKey.KP | p.READ_FLAG, 0.0), 0x602, "90 00 00 00 00 00 00 00"),
    (p.make_fault(2, p.DeviceFault.OVERCURRENT | p.DeviceFault.HALL_SENSOR, 3),
     0x082, "11 00 00 00 03 00 00 00"),
    (p.make_heartbeat(4, p.BoardState.READY, 1, 0x0102, 0x01020304),
     0x704, "02 01 02 01 04 03 02 01"),
    (p.make_config(1, p.ConfigKey.DUTY_LIMIT, 0.5), 0x601, "02 00 00 00 00 00 00 3F"),
    (p.make_config(5, p.ConfigKey.COMMIT, 1.0), 0x605, "7F 00 00 00 00 00 80 3F"),
    (p.make_config_ack(1, p.ConfigKey.DUTY_LIMIT, p.ConfigResult.OUT_OF_RANGE, 1.0),
     0x581, "02 02 00 00 00 00 80 3F"),
])
def test_exact_bytes(frame, arbitration_id, data):
    assert frame.arbitration_id == arbitration_id
    assert frame.data == bytes.fromhex(data)


def test_duty_scaling_saturates_symmetrically():
    assert p.duty_to_counts(1.0) == 2047
    assert p.duty_to_counts(-1.0) == -2047
    assert p.duty_to_counts(5.0) == 2047
    assert p.duty_to_counts(math.nan) == 0
    assert p.duty_to_counts(0.5) == 1024
    assert p.counts_to_duty(1024) == 0.5


@pytest.mark.parametrize("volts, counts", [(0.0, 0), (-0.3, 0), (2.5, 32768), (5.0, 65535),
                                           (7.0, 65535), (0.5, 6553)])
def test_load_cell_quantisation(volts, counts):
    assert p.volts_to_load_cell_counts(volts) == counts
    if 0.0 <= volts < 5.0:
        assert abs(p.load_cell_counts_to_volts(counts) - volts) <= p.LOAD_CELL_V_PER_COUNT


@pytest.mark.parametrize("angle, counts", [(0.0, 0), (math.pi, 8192), (2 * math.pi, 0),
                                           (-p.HALL_RAD_PER_COUNT, 16383),
                                           (5 * math.pi, 8192)])
def test_hall_quantisation(angle, counts):
    assert p.rad_to_hall_counts(angle) == counts


def test_twelve_bit_hall_angles_map_exactly():
    # The plant's 12-bit sensor: every level lands on a 14-bit count, none off by one.
    levels = np.arange(4096)
    angles = levels * (2 * math.pi / 4096)
    assert [p.rad_to_hall_counts(a) for a in angles] == list(levels * 4)


# ------------------------------------------------------------------ decoding

def test_round_trip_every_frame():
    frames = [
        (p.make_duty_command(2, [0.1, -0.2, 0.3, -0.4], [True, True, False, True], 7),
         p.DutyCommand),
        (p.make_status(9, 100, 200, -300, p.StatusFlag.WATCHDOG, 9, turns=-3), p.Status),
        (p.make_setpoint_command(1, [10.0, 0, 0, 0], [0, -0.5, 0, 0],
                                 [False, True, False, False], [True] * 4, 3),
         p.SetpointCommand),
        (p.make_control_terms(9, 0.1, 0.2, 0.3, -0.4, 0.5), p.ControlTerms),
        (p.make_identity(9, 2, 1, 0, 7, 12345), p.Identity),
        (p.make_fault(9, 0x40, 1), p.Fault),
        (p.make_heartbeat(9, p.BoardState.FAULT, 3, 65535, 2**32 - 1), p.Heartbeat),
        (p.make_config(9, p.ConfigKey.WATCHDOG_TIMEOUT_MS, 20.0), p.ConfigWrite),
        (p.make_config_ack(9, p.ConfigKey.COMMIT, p.ConfigResult.OK, 1.0), p.ConfigAck),
    ]
    for frame, cls in frames:
        decoded = p.decode(frame.arbitration_id, frame.data)
        assert isinstance(decoded, cls)
    cmd = p.decode(frames[0][0].arbitration_id, frames[0][0].data)
    assert cmd.group == 2 and cmd.counter == 7
    assert cmd.enable == (True, True, False, True)
    np.testing.assert_allclose(cmd.duty, [0.1, -0.2, 0.3, -0.4], atol=0.5 / 2048)
    st = p.decode(frames[1][0].arbitration_id, frames[1][0].data)
    assert (st.node_id, st.load_cell_counts, st.hall_counts, st.current_counts, st.counter,
            st.turns) == (9, 100, 200, -300, 9, 253)
    assert st.flags == p.StatusFlag.WATCHDOG
    assert st.motor_current == pytest.approx(-3.0)
    sp = p.decode(frames[2][0].arbitration_id, frames[2][0].data)
    assert sp.tension(0) == pytest.approx(10.0) and math.isnan(sp.duty(0))
    assert sp.duty(1) == -0.5 and math.isnan(sp.tension(1))
    terms = p.decode(frames[3][0].arbitration_id, frames[3][0].data)
    np.testing.assert_allclose([terms.p, terms.i, terms.d, terms.damping, terms.ff],
                               [0.1, 0.2, 0.3, -0.4, 0.5], atol=0.5 / 2048)
    ident = p.decode(frames[4][0].arbitration_id, frames[4][0].data)
    assert (ident.protocol, ident.conventions, ident.serial) == (2, 7, 12345)


def test_current_range_and_out_of_range_count():
    assert p.amps_to_current_counts(20.47) == 2047
    assert p.amps_to_current_counts(-20.47) == -2047
    assert p.amps_to_current_counts(25.0) == -2048  # beyond the range: flagged, not clipped
    assert p.amps_to_current_counts(math.nan) == -2048
    assert math.isnan(p.current_counts_to_amps(-2048))
    assert p.current_counts_to_amps(-2047) == pytest.approx(-20.47)


@pytest.mark.parametrize("arbitration_id, data, why", [
    (0x181, bytes(7), "short"),
    (0x181, bytes(8) + b"\0", "long"),
    (0x181, bytes.fromhex("00 00 00 80 00 00 00 00"), "status reserved bit 31"),
    (0x110, bytes.fromhex("00 08 00 00 00 00 10 00"), "setpoint duty -2048"),
    (0x281, bytes.fromhex("00 00 00 00 00 00 00 40"), "control reserved bit 62"),
    (0x281, bytes.fromhex("00 00 00 00 00 00 00 30"), "control adaptation 3"),
    (0x100, bytes.fromhex("00 00 00 00 00 00 10 00"), "duty reserved bit 52"),
    (0x100, bytes.fromhex("00 08 00 00 00 00 00 00"), "duty -2048"),
    (0x081, bytes.fromhex("00 00 00 00 00 01 00 00"), "fault reserved"),
    (0x701, bytes.fromhex("05 00 00 00 00 00 00 00"), "heartbeat state 5"),
    (0x601, bytes.fromhex("01 01 00 00 00 00 00 00"), "config reserved"),
    (0x581, bytes.fromhex("01 04 00 00 00 00 00 00"), "ack result 4"),
    (0x581, bytes.fromhex("01 00 01 00 00 00 00 00"), "ack reserved"),
])
def test_malformed_frames_are_rejected(arbitration_id, data, why):
    with pytest.raises(p.MalformedFrameError):
        p.decode(arbitration_id, data)


def test_remote_frame_on_our_id_is_malformed():
    with pytest.raises(p.MalformedFrameError):
        p.decode(0x181, b"", is_remote_frame=True)


@pytest.mark.parametrize("arbitration_id, extended", [
    (0x000, False), (0x7FF, False), (0x180, False), (0x1D0, False), (0x124, False),
    (0x700, False), (0x740, False), (0x280, False), (0x181, True), (0x12345678, True)])
def test_unknown_identifiers(arbitration_id, extended):
    assert extended or p.classify(arbitration_id) is None
    with pytest.raises(p.UnknownFrameError):
        p.decode(arbitration_id, bytes(8), is_extended_id=extended)


def test_addressing():
    assert p.group_of(1) == (0, 0)
    assert p.group_of(4) == (0, 3)
    assert p.group_of(5) == (1, 0)
    assert p.group_of(63) == (15, 2)
    assert p.node_of(15, 2) == 63
    assert p.groups_for([1, 2, 7, 9]) == [0, 1, 2]
    for k in (0, 64, True, 1.5):
        with pytest.raises(ValueError):
            p.check_node_id(k)
    ids = set()
    for k in range(1, 64):
        for base in (p.FAULT_BASE, p.STATUS_BASE, p.CONFIG_ACK_BASE, p.CONFIG_BASE,
                     p.HEARTBEAT_BASE, p.CONTROL_BASE, p.IDENTITY_BASE):
            assert p.classify(base + k)[1] == k
            ids.add(base + k)
    ids |= {p.DUTY_BASE + g for g in range(16)} | {p.SETPOINT_BASE + g for g in range(16)}
    assert len(ids) == 7 * 63 + 32  # no identifier serves two purposes
    assert p.classify(p.SETPOINT_BASE + 3) == (p.FrameKind.SETPOINT, 3)


def test_settings_translate_and_check():
    assert p.setting_to_wire("watchdog_timeout", 0.02) == (p.ConfigKey.WATCHDOG_TIMEOUT_MS,
                                                           pytest.approx(20.0))
    assert p.setting_to_wire("status_period", 0.001)[1] == pytest.approx(1000.0)
    for name, value in (("nonsense", 1.0), ("duty_limit", 1.5), ("duty_limit", math.nan),
                        ("current_limit", 1e40), ("status_period", 1e-5),
                        ("watchdog_timeout", "x")):
        with pytest.raises(ConfigurationError):
            p.setting_to_wire(name, value)
    assert p.check_config_value(0x33, 1.0) == p.ConfigResult.UNKNOWN_KEY
    assert p.check_config_value(p.ConfigKey.SP_ACTION, 0.5) == p.ConfigResult.OUT_OF_RANGE
    assert p.check_config_value(p.ConfigKey.I_BAND_N, math.inf) == p.ConfigResult.OK
    assert p.setting_to_wire("setpoint_hold", 0.5) == (
        p.ConfigKey.SP_HOLD_MS, pytest.approx(500.0))
    assert p.check_config_value(p.ConfigKey.DUTY_LIMIT, 2.0) == p.ConfigResult.OUT_OF_RANGE
    assert p.check_config_value(p.ConfigKey.COMMIT, math.nan) == p.ConfigResult.OK


def test_fault_and_flag_names():
    assert p.fault_names(0x11) == "OVERCURRENT|HALL_SENSOR"
    assert p.fault_names(1 << 31 | 1 << 20) == "BIT20|COMM_TIMEOUT"
    assert p.flag_names(0x09) == "ENABLED|CONFIGURED"


# ------------------------------------------------------------------ bus budget

def test_frame_bits():
    assert p.frame_bits_worst_case(8) == 135
    assert p.frame_bits_worst_case(0) == 55
    assert p.frame_bits_nominal(8) == 111


def test_bus_load_of_four_actuators_at_1khz():
    # The figures of doc/can_protocol.md.
    assert p.bus_load(4) == pytest.approx((1000 + 4 * 1010) * 135 / 1e6)
    assert p.bus_load(4) == pytest.approx(0.6804)
    assert p.bus_load(4, worst_case=False) == pytest.approx(0.5594, abs=1e-4)
    assert p.bus_load(4, fault_rate_hz=10) == pytest.approx(0.6858)
    assert p.bus_load(5) > 0.9  # the fifth needs a second group: over budget at 1 kHz
    assert p.bus_load(8, control_rate_hz=500) == pytest.approx(0.6858)


# ------------------------------------------------------------------ against the DBC

def _raw(db, frame):
    return db.decode_message(frame.arbitration_id, frame.data, decode_choices=False,
                             scaling=False)


def test_dbc_lists_every_message(db):
    names = {m.name: m for m in db.messages}
    for k in DBC_NODES:
        for name, base, cycle in (("STATUS", 0x180, 1), ("FAULT", 0x080, None),
                                  ("HEARTBEAT", 0x700, 100), ("CONFIG", 0x600, None),
                                  ("CONFIG_ACK", 0x580, None), ("CONTROL", 0x280, 100),
                                  ("IDENTITY", 0x740, None)):
            m = names[f"{name}_N{k}"]
            assert m.frame_id == base + k and m.length == 8 and not m.is_extended_frame
            assert m.cycle_time == cycle
    for g in DBC_GROUPS:
        m = names[f"DUTY_CMD_G{g}"]
        assert m.frame_id == 0x100 + g and m.cycle_time == 1
        assert names[f"SETPOINT_CMD_G{g}"].frame_id == 0x110 + g
    # With the FD frames (test_can_fd.py): SETPOINT_FD_G0 and STATUS_GROUP_G0, _G1.
    assert len(db.messages) == 7 * len(DBC_NODES) + 2 * len(DBC_GROUPS) + 3


def test_duty_command_matches_dbc(db):
    rng = np.random.default_rng(1)
    for _ in range(200):
        g = int(rng.choice(list(DBC_GROUPS)))
        duty = rng.uniform(-1.05, 1.05, 4)
        enable = rng.random(4) < 0.5
        counter = int(rng.integers(0, 256))
        frame = p.make_duty_command(g, duty, enable, counter)
        raw = _raw(db, frame)
        mine = p.decode(frame.arbitration_id, frame.data)
        assert raw["Counter"] == mine.counter == counter
        for s in range(4):
            assert raw[f"Duty{s}"] == mine.duty_counts[s] == p.duty_to_counts(duty[s])
            assert raw[f"Enable{s}"] == int(enable[s])
        phys = db.decode_message(frame.arbitration_id, frame.data)
        np.testing.assert_allclose([phys[f"Duty{s}"] for s in range(4)], mine.duty)
        encoded = db.encode_message(frame.arbitration_id, raw, scaling=False)
        assert encoded == frame.data


def test_status_matches_dbc(db):
    rng = np.random.default_rng(2)
    for _ in range(200):
        k = int(rng.choice(list(DBC_NODES)))
        lc, hall = int(rng.integers(0, 65536)), int(rng.integers(0, 16384))
        cur, flags = int(rng.integers(-2047, 2048)), int(rng.integers(0, 64))
        counter, herr = int(rng.integers(0, 64)), bool(rng.random() < 0.5)
        turns = int(rng.integers(0, 256))
        frame = p.make_status(k, lc, hall, cur, flags, counter, hall_error=herr, turns=turns)
        raw = _raw(db, frame)
        mine = p.decode(frame.arbitration_id, frame.data)
        assert (raw["LoadCell"], raw["HallAngle"], raw["MotorCurrent"], raw["Counter"],
                raw["HallError"], raw["Turns"]) == (lc, hall, cur, counter, int(herr), turns)
        bits = sum(raw[f"Flag{n}"] << i for i, n in enumerate(
            ["Enabled", "Watchdog", "Fault", "Configured", "Limit", "Tension"]))
        assert bits == flags == int(mine.flags)
        phys = db.decode_message(frame.arbitration_id, frame.data)
        assert phys["LoadCell"] == pytest.approx(mine.load_cell_v, rel=1e-12)
        assert phys["HallAngle"] == pytest.approx(mine.hall_angle, rel=1e-12, abs=1e-15)
        assert phys["MotorCurrent"] == pytest.approx(mine.motor_current, rel=1e-12)
        assert 0.0 <= mine.hall_angle < 2 * math.pi
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_fault_and_heartbeat_match_dbc(db):
    rng = np.random.default_rng(3)
    for _ in range(100):
        k = int(rng.choice(list(DBC_NODES)))
        active, count = int(rng.integers(0, 2**31)), int(rng.integers(0, 256))
        frame = p.make_fault(k, active, count)
        raw = _raw(db, frame)
        assert (raw["ActiveFaults"], raw["FaultCount"]) == (active, count)
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data
        state = p.BoardState(int(rng.integers(0, 5)))
        fw, lost, up = (int(rng.integers(0, 256)), int(rng.integers(0, 65536)),
                        int(rng.integers(0, 2**32)))
        frame = p.make_heartbeat(k, state, fw, lost, up)
        raw = _raw(db, frame)
        assert (raw["State"], raw["FwVersion"], raw["CmdLost"], raw["UptimeMs"]) == \
            (state, fw, lost, up)
        hb = p.decode(frame.arbitration_id, frame.data)
        assert db.decode_message(frame.arbitration_id, frame.data)["State"] == hb.state.name
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_config_frames_match_dbc(db):
    rng = np.random.default_rng(4)
    keys = list(p.ConfigKey)
    for _ in range(100):
        k = int(rng.choice(list(DBC_NODES)))
        key = keys[int(rng.integers(0, len(keys)))]
        value = struct.unpack("<f", struct.pack("<f", float(rng.uniform(-1e4, 1e4))))[0]
        frame = p.make_config(k, key, value)
        raw = _raw(db, frame)
        assert raw["Key"] == key and raw["Value"] == value
        assert db.decode_message(frame.arbitration_id, frame.data)["Key"] == key.name
        assert p.decode(frame.arbitration_id, frame.data).value == value
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data
        result = p.ConfigResult(int(rng.integers(0, 4)))
        frame = p.make_config_ack(k, key, result, value)
        raw = _raw(db, frame)
        ack = p.decode(frame.arbitration_id, frame.data)
        assert (raw["Key"], raw["Result"], raw["Value"]) == (key, result, value)
        assert (ack.key, ack.result, ack.value) == (key, result, value)
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_dbc_value_tables_match_enums(db):
    m = db.get_message_by_name("CONFIG_N1")
    assert {int(v): str(n) for v, n in m.get_signal_by_name("Key").choices.items()} == \
        {int(k): k.name for k in p.ConfigKey}
    m = db.get_message_by_name("HEARTBEAT_N1")
    assert {int(v): str(n) for v, n in m.get_signal_by_name("State").choices.items()} == \
        {int(s): s.name for s in p.BoardState}
    m = db.get_message_by_name("CONFIG_ACK_N1")
    assert {int(v): str(n) for v, n in m.get_signal_by_name("Result").choices.items()} == \
        {int(r): r.name for r in p.ConfigResult}


def test_setpoint_command_matches_dbc(db):
    rng = np.random.default_rng(5)
    for _ in range(200):
        g = int(rng.choice(list(DBC_GROUPS)))
        tension = rng.uniform(-5.0, 420.0, 4)
        duty = rng.uniform(-1.05, 1.05, 4)
        mode, enable = rng.random(4) < 0.5, rng.random(4) < 0.5
        counter = int(rng.integers(0, 256))
        frame = p.make_setpoint_command(g, tension, duty, mode, enable, counter)
        raw = _raw(db, frame)
        mine = p.decode(frame.arbitration_id, frame.data)
        assert raw["Counter"] == mine.counter == counter
        for s in range(4):
            assert raw[f"DutyMode{s}"] == int(mode[s]) and raw[f"Enable{s}"] == int(enable[s])
            if mode[s]:  # the raw 12 bits are the duty's two's complement
                want = p.duty_to_counts(duty[s]) & 0xFFF
                assert mine.duty(s) == p.counts_to_duty(p.duty_to_counts(duty[s]))
            else:
                want = p.tension_to_counts(tension[s])
                assert mine.tension(s) == pytest.approx(want * 0.1)
            assert raw[f"Value{s}"] == want
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_control_and_identity_match_dbc(db):
    rng = np.random.default_rng(6)
    for _ in range(100):
        k = int(rng.choice(list(DBC_NODES)))
        terms = rng.uniform(-1.0, 1.0, 5)
        adaptation = int(rng.integers(0, 3))
        frame = p.make_control_terms(k, *terms, adaptation)
        phys = db.decode_message(frame.arbitration_id, frame.data)
        mine = p.decode(frame.arbitration_id, frame.data)
        assert int(db.decode_message(frame.arbitration_id, frame.data, decode_choices=False)[
            "Adaptation"]) == mine.adaptation == adaptation
        np.testing.assert_allclose([phys[n] for n in ("TermP", "TermI", "TermD",
                                                      "TermDamping", "TermFF")],
                                   [mine.p, mine.i, mine.d, mine.damping, mine.ff])
        np.testing.assert_allclose([mine.p, mine.i, mine.d, mine.damping, mine.ff], terms,
                                   atol=0.5 / 2048)
        vals = [int(v) for v in rng.integers(0, 256, 4)] + [int(rng.integers(0, 2**32))]
        frame = p.make_identity(k, *vals)
        raw = _raw(db, frame)
        assert [raw[n] for n in ("Protocol", "FwMajor", "FwMinor", "Conventions",
                                 "Serial")] == vals
        assert db.encode_message(frame.arbitration_id, raw, scaling=False) == frame.data


def test_bus_budget_v2():
    """The figures of doc/can_protocol.md's budget table (worst case, every board faulted)."""
    def load(n, rate, loc):
        return p.bus_budget([p.ActuatorTraffic(k, loc, p.status_rate(loc, rate, 1000.0))
                             for k in range(1, n + 1)], 1000.0)
    eight = load(8, 500.0, p.BOARD)
    assert eight.frames_per_s == {"duty": 0.0, "setpoint": 500.0, "status": 4000.0,
                                  "control": 80.0, "heartbeat": 80.0, "fault": 80.0}
    assert eight.load == pytest.approx(4740 * 135 / 1e6)  # 64 %: the goal is 70 %
    assert load(4, 1000.0, p.BOARD).load == pytest.approx(4370 * 135 / 1e6)
    assert load(8, 1000.0, p.BOARD).load > 1.0
    assert load(4, 100.0, p.HOST).load == pytest.approx((1000 + 4 * 1020) * 135 / 1e6)
    mixed = p.bus_budget([p.ActuatorTraffic(1, p.HOST, 1000.0),
                          p.ActuatorTraffic(2, p.BOARD, 100.0)], 1000.0)
    assert mixed.frames_per_s["setpoint"] == 1000.0  # a host slot: every control cycle

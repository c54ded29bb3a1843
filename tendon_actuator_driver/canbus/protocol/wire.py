"""What the protocol's fields mean: identifiers, scaling, flags, fault bits, CONFIG keys.

With the bit-packing helpers that `frames` builds every payload from. Pure, no I/O.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

from ...core.errors import ConfigurationError, TendonActuatorError

__all__ = [
    'Convention',
    'FD_DLC',
    'FrameFormat',
    'FD_MAX_GROUP',
    'FD_SLOTS_PER_GROUP',
    'fd_group_of',
    'SETPOINT_FD_BASE',
    'STATUS_GROUP_BASE',
    'CONTROL_BASE',
    'current_counts_to_amps',
    'CURRENT_BITS',
    'CURRENT_MAX_COUNTS',
    'GAIN_KEYS',
    'IDENTITY_BASE',
    'PROTOCOL_VERSION',
    'READ_FLAG',
    'REQUIRED_CONVENTIONS',
    'SAFETY_KEYS',
    'SETPOINT_BASE',
    'SetpointAction',
    'TENSION_MAX_COUNTS',
    'TENSION_N_PER_COUNT',
    'tension_to_counts',
    'to_float32',
    'amps_to_current_counts',
    'BITRATE',
    'BoardState',
    'CanFrame',
    'check_config_value',
    'check_node_id',
    'classify',
    'CONFIG_ACK_BASE',
    'CONFIG_BASE',
    'CONFIG_RANGES',
    'ConfigKey',
    'ConfigResult',
    'counts_to_duty',
    'CURRENT_A_PER_COUNT',
    'DeviceFault',
    'DLC',
    'DUTY_BASE',
    'DUTY_BITS',
    'DUTY_MAX_COUNTS',
    'DUTY_SCALE',
    'duty_to_counts',
    'FAULT_BASE',
    'fault_names',
    'flag_names',
    'FrameKind',
    'group_of',
    'HALL_BITS',
    'HALL_COUNTS',
    'hall_counts_to_rad',
    'HALL_RAD_PER_COUNT',
    'HEARTBEAT_BASE',
    'LOAD_CELL_BITS',
    'load_cell_counts_to_volts',
    'LOAD_CELL_V_PER_COUNT',
    'LOAD_CELL_VREF',
    'MalformedFrameError',
    'MAX_GROUP',
    'MAX_NODE_ID',
    'MIN_NODE_ID',
    'node_of',
    'rad_to_hall_counts',
    'setting_to_wire',
    'SETTINGS',
    'SLOTS_PER_GROUP',
    'STATUS_BASE',
    'STATUS_FLAGS_RESERVED',
    'StatusFlag',
    'UnknownFrameError',
    'volts_to_load_cell_counts',
]

# --------------------------------------------------------------------------- identifiers

BITRATE = 1_000_000
"""Nominal bit rate of the actuator bus (bit/s)."""

DLC = 8
"""Every frame of the protocol carries exactly eight data bytes."""

MIN_NODE_ID = 1
MAX_NODE_ID = 63
SLOTS_PER_GROUP = 4
MAX_GROUP = (MAX_NODE_ID - 1) // SLOTS_PER_GROUP  # 15

FAULT_BASE = 0x080
"""Board -> driver, device fault report: ``0x080 + node``; highest priority."""
DUTY_BASE = 0x100
"""Driver -> boards, duty command of a group of four: ``0x100 + group``."""
STATUS_BASE = 0x180
"""Board -> driver, cyclic sensor status: ``0x180 + node``."""
CONFIG_ACK_BASE = 0x580
"""Board -> driver, answer to a configuration write: ``0x580 + node``."""
CONFIG_BASE = 0x600
"""Driver -> board, configuration write: ``0x600 + node``."""
HEARTBEAT_BASE = 0x700
"""Board -> driver, heartbeat: ``0x700 + node``."""
SETPOINT_BASE = 0x110
"""Driver -> boards (v2), setpoint command of a group of four: ``0x110 + group``."""
CONTROL_BASE = 0x280
"""Board -> driver (v2), the board's control terms: ``0x280 + node``."""
IDENTITY_BASE = 0x740
"""Board -> driver (v2), identity and version: ``0x740 + node``; lowest priority."""
SETPOINT_FD_BASE = 0x120
"""Driver -> boards (FD bus), setpoint command of an FD group of sixteen: ``0x120 + g``."""
STATUS_GROUP_BASE = 0x1C0
"""Board -> driver (FD bus), status of the four boards of a group: ``0x1C0 + group``."""
FD_SLOTS_PER_GROUP = 16
FD_MAX_GROUP = (MAX_NODE_ID - 1) // FD_SLOTS_PER_GROUP  # 3
FD_DLC = 32
"""Data bytes of the FD frames SETPOINT_FD and STATUS_GROUP."""

PROTOCOL_VERSION = 2
"""The protocol version this package speaks; a board reporting another is refused."""


class FrameKind(enum.Enum):
    """What an identifier of this protocol carries."""

    FAULT = "fault"
    DUTY = "duty"
    STATUS = "status"
    CONFIG_ACK = "config_ack"
    CONFIG = "config"
    HEARTBEAT = "heartbeat"
    SETPOINT = "setpoint"
    CONTROL = "control"
    IDENTITY = "identity"
    SETPOINT_FD = "setpoint_fd"
    STATUS_GROUP = "status_group"


_NODE_BASES = (
    (FAULT_BASE, FrameKind.FAULT),
    (STATUS_BASE, FrameKind.STATUS),
    (CONFIG_ACK_BASE, FrameKind.CONFIG_ACK),
    (CONFIG_BASE, FrameKind.CONFIG),
    (HEARTBEAT_BASE, FrameKind.HEARTBEAT),
    (CONTROL_BASE, FrameKind.CONTROL),
    (IDENTITY_BASE, FrameKind.IDENTITY),
)


def classify(arbitration_id: int) -> Optional[Tuple[FrameKind, int]]:
    """Return ``(kind, node id)``, or None.

    ``(kind, group)`` for the group frames DUTY, SETPOINT, STATUS_GROUP (groups of four)
    and SETPOINT_FD (FD groups of sixteen).
    """
    if DUTY_BASE <= arbitration_id <= DUTY_BASE + MAX_GROUP:
        return FrameKind.DUTY, arbitration_id - DUTY_BASE
    if SETPOINT_BASE <= arbitration_id <= SETPOINT_BASE + MAX_GROUP:
        return FrameKind.SETPOINT, arbitration_id - SETPOINT_BASE
    if SETPOINT_FD_BASE <= arbitration_id <= SETPOINT_FD_BASE + FD_MAX_GROUP:
        return FrameKind.SETPOINT_FD, arbitration_id - SETPOINT_FD_BASE
    if STATUS_GROUP_BASE <= arbitration_id <= STATUS_GROUP_BASE + MAX_GROUP:
        return FrameKind.STATUS_GROUP, arbitration_id - STATUS_GROUP_BASE
    for base, kind in _NODE_BASES:
        node = arbitration_id - base
        if MIN_NODE_ID <= node <= MAX_NODE_ID:
            return kind, node
    return None


def check_node_id(node_id: int) -> int:
    """Return `node_id` if it is a valid board address, else raise ValueError."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not (
            MIN_NODE_ID <= node_id <= MAX_NODE_ID):
        raise ValueError(f"node id must be an integer in {MIN_NODE_ID}..{MAX_NODE_ID}, "
                         f"got {node_id!r}")
    return node_id


def group_of(node_id: int) -> Tuple[int, int]:
    """Return ``(group, slot)`` of the duty command that addresses `node_id`."""
    check_node_id(node_id)
    return divmod(node_id - 1, SLOTS_PER_GROUP)


def fd_group_of(node_id: int) -> Tuple[int, int]:
    """Return ``(FD group, slot)`` of the SETPOINT_FD command that addresses `node_id`."""
    check_node_id(node_id)
    return divmod(node_id - 1, FD_SLOTS_PER_GROUP)


def node_of(group: int, slot: int) -> int:
    """Return the node id at `slot` (0..3) of duty group `group` (0..15)."""
    if not (0 <= group <= MAX_GROUP and 0 <= slot < SLOTS_PER_GROUP):
        raise ValueError(f"no node at group {group} slot {slot}")
    return group * SLOTS_PER_GROUP + slot + 1


@dataclass(frozen=True)
class CanFrame:
    """One CAN data frame with a standard identifier: classic, or FD with `fd` set."""

    arbitration_id: int
    data: bytes
    fd: bool = False
    """An FD frame (FDF 1, BRS 1: its data phase at the data bit rate)."""


class MalformedFrameError(TendonActuatorError, ValueError):
    """A frame has one of our identifiers but not a valid payload (length, reserved bits)."""


class UnknownFrameError(TendonActuatorError, ValueError):
    """A frame's identifier is not part of this protocol."""


# ------------------------------------------------------------------------------ scaling

LOAD_CELL_BITS = 16
LOAD_CELL_VREF = 5.0
"""Full scale of the board's load-cell ADC (V): ``volts = counts * 5.0 / 65536``."""
LOAD_CELL_V_PER_COUNT = LOAD_CELL_VREF / (1 << LOAD_CELL_BITS)

HALL_BITS = 14
HALL_COUNTS = 1 << HALL_BITS
"""Counts per spool revolution of the single-turn Hall angle: ``rad = counts * 2pi/16384``."""
HALL_RAD_PER_COUNT = 2.0 * math.pi / HALL_COUNTS

CURRENT_A_PER_COUNT = 0.01
"""Motor current resolution (v2): one count is 10 mA, signed 12 bit, -20.47..+20.47 A;
count -2048 means the current is out of the measurable range."""
CURRENT_BITS = 12
CURRENT_MAX_COUNTS = (1 << (CURRENT_BITS - 1)) - 1

TENSION_N_PER_COUNT = 0.1
"""Tension setpoint resolution (v2): 0.1 N per count, unsigned 12 bit, 0..409.5 N."""
TENSION_MAX_COUNTS = (1 << 12) - 1

DUTY_BITS = 12
DUTY_SCALE = 1 << (DUTY_BITS - 1)
"""Duty counts per unit duty: ``duty = counts / 2048``, counts in -2047..2047."""
DUTY_MAX_COUNTS = DUTY_SCALE - 1


def load_cell_counts_to_volts(counts: int) -> float:
    """Convert a raw load-cell ADC reading (0..65535) to the amplifier output (V)."""
    return counts * LOAD_CELL_V_PER_COUNT


def volts_to_load_cell_counts(volts: float) -> int:
    """Quantise an amplifier output (V) as the board's ADC does, saturating at its rails."""
    if math.isnan(volts):
        return 0
    return int(min(max(math.floor(volts / LOAD_CELL_V_PER_COUNT), 0), (1 << LOAD_CELL_BITS) - 1))


def hall_counts_to_rad(counts: int) -> float:
    """Convert a Hall angle reading (0..16383) to the spool angle in [0, 2*pi) (rad)."""
    return counts * HALL_RAD_PER_COUNT


def rad_to_hall_counts(angle: float) -> int:
    """Quantise a spool angle (rad, any value) to the nearest 14-bit single-turn count."""
    if not math.isfinite(angle):
        return 0
    return int(round(angle / HALL_RAD_PER_COUNT)) % HALL_COUNTS


def amps_to_current_counts(amps: float) -> int:
    """Quantise a motor current (A) to 10 mA counts; beyond +-20.47 A (or NaN): -2048."""
    if math.isnan(amps):
        return -CURRENT_MAX_COUNTS - 1
    c = round(amps / CURRENT_A_PER_COUNT)
    return int(c) if abs(c) <= CURRENT_MAX_COUNTS else -CURRENT_MAX_COUNTS - 1


def current_counts_to_amps(counts: int) -> float:
    """Convert current counts to amperes; the out-of-range count -2048 gives NaN."""
    return math.nan if counts < -CURRENT_MAX_COUNTS else counts * CURRENT_A_PER_COUNT


def tension_to_counts(tension: float) -> int:
    """Quantise a tension setpoint (N) to 0.1 N counts, saturating at 0 and 409.5 N."""
    if math.isnan(tension):
        return 0
    return int(min(max(round(tension / TENSION_N_PER_COUNT), 0), TENSION_MAX_COUNTS))


def duty_to_counts(duty: float) -> int:
    """Convert a signed duty fraction to command counts, saturating at +-2047."""
    if math.isnan(duty):
        return 0
    return int(min(max(round(duty * DUTY_SCALE), -DUTY_MAX_COUNTS), DUTY_MAX_COUNTS))


def counts_to_duty(counts: int) -> float:
    """Convert command counts to the signed duty fraction."""
    return counts / DUTY_SCALE


# ----------------------------------------------------------------------- enums and flags


class StatusFlag(enum.IntFlag):
    """Bits of the status frame's ``flags`` field (6 bits in v2)."""

    ENABLED = 0x01
    """The motor driver is energised (commanded enable accepted)."""
    WATCHDOG = 0x02
    """The watchdog of the slot's mode has fired: no valid duty command within
    WATCHDOG_TIMEOUT_MS (duty mode, motor cut), or no setpoint within SP_HOLD_MS (tension
    mode; the SP_ACTION is running or done). Set from power-on until the first command."""
    FAULT = 0x04
    """A device fault is active (see the fault frame); the motor is cut."""
    CONFIGURED = 0x08
    """A COMMIT was accepted since the board booted; until then it refuses to enable."""
    LIMIT = 0x10
    """The duty was clamped to the configured duty limit."""
    TENSION = 0x20
    """The board closes the tension loop itself (the slot's last command was a tension
    setpoint); clear: it drives the duty it was sent."""


STATUS_FLAGS_RESERVED = 0x00
"""No reserved bit is left in the 6-bit v2 flags field."""


def flag_names(flags: int) -> str:
    """Names of the set status flags, ``|``-separated."""
    return "|".join(f.name for f in StatusFlag if flags & f and f.name)


class DeviceFault(enum.IntFlag):
    """Fault bits of the fault frame; latched on the board until cleared."""

    OVERCURRENT = 1 << 0
    OVERTEMPERATURE = 1 << 1
    UNDERVOLTAGE = 1 << 2
    OVERVOLTAGE = 1 << 3
    HALL_SENSOR = 1 << 4
    LOAD_CELL = 1 << 5
    GATE_DRIVER = 1 << 6
    CONFIG_REFUSED = 1 << 30
    """Never sent by a board: the driver sets it when the board refused a setting, failed
    its read-back, or its identity or sign conventions do not match."""
    COMM_TIMEOUT = 1 << 31
    """Never sent by a board: the driver sets it when the board's status frames stop."""


def fault_names(bits: int) -> str:
    """Names of the set fault bits, ``|``-separated; unnamed bits as ``BIT<n>``."""
    names = []
    for n in range(32):
        if bits >> n & 1:
            try:
                names.append(DeviceFault(1 << n).name or f"BIT{n}")
            except ValueError:
                names.append(f"BIT{n}")
    return "|".join(names)


class BoardState(enum.IntEnum):
    """State byte of the heartbeat."""

    BOOT = 0
    UNCONFIGURED = 1
    READY = 2
    ENABLED = 3
    FAULT = 4


class Convention(enum.IntFlag):
    """Sign conventions a board declares in its identity frame; v2 requires all three."""

    HALL_REEL_IN = 0x01
    """The Hall angle increases when the spool reels the tendon in."""
    CURRENT_WITH_DUTY = 0x02
    """The measured motor current is positive while a positive duty drives the motor."""
    DUTY_REELS_IN = 0x04
    """A positive duty (or tension) pulls: it reels the tendon in."""


REQUIRED_CONVENTIONS = int(Convention.HALL_REEL_IN | Convention.CURRENT_WITH_DUTY
                           | Convention.DUTY_REELS_IN)


class SetpointAction(enum.IntEnum):
    """What a board does when tension setpoints stop for SP_HOLD_MS (value of SP_ACTION)."""

    CUT = 0
    """Disable the motor at once."""
    RAMP = 1
    """Ramp the setpoint to 0 N at SP_RAMP_N_S, then disable the motor."""


class FrameFormat(enum.IntEnum):
    """Value of CONFIG FRAME_FORMAT: the frame a board sends its status in."""

    CLASSIC = 0
    """STATUS as a classic frame (power-on value; a classic bus)."""
    FD = 1
    """STATUS as an FD frame with BRS (an FD bus, one actuator per board)."""
    FD_GROUP = 2
    """STATUS_GROUP: one FD frame for the four actuators of a group (a board driving
    all four; a one-actuator board answers OUT_OF_RANGE)."""


class ConfigKey(enum.IntEnum):
    """Keys of the configuration write; values are float32 in the units named."""

    WATCHDOG_TIMEOUT_MS = 0x01
    DUTY_LIMIT = 0x02
    CURRENT_LIMIT_A = 0x03
    STATUS_PERIOD_US = 0x04
    HEARTBEAT_PERIOD_MS = 0x05
    CONTROL_PERIOD_MS = 0x06
    """Period of the CONTROL frame (ms); 0: not sent."""
    FRAME_FORMAT = 0x07
    """How the board sends its status (:class:`FrameFormat`); sent only on an FD bus."""
    KP = 0x10
    KI = 0x11
    KD = 0x12
    KFF = 0x13
    KV = 0x14
    D_FILTER_S = 0x15
    I_LIMIT = 0x16
    I_BAND_N = 0x17
    SETPOINT_RATE_N_S = 0x18
    LOAD_CELL_GAIN_N_V = 0x19
    LOAD_CELL_OFFSET_V = 0x1A
    SPOOL_RADIUS_M = 0x1B
    KS_SLOPE = 0x1C
    I_BAND_REL = 0x1D
    ADAPT_FF, ADAPT_RANGE, ADAPT_RATE_PER_S = 0x1E, 0x1F, 0x23  # the adapted feedforward
    SP_HOLD_MS = 0x20
    SP_ACTION = 0x21
    SP_RAMP_N_S = 0x22
    IDENTIFY = 0x7C
    """Write any value: the board answers with its IDENTITY frame (no CONFIG_ACK)."""
    CLEAR_FAULTS = 0x7E
    """Write any value: clears the latched device faults; the ack's value is the fault
    bits still latched (0: cleared)."""
    COMMIT = 0x7F
    """Value: the number of distinct keys written since the last COMMIT. Accepted only if
    the board staged exactly that many; then every staged value takes effect at once and
    the board is CONFIGURED."""


READ_FLAG = 0x80
"""A write to ``key | 0x80`` reads `key`: the value is ignored, nothing changes, and the
ack (key ``key | 0x80``) carries the value in effect."""

GAIN_KEYS: Dict[str, "ConfigKey"] = {
    "kp": ConfigKey.KP, "ki": ConfigKey.KI, "kd": ConfigKey.KD, "kff": ConfigKey.KFF,
    "kv": ConfigKey.KV, "d_filter": ConfigKey.D_FILTER_S, "i_limit": ConfigKey.I_LIMIT,
    "i_band": ConfigKey.I_BAND_N, "i_band_rel": ConfigKey.I_BAND_REL,
    "adapt_ff": ConfigKey.ADAPT_FF, "adapt_range": ConfigKey.ADAPT_RANGE,
    "adapt_rate": ConfigKey.ADAPT_RATE_PER_S,
}
"""The controller's gains (names of ControllerGains) and their keys."""


class ConfigResult(enum.IntEnum):
    """Result byte of the configuration answer."""

    OK = 0
    UNKNOWN_KEY = 1
    """The key is not known; the ack's value is the quiet NaN 0x7FC00000."""
    OUT_OF_RANGE = 2
    """The value is outside the key's range (or NaN); not staged. The ack's value is the
    value in effect."""
    COMMIT_MISMATCH = 3
    """COMMIT's count differs from the keys staged; the batch is discarded, nothing
    changes. The ack's value is the count the board had staged."""


CONFIG_RANGES: Dict[ConfigKey, Tuple[float, float, float]] = {
    # key: (minimum, maximum, value after a board reset), wire units
    ConfigKey.WATCHDOG_TIMEOUT_MS: (2.0, 1000.0, 100.0),
    ConfigKey.DUTY_LIMIT: (0.0, 1.0, 1.0),
    ConfigKey.CURRENT_LIMIT_A: (0.1, 20.0, 8.0),
    ConfigKey.STATUS_PERIOD_US: (250.0, 100_000.0, 1000.0),
    ConfigKey.HEARTBEAT_PERIOD_MS: (10.0, 10_000.0, 100.0),
    ConfigKey.CONTROL_PERIOD_MS: (0.0, 10_000.0, 0.0),
    ConfigKey.FRAME_FORMAT: (0.0, 2.0, 0.0),
    ConfigKey.KP: (0.0, 1.0, 0.0),
    ConfigKey.KI: (0.0, 100.0, 0.0),
    ConfigKey.KD: (0.0, 1.0, 0.0),
    ConfigKey.KFF: (0.0, 0.1, 0.0),
    ConfigKey.KV: (0.0, 1000.0, 0.0),
    ConfigKey.D_FILTER_S: (0.0, 1.0, 0.01),
    ConfigKey.I_LIMIT: (0.0, 1.0, 0.0),
    ConfigKey.I_BAND_N: (0.1, math.inf, math.inf),
    ConfigKey.SETPOINT_RATE_N_S: (1.0, 1.0e6, 5000.0),
    ConfigKey.LOAD_CELL_GAIN_N_V: (1.0, 10_000.0, 100.0),
    ConfigKey.LOAD_CELL_OFFSET_V: (-1.0, 5.0, 0.0),
    ConfigKey.SPOOL_RADIUS_M: (0.001, 0.05, 0.004),
    ConfigKey.KS_SLOPE: (-0.01, 0.01, 0.0),
    ConfigKey.I_BAND_REL: (0.0, 10.0, 0.0),
    ConfigKey.ADAPT_FF: (0.0, 1.0, 0.0), ConfigKey.ADAPT_RANGE: (0.0, 0.9, 0.5),
    ConfigKey.ADAPT_RATE_PER_S: (0.0, 10.0, 0.1), ConfigKey.SP_HOLD_MS: (0.0, 60_000.0, 0.0),
    ConfigKey.SP_ACTION: (0.0, 1.0, 0.0),
    ConfigKey.SP_RAMP_N_S: (1.0, 1.0e5, 100.0),
}
"""Accepted range and power-on default of every setting the board stores. The power-on
gains are zero and the setpoint hold is 0 with CUT: an unconfigured board cannot pull."""


def check_config_value(key: int, value: float) -> ConfigResult:
    """Return how a board answers writing `value` to `key` (COMMIT aside)."""
    if key in (ConfigKey.CLEAR_FAULTS, ConfigKey.COMMIT, ConfigKey.IDENTIFY):
        return ConfigResult.OK
    try:
        lo, hi, _ = CONFIG_RANGES[ConfigKey(key)]
    except (ValueError, KeyError):
        return ConfigResult.UNKNOWN_KEY
    # Bounds in float32, as the board holds them: float32(0.1) is in kff's [0, 0.1].
    if not (to_float32(lo) <= value <= to_float32(hi)):  # also rejects NaN
        return ConfigResult.OUT_OF_RANGE
    if key in (ConfigKey.SP_ACTION, ConfigKey.ADAPT_FF) and value not in (0.0, 1.0):
        return ConfigResult.OUT_OF_RANGE
    if key == ConfigKey.FRAME_FORMAT and value not in (0.0, 1.0, 2.0):
        return ConfigResult.OUT_OF_RANGE
    return ConfigResult.OK


SETTINGS: Dict[str, Tuple[ConfigKey, float]] = {
    # driver-side name (SI units): (key, wire units per SI unit)
    "watchdog_timeout": (ConfigKey.WATCHDOG_TIMEOUT_MS, 1e3),
    "duty_limit": (ConfigKey.DUTY_LIMIT, 1.0),
    "current_limit": (ConfigKey.CURRENT_LIMIT_A, 1.0),
    "status_period": (ConfigKey.STATUS_PERIOD_US, 1e6),
    "heartbeat_period": (ConfigKey.HEARTBEAT_PERIOD_MS, 1e3),
    "control_period": (ConfigKey.CONTROL_PERIOD_MS, 1e3),
    "frame_format": (ConfigKey.FRAME_FORMAT, 1.0),
    "kp": (ConfigKey.KP, 1.0),
    "ki": (ConfigKey.KI, 1.0),
    "kd": (ConfigKey.KD, 1.0),
    "kff": (ConfigKey.KFF, 1.0),
    "kv": (ConfigKey.KV, 1.0),
    "d_filter": (ConfigKey.D_FILTER_S, 1.0),
    "i_limit": (ConfigKey.I_LIMIT, 1.0),
    "i_band": (ConfigKey.I_BAND_N, 1.0),
    "i_band_rel": (ConfigKey.I_BAND_REL, 1.0),
    **{n: (GAIN_KEYS[n], 1.0) for n in ("adapt_ff", "adapt_range", "adapt_rate")},
    "max_setpoint_rate": (ConfigKey.SETPOINT_RATE_N_S, 1.0),
    "load_cell_gain": (ConfigKey.LOAD_CELL_GAIN_N_V, 1.0),
    "load_cell_offset": (ConfigKey.LOAD_CELL_OFFSET_V, 1.0),
    "spool_radius": (ConfigKey.SPOOL_RADIUS_M, 1.0),
    "ks_slope": (ConfigKey.KS_SLOPE, 1.0),
    "setpoint_hold": (ConfigKey.SP_HOLD_MS, 1e3),
    "setpoint_action": (ConfigKey.SP_ACTION, 1.0),
    "setpoint_ramp": (ConfigKey.SP_RAMP_N_S, 1.0),
}
"""Settings a driver passes in SI units (s, A, N, fraction), with their wire key and scale."""

SAFETY_KEYS = frozenset({ConfigKey.WATCHDOG_TIMEOUT_MS, ConfigKey.DUTY_LIMIT,
                         ConfigKey.CURRENT_LIMIT_A, ConfigKey.SP_HOLD_MS, ConfigKey.SP_ACTION})
"""Settings whose refusal leaves a board unsafe to drive: the driver then disables it."""


def to_float32(value: float) -> float:
    """`value` as the board holds it: rounded to float32 (overflow to +-inf)."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def setting_to_wire(name: str, value: float) -> Tuple[ConfigKey, float]:
    """Translate an SI setting to ``(key, wire value)``; ConfigurationError if invalid."""
    try:
        key, scale = SETTINGS[name]
    except KeyError:
        raise ConfigurationError(
            f"unknown actuator setting {name!r}; known: {', '.join(sorted(SETTINGS))}"
        ) from None
    try:
        wire = float(value) * scale
    except (TypeError, ValueError):
        raise ConfigurationError(f"setting {name!r} must be a number, got {value!r}") from None
    wire = to_float32(wire)  # what the board will actually hold
    lo, hi, _ = CONFIG_RANGES[key]
    if not (to_float32(lo) <= wire <= to_float32(hi)):  # as the board compares them
        raise ConfigurationError(
            f"setting {name!r} = {value!r} out of range [{lo / scale:g}, {hi / scale:g}]")
    return key, wire

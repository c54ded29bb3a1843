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
"""Board -> driver, heartbeat: ``0x700 + node``; lowest priority."""


class FrameKind(enum.Enum):
    """What an identifier of this protocol carries."""

    FAULT = "fault"
    DUTY = "duty"
    STATUS = "status"
    CONFIG_ACK = "config_ack"
    CONFIG = "config"
    HEARTBEAT = "heartbeat"


_NODE_BASES = (
    (FAULT_BASE, FrameKind.FAULT),
    (STATUS_BASE, FrameKind.STATUS),
    (CONFIG_ACK_BASE, FrameKind.CONFIG_ACK),
    (CONFIG_BASE, FrameKind.CONFIG),
    (HEARTBEAT_BASE, FrameKind.HEARTBEAT),
)


def classify(arbitration_id: int) -> Optional[Tuple[FrameKind, int]]:
    """Return ``(kind, node id)`` (``(DUTY, group)`` for commands), or None if not ours."""
    if DUTY_BASE <= arbitration_id <= DUTY_BASE + MAX_GROUP:
        return FrameKind.DUTY, arbitration_id - DUTY_BASE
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


def node_of(group: int, slot: int) -> int:
    """Return the node id at `slot` (0..3) of duty group `group` (0..15)."""
    if not (0 <= group <= MAX_GROUP and 0 <= slot < SLOTS_PER_GROUP):
        raise ValueError(f"no node at group {group} slot {slot}")
    return group * SLOTS_PER_GROUP + slot + 1


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN data frame with a standard identifier."""

    arbitration_id: int
    data: bytes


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

CURRENT_A_PER_COUNT = 1e-3
"""Motor current resolution: one count is one milliampere (signed 16 bit, +-32.767 A)."""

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
    """Quantise a motor current (A) to signed milliamperes, saturating at int16."""
    if math.isnan(amps):
        return 0
    return int(min(max(round(amps / CURRENT_A_PER_COUNT), -32768), 32767))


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
    """Bits of the status frame's ``flags`` byte."""

    ENABLED = 0x01
    """The motor driver is energised (commanded enable accepted)."""
    WATCHDOG = 0x02
    """No valid duty command within the board's watchdog timeout; the motor is cut."""
    FAULT = 0x04
    """A device fault is active (see the fault frame); the motor is cut."""
    CONFIGURED = 0x08
    """The board was configured since it booted; until then it refuses to enable."""
    LIMIT = 0x10
    """The commanded duty was clamped to the configured duty limit."""


STATUS_FLAGS_RESERVED = 0xE0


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


class ConfigKey(enum.IntEnum):
    """Keys of the configuration write; values are float32 in the units named."""

    WATCHDOG_TIMEOUT_MS = 0x01
    DUTY_LIMIT = 0x02
    CURRENT_LIMIT_A = 0x03
    STATUS_PERIOD_US = 0x04
    HEARTBEAT_PERIOD_MS = 0x05
    CLEAR_FAULTS = 0x7E
    """Write any value: clears the latched device faults."""
    COMMIT = 0x7F
    """Write any value after the settings: the board becomes CONFIGURED."""


class ConfigResult(enum.IntEnum):
    """Result byte of the configuration answer."""

    OK = 0
    UNKNOWN_KEY = 1
    OUT_OF_RANGE = 2


CONFIG_RANGES: Dict[ConfigKey, Tuple[float, float, float]] = {
    # key: (minimum, maximum, value after a board reset), wire units
    ConfigKey.WATCHDOG_TIMEOUT_MS: (2.0, 1000.0, 100.0),
    ConfigKey.DUTY_LIMIT: (0.0, 1.0, 1.0),
    ConfigKey.CURRENT_LIMIT_A: (0.1, 30.0, 8.0),
    ConfigKey.STATUS_PERIOD_US: (250.0, 100_000.0, 1000.0),
    ConfigKey.HEARTBEAT_PERIOD_MS: (10.0, 10_000.0, 100.0),
}
"""Accepted range and power-on default of every setting the board stores."""


def check_config_value(key: int, value: float) -> ConfigResult:
    """Return how a board answers writing `value` to `key`."""
    if key in (ConfigKey.CLEAR_FAULTS, ConfigKey.COMMIT):
        return ConfigResult.OK
    try:
        lo, hi, _ = CONFIG_RANGES[ConfigKey(key)]
    except (ValueError, KeyError):
        return ConfigResult.UNKNOWN_KEY
    if not (lo <= value <= hi):  # also rejects NaN
        return ConfigResult.OUT_OF_RANGE
    return ConfigResult.OK


SETTINGS: Dict[str, Tuple[ConfigKey, float]] = {
    # driver-side name (SI units): (key, wire units per SI unit)
    "watchdog_timeout": (ConfigKey.WATCHDOG_TIMEOUT_MS, 1e3),
    "duty_limit": (ConfigKey.DUTY_LIMIT, 1.0),
    "current_limit": (ConfigKey.CURRENT_LIMIT_A, 1.0),
    "status_period": (ConfigKey.STATUS_PERIOD_US, 1e6),
    "heartbeat_period": (ConfigKey.HEARTBEAT_PERIOD_MS, 1e3),
}
"""Settings a driver passes in SI units (s, A, fraction), with their wire key and scale."""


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
    try:  # what the board will actually hold: float32
        wire = struct.unpack("<f", struct.pack("<f", wire))[0]
    except OverflowError:
        wire = math.copysign(math.inf, wire)
    lo, hi, _ = CONFIG_RANGES[key]
    if not (lo <= wire <= hi):
        raise ConfigurationError(
            f"setting {name!r} = {value!r} out of range [{lo / scale:g}, {hi / scale:g}]")
    return key, wire

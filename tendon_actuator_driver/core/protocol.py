"""CAN protocol of the tendon actuator board: pure frame builders and decoders.

The reference is ``doc/can_protocol.md`` and, for tools, ``data/tendon_actuator.dbc``.
This module holds no I/O: every ``make_*`` returns a :class:`CanFrame` (an 11-bit
identifier and eight data bytes), every ``parse_*`` turns eight bytes back into a
dataclass, and :func:`decode` classifies a received frame by its identifier. Nothing here
imports python-can; the backend and the emulator adapt frames to ``can.Message``.

Every frame is classic CAN, standard 11-bit identifier, DLC 8, and every field is an
Intel (little-endian) bit field of the 64-bit word ``int.from_bytes(data, "little")``:
a field starting at bit ``b`` of width ``w`` is ``(word >> b) & (2**w - 1)``, which is
exactly how a DBC ``start|length@1`` signal reads.

Identifiers are a function base plus the board's node id (1..63), as in CANopen, except
the duty command: one frame carries the duty of a group of four boards, so four actuators
cost one command frame per control cycle instead of four (see the bus budget in the
document). Node ``k`` is slot ``(k - 1) % 4`` of group ``(k - 1) // 4``.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Sequence, Tuple, Union

from ..errors import ConfigurationError, TendonActuatorError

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


# ------------------------------------------------------------------------- bit packing


def _field(word: int, start: int, width: int) -> int:
    return (word >> start) & ((1 << width) - 1)


def _signed(value: int, width: int) -> int:
    return value - (1 << width) if value >> (width - 1) else value


def _put(start: int, width: int, value: int) -> int:
    if not 0 <= value < (1 << width):
        raise ValueError(f"value {value} does not fit in {width} bits")
    return value << start


def _put_signed(start: int, width: int, value: int) -> int:
    if not -(1 << (width - 1)) <= value < (1 << (width - 1)):
        raise ValueError(f"value {value} does not fit in signed {width} bits")
    return (value & ((1 << width) - 1)) << start


def _to_bytes(word: int) -> bytes:
    return word.to_bytes(DLC, "little")


def _word(data: bytes, what: str) -> int:
    if len(data) != DLC:
        raise MalformedFrameError(f"{what}: {len(data)} data bytes, expected {DLC}")
    return int.from_bytes(bytes(data), "little")


def _f32_bits(value: float) -> int:
    return int.from_bytes(struct.pack("<f", value), "little")


def _bits_f32(bits: int) -> float:
    return struct.unpack("<f", bits.to_bytes(4, "little"))[0]


# ------------------------------------------------------------------------------ frames


@dataclass(frozen=True)
class DutyCommand:
    """Duty command of one group of four boards (driver -> boards, every control cycle).

    Layout: ``duty<s>`` signed 12 bit at bit ``12*s`` (s = slot 0..3), ``enable<s>`` at
    bit ``48+s``, bits 52..55 reserved (0), ``counter`` 8 bit at bit 56.
    """

    group: int
    duty_counts: Tuple[int, int, int, int]
    enable: Tuple[bool, bool, bool, bool]
    counter: int

    @property
    def duty(self) -> Tuple[float, ...]:
        """Signed duty fraction per slot."""
        return tuple(counts_to_duty(c) for c in self.duty_counts)


def make_duty_command(group: int, duty: Sequence[float], enable: Sequence[bool],
                      counter: int) -> CanFrame:
    """Build the duty command of `group`: up to four duties (fraction) and enable flags.

    Missing slots are sent as zero duty, disabled. Duty saturates at +-2047/2048.
    """
    if not 0 <= group <= MAX_GROUP:
        raise ValueError(f"duty group must be in 0..{MAX_GROUP}, got {group}")
    if len(duty) > SLOTS_PER_GROUP or len(enable) != len(duty):
        raise ValueError("need as many enable flags as duties, at most four")
    word = _put(56, 8, counter & 0xFF)
    for slot, (d, e) in enumerate(zip(duty, enable)):
        word |= _put_signed(12 * slot, 12, duty_to_counts(float(d)))
        word |= _put(48 + slot, 1, int(bool(e)))
    return CanFrame(DUTY_BASE + group, _to_bytes(word))


def parse_duty_command(group: int, data: bytes) -> DutyCommand:
    """Decode a duty command; MalformedFrameError on length, reserved bits or -2048."""
    word = _word(data, "duty command")
    if _field(word, 52, 4):
        raise MalformedFrameError("duty command: reserved bits 52..55 set")
    counts = tuple(_signed(_field(word, 12 * s, 12), 12) for s in range(SLOTS_PER_GROUP))
    if -DUTY_SCALE in counts:
        raise MalformedFrameError("duty command: duty count -2048 is not a valid value")
    enable = tuple(bool(_field(word, 48 + s, 1)) for s in range(SLOTS_PER_GROUP))
    return DutyCommand(group, counts, enable, _field(word, 56, 8))  # type: ignore[arg-type]


@dataclass(frozen=True)
class Status:
    """Cyclic sensor status of one board (board -> driver, every status period).

    Layout: ``load_cell`` u16 at bit 0, ``hall_angle`` u14 at bit 16, ``hall_error`` at
    bit 30, bit 31 reserved, ``current`` s16 (mA) at bit 32, ``flags`` u8 at bit 48
    (:class:`StatusFlag`, bits 5..7 reserved), ``counter`` u8 at bit 56.
    """

    node_id: int
    load_cell_counts: int
    hall_counts: int
    hall_error: bool
    current_ma: int
    flags: StatusFlag
    counter: int

    @property
    def load_cell_v(self) -> float:
        """Load-cell amplifier output (V)."""
        return load_cell_counts_to_volts(self.load_cell_counts)

    @property
    def hall_angle(self) -> float:
        """Single-turn spool angle in [0, 2*pi) (rad)."""
        return hall_counts_to_rad(self.hall_counts)

    @property
    def motor_current(self) -> float:
        """Motor current (A)."""
        return self.current_ma * CURRENT_A_PER_COUNT


def make_status(node_id: int, load_cell_counts: int, hall_counts: int, current_ma: int,
                flags: int, counter: int, hall_error: bool = False) -> CanFrame:
    """Build a status frame from raw readings (what the board's firmware sends)."""
    check_node_id(node_id)
    word = (_put(0, 16, load_cell_counts) | _put(16, 14, hall_counts)
            | _put(30, 1, int(bool(hall_error))) | _put_signed(32, 16, current_ma)
            | _put(48, 8, int(flags)) | _put(56, 8, counter & 0xFF))
    return CanFrame(STATUS_BASE + node_id, _to_bytes(word))


def parse_status(node_id: int, data: bytes) -> Status:
    """Decode a status frame; MalformedFrameError on length or reserved bits."""
    word = _word(data, "status")
    if _field(word, 31, 1) or _field(word, 48, 8) & STATUS_FLAGS_RESERVED:
        raise MalformedFrameError("status: reserved bits set")
    return Status(node_id, _field(word, 0, 16), _field(word, 16, 14), bool(_field(word, 30, 1)),
                  _signed(_field(word, 32, 16), 16), StatusFlag(_field(word, 48, 8)),
                  _field(word, 56, 8))


@dataclass(frozen=True)
class Fault:
    """Device fault report (board -> driver, on every change and every 100 ms while set).

    Layout: ``active`` u32 at bit 0 (:class:`DeviceFault`), ``count`` u8 at bit 32 (fault
    events since boot, wrapping), bits 40..63 reserved.
    """

    node_id: int
    active: int
    count: int


def make_fault(node_id: int, active: int, count: int) -> CanFrame:
    """Build a fault report: the latched fault bits and the fault event count."""
    check_node_id(node_id)
    return CanFrame(FAULT_BASE + node_id,
                    _to_bytes(_put(0, 32, active) | _put(32, 8, count & 0xFF)))


def parse_fault(node_id: int, data: bytes) -> Fault:
    """Decode a fault report; MalformedFrameError on length or reserved bits."""
    word = _word(data, "fault")
    if _field(word, 40, 24):
        raise MalformedFrameError("fault: reserved bits 40..63 set")
    return Fault(node_id, _field(word, 0, 32), _field(word, 32, 8))


@dataclass(frozen=True)
class Heartbeat:
    """Heartbeat (board -> driver, every heartbeat period).

    Layout: ``state`` u8 at bit 0 (:class:`BoardState`), ``fw_version`` u8 at bit 8,
    ``cmd_lost`` u16 at bit 16 (duty commands missed, from their counter, wrapping),
    ``uptime_ms`` u32 at bit 32 (wrapping; a decrease means the board rebooted).
    """

    node_id: int
    state: BoardState
    fw_version: int
    cmd_lost: int
    uptime_ms: int


def make_heartbeat(node_id: int, state: int, fw_version: int, cmd_lost: int,
                   uptime_ms: int) -> CanFrame:
    """Build a heartbeat."""
    check_node_id(node_id)
    word = (_put(0, 8, int(state)) | _put(8, 8, fw_version) | _put(16, 16, cmd_lost & 0xFFFF)
            | _put(32, 32, uptime_ms & 0xFFFFFFFF))
    return CanFrame(HEARTBEAT_BASE + node_id, _to_bytes(word))


def parse_heartbeat(node_id: int, data: bytes) -> Heartbeat:
    """Decode a heartbeat; MalformedFrameError on length or an unknown state."""
    word = _word(data, "heartbeat")
    try:
        state = BoardState(_field(word, 0, 8))
    except ValueError:
        raise MalformedFrameError(f"heartbeat: unknown state {_field(word, 0, 8)}") from None
    return Heartbeat(node_id, state, _field(word, 8, 8), _field(word, 16, 16),
                     _field(word, 32, 32))


@dataclass(frozen=True)
class ConfigWrite:
    """Configuration write (driver -> board).

    Layout: ``key`` u8 at bit 0 (:class:`ConfigKey`), bits 8..31 reserved, ``value``
    IEEE-754 float32 at bit 32.
    """

    node_id: int
    key: int
    value: float


def make_config(node_id: int, key: int, value: float) -> CanFrame:
    """Build a configuration write of `value` (wire units) to `key`."""
    check_node_id(node_id)
    return CanFrame(CONFIG_BASE + node_id,
                    _to_bytes(_put(0, 8, int(key)) | _put(32, 32, _f32_bits(float(value)))))


def parse_config(node_id: int, data: bytes) -> ConfigWrite:
    """Decode a configuration write; MalformedFrameError on length or reserved bits."""
    word = _word(data, "config")
    if _field(word, 8, 24):
        raise MalformedFrameError("config: reserved bits 8..31 set")
    return ConfigWrite(node_id, _field(word, 0, 8), _bits_f32(_field(word, 32, 32)))


@dataclass(frozen=True)
class ConfigAck:
    """Answer to a configuration write (board -> driver).

    Layout: ``key`` u8 at bit 0, ``result`` u8 at bit 8 (:class:`ConfigResult`), bits
    16..31 reserved, ``value`` float32 at bit 32 (the value now held).
    """

    node_id: int
    key: int
    result: ConfigResult
    value: float


def make_config_ack(node_id: int, key: int, result: int, value: float) -> CanFrame:
    """Build the answer to a configuration write."""
    check_node_id(node_id)
    word = _put(0, 8, int(key)) | _put(8, 8, int(result)) | _put(32, 32, _f32_bits(value))
    return CanFrame(CONFIG_ACK_BASE + node_id, _to_bytes(word))


def parse_config_ack(node_id: int, data: bytes) -> ConfigAck:
    """Decode a configuration answer; MalformedFrameError on length, reserved or result."""
    word = _word(data, "config ack")
    if _field(word, 16, 16):
        raise MalformedFrameError("config ack: reserved bits 16..31 set")
    try:
        result = ConfigResult(_field(word, 8, 8))
    except ValueError:
        raise MalformedFrameError(f"config ack: unknown result {_field(word, 8, 8)}") from None
    return ConfigAck(node_id, _field(word, 0, 8), result, _bits_f32(_field(word, 32, 32)))


Decoded = Union[DutyCommand, Status, Fault, Heartbeat, ConfigWrite, ConfigAck]

_PARSERS = {
    FrameKind.DUTY: parse_duty_command,
    FrameKind.STATUS: parse_status,
    FrameKind.FAULT: parse_fault,
    FrameKind.HEARTBEAT: parse_heartbeat,
    FrameKind.CONFIG: parse_config,
    FrameKind.CONFIG_ACK: parse_config_ack,
}


def decode(arbitration_id: int, data: bytes, is_extended_id: bool = False,
           is_remote_frame: bool = False) -> Decoded:
    """Decode any frame of the protocol.

    Raises UnknownFrameError for identifiers outside the protocol (extended identifiers
    included) and MalformedFrameError for our identifiers with an invalid payload (remote
    frames included).
    """
    found = None if is_extended_id else classify(arbitration_id)
    if found is None:
        raise UnknownFrameError(f"identifier 0x{arbitration_id:X} is not part of the protocol")
    kind, address = found
    if is_remote_frame:
        raise MalformedFrameError(f"remote frame on 0x{arbitration_id:X}")
    return _PARSERS[kind](address, data)


# ------------------------------------------------------------------------- bus budget

STANDARD_FRAME_OVERHEAD_BITS = 47
"""SOF, 11-bit id, RTR, IDE, r0, DLC 4, CRC 15, CRC delimiter, ACK 2, EOF 7, IFS 3."""


def frame_bits_worst_case(data_bytes: int = DLC) -> int:
    """Bits on the wire of a standard-id classic frame, worst-case stuffing, with IFS.

    ``8n + 47 + floor((34 + 8n - 1) / 4)``: 34 + 8n bits are exposed to stuffing, and the
    worst case inserts one stuff bit every four after the first (Davis et al., 2007).
    """
    n = data_bytes
    return 8 * n + STANDARD_FRAME_OVERHEAD_BITS + (34 + 8 * n - 1) // 4


def frame_bits_nominal(data_bytes: int = DLC) -> int:
    """Bits on the wire without stuff bits, with IFS."""
    return 8 * data_bytes + STANDARD_FRAME_OVERHEAD_BITS


def bus_load(n_actuators: int, control_rate_hz: float = 1000.0,
             status_rate_hz: Optional[float] = None, heartbeat_rate_hz: float = 10.0,
             fault_rate_hz: float = 0.0, bitrate: float = BITRATE,
             worst_case: bool = True) -> float:
    """Fraction of the bus `n_actuators` use in steady operation.

    Per control cycle one duty frame per started group of four; per actuator one status
    frame per status period (default: the control rate), a heartbeat, and optionally
    fault frames (10 Hz while a fault is active).
    """
    if status_rate_hz is None:
        status_rate_hz = control_rate_hz
    bits = frame_bits_worst_case() if worst_case else frame_bits_nominal()
    groups = -(-n_actuators // SLOTS_PER_GROUP)
    frames_per_s = (groups * control_rate_hz
                    + n_actuators * (status_rate_hz + heartbeat_rate_hz + fault_rate_hz))
    return frames_per_s * bits / bitrate


def groups_for(node_ids: Iterable[int]) -> List[int]:
    """Sorted duty groups that address the given node ids."""
    return sorted({group_of(k)[0] for k in node_ids})

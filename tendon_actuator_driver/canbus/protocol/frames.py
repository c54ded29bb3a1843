"""Every frame of the protocol: a dataclass, its ``make_*`` builder and ``parse_*`` reader.

And `decode`, which classifies a received frame by its identifier. Pure, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
import struct
from typing import Sequence, Tuple

from .wire import (BoardState, CanFrame, check_node_id, CONFIG_ACK_BASE, CONFIG_BASE,
                   ConfigResult, counts_to_duty, current_counts_to_amps, DLC, DUTY_BASE,
                   DUTY_SCALE, duty_to_counts, FAULT_BASE, hall_counts_to_rad, HEARTBEAT_BASE,
                   load_cell_counts_to_volts, MalformedFrameError, MAX_GROUP, READ_FLAG,
                   SLOTS_PER_GROUP, STATUS_BASE, StatusFlag)

__all__ = [
    'ConfigAck',
    'ConfigWrite',
    'DutyCommand',
    'Fault',
    'Heartbeat',
    'make_config',
    'make_config_ack',
    'make_duty_command',
    'make_fault',
    'make_heartbeat',
    'make_status',
    'parse_config',
    'parse_config_ack',
    'parse_duty_command',
    'parse_fault',
    'parse_heartbeat',
    'parse_status',
    'Status',
    'STATUS_COUNTER_MODULO',
]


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

    Layout (v2): ``load_cell`` u16 at bit 0, ``hall_angle`` u14 at bit 16, ``hall_error``
    at bit 30, bit 31 reserved, ``current`` s12 (10 mA) at bit 32, ``turns`` u8 at bit 44
    (whole turns of the board's multi-turn spool angle, wrapping), ``flags`` u6 at bit 52
    (:class:`StatusFlag`), ``counter`` u6 at bit 58.
    """

    node_id: int
    load_cell_counts: int
    hall_counts: int
    hall_error: bool
    current_counts: int
    turns: int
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
        """Motor current (A); NaN when out of the measurable range."""
        return current_counts_to_amps(self.current_counts)


STATUS_COUNTER_MODULO = 64
"""The status counter is 6 bits: it wraps from 63 to 0."""


def make_status(node_id: int, load_cell_counts: int, hall_counts: int, current_counts: int,
                flags: int, counter: int, hall_error: bool = False, turns: int = 0) -> CanFrame:
    """Build a status frame from raw readings (what the board's firmware sends)."""
    check_node_id(node_id)
    word = (_put(0, 16, load_cell_counts) | _put(16, 14, hall_counts)
            | _put(30, 1, int(bool(hall_error))) | _put_signed(32, 12, current_counts)
            | _put(44, 8, turns & 0xFF) | _put(52, 6, int(flags))
            | _put(58, 6, counter % STATUS_COUNTER_MODULO))
    return CanFrame(STATUS_BASE + node_id, _to_bytes(word))


def parse_status(node_id: int, data: bytes) -> Status:
    """Decode a status frame; MalformedFrameError on length or reserved bits."""
    word = _word(data, "status")
    if _field(word, 31, 1):
        raise MalformedFrameError("status: reserved bit 31 set")
    return Status(node_id, _field(word, 0, 16), _field(word, 16, 14), bool(_field(word, 30, 1)),
                  _signed(_field(word, 32, 12), 12), _field(word, 44, 8),
                  StatusFlag(_field(word, 52, 6)), _field(word, 58, 6))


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

    @property
    def is_read(self) -> bool:
        """True when this answers a read (``key | READ_FLAG``)."""
        return bool(self.key & READ_FLAG)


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

"""The frames protocol v2 adds for board-side control: setpoint, control terms, identity.

Pure, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence, Tuple

from .frames import _field, _put, _put_signed, _signed, _to_bytes, _word
from .wire import (CanFrame, check_node_id, CONTROL_BASE, counts_to_duty, DUTY_SCALE,
                   duty_to_counts, IDENTITY_BASE, MalformedFrameError, MAX_GROUP,
                   SETPOINT_BASE, SLOTS_PER_GROUP, TENSION_N_PER_COUNT, tension_to_counts)

__all__ = [
    'ADAPTATION_FROZEN',
    'ADAPTATION_LEARNING',
    'ADAPTATION_OFF',
    'ControlTerms',
    'Identity',
    'make_control_terms',
    'make_identity',
    'make_setpoint_command',
    'parse_control_terms',
    'parse_identity',
    'parse_setpoint_command',
    'SetpointCommand',
]


@dataclass(frozen=True)
class SetpointCommand:
    """Setpoint command of one group of four boards (driver -> boards, v2).

    Layout: ``value<s>`` 12 bit at bit ``12*s`` (s = slot 0..3), ``enable<s>`` at bit
    ``48+s``, ``duty_mode<s>`` at bit ``52+s``, ``counter`` u8 at bit 56. With duty_mode 0
    the value is an unsigned tension setpoint, 0.1 N per count (0..409.5 N), and the board
    closes the tension loop; with duty_mode 1 it is a signed duty exactly as in the duty
    command (counts/2048, -2048 invalid) and the board drives it.
    """

    group: int
    values: Tuple[int, int, int, int]
    enable: Tuple[bool, bool, bool, bool]
    duty_mode: Tuple[bool, bool, bool, bool]
    counter: int

    def tension(self, slot: int) -> float:
        """Tension setpoint of `slot` (N); NaN if the slot carries a duty."""
        return math.nan if self.duty_mode[slot] else self.values[slot] * TENSION_N_PER_COUNT

    def duty(self, slot: int) -> float:
        """Duty of `slot` (signed fraction); NaN if the slot carries a tension."""
        if not self.duty_mode[slot]:
            return math.nan
        return counts_to_duty(_signed(self.values[slot], 12))


def make_setpoint_command(group: int, tension: Sequence[float], duty: Sequence[float],
                          duty_mode: Sequence[bool], enable: Sequence[bool],
                          counter: int) -> CanFrame:
    """Build the setpoint command of `group`: per slot a tension (N) or a duty, and enable.

    Where `duty_mode` the slot carries `duty` (saturating at +-2047/2048), else `tension`
    (saturating at 0 and 409.5 N). Missing slots are sent as tension 0, disabled.
    """
    if not 0 <= group <= MAX_GROUP:
        raise ValueError(f"setpoint group must be in 0..{MAX_GROUP}, got {group}")
    k = len(enable)
    if k > SLOTS_PER_GROUP or not len(tension) == len(duty) == len(duty_mode) == k:
        raise ValueError("need as many tensions, duties, modes and enables, at most four")
    word = _put(56, 8, counter & 0xFF)
    for slot in range(k):
        if duty_mode[slot]:
            word |= _put_signed(12 * slot, 12, duty_to_counts(float(duty[slot])))
            word |= _put(52 + slot, 1, 1)
        else:
            word |= _put(12 * slot, 12, tension_to_counts(float(tension[slot])))
        word |= _put(48 + slot, 1, int(bool(enable[slot])))
    return CanFrame(SETPOINT_BASE + group, _to_bytes(word))


def parse_setpoint_command(group: int, data: bytes) -> SetpointCommand:
    """Decode a setpoint command; MalformedFrameError on length or a duty count of -2048."""
    word = _word(data, "setpoint command")
    values = tuple(_field(word, 12 * s, 12) for s in range(SLOTS_PER_GROUP))
    modes = tuple(bool(_field(word, 52 + s, 1)) for s in range(SLOTS_PER_GROUP))
    for v, m in zip(values, modes):
        if m and _signed(v, 12) == -DUTY_SCALE:
            raise MalformedFrameError("setpoint command: duty count -2048 is not a valid value")
    enable = tuple(bool(_field(word, 48 + s, 1)) for s in range(SLOTS_PER_GROUP))
    return SetpointCommand(group, values, enable, modes,  # type: ignore[arg-type]
                           _field(word, 56, 8))


@dataclass(frozen=True)
class ControlTerms:
    """The board's tension controller terms (board -> driver, every CONTROL_PERIOD_MS, v2).

    Layout: ``p``, ``i``, ``d``, ``damping``, ``ff`` signed 12 bit duty counts (counts/2048,
    saturating at +-2047) at bits 0, 12, 24, 36, 48; ``adaptation`` (ADAPTATION_OFF,
    _LEARNING, _FROZEN; 3 is reserved) at bits 60..61; bits 62..63 reserved (0). ``i``
    includes the fading bumpless-transfer term; the duty before the limit is their sum.
    """

    node_id: int
    p: float
    i: float
    d: float
    damping: float
    ff: float
    adaptation: int = 0
    """The adapted feedforward's state: 0 off, 1 learning, 2 frozen."""


_TERMS = ("p", "i", "d", "damping", "ff")
#: CONTROL's adaptation field (bits 60..61): what the board's feedforward estimate does.
ADAPTATION_OFF, ADAPTATION_LEARNING, ADAPTATION_FROZEN = 0, 1, 2


def make_control_terms(node_id: int, p: float, i: float, d: float, damping: float,
                       ff: float, adaptation: int = ADAPTATION_OFF) -> CanFrame:
    """Build a control-terms frame (duty fractions, ADAPTATION_*)."""
    check_node_id(node_id)
    if adaptation not in (ADAPTATION_OFF, ADAPTATION_LEARNING, ADAPTATION_FROZEN):
        raise ValueError(f"adaptation must be 0, 1 or 2, got {adaptation}")
    word = _put(60, 2, int(adaptation))
    for k, v in enumerate((p, i, d, damping, ff)):
        word |= _put_signed(12 * k, 12, duty_to_counts(float(v)))
    return CanFrame(CONTROL_BASE + node_id, _to_bytes(word))


def parse_control_terms(node_id: int, data: bytes) -> ControlTerms:
    """Decode a control-terms frame; MalformedFrameError on length or reserved bits."""
    word = _word(data, "control terms")
    if _field(word, 62, 2):
        raise MalformedFrameError("control terms: reserved bits 62..63 set")
    adaptation = _field(word, 60, 2)
    if adaptation == 3:
        raise MalformedFrameError("control terms: adaptation 3 is reserved")
    vals = [counts_to_duty(_signed(_field(word, 12 * k, 12), 12)) for k in range(5)]
    return ControlTerms(node_id, *vals, adaptation)


@dataclass(frozen=True)
class Identity:
    """Identity and version of one board (board -> driver, on IDENTIFY and at boot, v2).

    Layout: ``protocol`` u8 at bit 0 (2 for this document), ``fw_major`` u8 at bit 8,
    ``fw_minor`` u8 at bit 16, ``conventions`` u8 at bit 24 (:class:`Convention` bits, the
    rest 0), ``serial`` u32 at bit 32.
    """

    node_id: int
    protocol: int
    fw_major: int
    fw_minor: int
    conventions: int
    serial: int


def make_identity(node_id: int, protocol: int, fw_major: int, fw_minor: int,
                  conventions: int, serial: int) -> CanFrame:
    """Build an identity frame."""
    check_node_id(node_id)
    word = (_put(0, 8, protocol) | _put(8, 8, fw_major) | _put(16, 8, fw_minor)
            | _put(24, 8, conventions) | _put(32, 32, serial))
    return CanFrame(IDENTITY_BASE + node_id, _to_bytes(word))


def parse_identity(node_id: int, data: bytes) -> Identity:
    """Decode an identity frame; MalformedFrameError on length."""
    word = _word(data, "identity")
    return Identity(node_id, _field(word, 0, 8), _field(word, 8, 8), _field(word, 16, 8),
                    _field(word, 24, 8), _field(word, 32, 32))

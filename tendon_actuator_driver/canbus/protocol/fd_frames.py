"""The frames of an FD bus: SETPOINT_FD (sixteen boards) and STATUS_GROUP (four boards).

On a CAN FD bus (ISO 11898-1:2015, FDF 1, BRS 1) the cyclic traffic is packed: one
SETPOINT_FD frame of 32 data bytes commands the sixteen boards of an FD group, and a board
that drives the four actuators of a group reports them in one STATUS_GROUP frame of 32
bytes. A one-actuator board sends its STATUS as an FD frame of 8 bytes (the classic
layout, built by `make_status` and marked ``fd``). Every other frame stays classic.
Fields are Intel bit fields of the little-endian word of all the data bytes, as in the
classic frames. Pure, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Sequence, Tuple

from .board_frames import SetpointCommand
from .frames import _field, _put, _put_signed, _signed, parse_status, Status
from .wire import (CanFrame, DLC, DUTY_SCALE, duty_to_counts, FD_DLC, FD_MAX_GROUP,
                   FD_SLOTS_PER_GROUP, MalformedFrameError, MAX_GROUP, MAX_NODE_ID, node_of,
                   SETPOINT_FD_BASE, SLOTS_PER_GROUP, STATUS_BASE, STATUS_GROUP_BASE,
                   tension_to_counts)

__all__ = [
    'FD_DATA_LENGTHS',
    'fd_status',
    'make_setpoint_fd',
    'make_status_group',
    'parse_setpoint_fd',
    'parse_status_group',
    'SETPOINT_FD_COUNTER_BIT',
    'SETPOINT_FD_SLOT_BITS',
    'StatusGroup',
    'STATUS_GROUP_VALID_BIT',
]

FD_DATA_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The data lengths an FD frame can have (DLC 0..15)."""

SETPOINT_FD_SLOT_BITS = 14
"""Bits per slot of SETPOINT_FD: value 12 at ``14*s``, enable at ``14*s+12``, duty_mode
at ``14*s+13``."""
SETPOINT_FD_COUNTER_BIT = SETPOINT_FD_SLOT_BITS * FD_SLOTS_PER_GROUP  # 224
STATUS_GROUP_VALID_BIT = 31
"""In each 8-byte slot of STATUS_GROUP, the bit that STATUS reserves says the slot holds
a status (1) or is empty (0, and then the whole slot is zero)."""


def _fd_word(data: bytes, what: str) -> int:
    if len(data) != FD_DLC:
        raise MalformedFrameError(f"{what}: {len(data)} data bytes, expected {FD_DLC}")
    return int.from_bytes(bytes(data), "little")


def make_setpoint_fd(fd_group: int, tension: Sequence[float], duty: Sequence[float],
                     duty_mode: Sequence[bool], enable: Sequence[bool],
                     counter: int) -> CanFrame:
    """Build the SETPOINT_FD command of FD group `fd_group` (0..3): up to sixteen slots.

    Per slot as in SETPOINT_CMD: where `duty_mode` the slot carries `duty` (signed,
    saturating at +-2047/2048), else `tension` (N, saturating at 0 and 409.5 N). Missing
    slots are sent as tension 0, disabled.
    """
    if not 0 <= fd_group <= FD_MAX_GROUP:
        raise ValueError(f"FD setpoint group must be in 0..{FD_MAX_GROUP}, got {fd_group}")
    k = len(enable)
    if k > FD_SLOTS_PER_GROUP or not len(tension) == len(duty) == len(duty_mode) == k:
        raise ValueError("need as many tensions, duties, modes and enables, at most sixteen")
    word = _put(SETPOINT_FD_COUNTER_BIT, 8, counter & 0xFF)
    for slot in range(k):
        at = SETPOINT_FD_SLOT_BITS * slot
        if duty_mode[slot]:
            word |= _put_signed(at, 12, duty_to_counts(float(duty[slot])))
            word |= _put(at + 13, 1, 1)
        else:
            word |= _put(at, 12, tension_to_counts(float(tension[slot])))
        word |= _put(at + 12, 1, int(bool(enable[slot])))
    return CanFrame(SETPOINT_FD_BASE + fd_group, word.to_bytes(FD_DLC, "little"), fd=True)


def parse_setpoint_fd(fd_group: int, data: bytes) -> SetpointCommand:
    """Decode SETPOINT_FD into a SetpointCommand of sixteen slots (its `group`: the FD group).

    MalformedFrameError on length, reserved bits 232..255, or a duty count of -2048.
    """
    word = _fd_word(data, "FD setpoint command")
    if _field(word, SETPOINT_FD_COUNTER_BIT + 8, 24):
        raise MalformedFrameError("FD setpoint command: reserved bits 232..255 set")
    at = [SETPOINT_FD_SLOT_BITS * s for s in range(FD_SLOTS_PER_GROUP)]
    values = tuple(_field(word, b, 12) for b in at)
    modes = tuple(bool(_field(word, b + 13, 1)) for b in at)
    for v, m in zip(values, modes):
        if m and _signed(v, 12) == -DUTY_SCALE:
            raise MalformedFrameError("FD setpoint command: duty count -2048 is not valid")
    enable = tuple(bool(_field(word, b + 12, 1)) for b in at)
    return SetpointCommand(fd_group, values, enable, modes,  # type: ignore[arg-type]
                           _field(word, SETPOINT_FD_COUNTER_BIT, 8))


def fd_status(frame: CanFrame) -> CanFrame:
    """A STATUS frame (from `make_status`) as a one-actuator board sends it on an FD bus."""
    return replace(frame, fd=True)


@dataclass(frozen=True)
class StatusGroup:
    """The status of the four boards of a group, from one board driving them all (FD).

    Layout: slot ``s`` (0..3) is bytes ``8*s .. 8*s+7``, the STATUS layout of node
    ``4*group + s + 1`` with its reserved bit 31 set when the slot holds a status; an
    empty slot is all zero.
    """

    group: int
    statuses: Tuple[Optional[Status], ...]


def make_status_group(group: int, statuses: Sequence[Optional[CanFrame]]) -> CanFrame:
    """Pack up to four STATUS frames (from `make_status`; None: empty slot) of `group`."""
    if not 0 <= group <= MAX_GROUP:
        raise ValueError(f"status group must be in 0..{MAX_GROUP}, got {group}")
    if len(statuses) > SLOTS_PER_GROUP:
        raise ValueError("a status group has at most four slots")
    word = 0
    for slot, f in enumerate(statuses):
        if f is None:
            continue
        if f.arbitration_id != STATUS_BASE + node_of(group, slot) or len(f.data) != DLC:
            raise ValueError(f"slot {slot} of group {group} takes the STATUS of node "
                             f"{node_of(group, slot)}, got identifier 0x{f.arbitration_id:X}")
        w = int.from_bytes(f.data, "little") | (1 << STATUS_GROUP_VALID_BIT)
        word |= w << (64 * slot)
    return CanFrame(STATUS_GROUP_BASE + group, word.to_bytes(FD_DLC, "little"), fd=True)


def parse_status_group(group: int, data: bytes) -> StatusGroup:
    """Decode STATUS_GROUP.

    MalformedFrameError on length, or an empty slot (bit 31 clear) that is not all zero.
    """
    word = _fd_word(data, "status group")
    out = []
    for slot in range(SLOTS_PER_GROUP):
        w = _field(word, 64 * slot, 64)
        if not _field(w, STATUS_GROUP_VALID_BIT, 1):
            if w:
                raise MalformedFrameError(f"status group: empty slot {slot} is not zero")
            out.append(None)
            continue
        node = node_of(group, slot)
        if node > MAX_NODE_ID:  # group 15's slot 3 would be node 64: no such board
            raise MalformedFrameError(f"status group: slot {slot} of group {group} is node "
                                      f"{node}, above {MAX_NODE_ID}")
        w &= ~(1 << STATUS_GROUP_VALID_BIT)
        out.append(parse_status(node, w.to_bytes(DLC, "little")))
    return StatusGroup(group, tuple(out))

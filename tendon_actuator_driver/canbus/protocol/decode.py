"""`decode`: any received frame of the protocol, classified by its identifier. Pure."""

from __future__ import annotations

from typing import Union

from .board_frames import (ControlTerms, Identity, parse_control_terms, parse_identity,
                           parse_setpoint_command, SetpointCommand)
from .fd_frames import parse_setpoint_fd, parse_status_group, StatusGroup
from .frames import (ConfigAck, ConfigWrite, DutyCommand, Fault, Heartbeat, parse_config,
                     parse_config_ack, parse_duty_command, parse_fault, parse_heartbeat,
                     parse_status, Status)
from .wire import classify, FrameKind, MalformedFrameError, UnknownFrameError

__all__ = ['decode', 'Decoded']

Decoded = Union[DutyCommand, SetpointCommand, Status, ControlTerms, Fault, Heartbeat,
                Identity, ConfigWrite, ConfigAck, StatusGroup]

_PARSERS = {
    FrameKind.DUTY: parse_duty_command,
    FrameKind.SETPOINT: parse_setpoint_command,
    FrameKind.STATUS: parse_status,
    FrameKind.CONTROL: parse_control_terms,
    FrameKind.FAULT: parse_fault,
    FrameKind.HEARTBEAT: parse_heartbeat,
    FrameKind.IDENTITY: parse_identity,
    FrameKind.CONFIG: parse_config,
    FrameKind.CONFIG_ACK: parse_config_ack,
    FrameKind.SETPOINT_FD: parse_setpoint_fd,
    FrameKind.STATUS_GROUP: parse_status_group,
}


def decode(arbitration_id: int, data: bytes, is_extended_id: bool = False,
           is_remote_frame: bool = False) -> Decoded:
    """Decode any frame of the protocol, classic or FD (the layout follows the identifier).

    Raises UnknownFrameError for identifiers outside the protocol (extended identifiers
    included) and MalformedFrameError for our identifiers with an invalid payload (remote
    frames included). Whether a frame's format (classic or FD) suits its bus is the
    receiver's check: see ``doc/can_protocol.md``, "CAN FD".
    """
    found = None if is_extended_id else classify(arbitration_id)
    if found is None:
        raise UnknownFrameError(f"identifier 0x{arbitration_id:X} is not part of the protocol")
    kind, address = found
    if is_remote_frame:
        raise MalformedFrameError(f"remote frame on 0x{arbitration_id:X}")
    return _PARSERS[kind](address, data)

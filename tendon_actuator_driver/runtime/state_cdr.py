"""ActuatorState straight to CDR bytes, for publishing at thousands of messages a second.

Filling a generated message class and letting rclpy serialize it costs about 13 us a
message here; packing the same bytes with one precompiled `struct` and publishing them
raw costs about 5. With 64 actuators at 200 Hz that is the difference between a third
of a core and a sixteenth. The layout is XCDR1 little endian, as rmw_fastrtps writes
it; test/test_state_cdr.py checks every field against rclpy's own deserializer, so a
change to ActuatorState.msg that this module does not follow fails the tests.
"""

from __future__ import annotations

import struct

#: Encapsulation header: CDR, little endian.
_CDR_LE = b'\x00\x01\x00\x00'

#: The float64 fields between watchdog_tripped and length_referenced, in order.
MIDDLE_FIELDS = ('tension', 'tension_setpoint', 'tension_command', 'duty', 'motor_current',
                 'spool_angle', 'spool_angle_raw', 'tendon_length', 'tendon_velocity')
#: The float64 fields after length_referenced, in order.
TERM_FIELDS = ('p_term', 'i_term', 'd_term', 'ff_term', 'damping_term')
#: The float64 fields after the terms, in order; the uint8 `adaptation` follows them.
ADAPTATION_FIELDS = ('kff_estimate', 'adaptation_confidence')


def _pad(offset: int, align: int) -> int:
    return (-offset) % align


def _cdr_string(text: str, offset: int) -> bytes:
    """A CDR string at payload `offset`: aligned length (with the NUL), bytes, NUL."""
    raw = text.encode() + b'\x00'
    return b'\x00' * _pad(offset, 4) + struct.pack('<I', len(raw)) + raw


class ActuatorStateEncoder:
    """Encodes the ActuatorState of one actuator (fixed name and frame_id)."""

    def __init__(self, name: str, frame_id: str) -> None:
        offset = 8  # stamp: int32 sec, uint32 nanosec
        frame = _cdr_string(frame_id, offset)
        offset += len(frame)
        name_bytes = _cdr_string(name, offset)
        offset += len(name_bytes)
        self._strings = frame + name_bytes
        # measured (bool), mode (uint8), faults (uint32), watchdog_tripped (bool),
        # nine float64, length_referenced (bool), five + two float64, adaptation (uint8).
        fmt = '<?B'
        offset += 2
        fmt += 'x' * _pad(offset, 4) + 'I?'
        offset += _pad(offset, 4) + 5
        fmt += 'x' * _pad(offset, 8) + 'd' * len(MIDDLE_FIELDS) + '?'
        offset += _pad(offset, 8) + 8 * len(MIDDLE_FIELDS) + 1
        fmt += 'x' * _pad(offset, 8) + 'd' * (len(TERM_FIELDS) + len(ADAPTATION_FIELDS)) + 'B'
        self._tail = struct.Struct(fmt)
        self._stamp = struct.Struct('<iI')

    def encode(self, sec: int, nanosec: int, measured: bool, mode: int, faults: int,
               watchdog_tripped: bool, middle, length_referenced: bool, terms,
               adaptation: int) -> bytes:
        """The serialized message; `middle` and `terms` are the float64 fields in order.

        `terms`: TERM_FIELDS then ADAPTATION_FIELDS; `adaptation` one of ADAPTATION_*.
        """
        return b''.join((_CDR_LE, self._stamp.pack(sec, nanosec), self._strings,
                         self._tail.pack(measured, mode, faults, watchdog_tripped, *middle,
                                         length_referenced, *terms, adaptation)))

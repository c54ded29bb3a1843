"""The bus budget: frame sizes with worst-case bit stuffing, and a configuration's load."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Sequence

from .wire import (BITRATE, DLC, group_of, SLOTS_PER_GROUP)

__all__ = [
    'ActuatorTraffic',
    'BOARD',
    'bus_budget',
    'BusBudget',
    'CONTROL_LOCATIONS',
    'FAULT_REPEAT_HZ',
    'HOST',
    'SETPOINT_KEEPALIVE',
    'SETPOINT_RATE',
    'status_rate',
    'bus_load',
    'frame_bits_nominal',
    'frame_bits_worst_case',
    'groups_for',
    'STANDARD_FRAME_OVERHEAD_BITS',
]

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


# ------------------------------------------------------------------ v2: a configuration

BOARD = "board"
HOST = "host"
CONTROL_LOCATIONS = (BOARD, HOST)

SETPOINT_RATE = 250.0
"""Most setpoint frames a board-mode group is sent per second (Hz); one is sent as soon as a
command changes, unless one went less than 1/SETPOINT_RATE ago."""
SETPOINT_KEEPALIVE = 0.02
"""A board-mode group's setpoint frame is repeated at least this often (s)."""
FAULT_REPEAT_HZ = 10.0
"""A board repeats its fault frame at this rate while a fault is latched."""


@dataclass(frozen=True)
class ActuatorTraffic:
    """What one actuator puts on the bus: its board, where its loop runs, its status rate."""

    node_id: int
    location: str
    """'board': the board closes the tension loop; 'host': the driver sends duty."""
    status_rate_hz: float


@dataclass(frozen=True)
class BusBudget:
    """Worst-case frames per second of a configuration, and the load they make."""

    frames_per_s: Dict[str, float]
    """Per frame kind: duty, setpoint, status, control, heartbeat, fault."""
    bits_per_frame: int
    bitrate: float

    @property
    def total_frames_per_s(self) -> float:
        return sum(self.frames_per_s.values())

    @property
    def load(self) -> float:
        """Fraction of the bus, worst-case stuffing, every periodic frame at its top rate."""
        return self.total_frames_per_s * self.bits_per_frame / self.bitrate


def status_rate(location: str, state_rate_hz: float, control_rate_hz: float) -> float:
    """Return the status rate a board is configured with (Hz).

    The control rate when the host closes the loop, else the actuator's state rate (never
    above the control rate).
    """
    if location == HOST:
        return control_rate_hz
    return min(state_rate_hz, control_rate_hz)


def bus_budget(actuators: Sequence[ActuatorTraffic], control_rate_hz: float,
               heartbeat_rate_hz: float = 10.0, control_report_hz: float = 10.0,
               setpoint_rate_hz: float = SETPOINT_RATE, fault_rate_hz: float = FAULT_REPEAT_HZ,
               bitrate: float = BITRATE) -> BusBudget:
    """The worst case of a configuration in steady operation.

    A group with a host-mode actuator gets a duty (or setpoint) frame every control cycle;
    a group of board-mode actuators at most `setpoint_rate_hz` setpoint frames. Every
    board sends its status at its status rate, its heartbeat, its control terms (board
    mode) and, counted as if every board were faulted, its fault frame.
    """
    by_group: Dict[int, List[ActuatorTraffic]] = {}
    for a in actuators:
        by_group.setdefault(group_of(a.node_id)[0], []).append(a)
    duty = setpoint = 0.0
    for members in by_group.values():
        if all(a.location == HOST for a in members):
            duty += control_rate_hz
        elif any(a.location == HOST for a in members):
            setpoint += control_rate_hz
        else:
            setpoint += min(setpoint_rate_hz, control_rate_hz)
    n = len(actuators)
    frames = {
        "duty": duty,
        "setpoint": setpoint,
        "status": sum(a.status_rate_hz for a in actuators),
        "control": sum(control_report_hz for a in actuators if a.location == BOARD),
        "heartbeat": n * heartbeat_rate_hz,
        "fault": n * fault_rate_hz,
    }
    return BusBudget(frames, frame_bits_worst_case(), float(bitrate))

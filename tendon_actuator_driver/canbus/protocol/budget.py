"""The bus budget: frame sizes with worst-case bit stuffing, and a configuration's load."""

from __future__ import annotations

from typing import Iterable, List, Optional

from .wire import (BITRATE, DLC, group_of, SLOTS_PER_GROUP)

__all__ = [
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

"""The bus budget: frame sizes with worst-case bit stuffing, and a configuration's load.

Classic and FD buses (ISO 11898-1:2015). Print one configuration's worst case, frame by
frame::

    python -m tendon_actuator_driver.canbus.protocol --fd --actuators 16 \
        --state-rate 1000 --location board --status group
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

from .wire import (BITRATE, CONFIG_RANGES, ConfigKey, DLC, FD_DLC, fd_group_of, group_of,
                   SLOTS_PER_GROUP)

__all__ = [
    'budget_table',
    'FD_DATA_BITRATE',
    'FD_NOMINAL_BITS',
    'fd_frame_bits_worst_case',
    'fd_frame_time',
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


FD_DATA_BITRATE = 5_000_000
"""Default data-phase bit rate of an FD bus (bit/s)."""

FD_NOMINAL_BITS = 34
"""Bits of an FD frame at the nominal (arbitration) bit rate, worst case: SOF, 11-bit id,
RRS, IDE, FDF, res, BRS (17, with at most 4 stuff bits), then CRC delimiter, ACK slot and
delimiter, EOF 7 and IFS 3 (13; the rate switches back inside the CRC delimiter, counted
here at the slower rate)."""


def fd_frame_bits_worst_case(data_bytes: int) -> Tuple[int, int]:
    """``(nominal, data)`` bits of a standard-id FD frame with BRS, worst-case stuffing.

    Data phase (ISO 11898-1:2015): ESI 1, DLC 4, the data, dynamic stuff bits, then the
    stuff count (4: 3 Gray-coded bits and parity), the CRC (17 bits up to 16 data bytes,
    21 above) and its fixed stuff bits (one before the stuff count and one after every 4
    bits: 6 with CRC-17, 7 with CRC-21). Dynamic stuffing runs from SOF to the end of the
    data: at worst ``floor((L - 1) / 4)`` bits for ``L = 22 + 8n`` exposed bits, 4 of them
    in the arbitration phase (`FD_NOMINAL_BITS`), the rest ``floor((5 + 8n) / 4)`` here.
    """
    n = int(data_bytes)
    if n not in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
        raise ValueError(f"an FD frame carries 0..8, 12, 16, 20, 24, 32, 48 or 64 bytes, "
                         f"not {n}")
    crc = 4 + 17 + 6 if n <= 16 else 4 + 21 + 7
    return FD_NOMINAL_BITS, 5 + 8 * n + (5 + 8 * n) // 4 + crc


def fd_frame_time(data_bytes: int, bitrate: float = BITRATE,
                  data_bitrate: float = FD_DATA_BITRATE) -> float:
    """Worst-case time on the bus of an FD frame with BRS, IFS included (s)."""
    nominal, data = fd_frame_bits_worst_case(data_bytes)
    return nominal / bitrate + data / data_bitrate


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
    """Bits of a classic frame (worst case)."""
    bitrate: float
    """Nominal (arbitration) bit rate (bit/s)."""
    frame_time_s: Dict[str, float] = field(default_factory=dict)
    """Per frame kind, the worst-case time of one frame (s); a kind not listed is a
    classic frame of `bits_per_frame` bits."""
    fd: bool = False
    data_bitrate: Optional[float] = None
    """Data-phase bit rate of an FD bus (bit/s)."""
    data_bytes: Dict[str, int] = field(default_factory=dict)
    """Per frame kind, its data bytes (8 where not listed)."""

    @property
    def total_frames_per_s(self) -> float:
        return sum(self.frames_per_s.values())

    def time_of(self, kind: str) -> float:
        """Worst-case time on the bus of one frame of `kind` (s)."""
        return self.frame_time_s.get(kind, self.bits_per_frame / self.bitrate)

    @property
    def load(self) -> float:
        """Fraction of the bus, worst-case stuffing, every periodic frame at its top rate."""
        return sum(f * self.time_of(k) for k, f in self.frames_per_s.items())


#: The status rates a board takes (Hz), from the range of its STATUS_PERIOD_US (us).
STATUS_RATE_RANGE = tuple(1e6 / CONFIG_RANGES[ConfigKey.STATUS_PERIOD_US][i] for i in (1, 0))


def status_rate(location: str, state_rate_hz: float, control_rate_hz: float) -> float:
    """Return the status rate a board is configured with (Hz).

    The control rate when the host closes the loop, else the actuator's state rate (never
    above the control rate), within what the board's STATUS_PERIOD_US takes: 10 Hz to
    4 kHz (a board-mode state_rate of 1 Hz still has the board report at 10 Hz, inside the
    driver's status timeout; a 5 kHz host loop reads statuses at 4 kHz).
    """
    rate = control_rate_hz if location == HOST else min(state_rate_hz, control_rate_hz)
    return min(max(rate, STATUS_RATE_RANGE[0]), STATUS_RATE_RANGE[1])


def bus_budget(actuators: Sequence[ActuatorTraffic], control_rate_hz: float,
               heartbeat_rate_hz: float = 10.0, control_report_hz: float = 10.0,
               setpoint_rate_hz: float = SETPOINT_RATE, fault_rate_hz: float = FAULT_REPEAT_HZ,
               bitrate: float = BITRATE, fd: bool = False,
               data_bitrate: float = FD_DATA_BITRATE, group_status: bool = False) -> BusBudget:
    """The worst case of a configuration in steady operation.

    Classic bus: a group of four with a host-mode actuator gets a duty (or setpoint) frame
    every control cycle; a group of board-mode actuators at most `setpoint_rate_hz`
    setpoint frames. FD bus (`fd`): the same per FD group of sixteen, in SETPOINT_FD frames
    (32 bytes). Every board sends its status at its status rate (on an FD bus an 8-byte FD
    frame; with `group_status` one 32-byte STATUS_GROUP per group of four, at the fastest
    rate of its boards), its heartbeat, its control terms (board mode) and, counted as if
    every board were faulted, its fault frame (classic frames on either bus).
    """
    group = (lambda k: fd_group_of(k)[0]) if fd else (lambda k: group_of(k)[0])
    by_group: Dict[int, List[ActuatorTraffic]] = {}
    for a in actuators:
        by_group.setdefault(group(a.node_id), []).append(a)
    duty = setpoint = 0.0
    for members in by_group.values():
        if all(a.location == HOST for a in members) and not fd:
            duty += control_rate_hz
        elif any(a.location == HOST for a in members):
            setpoint += control_rate_hz
        else:
            setpoint += min(setpoint_rate_hz, control_rate_hz)
    status = sum(a.status_rate_hz for a in actuators)
    if fd and group_status:
        fours: Dict[int, float] = {}
        for a in actuators:
            g = group_of(a.node_id)[0]
            fours[g] = max(fours.get(g, 0.0), a.status_rate_hz)
        status = sum(fours.values())
    n = len(actuators)
    frames = {
        "duty": duty,
        "setpoint": setpoint,
        "status": status,
        "control": sum(control_report_hz for a in actuators if a.location == BOARD),
        "heartbeat": n * heartbeat_rate_hz,
        "fault": n * fault_rate_hz,
    }
    if not fd:
        return BusBudget(frames, frame_bits_worst_case(), float(bitrate))
    sizes = {"setpoint": FD_DLC, "status": FD_DLC if group_status else DLC}
    times = {k: fd_frame_time(b, bitrate, data_bitrate) for k, b in sizes.items()}
    return BusBudget(frames, frame_bits_worst_case(), float(bitrate), times, True,
                     float(data_bitrate), sizes)


def budget_table(budget: BusBudget) -> str:
    """The worst case of `budget` frame kind by frame kind, as a text table."""
    if budget.fd:
        head = (f"CAN FD bus, {budget.bitrate / 1e6:g} Mbit/s arbitration, "
                f"{(budget.data_bitrate or 0) / 1e6:g} Mbit/s data (BRS), worst-case stuffing")
    else:
        head = f"classic CAN bus, {budget.bitrate / 1e6:g} Mbit/s, worst-case stuffing"
    rows = [head, f"{'frame':<10} {'format':<14} {'frames/s':>9} {'us/frame':>9} "
                  f"{'load %':>7}"]
    for kind, f in budget.frames_per_s.items():
        if not f:
            continue
        fd_kind = kind in budget.frame_time_s
        fmt = f"FD {budget.data_bytes.get(kind, DLC)} B" if fd_kind else "classic 8 B"
        t = budget.time_of(kind)
        rows.append(f"{kind:<10} {fmt:<14} {f:>9.0f} {t * 1e6:>9.1f} {f * t * 100:>7.2f}")
    rows.append(f"{'total':<10} {'':<14} {budget.total_frames_per_s:>9.0f} {'':>9} "
                f"{budget.load * 100:>7.2f}")
    return "\n".join(rows)

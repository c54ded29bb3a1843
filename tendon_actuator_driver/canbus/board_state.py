"""What one emulated board holds, and how it answers configuration (protocol v2).

`EmulatedBoard` is the state of one board of `emulator.ActuatorBoardEmulator`: its
committed and staged configuration, its counters, its fault latch and its identity;
`answer_config` is the board's side of the CONFIG exchange (staged writes, COMMIT with
a count, reads, IDENTIFY, CLEAR_FAULTS), as ``doc/can_protocol.md`` specifies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Tuple

from . import protocol as p

FAULT_REPEAT = 0.1
"""While a fault is latched, its frame is repeated at this period (s)."""


def adaptation_state(controller, index: int) -> int:
    """Return CONTROL's adaptation field for actuator `index` of a TensionController."""
    if controller.adapt_ff[index] == 0.0:
        return p.ADAPTATION_OFF
    return p.ADAPTATION_FROZEN if controller.adapter.frozen[index] else p.ADAPTATION_LEARNING


@dataclass
class BoardSnapshot:
    """What one emulated board holds, for tests and tools (a copy)."""

    node_id: int
    configured: bool
    config: Dict[str, float]
    """Settings in effect by ConfigKey name, wire units."""
    enabled: bool
    """The motor is energised."""
    applied_duty: float
    commanded_duty: float
    commanded_enable: bool
    tension_mode: bool
    """The board closes the tension loop (its last command was a tension setpoint)."""
    setpoint: float
    """The rate-limited tension setpoint the board's controller follows (N)."""
    target: float
    """The last tension setpoint received (N)."""
    watchdog: bool
    """The watchdog of the board's mode has fired."""
    faults: int
    status_counter: int
    commands: int
    commands_lost: int
    malformed_commands: int
    config_writes: int
    commits: int
    commits_refused: int
    watchdog_trips: int
    resets: int
    uptime_ms: int


@dataclass(frozen=True)
class CommandChange:
    """A board's commanded duty or enable changed: one entry of `command_log()`."""

    timestamp: float
    """Time the command frame went on the bus, as python-can stamps it (s since the epoch:
    the send time on ``virtual``, the kernel's receive time on ``socketcan``)."""
    node_id: int
    duty: float
    """The commanded duty; NaN for a tension setpoint."""
    enable: bool
    tension: float = math.nan
    """The commanded tension (N); NaN for a duty."""
    taken: float = math.nan
    """When the board took the command into its loop (s since the epoch, `time.time()`):
    from then on its next loop step applies it."""


@dataclass
class EmulatedBoard:
    node_id: int
    index: int
    group: int
    slot: int
    boot_at: float
    config: Dict[int, float] = field(default_factory=dict)
    staged: Dict[int, float] = field(default_factory=dict)
    configured: bool = False
    faults: int = 0
    persistent: int = 0
    fault_count: int = 0
    fault_dirty: bool = False
    next_fault: float = 0.0
    status_counter: int = 0
    next_status: float = 0.0
    next_heartbeat: float = 0.0
    next_control: float = 0.0
    identity_due: bool = False
    cmd_counter: Dict[int, Optional[int]] = field(default_factory=dict)
    cmd_duty: float = 0.0
    cmd_tension: float = 0.0
    cmd_enable: bool = False
    last_duty_cmd: Optional[float] = None
    alive: bool = False
    enabled: bool = False
    limited: bool = False
    applied: float = 0.0
    overcurrent_ticks: int = 0
    offline_until: float = 0.0
    commands: int = 0
    commands_lost: int = 0
    malformed_commands: int = 0
    config_writes: int = 0
    commits: int = 0
    commits_refused: int = 0
    watchdog_trips: int = 0
    resets: int = 0
    # fault injection
    muted: bool = False
    drop: int = 0
    garble: int = 0
    garble_how: str = "short"
    drop_config: Dict[int, int] = field(default_factory=dict)
    """Config writes of these keys to lose on the bus: key -> how many more."""

    def power_on(self, now: float, boot_time: float = 0.0, keep_config: bool = False) -> None:
        if not keep_config:
            self.config = {int(k): v[2] for k, v in p.CONFIG_RANGES.items()}
            self.configured = False
        self.staged = {}
        self.faults = self.persistent
        self.fault_count = 1 if self.faults else 0
        self.fault_dirty = bool(self.faults)
        self.status_counter = 0
        self.cmd_counter = {}
        self.last_duty_cmd = None
        self.alive = False
        self.cmd_duty = 0.0
        self.cmd_tension = 0.0
        self.cmd_enable = False
        self.boot_at = now
        self.offline_until = now + boot_time
        self.next_status = now + boot_time
        self.next_heartbeat = now + boot_time
        self.next_control = now + boot_time
        self.next_fault = now + boot_time
        self.identity_due = True
        self.commands_lost = 0

    def state(self, now: float) -> p.BoardState:
        if now < self.offline_until:
            return p.BoardState.BOOT
        if self.faults:
            return p.BoardState.FAULT
        if self.enabled:
            return p.BoardState.ENABLED
        return p.BoardState.READY if self.configured else p.BoardState.UNCONFIGURED

    def latch(self, bits: int) -> bool:
        """Latch fault `bits`; True if any is new."""
        new = bool(bits & ~self.faults)
        if new:
            self.fault_count = (self.fault_count + 1) & 0xFF
            self.fault_dirty = True
        self.faults |= int(bits)
        return new

    def count_gap(self, group_key: int, counter: int) -> None:
        """Count the commands lost before `counter`, by the counter-gap rule.

        A gap of 1..127 is that many commands lost; 128..255 is a repeat or a restart of
        the sender, not counted.
        """
        last = self.cmd_counter.get(group_key)
        if last is not None:
            gap = (counter - last - 1) & 0xFF
            if gap < 128:
                self.commands_lost += gap
        self.cmd_counter[group_key] = counter


def board_ranges(fd: bool, overrides: Optional[Mapping[int, Tuple[float, float, float]]] = None
                 ) -> Dict[int, Tuple[float, float, float]]:
    """Accepted range and power-on value per key of a board on a classic or an FD bus.

    A classic-only board takes FRAME_FORMAT 0 only (it cannot send an FD frame): 1 and 2
    are OUT_OF_RANGE. `overrides` replace the document's ranges (a board that disagrees).
    """
    ranges = {int(k): v for k, v in p.CONFIG_RANGES.items()}
    if not fd:
        ranges[int(p.ConfigKey.FRAME_FORMAT)] = (0.0, 0.0, 0.0)
    ranges.update({int(k): v for k, v in (overrides or {}).items()})
    return ranges


def settings_of(config: Mapping[int, float]) -> Dict[str, float]:
    """Wire-unit configuration -> the SI settings `BoardLaw.configure` takes."""
    out = {}
    for name, (key, scale) in p.SETTINGS.items():
        if int(key) in config:
            out[name] = config[int(key)] / scale
    return out


def status_on_wire(b: EmulatedBoard, frame: p.CanFrame) -> Tuple[p.CanFrame, bool, bool]:
    """Board `b`'s STATUS `frame` as it goes out: in its FRAME_FORMAT, garbled if asked.

    Returns ``(frame, grouped, garbled)``: with FRAME_FORMAT FD_GROUP the frame is the
    slot of its group's STATUS_GROUP (`grouped`), and a garbled one spoils that whole
    group frame (sent 24 bytes short); else it is sent as it is, classic or FD.
    """
    fmt = b.config.get(p.ConfigKey.FRAME_FORMAT, 0.0)
    garbled = b.garble > 0
    if garbled:
        b.garble -= 1
    if fmt == p.FrameFormat.FD_GROUP:
        return frame, True, garbled
    if fmt == p.FrameFormat.FD:
        frame = p.fd_status(frame)
    if garbled and b.garble_how == "short":
        frame = p.CanFrame(frame.arbitration_id, frame.data[:5], frame.fd)
    elif garbled:
        data = bytearray(frame.data)
        data[3] |= 0x80  # reserved bit 31
        frame = p.CanFrame(frame.arbitration_id, bytes(data), frame.fd)
    return frame, False, garbled


def answer_config(b: EmulatedBoard, w: p.ConfigWrite, now: float,
                  ranges: Mapping[int, Tuple[float, float, float]]
                  ) -> Tuple[List[p.CanFrame], Optional[Dict[int, float]]]:
    """Answer one CONFIG write as a board does.

    Returns the frames to send, and the settings a COMMIT put into effect (None when
    nothing took effect).
    """
    node = b.node_id
    key = w.key
    if key == p.ConfigKey.COMMIT:
        want = w.value
        # COMMIT 0 applies nothing: it cannot make a board CONFIGURED on power-on limits.
        if math.isfinite(want) and want == len(b.staged) and (want > 0 or b.configured):
            changed = dict(b.staged)
            b.config.update(changed)
            b.staged = {}
            b.configured = True
            b.commits += 1
            return [p.make_config_ack(node, key, p.ConfigResult.OK, float(len(changed)))], changed
        got = float(len(b.staged))
        b.staged = {}
        b.commits_refused += 1
        return [p.make_config_ack(node, key, p.ConfigResult.COMMIT_MISMATCH, got)], None
    if key == p.ConfigKey.IDENTIFY:
        b.identity_due = True
        return [], None
    if key == p.ConfigKey.CLEAR_FAULTS:
        left = b.faults & b.persistent
        frames = []
        if left != b.faults:
            b.faults = left
            b.fault_dirty = False
            b.next_fault = now + FAULT_REPEAT
            frames.append(p.make_fault(node, b.faults, b.fault_count))
        frames.append(p.make_config_ack(node, key, p.ConfigResult.OK, float(left)))
        return frames, None
    if key & p.READ_FLAG:
        k = key & ~p.READ_FLAG
        if k in b.config:
            return [p.make_config_ack(node, key, p.ConfigResult.OK, b.config[k])], None
        return [p.make_config_ack(node, key, p.ConfigResult.UNKNOWN_KEY, math.nan)], None
    if key not in ranges:
        return [p.make_config_ack(node, key, p.ConfigResult.UNKNOWN_KEY, math.nan)], None
    lo, hi, _ = ranges[key]
    result = p.check_config_value(key, w.value)
    if result == p.ConfigResult.OK and not (p.to_float32(lo) <= w.value <= p.to_float32(hi)):
        result = p.ConfigResult.OUT_OF_RANGE
    if result == p.ConfigResult.OK:
        b.staged[key] = w.value
        return [p.make_config_ack(node, key, result, w.value)], None
    return [p.make_config_ack(node, key, result, b.config.get(key, math.nan))], None

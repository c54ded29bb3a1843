"""The conformance tool's only I/O: one board's frames on a python-can bus.

`BoardPort` sends what the driver would send to one board (CONFIG, its slot of the
setpoint frame, raw frames for the malformed cases) and keeps, in arrival order, every
frame that board sends (`log`), decoded by the protocol codec; STATUS_GROUP is taken
apart into the board's own STATUS. While `stream` is set it repeats the board's command
every 10 ms, as the driver's keepalive does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, List, Optional

import can

from .. import protocol as p

#: The kinds of frame a board sends, addressed by its node id.
_BOARD_KINDS = (p.FrameKind.FAULT, p.FrameKind.STATUS, p.FrameKind.CONTROL,
                p.FrameKind.CONFIG_ACK, p.FrameKind.HEARTBEAT, p.FrameKind.IDENTITY)
#: The command stream's repeat period (s): the driver's is at most 20 ms.
STREAM_PERIOD = 0.01


@dataclass(frozen=True)
class Rx:
    """One frame the board sent, as received."""

    t: float
    """Monotonic time of receipt (s)."""
    kind: p.FrameKind
    frame: Any
    """The decoded frame (`protocol.Status`, `Heartbeat`, ...); None when malformed."""
    data: bytes
    error: str = ""
    """Why the frame is malformed ('' when it is not)."""


@dataclass
class Command:
    """The board's slot of the command frame: a tension (N) or a duty, and enable."""

    tension: float = 0.0
    duty: Optional[float] = None
    """Not None: the slot is in duty mode with this duty."""
    enable: bool = False


class BoardPort:
    """The driver's side of one board at `node_id` on `bus` (classic, or FD if `fd`)."""

    def __init__(self, bus: can.BusABC, node_id: int, fd: bool = False) -> None:
        self.bus = bus
        self.node_id = p.check_node_id(node_id)
        self.fd = bool(fd)
        self.group, self.slot = p.group_of(node_id)
        self.fd_group, self.fd_slot = p.fd_group_of(node_id)
        self.log: List[Rx] = []
        self.stream: Optional[Command] = None
        self.counter = 0
        """The counter of the next command frame sent."""
        self.last_command_at = -math.inf
        """When the last command frame was sent (s, monotonic)."""
        self._next_stream = 0.0

    # ------------------------------------------------------------------ sending
    def send(self, frame: p.CanFrame) -> float:
        """Send `frame`; return the time it was handed to the bus (s, monotonic)."""
        return self.send_raw(frame.arbitration_id, frame.data, frame.fd)

    def send_raw(self, arbitration_id: int, data: bytes, fd: bool = False) -> float:
        """Send any frame (a malformed one included)."""
        t = time.monotonic()
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=bytes(data),
                                  is_extended_id=False, is_fd=fd, bitrate_switch=fd))
        return t

    def config(self, key: int, value: float = 0.0) -> float:
        """Write `value` to CONFIG `key` (``key | READ_FLAG``: a read)."""
        return self.send(p.make_config(self.node_id, key, value))

    def command_frame(self, cmd: Command, counter: Optional[int] = None) -> p.CanFrame:
        """The command frame carrying `cmd` in this board's slot, the others disabled.

        A slot with no board behind it goes disabled, in duty mode with duty 0, as the
        driver sends it. `counter` (default: the next) is the frame's counter.
        """
        slots, slot = (p.FD_SLOTS_PER_GROUP, self.fd_slot) if self.fd else \
            (p.SLOTS_PER_GROUP, self.slot)
        tension, duty = [0.0] * slots, [0.0] * slots
        mode, enable = [True] * slots, [False] * slots
        mode[slot] = cmd.duty is not None
        duty[slot] = cmd.duty if cmd.duty is not None else 0.0
        tension[slot] = cmd.tension
        enable[slot] = cmd.enable
        c = self.counter if counter is None else counter
        if self.fd:
            return p.make_setpoint_fd(self.fd_group, tension, duty, mode, enable, c)
        return p.make_setpoint_command(self.group, tension, duty, mode, enable, c)

    def command(self, cmd: Command) -> float:
        """Send `cmd` in the next command frame (its counter advances by one)."""
        t = self.send(self.command_frame(cmd))
        self.counter = (self.counter + 1) & 0xFF
        self.last_command_at = t
        return t

    # ------------------------------------------------------------------ receiving
    def mark(self) -> int:
        """The index in `log` of the next frame to arrive."""
        return len(self.log)

    def pump(self, seconds: float, until: Optional[Callable[[Rx], bool]] = None,
             since: Optional[int] = None) -> Optional[Rx]:
        """Receive for `seconds`, or until a frame for which `until` is true.

        With `since`, frames already logged from that index count for `until` too.
        Returns the frame that satisfied `until` (None: none did in time).
        """
        if until is not None and since is not None:
            for rx in self.log[since:]:
                if until(rx):
                    return rx
        deadline = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if self.stream is not None and now >= self._next_stream:
                self.command(self.stream)
                self._next_stream = now + STREAM_PERIOD
            left = deadline - now
            if left <= 0:
                return None
            wait = min(left, STREAM_PERIOD) if self.stream is not None else min(left, 0.05)
            msg = self.bus.recv(timeout=wait)
            if msg is None:
                continue
            for rx in self._take(msg):
                self.log.append(rx)
                if until is not None and until(rx):
                    return rx

    def frames(self, kind: p.FrameKind, since: int = 0) -> List[Rx]:
        """Logged frames of `kind` from index `since` on, malformed ones included."""
        return [rx for rx in self.log[since:] if rx.kind == kind]

    def _take(self, msg: can.Message) -> List[Rx]:
        if msg.is_error_frame or msg.is_extended_id:
            return []
        found = p.classify(msg.arbitration_id)
        if found is None:
            return []
        kind, addr = found
        t = time.monotonic()
        data = bytes(msg.data)
        if kind == p.FrameKind.STATUS_GROUP and addr == self.group:
            try:
                st = p.parse_status_group(addr, data).statuses[self.slot]
            except p.MalformedFrameError as e:
                return [Rx(t, p.FrameKind.STATUS, None, data, str(e))]
            return [] if st is None else [Rx(t, p.FrameKind.STATUS, st, data[8 * self.slot:
                                                                             8 * self.slot + 8])]
        if kind not in _BOARD_KINDS or addr != self.node_id:
            return []
        if msg.is_fd and not self.fd:
            return [Rx(t, kind, None, data, "an FD frame on a classic bus")]
        try:
            return [Rx(t, kind, p.decode(msg.arbitration_id, data,
                                         is_remote_frame=msg.is_remote_frame), data)]
        except p.MalformedFrameError as e:
            return [Rx(t, kind, None, data, str(e))]

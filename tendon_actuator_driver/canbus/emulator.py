r"""Firmware emulator of the actuator boards, backed by the plant model.

`ActuatorBoardEmulator` behaves on the bus as a set of boards would (protocol:
``doc/can_protocol.md``): it answers duty commands, sends its status every status period
and its heartbeat every heartbeat period, keeps its own command watchdog that cuts the
motor when commands stop, counts the duty commands it missed, refuses to enable until it
is configured, and reports device faults. Behind it one :class:`~.core.plant.Plant` steps
every actuator at 1 kHz in real time. It owns its bus, by default python-can's
``virtual`` interface, which connects buses of one process only::

    with ActuatorBoardEmulator([1, 2, 3, 4], channel="bench"):
        with CanBackend(names, [1, 2, 3, 4], interface="virtual", channel="bench") as be:
            ...

Tests break it on purpose: `mute`, `drop_status`, `garble`, `reset_board`, `send_raw`,
`raise_fault`. `fault_injection.FaultInjectingBus` wraps any bus and fails it on demand
(send or receive errors, bus-off), for the driver's reopen-with-back-off.

Run on its own against a real or virtual SocketCAN interface::

    python -m tendon_actuator_driver.canbus.emulator --interface socketcan --channel vcan0 \
        --nodes 1 2 3 4
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Deque, Dict, List, Mapping, Optional, Sequence

import can
import numpy as np

from . import protocol as p
from ..core.plant import Plant, PlantParams

_LOG = logging.getLogger(__name__)

FAULT_REPEAT = 0.1
"""While a fault is latched, its frame is repeated at this period (s)."""


@dataclass
class BoardSnapshot:
    """What one emulated board holds, for tests and tools (a copy)."""

    node_id: int
    configured: bool
    config: Dict[str, float]
    """Stored settings by ConfigKey name, wire units."""
    enabled: bool
    """The motor is energised."""
    applied_duty: float
    commanded_duty: float
    commanded_enable: bool
    watchdog: bool
    """The command watchdog has cut the motor."""
    faults: int
    status_counter: int
    commands: int
    commands_lost: int
    malformed_commands: int
    config_writes: int
    commits: int
    watchdog_trips: int
    resets: int
    uptime_ms: int


@dataclass(frozen=True)
class CommandChange:
    """A board's commanded duty or enable changed: one entry of `command_log()`."""

    timestamp: float
    """Time the duty frame went on the bus, as python-can stamps it (s since the epoch:
    the send time on ``virtual``, the kernel's receive time on ``socketcan``)."""
    node_id: int
    duty: float
    enable: bool


@dataclass
class _Board:
    node_id: int
    index: int
    group: int
    slot: int
    boot_at: float
    config: Dict[int, float] = field(default_factory=dict)
    configured: bool = False
    faults: int = 0
    persistent: int = 0
    fault_count: int = 0
    fault_dirty: bool = False
    next_fault: float = 0.0
    status_counter: int = 0
    next_status: float = 0.0
    next_heartbeat: float = 0.0
    cmd_counter: Optional[int] = None
    cmd_duty: float = 0.0
    cmd_enable: bool = False
    last_cmd: Optional[float] = None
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
    watchdog_trips: int = 0
    resets: int = 0
    # fault injection
    muted: bool = False
    drop: int = 0
    garble: int = 0
    garble_how: str = "short"

    def power_on(self, now: float, boot_time: float = 0.0) -> None:
        self.config = {int(k): v[2] for k, v in p.CONFIG_RANGES.items()}
        self.configured = False
        self.faults = self.persistent
        self.fault_count = 1 if self.faults else 0
        self.fault_dirty = bool(self.faults)
        self.status_counter = 0
        self.cmd_counter = None
        self.last_cmd = None
        self.alive = False
        self.cmd_duty = 0.0
        self.cmd_enable = False
        self.boot_at = now
        self.offline_until = now + boot_time
        self.next_status = now + boot_time
        self.next_heartbeat = now + boot_time
        self.next_fault = now + boot_time
        self.commands_lost = 0

    def state(self, now: float) -> p.BoardState:
        if now < self.offline_until:
            return p.BoardState.BOOT
        if self.faults:
            return p.BoardState.FAULT
        if self.enabled:
            return p.BoardState.ENABLED
        return p.BoardState.READY if self.configured else p.BoardState.UNCONFIGURED


class ActuatorBoardEmulator:
    """Boards at `node_ids` on one bus, their actuators simulated by one plant.

    :param node_ids: board addresses (1..63), one emulated actuator each.
    :param channel: bus channel; with the ``virtual`` interface any name, shared with the
        driver's bus in the same process.
    :param interface: python-can interface of the emulator's own bus.
    :param bus: use this bus instead of building one (it is shut down with the emulator).
    :param plant: the plant to drive (``n == len(node_ids)``); default: a new
        ``Plant(n, params, dt, seed, slack)``.
    :param dt: plant step and emulator tick (s).
    :param overcurrent_time: current above the limit this long latches OVERCURRENT (s).
    :param record_commands: keep the last this many changes of the boards' commanded duty
        or enable, with the bus time of the frame that made them (`command_log()`); 0: none.
        Benchmarks use it to see when a setpoint reached the bus.
    """

    def __init__(
        self,
        node_ids: Sequence[int],
        channel: Any = "tendon_actuator",
        *,
        interface: str = "virtual",
        bus_kwargs: Optional[Mapping[str, Any]] = None,
        bus: Optional[can.BusABC] = None,
        plant: Optional[Plant] = None,
        params: Any = None,
        seed: Optional[int] = None,
        slack: Any = None,
        dt: float = 1e-3,
        fw_version: int = 1,
        overcurrent_time: float = 0.01,
        record_commands: int = 0,
    ) -> None:
        ids = [p.check_node_id(int(k)) for k in node_ids]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"need distinct node ids, got {list(node_ids)}")
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.node_ids = ids
        self.channel = channel
        self.interface = interface
        self.dt = float(dt)
        self.fw_version = int(fw_version)
        self._overcurrent_ticks = max(1, int(round(overcurrent_time / dt)))
        if plant is None:
            plant = Plant(len(ids), params if params is not None else PlantParams(), dt=dt,
                          seed=seed, slack=slack)
        elif plant.n != len(ids):
            raise ValueError(f"plant has {plant.n} actuators for {len(ids)} boards")
        self.plant = plant
        self._bus_kwargs = dict(bus_kwargs or {})
        self._bus = bus
        now = time.monotonic()
        self._boards = {}
        for i, k in enumerate(ids):
            g, s = p.group_of(k)
            b = _Board(k, i, g, s, now)
            b.power_on(now)
            self._boards[k] = b
        self._by_group: Dict[int, List[_Board]] = {}
        for b in self._boards.values():
            self._by_group.setdefault(b.group, []).append(b)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._closed = False
        self._plant_t = now
        self._sensors = plant.sensors()
        self.unknown_frames = 0
        self.tx_errors = 0
        self.ticks = 0
        self._commands: Optional[Deque[CommandChange]] = (
            deque(maxlen=int(record_commands)) if record_commands > 0 else None)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "ActuatorBoardEmulator":
        """Open the bus (if not given) and start the boards' thread; idempotent."""
        if self._closed:
            raise RuntimeError("emulator already closed")
        if self._thread is not None:
            return self
        if self._bus is None:
            self._bus = can.Bus(channel=self.channel, interface=self.interface,
                                ignore_config=True, **self._bus_kwargs)
        now = time.monotonic()
        with self._lock:
            self._plant_t = now
            for b in self._boards.values():
                b.power_on(now)
        self._thread = threading.Thread(target=self._run, name="board_emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and shut the bus down; idempotent.

        Frames already on the bus are taken first, as boards would have taken them: the
        zero-duty command a driver sends as it closes is the boards' last command.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bus is not None:
            with self._lock:
                now = time.monotonic()
                self._receive(now)
                for b in self._boards.values():
                    self._drive(b, now)
            self._bus.shutdown()
            self._bus = None

    stop = close

    def __enter__(self) -> "ActuatorBoardEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ injection

    def mute(self, node_id: int, muted: bool = True) -> None:
        """Make a board stop (or resume) transmitting; it still obeys commands."""
        with self._lock:
            self._boards[node_id].muted = muted

    def drop_status(self, node_id: int, count: int) -> None:
        """Skip the next `count` status frames of a board; its counter still advances."""
        with self._lock:
            self._boards[node_id].drop += int(count)

    def garble(self, node_id: int, count: int = 1, how: str = "short") -> None:
        """Send the next `count` status frames malformed: 'short' (DLC 5) or 'reserved'."""
        if how not in ("short", "reserved"):
            raise ValueError("how must be 'short' or 'reserved'")
        with self._lock:
            b = self._boards[node_id]
            b.garble += int(count)
            b.garble_how = how

    def reset_board(self, node_id: int, boot_time: float = 0.0) -> None:
        """Reboot a board: configuration lost, counters restart, silent for `boot_time`."""
        with self._lock:
            b = self._boards[node_id]
            b.power_on(time.monotonic(), boot_time)
            b.resets += 1

    def raise_fault(self, node_id: int, bits: int, persistent: bool = False) -> None:
        """Have a board detect device fault `bits`; `persistent`: clearing cannot remove it."""
        with self._lock:
            b = self._boards[node_id]
            self._latch(b, int(bits))
            if persistent:
                b.persistent |= int(bits)

    def remove_fault_cause(self, node_id: int, bits: int) -> None:
        """Let a persistent fault be cleared by the next CLEAR_FAULTS."""
        with self._lock:
            self._boards[node_id].persistent &= ~int(bits)

    def send_raw(self, arbitration_id: int, data: bytes = b"", is_extended_id: bool = False,
                 is_remote_frame: bool = False) -> None:
        """Put any frame on the bus (unknown identifiers, foreign traffic)."""
        self._transmit(can.Message(arbitration_id=arbitration_id, data=data,
                                   is_extended_id=is_extended_id,
                                   is_remote_frame=is_remote_frame))

    # ------------------------------------------------------------------ inspection

    def board(self, node_id: int) -> BoardSnapshot:
        """Return a copy of what board `node_id` holds now."""
        with self._lock:
            b = self._boards[node_id]
            now = time.monotonic()
            return BoardSnapshot(
                node_id=b.node_id, configured=b.configured,
                config={p.ConfigKey(k).name: v for k, v in b.config.items()},
                enabled=b.enabled, applied_duty=b.applied, commanded_duty=b.cmd_duty,
                commanded_enable=b.cmd_enable, watchdog=not b.alive, faults=b.faults,
                status_counter=b.status_counter, commands=b.commands,
                commands_lost=b.commands_lost, malformed_commands=b.malformed_commands,
                config_writes=b.config_writes, commits=b.commits,
                watchdog_trips=b.watchdog_trips, resets=b.resets,
                uptime_ms=int((now - b.boot_at) * 1e3))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def command_log(self) -> List[CommandChange]:
        """Return the recorded changes of commanded duty or enable, oldest first.

        Empty unless the emulator was made with ``record_commands``.
        """
        with self._lock:
            return list(self._commands) if self._commands is not None else []

    # ------------------------------------------------------------------ the boards

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                self._tick(now)
            self.ticks += 1
            next_tick += self.dt
            late = time.monotonic() - next_tick
            if late > 10 * self.dt:
                next_tick = time.monotonic()  # fell far behind: do not rush to catch up
            elif late < 0:
                self._stop.wait(-late)

    def _receive(self, now: float) -> None:
        """Take the frames waiting on the bus (at most 512)."""
        bus = self._bus
        for _ in range(512):
            try:
                msg = bus.recv(timeout=0.0)
            except can.CanError as e:
                _LOG.warning("emulator receive failed: %s", e)
                break
            if msg is None:
                break
            self._on_frame(msg, now)

    def _tick(self, now: float) -> None:
        self._receive(now)
        boards = list(self._boards.values())
        duty = np.zeros(len(boards))
        for b in boards:
            self._drive(b, now)
            duty[b.index] = b.applied
        steps = int((now - self._plant_t) / self.dt)
        if steps > 50:  # stalled: let the plant skip the time it lost
            self._plant_t = now - 50 * self.dt
            steps = 50
        for _ in range(steps):
            self.plant.step(duty)
        self._plant_t += steps * self.dt
        if steps:
            self._sensors = self.plant.sensors()
        s = self._sensors

        for b in boards:
            i = b.index
            if now < b.offline_until:
                continue
            current = float(s.motor_current[i])
            if abs(current) > b.config[p.ConfigKey.CURRENT_LIMIT_A]:
                b.overcurrent_ticks += 1
                if b.overcurrent_ticks >= self._overcurrent_ticks:
                    self._latch(b, p.DeviceFault.OVERCURRENT)
            else:
                b.overcurrent_ticks = 0
            if b.fault_dirty or (b.faults and now >= b.next_fault):
                b.fault_dirty = False
                b.next_fault = now + FAULT_REPEAT
                if not b.muted:
                    self._send(p.make_fault(b.node_id, b.faults, b.fault_count))
            if now >= b.next_status:
                b.next_status += b.config[p.ConfigKey.STATUS_PERIOD_US] * 1e-6
                if b.next_status < now:
                    b.next_status = now + b.config[p.ConfigKey.STATUS_PERIOD_US] * 1e-6
                self._send_status(b, s, current)
            if now >= b.next_heartbeat:
                b.next_heartbeat = now + b.config[p.ConfigKey.HEARTBEAT_PERIOD_MS] * 1e-3
                if not b.muted:
                    self._send(p.make_heartbeat(b.node_id, b.state(now), self.fw_version,
                                                b.commands_lost,
                                                int((now - b.boot_at) * 1e3)))

    def _drive(self, b: _Board, now: float) -> None:
        """Run the board's output stage: watchdog, configuration, faults, duty limit."""
        alive = (b.last_cmd is not None
                 and (now - b.last_cmd) * 1e3 <= b.config[p.ConfigKey.WATCHDOG_TIMEOUT_MS])
        if b.alive and not alive:
            b.watchdog_trips += 1
            _LOG.info("board %d: command watchdog, motor cut", b.node_id)
        b.alive = alive
        on = (alive and b.cmd_enable and b.configured and not b.faults
              and now >= b.offline_until)
        limit = b.config[p.ConfigKey.DUTY_LIMIT]
        b.limited = on and abs(b.cmd_duty) > limit
        b.applied = min(max(b.cmd_duty, -limit), limit) if on else 0.0
        b.enabled = on

    def _send_status(self, b: _Board, s: Any, current: float) -> None:
        i = b.index
        counter = b.status_counter
        b.status_counter = (counter + 1) & 0xFF
        if b.muted:
            return
        if b.drop > 0:
            b.drop -= 1
            return
        flags = ((p.StatusFlag.ENABLED if b.enabled else 0)
                 | (p.StatusFlag.WATCHDOG if not b.alive else 0)
                 | (p.StatusFlag.FAULT if b.faults else 0)
                 | (p.StatusFlag.CONFIGURED if b.configured else 0)
                 | (p.StatusFlag.LIMIT if b.limited else 0))
        hall = float(s.hall_angle[i])
        frame = p.make_status(
            b.node_id, p.volts_to_load_cell_counts(float(s.load_cell_v[i])),
            p.rad_to_hall_counts(hall), p.amps_to_current_counts(current), int(flags),
            counter, hall_error=not math.isfinite(hall))
        if b.garble > 0:
            b.garble -= 1
            if b.garble_how == "short":
                frame = p.CanFrame(frame.arbitration_id, frame.data[:5])
            else:
                data = bytearray(frame.data)
                data[3] |= 0x80  # reserved bit 31
                frame = p.CanFrame(frame.arbitration_id, bytes(data))
        self._send(frame)

    def _latch(self, b: _Board, bits: int) -> None:
        if bits & ~b.faults:
            b.fault_count = (b.fault_count + 1) & 0xFF
            b.fault_dirty = True
            _LOG.warning("board %d: device fault 0x%08X", b.node_id, bits)
        b.faults |= int(bits)

    def _on_frame(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            return
        found = None if msg.is_extended_id else p.classify(msg.arbitration_id)
        if found is None:
            self.unknown_frames += 1
            return
        kind, addr = found
        if kind == p.FrameKind.DUTY:
            for b in self._by_group.get(addr, ()):
                self._on_duty(b, msg, now)
        elif kind == p.FrameKind.CONFIG and addr in self._boards:
            self._on_config(self._boards[addr], msg, now)

    def _on_duty(self, b: _Board, msg: can.Message, now: float) -> None:
        if now < b.offline_until:
            return
        try:
            if msg.is_remote_frame:
                raise p.MalformedFrameError("remote duty frame")
            cmd = p.parse_duty_command(b.group, bytes(msg.data))
        except p.MalformedFrameError:
            b.malformed_commands += 1
            return
        if b.cmd_counter is not None:
            gap = (cmd.counter - b.cmd_counter - 1) & 0xFF
            if gap < 128:
                b.commands_lost += gap
        b.cmd_counter = cmd.counter
        duty, enable = cmd.duty[b.slot], cmd.enable[b.slot]
        if self._commands is not None and (duty != b.cmd_duty or enable != b.cmd_enable
                                           or b.commands == 0):
            self._commands.append(CommandChange(msg.timestamp, b.node_id, duty, enable))
        b.cmd_duty = duty
        b.cmd_enable = enable
        b.last_cmd = now
        b.commands += 1

    def _on_config(self, b: _Board, msg: can.Message, now: float) -> None:
        if now < b.offline_until:
            return
        try:
            if msg.is_remote_frame:
                raise p.MalformedFrameError("remote config frame")
            w = p.parse_config(b.node_id, bytes(msg.data))
        except p.MalformedFrameError:
            b.malformed_commands += 1
            return
        b.config_writes += 1
        if w.key == p.ConfigKey.COMMIT:
            b.configured = True
            b.commits += 1
            self._send(p.make_config_ack(b.node_id, w.key, p.ConfigResult.OK, 1.0))
        elif w.key == p.ConfigKey.CLEAR_FAULTS:
            left = b.faults & b.persistent
            if left != b.faults:
                b.faults = left
                b.fault_dirty = False
                b.next_fault = now + FAULT_REPEAT
                self._send(p.make_fault(b.node_id, b.faults, b.fault_count))
            self._send(p.make_config_ack(b.node_id, w.key, p.ConfigResult.OK, float(left)))
        else:
            result = p.check_config_value(w.key, w.value)
            if result == p.ConfigResult.OK:
                b.config[w.key] = w.value
            held = b.config.get(w.key, math.nan)
            self._send(p.make_config_ack(b.node_id, w.key, result, held))

    def _send(self, frame: p.CanFrame) -> None:
        self._transmit(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                   is_extended_id=False))

    def _transmit(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            return
        try:
            bus.send(msg, timeout=0.001)
        except can.CanError as e:
            self.tx_errors += 1
            _LOG.debug("emulator send failed: %s", e)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Emulate boards on a bus until interrupted."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--nodes", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--bitrate", type=int, default=None)
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    kwargs = {"bitrate": args.bitrate} if args.bitrate else {}
    with ActuatorBoardEmulator(args.nodes, args.channel, interface=args.interface,
                               bus_kwargs=kwargs, seed=args.seed) as emu:
        print(f"emulating boards {args.nodes} on {args.interface} {args.channel}; "
              "Ctrl-C to stop")
        try:
            while emu.running:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

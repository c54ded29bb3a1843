r"""Firmware emulator of the actuator boards, backed by the plant model.

`ActuatorBoardEmulator` behaves on the bus as a set of boards would (protocol v2:
``doc/can_protocol.md``): it answers duty and setpoint commands, closes the tension loop
itself on a setpoint (board mode: `runtime.board_law.BoardLaw`, the core controller and
observer, at 1 kHz), counts spool turns, sends its status every status period, its
control terms, heartbeat and identity, keeps its command and setpoint watchdogs, counts
the commands it missed, refuses to enable until a COMMIT with the right count, and
reports device faults. Behind it one :class:`~.core.plant.Plant` steps every actuator at
1 kHz in real time. It owns its bus, by default python-can's
``virtual`` interface, which connects buses of one process only::

    with ActuatorBoardEmulator([1, 2, 3, 4], channel="bench"):
        with CanBackend(names, [1, 2, 3, 4], interface="virtual", channel="bench") as be:
            ...

Tests break it on purpose: `mute`, `drop_status`, `drop_config`, `garble`, `reset_board`,
`send_raw`, `raise_fault`; and build boards that disagree with the driver (`protocol`,
`conventions`, `config_ranges`). `fault_injection.FaultInjectingBus` wraps any bus and
fails it on demand (send or receive errors, bus-off), for the driver's reopen-with-back-off.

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
from typing import Any, Deque, Dict, List, Mapping, Optional, Sequence, Tuple

import can
import numpy as np

from . import protocol as p
from .board_state import (answer_config, board_ranges, BoardSnapshot,  # noqa: F401
                          adaptation_state as _adaptation, CommandChange, EmulatedBoard,
                          FAULT_REPEAT, settings_of, status_on_wire)
from ..core.plant import Plant, PlantParams
from ..runtime.board_law import BoardLaw

_LOG = logging.getLogger(__name__)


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
    :param protocol: the protocol version the boards report in their identity frame.
    :param conventions: the sign conventions (`protocol.Convention` bits) they report.
    :param serial_base: board `k` reports serial number ``serial_base + k``.
    :param config_ranges: accepted ranges per ConfigKey replacing the document's (a
        board whose firmware refuses what the driver sends).
    :param fd: a CAN FD bus, opened with ``fd=True``: the boards obey SETPOINT_FD and send
        status as FRAME_FORMAT says. On a classic bus FD frames are not taken (counted in
        `fd_frames_ignored`).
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
        protocol: int = p.PROTOCOL_VERSION,
        conventions: int = p.REQUIRED_CONVENTIONS,
        serial_base: int = 0x5A000000,
        config_ranges: Optional[Mapping[int, Tuple[float, float, float]]] = None,
        fd: bool = False,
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
        self.protocol = int(protocol)
        self.conventions = int(conventions)
        self.serial_base = int(serial_base)
        self.ranges = board_ranges(bool(fd), config_ranges)
        self._overcurrent_ticks = max(1, int(round(overcurrent_time / dt)))
        if plant is None:
            plant = Plant(len(ids), params if params is not None else PlantParams(), dt=dt,
                          seed=seed, slack=slack)
        elif plant.n != len(ids):
            raise ValueError(f"plant has {plant.n} actuators for {len(ids)} boards")
        self.plant = plant
        self.law = BoardLaw(len(ids))
        """The boards' control law (one batch for all boards, each its own row)."""
        self.fd = bool(fd)
        self._bus_kwargs = dict(bus_kwargs or {})
        if self.fd:
            self._bus_kwargs.setdefault("fd", True)
            if interface == "virtual":
                self._bus_kwargs.setdefault("protocol", can.CanProtocol.CAN_FD)
        self._bus = bus
        now = time.monotonic()
        self._boards = {}
        for i, k in enumerate(ids):
            g, s = p.group_of(k)
            b = EmulatedBoard(k, i, g, s, now)
            b.power_on(now)
            self._boards[k] = b
        self._by_group: Dict[int, List[EmulatedBoard]] = {}
        self._by_fd_group: Dict[int, List[Tuple[EmulatedBoard, int]]] = {}
        for b in self._boards.values():
            self._by_group.setdefault(b.group, []).append(b)
            fg, fs = p.fd_group_of(b.node_id)
            self._by_fd_group.setdefault(fg, []).append((b, fs))
        self._group_status: Dict[int, Dict[int, p.CanFrame]] = {}
        self._group_garbled: set = set()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._closed = False
        self._plant_t = now
        self._sensors = plant.sensors()
        self.unknown_frames = 0
        self.fd_frames_ignored = 0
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
                self._power_on(b, now)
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
                # One last step of the boards' loop, as a board takes its last command at
                # its next step: the state then says what that command did.
                self._tick(max(time.monotonic(), self._plant_t + self.dt))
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

    def reset_board(self, node_id: int, boot_time: float = 0.0,
                    keep_config: bool = False) -> None:
        """Reboot a board: configuration lost, counters restart, silent for `boot_time`.

        `keep_config`: a board that restores its configuration from flash at boot, so its
        status never shows the reset; only its heartbeat's uptime does.
        """
        with self._lock:
            b = self._boards[node_id]
            self._power_on(b, time.monotonic(), boot_time, keep_config)
            b.resets += 1

    def drop_config(self, node_id: int, key: int, count: int = 1) -> None:
        """Lose the next `count` CONFIG writes of `key` to a board, as a bus would."""
        with self._lock:
            b = self._boards[node_id]
            b.drop_config[int(key)] = b.drop_config.get(int(key), 0) + int(count)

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
                 is_remote_frame: bool = False, is_fd: bool = False) -> None:
        """Put any frame on the bus (unknown identifiers, foreign traffic, FD or not)."""
        self._transmit(can.Message(arbitration_id=arbitration_id, data=data,
                                   is_extended_id=is_extended_id,
                                   is_remote_frame=is_remote_frame, is_fd=is_fd,
                                   bitrate_switch=is_fd))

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
                commanded_enable=b.cmd_enable,
                tension_mode=bool(self.law.tension_mode[b.index]),
                setpoint=float(self.law.setpoint[b.index]),
                target=float(self.law.target[b.index]),
                watchdog=self._watchdog_flag(b), faults=b.faults,
                status_counter=b.status_counter, commands=b.commands,
                commands_lost=b.commands_lost, malformed_commands=b.malformed_commands,
                config_writes=b.config_writes, commits=b.commits,
                commits_refused=b.commits_refused,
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

    def _power_on(self, b: EmulatedBoard, now: float, boot_time: float = 0.0,
                  keep_config: bool = False) -> None:
        b.power_on(now, boot_time, keep_config)
        self.law.reset(b.index)
        self.law.configure(b.index, settings_of(b.config))

    def _watchdog_flag(self, b: EmulatedBoard) -> bool:
        if self.law.tension_mode[b.index]:
            return bool(self.law.watchdog[b.index])
        return not b.alive

    def _tick(self, now: float) -> None:
        self._receive(now)
        boards = list(self._boards.values())
        n = len(boards)
        allowed = np.zeros(n, dtype=bool)
        alive = np.zeros(n, dtype=bool)
        for b in boards:
            self._drive(b, now)
            allowed[b.index] = b.configured and not b.faults and now >= b.offline_until
            alive[b.index] = b.alive
        steps = int((now - self._plant_t) / self.dt)
        if steps > 50:  # stalled: let the plant skip the time it lost
            self._plant_t = now - 50 * self.dt
            steps = 50
        law = self.law
        if steps:
            # The board's loop: one law step per tick, on what the sensors read, over the
            # time the tick covers (one period, unless this host fell behind).
            s = self.plant.sensors()
            hall = s.hall_angle
            duty = law.step(s.load_cell_v, hall, np.isfinite(hall), allowed, alive,
                            self._plant_t + steps * self.dt, steps * self.dt)
            for _ in range(steps):
                self.plant.step(duty)
            self._sensors = self.plant.sensors()
        self._plant_t += steps * self.dt
        s = self._sensors
        for b in boards:
            i = b.index
            on = bool(allowed[i] and law.enable[i]
                      and (law.tension_mode[i] and not law.sp_state[i] == 2
                           or not law.tension_mode[i] and alive[i]))
            # An early tick (no law step) keeps the law's old output: an off board applies 0.
            b.applied = float(law.output[i]) if on else 0.0
            b.enabled = on
            b.limited = bool(law.limited[i])

        grouped = {b.group for b in boards if now >= max(b.next_status, b.offline_until)
                   and b.config[p.ConfigKey.FRAME_FORMAT] == p.FrameFormat.FD_GROUP}
        for b in boards:
            i = b.index
            if now < b.offline_until:
                continue
            if b.identity_due:
                b.identity_due = False
                if not b.muted:
                    self._send(p.make_identity(b.node_id, self.protocol, self.fw_version, 0,
                                               self.conventions, self.serial_base + b.node_id))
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
            if now >= b.next_status or b.group in grouped:  # a group board samples all four
                b.next_status += b.config[p.ConfigKey.STATUS_PERIOD_US] * 1e-6
                if b.next_status < now or b.group in grouped:
                    b.next_status = now + b.config[p.ConfigKey.STATUS_PERIOD_US] * 1e-6
                self._send_status(b, s, current)
            period = b.config[p.ConfigKey.CONTROL_PERIOD_MS] * 1e-3
            if period > 0 and now >= b.next_control:
                b.next_control = now + period
                if not b.muted:
                    c = law.controller
                    self._send(p.make_control_terms(
                        b.node_id, c.p_term[i], c.i_term[i] + c.transfer[i], c.d_term[i],
                        c.damping_term[i], c.ff_term[i], _adaptation(c, i)))
            if now >= b.next_heartbeat:
                b.next_heartbeat = now + b.config[p.ConfigKey.HEARTBEAT_PERIOD_MS] * 1e-3
                if not b.muted:
                    self._send(p.make_heartbeat(b.node_id, b.state(now), self.fw_version,
                                                b.commands_lost,
                                                int((now - b.boot_at) * 1e3)))
        self._send_group_status()

    def _send_group_status(self) -> None:
        """Send the STATUS_GROUP frames whose slots the boards filled this tick."""
        for g, slots in sorted(self._group_status.items()):
            frame = p.make_status_group(g, [slots.get(s) for s in range(p.SLOTS_PER_GROUP)])
            if g in self._group_garbled:
                frame = p.CanFrame(frame.arbitration_id, frame.data[:24], fd=True)
            self._send(frame)
        self._group_status.clear()
        self._group_garbled.clear()

    def _drive(self, b: EmulatedBoard, now: float) -> None:
        """The duty-mode command watchdog (WATCHDOG_TIMEOUT_MS)."""
        alive = (b.last_duty_cmd is not None
                 and (now - b.last_duty_cmd) * 1e3 <= b.config[p.ConfigKey.WATCHDOG_TIMEOUT_MS])
        if b.alive and not alive and not self.law.tension_mode[b.index]:
            b.watchdog_trips += 1
            _LOG.info("board %d: command watchdog, motor cut", b.node_id)
        b.alive = alive

    def _send_status(self, b: EmulatedBoard, s: Any, current: float) -> None:
        i = b.index
        counter = b.status_counter
        b.status_counter = (counter + 1) % p.STATUS_COUNTER_MODULO
        if b.muted:
            return
        if b.drop > 0:
            b.drop -= 1
            return
        law = self.law
        flags = ((p.StatusFlag.ENABLED if b.enabled else 0)
                 | (p.StatusFlag.WATCHDOG if self._watchdog_flag(b) else 0)
                 | (p.StatusFlag.FAULT if b.faults else 0)
                 | (p.StatusFlag.CONFIGURED if b.configured else 0)
                 | (p.StatusFlag.LIMIT if b.limited else 0)
                 | (p.StatusFlag.TENSION if law.tension_mode[i] else 0))
        hall = float(s.hall_angle[i])
        if law.observer.initialised[i]:
            # One count of the multi-turn angle, so that they agree (held on a Hall error).
            total = int(round(float(law.multi_turn_angle[i]) / p.HALL_RAD_PER_COUNT))
            hall_counts, turns = total % p.HALL_COUNTS, total // p.HALL_COUNTS
        else:
            hall_counts, turns = p.rad_to_hall_counts(hall), 0
        frame = p.make_status(
            b.node_id, p.volts_to_load_cell_counts(float(s.load_cell_v[i])), hall_counts,
            p.amps_to_current_counts(current), int(flags), counter,
            hall_error=not math.isfinite(hall), turns=turns)
        frame, grouped, garbled = status_on_wire(b, frame)
        if grouped:  # the group's STATUS_GROUP goes out once every board had its turn
            self._group_status.setdefault(b.group, {})[b.slot] = frame
            if garbled:
                self._group_garbled.add(b.group)
        else:
            self._send(frame)

    def _latch(self, b: EmulatedBoard, bits: int) -> None:
        if b.latch(int(bits)):
            _LOG.warning("board %d: device fault 0x%08X", b.node_id, bits)

    def _on_frame(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            return
        if msg.is_fd and not self.fd:
            self.fd_frames_ignored += 1
            return
        found = None if msg.is_extended_id else p.classify(msg.arbitration_id)
        if found is None:
            self.unknown_frames += 1
            return
        kind, addr = found
        if kind in (p.FrameKind.DUTY, p.FrameKind.SETPOINT):
            for b in self._by_group.get(addr, ()):
                self._on_command(b, kind, msg, now, b.slot)
        elif kind == p.FrameKind.SETPOINT_FD:
            for b, slot in self._by_fd_group.get(addr, ()):
                self._on_command(b, kind, msg, now, slot)
        elif kind == p.FrameKind.CONFIG and addr in self._boards:
            self._on_config(self._boards[addr], msg, now)

    def _on_command(self, b: EmulatedBoard, kind: p.FrameKind, msg: can.Message,
                    now: float, slot: int) -> None:
        if now < b.offline_until:
            return
        try:
            if msg.is_remote_frame:
                raise p.MalformedFrameError("remote command frame")
            if kind == p.FrameKind.DUTY:
                cmd = p.parse_duty_command(b.group, bytes(msg.data))
                duty_mode, duty, tension = True, cmd.duty[slot], math.nan
            else:
                parse = (p.parse_setpoint_fd if kind == p.FrameKind.SETPOINT_FD
                         else p.parse_setpoint_command)
                cmd = parse(b.group, bytes(msg.data))
                duty_mode = cmd.duty_mode[slot]
                duty, tension = cmd.duty(slot), cmd.tension(slot)
        except p.MalformedFrameError:
            b.malformed_commands += 1
            return
        b.count_gap(msg.arbitration_id, cmd.counter)
        enable = cmd.enable[slot]
        changed = (enable != b.cmd_enable or b.commands == 0
                   or (duty_mode and duty != b.cmd_duty)
                   or (not duty_mode and tension != b.cmd_tension))
        if self._commands is not None and changed:
            self._commands.append(CommandChange(msg.timestamp, b.node_id, duty, enable,
                                                tension, time.time()))
        if duty_mode:
            self.law.command_duty(b.index, duty, enable, now)
            b.cmd_duty = duty
            b.last_duty_cmd = now
        else:
            self.law.command_tension(b.index, tension, enable, now)
            b.cmd_tension = tension
        b.cmd_enable = enable
        b.commands += 1

    def _on_config(self, b: EmulatedBoard, msg: can.Message, now: float) -> None:
        if now < b.offline_until:
            return
        try:
            if msg.is_remote_frame:
                raise p.MalformedFrameError("remote config frame")
            w = p.parse_config(b.node_id, bytes(msg.data))
        except p.MalformedFrameError:
            b.malformed_commands += 1
            return
        if b.drop_config.get(w.key, 0) > 0:  # injected: lost on the bus
            b.drop_config[w.key] -= 1
            return
        b.config_writes += 1
        frames, changed = answer_config(b, w, now, self.ranges)
        if changed:
            self.law.configure(b.index, settings_of(changed))
        for f in frames:
            self._send(f)

    def _send(self, frame: p.CanFrame) -> None:
        self._transmit(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                   is_extended_id=False, is_fd=frame.fd,
                                   bitrate_switch=frame.fd))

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
    ap.add_argument("--fd", action="store_true", help="a CAN FD bus")
    ap.add_argument("--data-bitrate", type=int, default=None, help="FD data bit rate (bit/s)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    kwargs = {"bitrate": args.bitrate} if args.bitrate else {}
    if args.fd and args.data_bitrate:
        kwargs["data_bitrate"] = args.data_bitrate
    with ActuatorBoardEmulator(args.nodes, args.channel, interface=args.interface,
                               bus_kwargs=kwargs, seed=args.seed, fd=args.fd) as emu:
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

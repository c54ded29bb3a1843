"""The hardware backend: actuator boards on a CAN bus, through python-can.

One `can.BusABC` is built from parameters with ``can.Bus(channel=..., interface=...,
ignore_config=True)``, so any interface python-can supports (socketcan, pcan, slcan,
gs_usb, virtual, ...) is a matter of configuration. The protocol is in
:mod:`tendon_actuator_driver.canbus.protocol` and ``doc/can_protocol.md``. A bus is classic
or CAN FD (``fd=True``, opened with python-can's ``fd=True``): on an FD bus sixteen boards
share one SETPOINT_FD frame and the boards send FD status (``doc/can_protocol.md``, "CAN FD").

Threads: the control loop calls :meth:`CanBackend.read` and :meth:`CanBackend.write` from
its own thread. ``read()`` never touches the bus: it copies the latest status of every
actuator, kept up to date by this backend's I/O thread, which receives every frame, checks
the status timeouts, (re)sends the boards' configuration and reopens the bus with back-off
after a bus error or bus-off. ``write()`` sends the duty frames itself, so a command leaves
in the cycle that computed it.

Each board's link (identity, configuration, read-back, timeouts, resets, turns) is one
state machine, :mod:`.link_machine`: this backend feeds it every frame and sends what it
answers. On a bus error (``can.CanError`` from send or receive, an error frame reporting
bus-off, ``BusState.ERROR``) the bus is reopened after ``reconnect_delay``, doubling up to
``reconnect_max_delay``. Frames with foreign identifiers are counted as unknown, a
driver's (our own echoed, another master's) as driver frames, ours with invalid payloads
as malformed; all are otherwise ignored. A command frame due to leave longer than a
board's watchdog after the reading it was computed from goes disabled instead.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import replace
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import can
import numpy as np

from ..runtime.backend import Backend, SensorSample
from . import bus_checks, protocol as p
from .command_schedule import CommandSchedule, Outgoing
from .link import (BoardLink, BusStats, LINK_DOWN, LINK_TIMEOUT, LINK_UP,  # noqa: F401
                   LINK_WAITING, LinkStats)
from .link_machine import HEARD, LinkMachine, receive_time, SETUP_TIMEOUT
from ..core.errors import BusError, ConfigurationError

_LOG = logging.getLogger(__name__)

#: Error class bit of a SocketCAN error frame's identifier: the controller went bus-off.
CAN_ERR_BUSOFF = 0x040

from .bus_checks import INTERFACES  # noqa: E402,F401 (its home was here)

DEFAULT_SETTINGS: Dict[str, float] = {
    "watchdog_timeout": 0.1,
    "duty_limit": 1.0,
    "current_limit": 8.0,
    "status_period": 0.001,
    "heartbeat_period": 0.1,
    "control_period": 0.0,
}
"""Board settings sent at every connection unless `configure_actuator` changes them (SI)."""

EMULATED_TIMEOUT = 0.5
"""Status timeout and board watchdog when emulating (s). The emulator and the driver then
share one general-purpose host, whose scheduler can stall a process for 100 ms; that is
not a bus fault, and should not latch one."""

BusFactory = Callable[[], can.BusABC]

_FROM_BOARDS = (p.FrameKind.STATUS, p.FrameKind.FAULT, p.FrameKind.HEARTBEAT,
                p.FrameKind.CONFIG_ACK, p.FrameKind.CONTROL, p.FrameKind.IDENTITY)
"""The frames a board sends that address it by its node id."""

CONTROL_REPORT_PERIOD = 0.1
"""A board-mode board sends its control terms at this period (s)."""
CLEAR_RETRY = 0.05
"""CLEAR_FAULTS is repeated after this long without the answer that faults are gone (s)."""


class CanBackend(Backend):
    """Actuator boards on one CAN bus.

    :param names: actuator names, in configuration order.
    :param node_ids: the board address (1..63) of each actuator.
    :param interface: python-can interface name (``socketcan``, ``pcan``, ``slcan``,
        ``gs_usb``, ``virtual``, ...).
    :param channel: interface channel (``can0``, ``PCAN_USBBUS1``, ``/dev/ttyACM0``, ...).
    :param bitrate: bus bit rate (bit/s); ignored by interfaces configured outside the
        process (socketcan: ``ip link set can0 type can bitrate 1000000``).
    :param status_timeout: a board whose status is older than this is timed out (s);
        default 0.1, or `EMULATED_TIMEOUT` when emulating.
    :param reconnect_delay: first wait before reopening a failed bus (s).
    :param reconnect_max_delay: the wait doubles up to this (s).
    :param config_retry: unacknowledged configuration is resent after this (s).
    :param send_timeout: timeout of one frame's send (s).
    :param settings: board settings (SI units, see `DEFAULT_SETTINGS`) for every actuator;
        when emulating, the watchdog defaults to `EMULATED_TIMEOUT`.
    :param fd: a CAN FD bus (``doc/can_protocol.md``, "CAN FD"): python-can opens it with
        ``fd=True``; commands go in SETPOINT_FD frames, the boards are told to send their
        status as FD frames (CONFIG FRAME_FORMAT), and the budget counts FD frames.
    :param data_bitrate: the FD data-phase bit rate (bit/s; default 5 Mbit/s).
    :param group_status: on an FD bus, the boards report four actuators per STATUS_GROUP
        frame (boards that drive a group of four) instead of one STATUS frame each.
    :param bus_kwargs: extra keyword arguments for ``can.Bus`` (``serial``, ...).
    :param bus_factory: builds the bus instead of ``can.Bus`` (tests, wrappers).
    :param emulate: run an :class:`~tendon_actuator_driver.canbus.emulator.ActuatorBoardEmulator`
        for the boards on a private virtual bus (or in a process of their own:
        `emulator_process`), opened and closed with this backend.
    :param emulator_options: keyword arguments of the emulator (``seed``, ``params``...).
    :param emulator_process: emulate the boards in a process of their own
        (`emulator_process.EmulatorProcess`, over an `ipc_bus.IpcBus`), as the ``driver``
        executable does, instead of in this process on a virtual bus.
    :param locations: per actuator 'board' (the board closes the tension loop) or 'host'
        (default: every actuator 'host', the v1 duty path).
    :param state_rates: per actuator state rate (Hz): a board-mode board's status period
        follows it; a host-mode one sends status every control period.
    :param control_rate: the control loop's rate (Hz).
    :param setpoint_rate: most setpoint frames per second of a board-mode group (Hz).
    :param setup_timeout: a board heard but not verified (identity, settings, read-back)
        after this long faults its actuator (s); default `SETUP_TIMEOUT`, five times
        that when emulating.
    :param clock: the monotonic clock (s) of every timeout; tests drive one of their own
        and call `poll` instead of running the I/O thread (``open(thread=False)``).
    :raises ConfigurationError: among others when the worst-case bus load is above 100 %.
    """

    simulated = False
    board_control = True

    def __init__(
        self, names: Sequence[str], node_ids: Sequence[int], *,
        interface: str = "socketcan", channel: Any = "can0",
        bitrate: Optional[int] = p.BITRATE, status_timeout: Optional[float] = None,
        reconnect_delay: float = 0.1, reconnect_max_delay: float = 5.0,
        config_retry: float = 0.1, send_timeout: float = 0.002,
        settings: Optional[Mapping[str, float]] = None,
        bus_kwargs: Optional[Mapping[str, Any]] = None,
        bus_factory: Optional[BusFactory] = None, emulate: bool = False,
        emulator_options: Optional[Mapping[str, Any]] = None,
        emulator_process: bool = False,
        locations: Optional[Sequence[str]] = None,
        state_rates: Optional[Sequence[float]] = None, control_rate: float = 1000.0,
        setpoint_rate: float = p.SETPOINT_RATE, fd: bool = False,
        data_bitrate: Optional[int] = None, group_status: bool = False,
        setup_timeout: Optional[float] = None, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(list(names))
        if status_timeout is None:
            status_timeout = EMULATED_TIMEOUT if emulate else 0.1
        ids, locations, rates = bus_checks.check_arguments(
            self.n, node_ids, interface, locations, state_rates, control_rate, setpoint_rate,
            status_timeout=status_timeout, reconnect_delay=reconnect_delay,
            reconnect_max_delay=reconnect_max_delay, config_retry=config_retry)
        self.fd = bool(fd)
        self.data_bitrate = int(data_bitrate or p.FD_DATA_BITRATE) if self.fd else None
        if group_status and not self.fd:
            raise ConfigurationError("group_status needs an FD bus (fd true)")
        if self.fd and not self.data_bitrate >= (bitrate or p.BITRATE):
            raise ConfigurationError(f"data_bitrate {self.data_bitrate} bit/s is below the "
                                     f"bus's bitrate {bitrate or p.BITRATE} bit/s")
        self.group_status = bool(group_status)
        self.control_rate = float(control_rate)
        self.setpoint_rate = float(setpoint_rate)
        self.locations = locations
        self.status_rates = [p.status_rate(loc, r, control_rate) for loc, r in
                             zip(locations, rates)]
        self.budget = p.bus_budget(
            [p.ActuatorTraffic(k, loc, r) for k, loc, r in
             zip(ids, locations, self.status_rates)], control_rate,
            control_report_hz=1.0 / CONTROL_REPORT_PERIOD, setpoint_rate_hz=setpoint_rate,
            bitrate=float(bitrate or p.BITRATE), fd=self.fd,
            data_bitrate=float(self.data_bitrate or p.FD_DATA_BITRATE),
            group_status=self.group_status)
        bus_checks.check_budget(self.budget, self.n, bitrate, self.data_bitrate if self.fd
                                else None)
        self.node_ids = ids
        self.emulate = bool(emulate)
        self.emulator_process = self.emulate and bool(emulator_process)
        self.interface = ("ipc" if self.emulator_process else "virtual") if self.emulate \
            else interface
        self.channel = (f"tendon_actuator_emulated_{id(self):x}" if self.emulate else channel)
        self.bitrate = bitrate
        self.status_timeout = float(status_timeout)
        self.reconnect_delay = float(reconnect_delay)
        self.reconnect_max_delay = float(reconnect_max_delay)
        self.config_retry = float(config_retry)
        self.send_timeout = float(send_timeout)
        self._bus_kwargs = dict(bus_kwargs or {})
        self._bus_factory = bus_factory or self._make_bus
        self._emulator_options = dict(emulator_options or {})
        self.emulator: Any = None
        self._clock = clock

        base = dict(DEFAULT_SETTINGS)
        if self.emulate:
            base["watchdog_timeout"] = EMULATED_TIMEOUT
        base.update(settings or {})
        if self.fd:
            base["frame_format"] = float(p.FrameFormat.FD_GROUP if self.group_status
                                         else p.FrameFormat.FD)
        wire = self._to_wire(base)
        self._acts = []
        for i, k in enumerate(ids):
            g, slot = p.group_of(k)
            own = dict(wire)
            own.update(self._to_wire({
                "status_period": 1.0 / self.status_rates[i],
                "control_period": CONTROL_REPORT_PERIOD if locations[i] == p.BOARD else 0.0}))
            self._acts.append(BoardLink(i, k, g, slot, own, location=locations[i]))
        self._by_node = {a.node_id: a for a in self._acts}
        self._by_group: Dict[int, List[BoardLink]] = {}
        for a in self._acts:
            self._by_group.setdefault(a.group, []).append(a)
        self._schedule = CommandSchedule(self._acts, self.setpoint_rate, fd=self.fd)
        self._last_poll = -math.inf
        if setup_timeout is None:
            setup_timeout = SETUP_TIMEOUT * (5.0 if self.emulate else 1.0)
        self._machine = LinkMachine(self.status_timeout, self.config_retry, setup_timeout)
        self._read_at: Optional[float] = None
        self._stale_logged = -math.inf

        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._tx_lock = threading.Lock()
        self._bus: Optional[can.BusABC] = None
        self._bus_state = "closed"
        self._bus_stats = BusStats()
        self._outbox: List[p.CanFrame] = []
        self._failure: Optional[str] = None
        self._delay = self.reconnect_delay
        self._next_open = 0.0
        self._next_state_check = 0.0
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._opened = False
        self._closed = False
        n = self.n
        self._load_cell_v = np.full(n, math.nan)
        self._hall_angle = np.full(n, math.nan)
        self._current = np.full(n, math.nan)

    # ------------------------------------------------------------------ lifecycle

    def _make_bus(self) -> can.BusABC:
        if self.emulator_process:
            return self.emulator.bus()
        kwargs = dict(self._bus_kwargs)
        if self.bitrate is not None:
            kwargs.setdefault("bitrate", int(self.bitrate))
        if self.fd:
            kwargs.update(fd=True, data_bitrate=self.data_bitrate)
            if self.interface == "virtual":  # it says what it carries; frames pass anyway
                kwargs.setdefault("protocol", can.CanProtocol.CAN_FD)
        return can.Bus(channel=self.channel, interface=self.interface, ignore_config=True,
                       **kwargs)

    def open(self, thread: bool = True) -> None:
        """Open the bus (BusError if that fails) and start the I/O thread.

        `thread` False: no I/O thread; the caller runs its work with `poll`.
        """
        if self._opened:
            return
        try:
            if self.emulate:
                self._start_emulator()
            bus = self._bus_factory()
        except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
            if self.emulator is not None:
                self.emulator.close()
            raise BusError(f"cannot open CAN interface {self.interface!r} channel "
                           f"{self.channel!r}: {e}") from e
        self._opened = True
        with self._lock:
            self._install(bus, self._clock())
        if thread:
            self._thread = threading.Thread(target=self._run, name="can_backend_io",
                                            daemon=True)
            self._thread.start()

    def _start_emulator(self) -> None:
        if self.emulator_process:
            from .emulator_process import EmulatorProcess
            self.emulator = EmulatorProcess(self.node_ids, fd=self.fd, name=self.channel,
                                            options=self._emulator_options)
        else:
            from .emulator import ActuatorBoardEmulator  # the plant only when emulating
            self.emulator = ActuatorBoardEmulator(self.node_ids, channel=self.channel,
                                                  fd=self.fd, **self._emulator_options)
        self.emulator.start()

    def close(self) -> None:
        """Command zero duty to every board, stop the I/O thread, release the bus."""
        if not self._opened or self._closed:
            self._closed = True
            return
        self._closed = True
        with self._lock:
            off = np.zeros(self.n, dtype=bool)
            frames = self._schedule.frames(np.zeros(self.n), np.zeros(self.n), ~off, off,
                                           self._clock(), lambda a: False, force=True)
        self._send_commands(frames, self._clock())
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._tx_lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            self._shutdown_bus(bus)
        with self._lock:
            self._bus_state = "closed"
            for a in self._acts:
                self._machine.closed(a, self._clock())
        if self.emulator is not None:
            self.emulator.close()

    def __enter__(self) -> "CanBackend":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the seam

    def read(self) -> SensorSample:
        """Copy the latest status of every actuator; never waits for the bus."""
        now = self._clock()
        with self._lock:
            self._tick(now)
            self._read_at = now
            acts = self._acts
            valid = np.array([a.state in HEARD and a.status is not None and not a.latched
                              for a in acts])
            lost = {a.index: a.turns_lost for a in acts if a.turns_lost}
            for a in acts:
                a.turns_lost = ""
            faults = np.array([a.fault_bits for a in acts], dtype=np.uint32)
            terms = None
            if any(a.location == p.BOARD for a in acts):
                terms = {k: np.array([getattr(a.terms, k) if a.terms is not None else 0.0
                                      for a in acts]) for k in ("p", "i", "d", "damping", "ff")}
                # The state of the board's adapted feedforward, 3 until its first CONTROL
                # (ActuatorState.ADAPTATION_UNKNOWN); its estimate does not go over CAN.
                terms["adaptation"] = np.array([a.terms.adaptation if a.terms is not None
                                                else 3 for a in acts], dtype=np.uint8)
            return SensorSample(stamp=now, load_cell_v=self._load_cell_v.copy(),
                                hall_angle=self._hall_angle.copy(),
                                motor_current=self._current.copy(), valid=valid,
                                device_faults=faults,
                                multi_turn_angle=np.array([a.multi_turn for a in acts]),
                                reading_time=np.array([a.last_rx for a in acts]),
                                control_terms=terms, turns_lost=lost or None)

    def write(self, duty: np.ndarray, enable: np.ndarray) -> None:
        """Send the duty of every actuator (host mode); timed-out ones get zero, disabled."""
        self.write_commands(np.zeros(self.n), duty, np.ones(self.n, dtype=bool), enable)

    def write_commands(self, tension: np.ndarray, duty: np.ndarray, duty_mode: np.ndarray,
                       enable: np.ndarray, computed_at: Optional[float] = None) -> None:
        """Send every group its command; actuators not READY get disabled.

        A duty frame every call to a group of host-mode actuators, else a setpoint frame
        when it changed (at most `setpoint_rate` per second) and at least every
        SETPOINT_KEEPALIVE. `computed_at`: when the readings the command was computed
        from were taken (this clock; default: the `read` before this call, if any, else
        now). A frame that would leave
        later than a board's watchdog after that goes disabled (`_send_commands`).
        """
        n = self.n
        tension = np.broadcast_to(np.asarray(tension, dtype=float), (n,))
        duty = np.broadcast_to(np.asarray(duty, dtype=float), (n,))
        duty_mode = np.broadcast_to(np.asarray(duty_mode, dtype=bool), (n,))
        enable = np.broadcast_to(np.asarray(enable, dtype=bool), (n,))
        now = self._clock()
        # A command comes from the readings of the read before it; a caller that writes
        # without reading computed it now.
        at = (computed_at if computed_at is not None else
              self._read_at if self._read_at is not None else now)
        self._read_at = None
        m = self._machine
        with self._lock:
            self._tick(now)
            for a in self._acts:
                i = a.index
                m.commanded(a, not enable[i] or (duty[i] == 0.0 if duty_mode[i]
                                                 else tension[i] == 0.0))
            frames = self._schedule.frames(tension, duty, duty_mode, enable, now,
                                           lambda a: m.may_enable(a, at))
        self._send_commands(frames, at)

    def configure_actuator(self, index: int, settings: Dict[str, float]) -> None:
        """Change board settings of actuator `index` (SI units, keys of DEFAULT_SETTINGS).

        Kept here and sent now if the board is reachable, and again at every connection.
        """
        wire = self._to_wire(settings)
        with self._lock:
            a = self._acts[index]
            changed = [k for k, v in wire.items() if a.settings.get(k) != v]
            a.settings.update(wire)
            if self._bus is not None and changed:
                self._outbox += self._machine.live_change(a, changed, self._clock())

    def clear_faults(self, index: Optional[int] = None, timeout: float = 0.5) -> bool:
        """Ask the board(s) to clear latched device faults; wait for their answer.

        Also releases a comms-timeout latch whose link is up again. Returns True when every
        board addressed answered and reports no fault within `timeout` (s).
        """
        acts = self._acts if index is None else [self._acts[index]]
        deadline = self._clock() + timeout

        def cleared(a: BoardLink) -> bool:
            # The ack's value says no fault is left, and so do the fault and status frames.
            st = a.status
            return (a.clear_acked and a.clear_left == 0 and a.faults == 0
                    and st is not None and not st.flags & p.StatusFlag.FAULT)

        with self._lock:
            for a in acts:
                if a.latched and a.link == LINK_UP:
                    a.latched = False
                a.clear_acked = False
                a.clear_left = -1
            while True:
                # Repeated until answered: one lost CLEAR_FAULTS (or its ack) cannot defeat it.
                for a in acts:
                    if not cleared(a):
                        a.clear_acked = False
                        a.stats.clears_sent += 1
                        self._outbox.append(p.make_config(a.node_id, p.ConfigKey.CLEAR_FAULTS,
                                                          1.0))
                left = deadline - self._clock()
                if left <= 0:
                    return all(cleared(a) for a in acts)
                if self._changed.wait_for(lambda: all(cleared(a) for a in acts),
                                          min(left, CLEAR_RETRY)):
                    return True

    # ------------------------------------------------------------------ reports

    def link_state(self, index: int) -> str:
        """Link state of actuator `index`: 'bus down', 'waiting for status', 'up', 'timeout'."""
        with self._lock:
            return self._acts[index].link

    def link_stats(self, index: int) -> LinkStats:
        """Return a copy of actuator `index`'s link counters."""
        with self._lock:
            return replace(self._acts[index].stats)

    def bus_stats(self) -> BusStats:
        """Return a copy of the bus counters."""
        with self._lock:
            return replace(self._bus_stats)

    @property
    def bus_state(self) -> str:
        """'open', 'reopening' or 'closed'."""
        return self._bus_state

    def board_configured(self, index: int) -> bool:
        """Tell whether actuator `index`'s board acknowledged all its settings."""
        with self._lock:
            return self._acts[index].configured

    def diagnostics(self) -> List[Dict[str, str]]:
        """Per-actuator key/values for /diagnostics: link, counters, device faults."""
        now = self._clock()
        with self._lock:
            return [a.diagnostics(self._bus_stats, f"{self.interface} {self.channel}",
                                  self._bus_state, now) for a in self._acts]

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _to_wire(settings: Mapping[str, float]) -> Dict[int, float]:
        return {int(k): v for k, v in (p.setting_to_wire(name, value)
                                       for name, value in settings.items())}

    def _send(self, frames: Sequence[p.CanFrame]) -> None:
        """Send frames; on a bus error, count it and have the I/O thread reopen the bus."""
        self._send_commands([(f, None) for f in frames], math.inf)

    @property
    def command_max_age(self) -> float:
        """The oldest a command may be when it leaves (s): the shortest board watchdog."""
        key = int(p.ConfigKey.WATCHDOG_TIMEOUT_MS)
        return min(a.settings.get(key, 100.0) for a in self._acts) / 1e3

    def _send_commands(self, frames: Outgoing, computed_at: float) -> None:
        """Send frames; one computed too long ago goes as its disabled stand-in.

        The age is judged just before each ``bus.send``: a host stall anywhere in the
        cycle (between read, compute, write and send) cannot put a command computed
        before it on the bus after it. On a bus error, count it and have the I/O thread
        reopen the bus.
        """
        if not frames:
            return
        stale = 0
        with self._tx_lock:
            bus = self._bus
            if bus is None:
                self._bus_stats.tx_dropped += len(frames)
                return
            max_age = self.command_max_age
            try:
                for f, stand_in in frames:
                    if stand_in is not None and self._clock() - computed_at > max_age:
                        f, stale = stand_in(), stale + 1
                    bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data,
                                         is_extended_id=False, is_fd=f.fd,
                                         bitrate_switch=f.fd), timeout=self.send_timeout)
            except can.CanError as e:
                self._bus_stats.tx_errors += 1
                if self._failure is None:
                    self._failure = f"send failed: {e}"
        if stale:
            now = self._clock()
            with self._lock:
                self._bus_stats.stale_commands += stale
                self._schedule.forget()
            if now - self._stale_logged > 1.0:
                self._stale_logged = now
                _LOG.warning("%d command frame(s) computed %.0f ms before they were due to "
                             "leave (a host stall): sent disabled", stale,
                             (now - computed_at) * 1e3)

    def _install(self, bus: can.BusABC, now: float) -> None:
        """Adopt a freshly opened bus (lock held): every board gets its configuration."""
        with self._tx_lock:
            self._bus = bus
            self._failure = None
        b = self._bus_stats
        if b.opens:
            b.reconnects += 1
        b.opens += 1
        self._bus_state = "open"
        self._next_state_check = now
        for a in self._acts:
            self._outbox += self._machine.bus_opened(a, now)

    def _tick(self, now: float) -> None:
        """Every link's timeouts and retries (lock held).

        A board is timed out by its last frame's receive time against the moment the I/O
        thread last found the socket empty: when this process was stalled (frozen,
        descheduled) the frames that came meanwhile are still in the socket, and a board
        is not timed out for this host's silence. With no bus (failed, not reopened yet)
        no frame can be waiting: the boards time out by the clock.
        """
        heard_until = min(now, self._last_poll) if self._bus is not None else now
        for a in self._acts:
            self._outbox += self._machine.tick(a, now, heard_until)

    def _take_status(self, a: BoardLink, st: p.Status, now: float) -> None:
        self._outbox += self._machine.on_frame(a, st, now)
        i = a.index
        self._load_cell_v[i] = st.load_cell_v
        self._hall_angle[i] = st.hall_angle
        self._current[i] = st.motor_current

    def _drop_bus(self, reason: str, now: float) -> None:
        """Shut the failed bus down and schedule its reopening with back-off."""
        with self._tx_lock:
            bus, self._bus = self._bus, None
            self._failure = None
        if bus is not None:
            self._shutdown_bus(bus)
        _LOG.error("CAN bus %s %s failed (%s); reopening in %.2f s",
                   self.interface, self.channel, reason, self._delay)
        with self._lock:
            self._bus_stats.errors += 1
            self._bus_stats.last_error = reason
            self._bus_state = "reopening"
            self._outbox.clear()
            for a in self._acts:
                self._machine.bus_failed(a, now)
        self._next_open = now + self._delay
        self._delay = min(self._delay * 2.0, self.reconnect_max_delay)

    @staticmethod
    def _shutdown_bus(bus: can.BusABC) -> None:
        try:
            bus.shutdown()
        except (can.CanError, OSError) as e:
            _LOG.warning("CAN bus shutdown failed: %s", e)

    def _run(self) -> None:
        """Run the I/O thread: receive, supervise, configure, reopen."""
        poll = min(0.005, self.status_timeout / 4)
        while not self._stop.is_set():
            now = self._clock()
            if self._bus is None:
                if self._stop.wait(max(self._next_open - now, 0.0)):
                    break
                self._reopen()
                continue
            self.poll(poll)

    def _reopen(self) -> None:
        """Try to open the bus again; on failure, schedule the next try with back-off."""
        try:
            bus = self._bus_factory()
        except (can.CanError, OSError, ValueError) as e:
            now = self._clock()
            _LOG.error("cannot reopen CAN bus: %s; next try in %.2f s", e, self._delay)
            with self._lock:
                self._bus_stats.errors += 1
                self._bus_stats.last_error = f"reopen failed: {e}"
            self._next_open = now + self._delay
            self._delay = min(self._delay * 2.0, self.reconnect_max_delay)
            return
        with self._lock:
            self._install(bus, self._clock())
        _LOG.info("CAN bus %s %s reopened", self.interface, self.channel)

    def poll(self, timeout: float = 0.0) -> None:
        """One round of the I/O thread's work: receive, supervise, (re)configure.

        Waits up to `timeout` (s) for the first frame. The I/O thread calls it in a loop;
        a backend opened with ``thread=False`` is driven by calling it.
        """
        bus = self._bus
        if bus is None:
            return
        try:
            before = self._clock()
            msg = bus.recv(timeout=timeout)
            handled = 0
            while msg is not None:
                busoff = self._handle(msg)
                if busoff:
                    raise can.CanOperationError("bus-off reported by an error frame")
                handled += 1
                before = self._clock()
                msg = bus.recv(timeout=0.0) if handled < 256 else None
            now = self._clock()
            if handled < 256:
                # The socket was empty when the last recv began: every frame that came
                # before that instant has been taken (a late thread does not move it on).
                self._last_poll = before
            if now >= self._next_state_check:
                self._next_state_check = now + 0.05
                if bus.state == can.BusState.ERROR:
                    raise can.CanOperationError("controller reports bus-off")
            with self._lock:
                self._tick(now)
                frames, self._outbox = self._outbox, []
            self._send(frames)
            if self._failure is not None:
                raise can.CanOperationError(self._failure)
        except can.CanError as e:
            self._drop_bus(str(e), self._clock())

    def _handle(self, msg: can.Message) -> bool:
        """Consume one received frame; True if it reports bus-off."""
        now = self._clock()
        with self._lock:
            if msg.is_error_frame:
                self._bus_stats.error_frames += 1
                return bool(msg.arbitration_id & CAN_ERR_BUSOFF)
            found = None if msg.is_extended_id else p.classify(msg.arbitration_id)
            kind = found[0] if found is not None else None
            if kind == p.FrameKind.STATUS_GROUP:
                targets = self._by_group.get(found[1], [])
            elif kind in _FROM_BOARDS and found[1] in self._by_node:
                targets = [self._by_node[found[1]]]
            elif kind is not None and kind not in _FROM_BOARDS:
                self._bus_stats.driver_frames += 1  # ours echoed, or another master's
                return False
            else:
                targets = []
            if not targets:
                self._bus_stats.unknown += 1
                return False
            try:
                if msg.is_fd and not self.fd:
                    raise p.MalformedFrameError("an FD frame on a classic bus")
                frame = p.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                 msg.is_remote_frame)
            except p.MalformedFrameError:
                for a in targets:
                    a.stats.malformed += 1
                return False
            rx = receive_time(msg.timestamp, now, time.time())
            a = targets[0]
            if isinstance(frame, p.StatusGroup):
                for st in frame.statuses:
                    if st is not None and st.node_id in self._by_node:
                        self._take_status(self._by_node[st.node_id], st, rx)
            elif isinstance(frame, p.Status):
                if self.fd and not msg.is_fd and a.configured:
                    a.stats.classic_status += 1  # it should send FD: the budget is off
                self._take_status(a, frame, rx)
            else:
                self._outbox += self._machine.on_frame(a, frame, rx)
                if isinstance(frame, (p.Fault, p.ConfigAck, p.Identity)):
                    self._changed.notify_all()
            self._delay = self.reconnect_delay  # a board talks: the bus works
            return False

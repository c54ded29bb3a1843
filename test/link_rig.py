"""A CanBackend driven step by step against adversarial boards on a python-can virtual bus.

`Rig` owns the clock: the backend runs without its I/O thread (``open(thread=False)``) and
every `Rig.step` sends what the boards have to say, then runs one `CanBackend.poll`. The
boards (`Board`) speak protocol v2 as ``doc/can_protocol.md`` has it, frame by frame, and
can be told to misbehave: reset (with or without their settings restored), lie on a
read-back, change identity, go silent, lose, duplicate, reorder or invent frames. Each
board also keeps what the driver must have done before it may be enabled (identity, every
key read back since it last booted or reappeared), and `Rig.violations` lists every
command frame that broke an invariant of the link.
"""

from __future__ import annotations

import collections
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Dict, List, Set

import can

from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.canbus.can_backend import CanBackend

_channels = itertools.count()
HC = p.HALL_COUNTS


@dataclass
class Board:
    """One adversarial board: its state as a board holds it, and what the driver did."""

    node_id: int
    protocol: int = p.PROTOCOL_VERSION
    conventions: int = p.REQUIRED_CONVENTIONS
    serial: int = 0x5A000000
    restores: bool = False
    """It restores its settings from flash at boot: its STATUS never shows a reset."""
    lie: Dict[int, float] = field(default_factory=dict)
    """Keys whose read-back answers this value instead of the one held."""
    silent: bool = False
    """It sends nothing (unplugged), and answers nothing."""
    deaf: Set[int] = field(default_factory=set)
    """CONFIG keys it never answers (IDENTIFY: a board that never identifies)."""
    refuse: Dict[int, int] = field(default_factory=dict)
    """Keys whose next writes it answers OUT_OF_RANGE: key -> how many more."""
    config: Dict[int, float] = field(default_factory=dict)
    staged: Dict[int, float] = field(default_factory=dict)
    configured: bool = False
    counter: int = 0
    boot_at: float = 0.0
    true_count: int = 5 * HC + 1000
    """The spool's true multi-turn angle (Hall counts)."""
    base: int = 0
    """What the board's own count started from at boot (a whole number of turns)."""
    hall_error: bool = False
    load_cell: int = 9175
    """Its load-cell reading (counts): 0.70 V, 20 N on the sim's nominal load cell."""
    faults: int = 0
    # What the driver has done since the board last booted or reappeared.
    identified: bool = False
    identity_at: float = -math.inf
    unseen_reset: bool = False
    """Its reset shows only in its next HEARTBEAT, if that one's uptime is below the one
    before: verified again from then on."""
    last_uptime: int = 0
    boot_unheard: bool = False
    """It booted since the driver last polled the bus: what it sent is not heard yet."""
    lied: bool = False
    """It answered a read-back with a value it does not hold, since it booted."""
    read: Set[int] = field(default_factory=set)
    booted_identified: bool = False
    booted_read: Set[int] = field(default_factory=set)
    booted_lied: bool = False
    """The same three, since it last booted only (what an unseen reset leaves)."""
    enabled_by: List[float] = field(default_factory=list)

    def boot(self, now: float) -> None:
        """Power on: counters restart, settings lost unless `restores`."""
        if not self.restores:
            self.config = {int(k): v[2] for k, v in p.CONFIG_RANGES.items()}
            self.configured = False
        self.staged = {}
        self.counter = 0
        self.boot_at = now
        self.base = (self.true_count // HC) * HC
        self.faults = 0
        # An IDENTITY it sent this very instant is in flight: it reaches the driver after
        # the boot, and says what the board is now.
        in_flight = self.identity_at == now
        self.forget()
        self.identified = self.booted_identified = in_flight

    def forget(self) -> None:
        """The driver must identify and verify this board again (a lie before is void)."""
        self.identified = self.booted_identified = False
        self.read, self.booted_read = set(), set()
        self.lied = self.booted_lied = False

    @property
    def count(self) -> int:
        """Its own multi-turn angle since boot (Hall counts)."""
        return self.true_count - self.base

    @property
    def genuine(self) -> bool:
        """It speaks protocol 2 with the protocol's sign conventions and tells the truth."""
        return (self.protocol == p.PROTOCOL_VERSION and self.conventions
                == p.REQUIRED_CONVENTIONS and not self.lied)

    def status(self) -> p.CanFrame:
        """Its next STATUS frame."""
        c = self.count
        flags = p.StatusFlag.CONFIGURED if self.configured else 0
        if self.faults:
            flags |= p.StatusFlag.FAULT
        f = p.make_status(self.node_id, self.load_cell, c % HC, 0, int(flags), self.counter,
                          hall_error=self.hall_error, turns=(c // HC) & 0xFF)
        self.counter = (self.counter + 1) % p.STATUS_COUNTER_MODULO
        return f

    def heartbeat(self, now: float) -> p.CanFrame:
        """Its HEARTBEAT frame."""
        state = p.BoardState.READY if self.configured else p.BoardState.UNCONFIGURED
        return p.make_heartbeat(self.node_id, state, 1, 0, int((now - self.boot_at) * 1e3))

    def identity(self) -> p.CanFrame:
        """Its IDENTITY frame."""
        return p.make_identity(self.node_id, self.protocol, 1, 0, self.conventions,
                               self.serial + self.node_id)

    def answer(self, w: p.ConfigWrite, now: float) -> List[p.CanFrame]:
        """Its answer to one CONFIG write, as the document specifies it."""
        node, key = self.node_id, w.key
        if key in self.deaf:
            return []
        if self.refuse.get(key, 0) > 0:
            self.refuse[key] -= 1
            return [p.make_config_ack(node, key, p.ConfigResult.OUT_OF_RANGE,
                                      self.config.get(key, math.nan))]
        if key == p.ConfigKey.IDENTIFY:
            # A check starts again from the identity: what it lied on before is void.
            self.identified = self.booted_identified = True
            self.read, self.booted_read = set(), set()
            self.lied = self.booted_lied = False
            self.identity_at = now
            return [self.identity()]
        if key == p.ConfigKey.COMMIT:
            if w.value == len(self.staged):
                self.config.update(self.staged)
                n = len(self.staged)
                self.staged = {}
                self.configured = True
                # What was read before this commit tells nothing now.
                self.read, self.booted_read = set(), set()
                return [p.make_config_ack(node, key, p.ConfigResult.OK, float(n))]
            n = len(self.staged)
            self.staged = {}
            return [p.make_config_ack(node, key, p.ConfigResult.COMMIT_MISMATCH, float(n))]
        if key == p.ConfigKey.CLEAR_FAULTS:
            self.faults = 0
            return [p.make_config_ack(node, key, p.ConfigResult.OK, 0.0)]
        if key & p.READ_FLAG:
            k = key & ~p.READ_FLAG
            if k not in self.config:
                return [p.make_config_ack(node, key, p.ConfigResult.UNKNOWN_KEY, math.nan)]
            self.read.add(k)
            self.booted_read.add(k)
            lied = self.lie.get(k, self.config[k]) != self.config[k]
            self.lied, self.booted_lied = self.lied or lied, self.booted_lied or lied
            return [p.make_config_ack(node, key, p.ConfigResult.OK,
                                      self.lie.get(k, self.config[k]))]
        if key not in p.CONFIG_RANGES:
            return [p.make_config_ack(node, key, p.ConfigResult.UNKNOWN_KEY, math.nan)]
        self.staged[key] = p.to_float32(w.value)
        return [p.make_config_ack(node, key, p.ConfigResult.OK, w.value)]


class RigBus(can.BusABC):
    """The driver's virtual bus, stamping each board frame with its emission time.

    python-can stamps a frame with the wall clock when it is sent; the rig's clock is its
    own, so each board frame is given the wall time that is as long ago as the rig's
    clock says it was emitted (a frame sent before a stall was received before it).
    """

    def __init__(self, rig: "Rig", channel: str, **kwargs) -> None:
        self.inner = can.Bus(channel=channel, interface="virtual", ignore_config=True,
                             **kwargs)
        self.rig = rig
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        msg = self.inner.recv(timeout=0.0)
        if msg is not None:
            found = p.classify(msg.arbitration_id)
            if found is not None and found[0] not in (p.FrameKind.CONFIG, p.FrameKind.DUTY,
                                                      p.FrameKind.SETPOINT):
                msg.timestamp = time.time() - (self.rig.t - self.rig.emitted.popleft())
        return msg, False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


@dataclass
class Sent:
    """One command frame the driver sent, as the boards saw it."""

    at: float
    computed_at: float
    """When the command's reading was taken (the rig's clock at the last `read`)."""
    node_id: int
    enable: bool
    value: int
    duty_mode: bool


class Rig:
    """A backend on a virtual bus, its boards, and one clock for all of them."""

    def __init__(self, node_ids=(1,), locations=None, status_period: float = 0.005,
                 status_timeout: float = 0.1, bus_class=None, **backend) -> None:
        self.t = 1000.0
        self.channel = f"link_rig_{next(_channels)}"
        self.boards = {k: Board(k) for k in node_ids}
        for b in self.boards.values():
            b.boot(self.t - 10.0)  # running for a while when the driver starts
            b.base = 0  # the driver's angle starts at the board's first count
        n = len(node_ids)
        bus_class = bus_class or RigBus  # the driver's bus: bus_class(rig, channel)
        extra = backend.pop("bus_kwargs", {})
        backend["bus_factory"] = lambda: bus_class(self, self.channel, **extra)
        self.emitted: collections.deque = collections.deque()
        locations = list(locations or ["board"] * n)
        self.backend = CanBackend([f"a{k}" for k in node_ids], list(node_ids),
                                  interface="virtual", channel=self.channel,
                                  status_timeout=status_timeout, locations=locations,
                                  state_rates=[1.0 / status_period] * n,
                                  clock=lambda: self.t, **backend)
        self.keys = set(self.backend._acts[0].settings)
        self.bus = can.Bus(channel=self.channel, interface="virtual", ignore_config=True,
                           receive_own_messages=False)
        self.read_at = -math.inf
        self.sent: List[Sent] = []
        self.violations: List[str] = []
        self.lost: Dict[int, str] = {}
        """Actuator index -> why the backend said its length is lost (since cleared)."""
        self.pending: List[p.CanFrame] = []
        """Frames the boards hold back (a reorder) until the next step."""
        self.backend.open(thread=False)
        self.silent_since: Dict[int, float] = {}

    # ------------------------------------------------------------------ the boards' side

    def emit(self, frame: p.CanFrame) -> None:
        """Put one board frame on the bus."""
        self.emitted.append(self.t)
        self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                  is_extended_id=False))

    def take(self) -> None:
        """Every frame the driver sent: the boards answer and record them."""
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            found = p.classify(msg.arbitration_id)
            if found is None:
                continue
            kind, who = found
            frame = p.decode(msg.arbitration_id, bytes(msg.data))
            if kind == p.FrameKind.CONFIG:
                b = self.boards.get(who)
                if b is not None and not b.silent:
                    for f in b.answer(frame, self.t):
                        self.emit(f)
            elif kind in (p.FrameKind.SETPOINT, p.FrameKind.DUTY):
                self.record(kind, who, frame)

    def record(self, kind, group: int, frame) -> None:
        """Check each slot of one command frame against the invariants of the link."""
        for b in self.boards.values():
            g, slot = p.group_of(b.node_id)
            if g != group:
                continue
            on = bool(frame.enable[slot])
            if kind == p.FrameKind.SETPOINT:
                value, dm = frame.values[slot], bool(frame.duty_mode[slot])
            else:
                value, dm = frame.duty_counts[slot], True
            self.sent.append(Sent(self.t, self.read_at, b.node_id, on, value, dm))
            if not on:
                continue
            if b.boot_unheard:
                pass  # sent before the driver could hear the boot: the board's own concern
            elif not b.genuine:
                self.violations.append(f"t={self.t:.3f}: node {b.node_id} enabled, but it "
                                       f"is not what the driver requires")
            elif not (b.identified and self.keys <= b.read):
                self.violations.append(
                    f"t={self.t:.3f}: node {b.node_id} enabled before it was verified "
                    f"(identified {b.identified}, keys not read back "
                    f"{sorted(self.keys - b.read)})")
            age = self.t - self.read_at
            if age > self.max_age(b):
                self.violations.append(f"t={self.t:.3f}: node {b.node_id} enabled by a "
                                       f"command computed {age * 1e3:.0f} ms before")

    def max_age(self, b: Board) -> float:
        """The oldest a command may be when it reaches board `b` (s): its watchdog."""
        return b.config.get(int(p.ConfigKey.WATCHDOG_TIMEOUT_MS), 100.0) / 1e3

    def step(self, dt: float = 0.001, status: bool = True, heartbeat: bool = False) -> None:
        """Advance `dt`; every board that talks sends a STATUS (and a HEARTBEAT); poll."""
        self.t += dt
        self.take()
        for f in self.pending:
            self.emit(f)
        self.pending = []
        for b in self.boards.values():
            if b.silent:
                continue
            if heartbeat:
                uptime = int((self.t - b.boot_at) * 1e3)
                self.emit(b.heartbeat(self.t))
                if b.unseen_reset and uptime < b.last_uptime:  # it shows the reset:
                    # what was verified before the boot is void, not what came after it
                    b.identified, b.read = b.booted_identified, set(b.booted_read)
                    b.lied = b.booted_lied
                b.unseen_reset, b.last_uptime = False, uptime
            if status:
                self.emit(b.status())
        self.backend.poll()
        for b in self.boards.values():
            b.boot_unheard = False
        self.take()

    def silence(self, node_id: int, silent: bool = True) -> None:
        """Mute or unmute one board; back after a silence, it has reappeared."""
        b = self.boards[node_id]
        if silent and not b.silent:
            self.silent_since[node_id] = self.t
        elif not silent and b.silent:
            if self.t - self.silent_since.pop(node_id, self.t) > self.backend.status_timeout:
                b.forget()
        b.silent = silent

    def reset(self, node_id: int, announce: bool = True) -> None:
        """Board `node_id` reboots now; `announce`: its IDENTITY at boot is not lost.

        A board that restores its settings and whose IDENTITY at boot is lost drives on
        the settings it restored, those the driver verified, until a HEARTBEAT shows the
        reset (its uptime below the one before): nothing else can (``doc/can_protocol.md``,
        the driver's side).
        """
        b = self.boards[node_id]
        b.boot_unheard = True
        if b.restores and not announce:
            kept = (b.identified, set(b.read), b.lied)
            b.boot(self.t)
            b.identified, b.read, b.lied = kept
            b.unseen_reset = True
            return
        b.boot(self.t)
        if announce and not b.silent:
            self.emit(b.identity())
            b.identified = True

    # ------------------------------------------------------------------ the driver's side

    def cycle(self, tension: float = 100.0, enable: bool = True, duty_mode: bool = False,
              duty: float = 0.2, stall_after_read: float = 0.0) -> None:
        """One control cycle: read, (stall), write; then the boards take the frames."""
        be = self.backend
        self.read()
        self.read_at = self.t
        self.t += stall_after_read
        n = be.n
        be.write_commands([tension] * n, [duty] * n, [duty_mode] * n, [enable] * n)
        self.take()

    def run(self, seconds: float, enable: bool = True, **kw) -> None:
        """Run cycles of 1 ms, STATUS every ms and HEARTBEAT every 100 ms, for `seconds`."""
        for k in range(int(round(seconds * 1000))):
            self.step(heartbeat=k % 100 == 0)
            self.cycle(enable=enable, **kw)

    def read(self):
        """The backend's reading; the lengths it says are lost are kept in `lost`."""
        s = self.backend.read()
        self.lost.update(s.turns_lost or {})
        return s

    def enabled(self, node_id: int, since: float = -math.inf) -> bool:
        """Whether any command since `since` enabled board `node_id`."""
        return any(s.enable for s in self.sent if s.node_id == node_id and s.at >= since)

    def length(self, index: int = 0) -> float:
        """The backend's multi-turn angle of actuator `index`, in Hall counts."""
        return float(self.read().multi_turn_angle[index]) / p.HALL_RAD_PER_COUNT

    def true_length(self, node_id: int) -> float:
        """The true angle, in the counts the driver reports (from its first reading)."""
        return float(self.boards[node_id].true_count)

    def close(self) -> None:
        """Close the backend and the boards' bus."""
        self.backend.close()
        self.bus.shutdown()

"""Several CAN buses behind one backend: one `CanBackend` per bus, one seam for the loop.

Each bus keeps its own I/O thread, status timeouts, reconnection with back-off and bus
budget, exactly as a single `CanBackend` does; this class only routes the actuators'
arrays to the bus each one is on, in the node's configuration order. A bus that fails
(unplugged, bus-off, silent) therefore times out only its own boards: their readings turn
invalid with ``COMMS_TIMEOUT_BIT`` set and their duty is forced to zero by their own
backend, while the other buses' actuators keep their readings and their commands.

A bus that cannot be opened at all when the node configures is treated as one that failed
later: its actuators read invalid with ``COMMS_TIMEOUT_BIT`` (the loop latches the comms
fault), their diagnostics say which bus and why (``comms fault``), the bus's own status is
ERROR, and it is tried again with the back-off of a failed bus (``reconnect_delay``,
doubling up to ``reconnect_max_delay``) until it opens; the other buses run meanwhile. When
*no* bus can be opened, `open` raises one `BusError` naming each bus and its error, so
configure fails as it does for a single bus.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import math
import threading
import time
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from ..core.errors import BusError, ConfigurationError
from ..runtime.backend import COMMS_TIMEOUT_BIT, Backend, SensorSample
from .can_backend import CanBackend
from .link import LINK_UP

_LOG = logging.getLogger(__name__)

_TERMS = ("p", "i", "d", "damping", "ff")


@dataclass
class UnopenedBus:
    """A bus that could not be opened at configure, while it is retried."""

    error: str
    """Why its latest attempt failed (the BusError's text)."""
    delay: float
    """The wait before the next attempt after that one (s)."""
    next_try: float
    """When the next attempt is due (time.monotonic())."""
    attempts: int = 1

    def reason(self, bus: str) -> str:
        """What its actuators' comms fault is due to: the bus and its error."""
        return f"bus {bus!r} not open: {self.error}"


class MultiBusBackend(Backend):
    """Actuators spread over several CAN buses, each driven by its own `CanBackend`.

    :param names: every actuator's name, in the node's configuration order.
    :param buses: bus name -> its backend, whose ``names`` are the actuators on that bus
        in configuration order; together they hold every one of `names` exactly once.
    """

    simulated = False
    board_control = True

    def __init__(self, names: Sequence[str], buses: Mapping[str, CanBackend]) -> None:
        super().__init__(list(names))
        if not buses:
            raise ConfigurationError("a multi-bus backend needs at least one bus")
        self.buses: Dict[str, CanBackend] = dict(buses)
        where: Dict[str, tuple] = {}
        for bus, be in self.buses.items():
            for local, a in enumerate(be.names):
                if a in where:
                    raise ConfigurationError(f"actuator {a!r} is on two buses: "
                                             f"{where[a][0]!r} and {bus!r}")
                where[a] = (bus, local)
        missing = [a for a in self.names if a not in where]
        extra = sorted(set(where) - set(self.names))
        if missing or extra:
            raise ConfigurationError(f"the buses' actuators differ from the node's: "
                                     f"missing {missing}, unknown {extra}")
        #: (bus name, index on that bus) of each actuator.
        self.place = [where[a] for a in self.names]
        #: Bus name -> the node-order indices of its actuators.
        self.indices = {bus: np.array([self.names.index(a) for a in be.names], dtype=int)
                        for bus, be in self.buses.items()}
        self._opened: List[str] = []
        self._lock = threading.Lock()
        self._unopened: Dict[str, UnopenedBus] = {}
        """The buses that could not open at `open`, while they are retried."""
        self._stop = threading.Event()
        self._retry_thread: Optional[threading.Thread] = None

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Open every bus; the ones that cannot open are retried, unless none could.

        A bus whose open fails has its actuators faulted (comms timeout, see the module
        docstring) and is tried again by a thread of this backend with the reconnect
        back-off of its own `CanBackend`. If every bus fails, nothing stays open and one
        BusError names each bus and its error.
        """
        now = time.monotonic()
        failed: Dict[str, UnopenedBus] = {}
        for bus, be in self.buses.items():
            try:
                be.open()
            except BusError as e:
                failed[bus] = UnopenedBus(str(e), min(be.reconnect_delay * 2.0,
                                                      be.reconnect_max_delay),
                                          now + be.reconnect_delay)
                continue
            self._opened.append(bus)
        if failed and not self._opened:
            raise BusError("no CAN bus could be opened: " + "; ".join(
                f"bus {bus!r}: {u.error}" for bus, u in failed.items()))
        for bus, u in failed.items():
            be = self.buses[bus]
            _LOG.error("%s; its actuators (%s) are faulted (comms timeout), the other buses "
                       "run; next try in %.2f s", u.reason(bus), ", ".join(be.names),
                       be.reconnect_delay)
        with self._lock:
            self._unopened = failed
        if failed:
            self._stop.clear()
            self._retry_thread = threading.Thread(target=self._retry, name="multibus_open",
                                                  daemon=True)
            self._retry_thread.start()

    def _retry(self) -> None:
        """Try the unopened buses again, each on its own back-off, until all are open."""
        while True:
            with self._lock:
                if not self._unopened:
                    return
                due = min(u.next_try for u in self._unopened.values())
            if self._stop.wait(max(due - time.monotonic(), 0.0)):
                return
            with self._lock:
                waiting = [b for b, u in self._unopened.items()
                           if u.next_try <= time.monotonic()]
            for bus in waiting:
                be = self.buses[bus]
                try:
                    be.open()
                except BusError as e:
                    with self._lock:
                        u = self._unopened.get(bus)
                        if u is None:  # closed meanwhile
                            return
                        u.error, u.attempts = str(e), u.attempts + 1
                        u.next_try = time.monotonic() + u.delay
                        _LOG.error("%s; next try in %.2f s", u.reason(bus), u.delay)
                        u.delay = min(u.delay * 2.0, be.reconnect_max_delay)
                    continue
                with self._lock:
                    u = self._unopened.pop(bus, None)
                    if u is not None:  # else closed meanwhile: not one of the open buses
                        self._opened.append(bus)
                if u is None:  # closed meanwhile: close what this opened
                    be.close()
                    return
                _LOG.info("bus %r opened after %d failed attempts; its actuators' comms fault "
                          "stays latched until clear_fault", bus, u.attempts)

    def unopened(self) -> Dict[str, str]:
        """Bus name -> why it is not open, for each bus that has not opened since `open`."""
        with self._lock:
            return {bus: u.error for bus, u in self._unopened.items()}

    def close(self) -> None:
        """Zero duty on every bus and release them all, even if one fails to close."""
        self._stop.set()
        if self._retry_thread is not None:
            self._retry_thread.join(timeout=5.0)
            self._retry_thread = None
        with self._lock:
            opened, self._opened = list(self._opened), []
            self._unopened = {}
        for bus in opened:
            try:
                self.buses[bus].close()
            except Exception as e:  # noqa: BLE001 - one bus must not keep the others powered
                _LOG.error("closing CAN bus %r failed: %s", bus, e)

    # ------------------------------------------------------------------ the seam

    def read(self) -> SensorSample:
        """Every bus's latest reading, gathered into node order; never waits for a bus."""
        n = self.n
        out = SensorSample(stamp=-math.inf, load_cell_v=np.full(n, math.nan),
                           hall_angle=np.full(n, math.nan),
                           motor_current=np.full(n, math.nan),
                           valid=np.zeros(n, dtype=bool),
                           device_faults=np.zeros(n, dtype=np.uint32),
                           multi_turn_angle=np.full(n, math.nan),
                           reading_time=np.full(n, -math.inf))
        terms: Optional[Dict[str, np.ndarray]] = None
        lost: Dict[int, str] = {}
        with self._lock:
            unopened = set(self._unopened)
        for bus, be in self.buses.items():
            idx = self.indices[bus]
            if bus in unopened:  # never opened: nothing read, the link is lost
                out.device_faults[idx] = COMMS_TIMEOUT_BIT
                continue
            s = be.read()
            out.stamp = max(out.stamp, s.stamp)
            for field in ("load_cell_v", "hall_angle", "motor_current", "valid",
                          "device_faults", "multi_turn_angle", "reading_time"):
                getattr(out, field)[idx] = getattr(s, field)
            for local, why in (s.turns_lost or {}).items():
                lost[int(idx[local])] = why
            if s.control_terms is not None:
                if terms is None:
                    terms = {k: np.zeros(n) for k in _TERMS}
                    terms["adaptation"] = np.full(n, 3, dtype=np.uint8)  # not reported
                for k in _TERMS:
                    terms[k][idx] = s.control_terms[k]
                if "adaptation" in s.control_terms:
                    terms["adaptation"][idx] = s.control_terms["adaptation"]
        out.control_terms = terms
        out.turns_lost = lost or None
        return out

    def write(self, duty: np.ndarray, enable: np.ndarray) -> None:
        """Send every bus its actuators' duty (host mode)."""
        n = self.n
        self.write_commands(np.zeros(n), duty, np.ones(n, dtype=bool), enable)

    def write_commands(self, tension: np.ndarray, duty: np.ndarray, duty_mode: np.ndarray,
                       enable: np.ndarray) -> None:
        """Send every bus the commands of its actuators, bus by bus."""
        n = self.n
        arrays = [np.broadcast_to(np.asarray(x), (n,)) for x in
                  (tension, duty, duty_mode, enable)]
        with self._lock:
            unopened = set(self._unopened)
        for bus, be in self.buses.items():
            if bus in unopened:  # nothing to send on: its actuators are faulted
                continue
            idx = self.indices[bus]
            be.write_commands(*(x[idx] for x in arrays))

    def configure_actuator(self, index: int, settings: Dict[str, float]) -> None:
        bus, local = self.place[index]
        self.buses[bus].configure_actuator(local, settings)

    def clear_faults(self, index: Optional[int] = None, timeout: float = 0.5) -> bool:
        """Clear one actuator's faults on its bus, or every bus's (None)."""
        unopened = self.unopened()
        if index is not None:
            bus, local = self.place[index]
            return bus not in unopened and self.buses[bus].clear_faults(local, timeout)
        return all([be.clear_faults(None, timeout) if bus not in unopened else False
                    for bus, be in self.buses.items()])

    # ------------------------------------------------------------------ reports

    def bus_of(self, index: int) -> CanBackend:
        """The backend of actuator `index`'s bus."""
        return self.buses[self.place[index][0]]

    def link_state(self, index: int) -> str:
        bus, local = self.place[index]
        return self.buses[bus].link_state(local)

    def diagnostics(self) -> List[Dict[str, str]]:
        """Per-actuator key/values, each with the name of its bus.

        An actuator on a bus that has not opened also has ``comms fault``: the bus and
        its error (the node shows it in the actuator's message).
        """
        with self._lock:
            unopened = {bus: (u.reason(bus), u.error) for bus, u in self._unopened.items()}
        per_bus = {bus: be.diagnostics() for bus, be in self.buses.items()}
        out = []
        for bus, local in self.place:
            d = dict(per_bus[bus][local], **{"can bus name": bus})
            if bus in unopened:
                d.update({"can bus": "not opened", "last bus error": unopened[bus][1],
                          "comms fault": unopened[bus][0]})
            out.append(d)
        return out

    def bus_diagnostics(self) -> List[Dict[str, str]]:
        """One entry per bus: level, message, and its load, counters and state."""
        with self._lock:
            unopened = {bus: UnopenedBus(**vars(u)) for bus, u in self._unopened.items()}
        return [bus_report(bus, be, unopened.get(bus)) for bus, be in self.buses.items()]


def bus_report(name: str, be: CanBackend,
               unopened: Optional[UnopenedBus] = None) -> Dict[str, str]:
    """One bus's /diagnostics entry: 'level' (ok, warn, error), 'message', then values.

    `unopened`: the bus has not opened since configure (ERROR, with its latest error).
    """
    s = be.bus_stats()
    links = [be.link_state(i) for i in range(be.n)]
    up = sum(link == LINK_UP for link in links)
    state = be.bus_state
    if unopened is not None:
        state = "not opened"
        level, message = "error", f"bus not opened: {unopened.error}"
        s.errors, s.last_error = unopened.attempts, unopened.error
    elif state != "open":
        level, message = "error", f"bus {state}" + (f": {s.last_error}" if s.last_error else "")
    elif up < be.n:
        level, message = "error" if up == 0 else "warn", f"{up} of {be.n} boards up"
    else:
        level, message = "ok", f"open, {be.n} boards up"
    f = be.budget.frames_per_s
    return {
        "level": level, "message": message,
        "bus": name,
        "can interface": f"{be.interface} {be.channel}",
        "bit rate (bit/s)": str(be.bitrate or ""),
        "frame format": (f"CAN FD, data {be.data_bitrate} bit/s" if be.fd
                         else "classic CAN"),
        "state": state,
        "actuators": " ".join(be.names),
        "boards up": str(up),
        "worst-case load (%)": f"{be.budget.load * 100:.1f}",
        "worst-case frames/s": f"{be.budget.total_frames_per_s:.0f}",
        "worst-case status frames/s": f"{f.get('status', 0.0):.0f}",
        "opens": str(s.opens), "reconnects": str(s.reconnects),
        "bus errors": str(s.errors), "error frames": str(s.error_frames),
        "tx errors": str(s.tx_errors), "tx dropped": str(s.tx_dropped),
        "unknown frames": str(s.unknown), "last bus error": s.last_error,
    }

"""Several CAN buses behind one backend: one `CanBackend` per bus, one seam for the loop.

Each bus keeps its own I/O thread, status timeouts, reconnection with back-off and bus
budget, exactly as a single `CanBackend` does; this class only routes the actuators'
arrays to the bus each one is on, in the node's configuration order. A bus that fails
(unplugged, bus-off, silent) therefore times out only its own boards: their readings turn
invalid with ``COMMS_TIMEOUT_BIT`` set and their duty is forced to zero by their own
backend, while the other buses' actuators keep their readings and their commands.
"""

from __future__ import annotations

import logging
import math
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from ..core.errors import BusError, ConfigurationError
from ..runtime.backend import Backend, SensorSample
from .can_backend import CanBackend
from .link import LINK_UP

_LOG = logging.getLogger(__name__)

_TERMS = ("p", "i", "d", "damping", "ff")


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

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Open every bus; if one cannot open, close those opened and raise its BusError."""
        for bus, be in self.buses.items():
            try:
                be.open()
            except BusError as e:
                self.close()
                raise BusError(f"bus {bus!r}: {e}") from e
            self._opened.append(bus)

    def close(self) -> None:
        """Zero duty on every bus and release them all, even if one fails to close."""
        for bus in list(self._opened) or list(self.buses):
            try:
                self.buses[bus].close()
            except Exception as e:  # noqa: BLE001 - one bus must not keep the others powered
                _LOG.error("closing CAN bus %r failed: %s", bus, e)
        self._opened = []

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
        for bus, be in self.buses.items():
            idx = self.indices[bus]
            s = be.read()
            out.stamp = max(out.stamp, s.stamp)
            for field in ("load_cell_v", "hall_angle", "motor_current", "valid",
                          "device_faults", "multi_turn_angle", "reading_time"):
                getattr(out, field)[idx] = getattr(s, field)
            if s.control_terms is not None:
                if terms is None:
                    terms = {k: np.zeros(n) for k in _TERMS}
                for k in _TERMS:
                    terms[k][idx] = s.control_terms[k]
        out.control_terms = terms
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
        for bus, be in self.buses.items():
            idx = self.indices[bus]
            be.write_commands(*(x[idx] for x in arrays))

    def configure_actuator(self, index: int, settings: Dict[str, float]) -> None:
        bus, local = self.place[index]
        self.buses[bus].configure_actuator(local, settings)

    def clear_faults(self, index: Optional[int] = None, timeout: float = 0.5) -> bool:
        """Clear one actuator's faults on its bus, or every bus's (None)."""
        if index is not None:
            bus, local = self.place[index]
            return self.buses[bus].clear_faults(local, timeout)
        return all([be.clear_faults(None, timeout) for be in self.buses.values()])

    # ------------------------------------------------------------------ reports

    def bus_of(self, index: int) -> CanBackend:
        """The backend of actuator `index`'s bus."""
        return self.buses[self.place[index][0]]

    def link_state(self, index: int) -> str:
        bus, local = self.place[index]
        return self.buses[bus].link_state(local)

    def diagnostics(self) -> List[Dict[str, str]]:
        """Per-actuator key/values, each with the name of its bus."""
        per_bus = {bus: be.diagnostics() for bus, be in self.buses.items()}
        return [dict(per_bus[bus][local], **{"can bus name": bus})
                for bus, local in self.place]

    def bus_diagnostics(self) -> List[Dict[str, str]]:
        """One entry per bus: level, message, and its load, counters and state."""
        return [bus_report(bus, be) for bus, be in self.buses.items()]


def bus_report(name: str, be: CanBackend) -> Dict[str, str]:
    """One bus's /diagnostics entry: 'level' (ok, warn, error), 'message', then values."""
    s = be.bus_stats()
    links = [be.link_state(i) for i in range(be.n)]
    up = sum(link == LINK_UP for link in links)
    state = be.bus_state
    if state != "open":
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

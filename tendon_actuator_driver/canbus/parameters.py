"""The CAN backend's node parameters, and the backend built from their values.

Declared by the `driver` executable; plain data and a builder, no rclpy.

One bus (today's default): ``can.interface``, ``can.channel``, ``can.bitrate``. Several:
list them once in ``can.buses`` (``[arm, hand]``), give each ``can.<bus>.interface``,
``.channel``, ``.bitrate`` and, for a CAN FD bus, ``.fd``, ``.data_bitrate`` and
``.fd_status`` (`BUS_KEYS`; the ``can.*`` bus is classic), and put each actuator on one with
``<actuator>.bus``; an actuator whose ``bus`` is empty is on the ``can.*`` bus. The other
``can.*`` parameters (emulate, timeouts, back-off) apply to every bus.
"""

from __future__ import annotations

import re
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Union

from . import protocol as p
from ..runtime.params import ParamSpec
from ..core.errors import ConfigurationError
from .can_backend import CanBackend, DEFAULT_SETTINGS
from .multibus import MultiBusBackend


BUS_PARAMETERS = (
    ParamSpec("can.interface", "socketcan",
              "python-can interface: socketcan, pcan, slcan, gs_usb, virtual, ..."),
    ParamSpec("can.channel", "can0",
              "interface channel: can0, PCAN_USBBUS1, /dev/ttyACM0, ..."),
    ParamSpec("can.bitrate", p.BITRATE,
              "bus bit rate (bit/s); socketcan takes it from 'ip link' instead",
              10_000, 1_000_000),
    ParamSpec("can.emulate", False,
              "emulate the boards (a process per bus beside the node): no hardware needed"),
    ParamSpec("can.status_timeout", 0.0,
              "board status older than this latches a comms fault (s); "
              "0: 0.1, or 0.5 when emulating", 0.0, 10.0),
    ParamSpec("can.reconnect_delay", 0.1,
              "first wait before reopening a failed bus (s)", 0.001, 10.0),
    ParamSpec("can.reconnect_max_delay", 5.0,
              "longest wait between attempts to reopen the bus (s)", 0.001, 60.0),
)
"""Bus-wide parameters, all read-only once the node is configured."""

ACTUATOR_PARAMETERS = (
    ParamSpec("node_id", 0, "CAN node id of this actuator's board (1..63); "
              "0: its position in 'actuators' plus one", 0, p.MAX_NODE_ID),
    ParamSpec("board_watchdog_timeout", 0.0,
              "the board cuts the motor when duty commands stop this long (s), 0.002 to 1; "
              "0: 0.1, or 0.5 when emulating", 0.0, 1.0),
    ParamSpec("board_current_limit", DEFAULT_SETTINGS["current_limit"],
              "the board latches OVERCURRENT above this motor current (A)",
              *p.CONFIG_RANGES[p.ConfigKey.CURRENT_LIMIT_A][:2]),
    ParamSpec("bus", "", "the CAN bus of this actuator's board, one of can.buses; "
              "'': the can.* bus"),
)
"""Per-actuator parameters, declared as ``<actuator>.<name>``. The board also enforces
the node's ``<actuator>.max_duty`` as its duty limit."""


BUSES_PARAMETER = "can.buses"
"""The node's named buses (a list of strings; unset or empty: only the ``can.*`` bus)."""
BUSES_DESCRIPTION = ("names of the node's CAN buses, each set by can.<bus>.interface, "
                     ".channel, .bitrate (.fd, .data_bitrate, .fd_status for CAN FD); an "
                     "actuator picks one with <actuator>.bus")

FD_STATUS = ("board", "group")
"""Values of ``can.<bus>.fd_status``."""

BUS_KEYS = (
    ParamSpec("interface", "socketcan", "python-can interface of this bus"),
    ParamSpec("channel", "can0", "interface channel of this bus"),
    ParamSpec("bitrate", p.BITRATE, "bit rate of this bus (bit/s)", 10_000, 1_000_000),
    ParamSpec("fd", False, "CAN FD on this bus: every board on it FD-capable "
              "(doc/can_protocol.md, CAN FD)"),
    ParamSpec("data_bitrate", p.FD_DATA_BITRATE, "data-phase bit rate of this FD bus (bit/s); "
              "ignored on a classic bus", 1_000_000, 8_000_000),
    ParamSpec("fd_status", FD_STATUS[0], "how the boards of this FD bus report: 'board' (a "
              "STATUS frame each) or 'group' (one STATUS_GROUP per four: boards driving four)"),
)
"""Per-bus parameters, declared as ``can.<bus>.<name>`` for each of ``can.buses``."""

DEFAULT_BUS = ""
"""The ``<actuator>.bus`` of an actuator on the ``can.*`` bus."""

_BUS_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


WATCHDOG_MIN = p.CONFIG_RANGES[p.ConfigKey.WATCHDOG_TIMEOUT_MS][0] / 1e3
"""The shortest board watchdog (s) a board takes; ``board_watchdog_timeout`` 0: default."""


def check_parameters(names: Sequence[str], get: Callable[[str], Any],
                     buses: Sequence[str] = ()) -> None:
    """Raise ConfigurationError for values configure would refuse: said at start-up.

    Builds the unopened backend (`from_parameters`) and drops it: node ids distinct on each
    bus, each bus's budget, every board setting within what the board takes. Nothing is
    opened. The driver calls it once every parameter is declared, so that such an error
    exits 2 with one line rather than failing configure (exit 1).
    """
    from_parameters(names, get, buses)


def check_bus_names(buses: Sequence[str]) -> List[str]:
    """The bus names of ``can.buses``, or ConfigurationError saying what is wrong."""
    buses = [str(b) for b in buses]
    reserved = {s.name.split(".", 1)[1] for s in BUS_PARAMETERS}
    for b in buses:
        if not _BUS_NAME.match(b):
            raise ConfigurationError(f"can.buses: bus name {b!r} must be a letter then "
                                     "letters, digits or '_' (it names parameters)")
        if b in reserved:
            raise ConfigurationError(f"can.buses: bus name {b!r} is a can.* parameter; "
                                     "choose another")
    if len(set(buses)) != len(buses):
        raise ConfigurationError(f"can.buses: names must be distinct, got {buses}")
    return buses


def bus_parameter_names(buses: Sequence[str]) -> List[str]:
    """The ``can.<bus>.<key>`` parameters of `buses`."""
    return [f"can.{b}.{s.name}" for b in buses for s in BUS_KEYS]


def from_parameters(names: Sequence[str], get: Callable[[str], Any],
                    buses: Sequence[str] = (),
                    per_bus: Optional[Mapping[str, Mapping[str, Any]]] = None,
                    **extra: Any) -> Union[CanBackend, MultiBusBackend]:
    """Build an unopened backend from a node's parameter values.

    Every actuator on the ``can.*`` bus (no `buses`, or every ``<actuator>.bus`` empty):
    one `CanBackend`, as before. Else a `MultiBusBackend` of one `CanBackend` per bus in
    use, each checked against its own bus budget. `buses` are the names of
    ``can.buses``; `per_bus` are further keyword arguments for one bus's backend (by bus
    name, ``""`` for the ``can.*`` bus), as `extra` are for all of them.
    """
    buses = check_bus_names(buses)
    on = [str(get(f"{a}.bus")) for a in names]
    for a, b in zip(names, on):
        if b != DEFAULT_BUS and b not in buses:
            known = ", ".join(buses) if buses else "none: can.buses is empty"
            raise ConfigurationError(f"actuator {a!r}: bus {b!r} is not one of can.buses "
                                     f"({known})")
    ids = [int(get(f"{a}.node_id")) or i + 1 for i, a in enumerate(names)]
    first: Dict[tuple, str] = {}
    for a, b, k in zip(names, on, ids):
        other = first.setdefault((b, k), a)
        if other != a:
            raise ConfigurationError(
                f"parameters '{other}.node_id' and '{a}.node_id': both actuators are board "
                f"{k} on bus {b or 'can'!r} (0 stands for the position in 'actuators' plus "
                "one); node ids must be distinct on a bus")
    per_bus = dict(per_bus or {})
    if all(b == DEFAULT_BUS for b in on):
        return _one_bus(list(names), ids, get, None, **dict(extra, **per_bus.get("", {})))
    parts: Dict[str, CanBackend] = {}
    for b in [DEFAULT_BUS] + buses:
        mine = [i for i, x in enumerate(on) if x == b]
        if not mine:
            continue
        try:
            parts[b or "can"] = _one_bus([names[i] for i in mine], [ids[i] for i in mine],
                                         get, b or None, **dict(extra, **per_bus.get(b, {})))
        except ConfigurationError as e:
            raise ConfigurationError(f"bus {b or 'can'!r}: {e}") from None
    return MultiBusBackend(names, parts)


def _one_bus(names: List[str], ids: List[int], get: Callable[[str], Any],
             bus: Optional[str], **extra: Any) -> CanBackend:
    """One bus's backend: ``can.<bus>.*`` (``can.*`` when `bus` is None) for its link."""
    key = (lambda k: f"can.{k}") if bus is None else (lambda k: f"can.{bus}.{k}")
    fd = {}
    if bus is not None and bool(get(key("fd"))):
        how = str(get(key("fd_status")))
        if how not in FD_STATUS:
            raise ConfigurationError(f"{key('fd_status')} must be one of "
                                     f"{', '.join(FD_STATUS)}, got {how!r}")
        fd = dict(fd=True, data_bitrate=int(get(key("data_bitrate"))),
                  group_status=how == "group")
    return from_parameters_one(names, ids, get, interface=str(get(key("interface"))),
                               channel=get(key("channel")),
                               bitrate=int(get(key("bitrate"))), **fd, **extra)


def from_parameters_one(names: Sequence[str], ids: Sequence[int], get: Callable[[str], Any],
                        *, interface: str, channel: Any, bitrate: int,
                        **extra: Any) -> CanBackend:
    """Build an unopened CanBackend from a node's parameter values.

    `get(name)` returns the value of a parameter of `BUS_PARAMETERS`, of ``control_rate``,
    or of ``<actuator>.<name>`` for `ACTUATOR_PARAMETERS` and ``<actuator>.max_duty``,
    ``.control_location`` and ``.state_rate``; this
    keeps rclpy out of this module (pass ``lambda n: node.get_parameter(n).value``).
    `extra` are further `CanBackend` keyword arguments that no parameter sets
    (``emulator_options``, ``bus_factory``), for tools and tests.
    """
    emulate = bool(get("can.emulate"))
    timeout = float(get("can.status_timeout")) or None
    be = CanBackend(names, ids, interface=interface, channel=channel, bitrate=bitrate,
                    status_timeout=timeout, reconnect_delay=float(get("can.reconnect_delay")),
                    reconnect_max_delay=float(get("can.reconnect_max_delay")),
                    emulate=emulate, locations=[str(get(f"{a}.control_location"))
                                                for a in names],
                    state_rates=[float(get(f"{a}.state_rate")) for a in names],
                    control_rate=float(get("control_rate")), **extra)
    for i, a in enumerate(names):
        settings = {"current_limit": float(get(f"{a}.board_current_limit")),
                    "duty_limit": min(abs(float(get(f"{a}.max_duty"))), 1.0)}
        watchdog = float(get(f"{a}.board_watchdog_timeout"))
        if 0.0 < watchdog < WATCHDOG_MIN:
            raise ConfigurationError(
                f"parameter '{a}.board_watchdog_timeout' = {watchdog} is out of range: "
                f"allowed 0 (the default) or {WATCHDOG_MIN} to 1.0, what the board takes")
        if watchdog > 0.0:
            settings["watchdog_timeout"] = watchdog
        be.configure_actuator(i, settings)
    return be

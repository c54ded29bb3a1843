"""The CAN backend's node parameters, and the backend built from their values.

Declared by the `driver` executable; plain data and a builder, no rclpy.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from . import protocol as p
from ..runtime.params import ParamSpec
from .can_backend import CanBackend, DEFAULT_SETTINGS


BUS_PARAMETERS = (
    ParamSpec("can.interface", "socketcan",
              "python-can interface: socketcan, pcan, slcan, gs_usb, virtual, ..."),
    ParamSpec("can.channel", "can0",
              "interface channel: can0, PCAN_USBBUS1, /dev/ttyACM0, ..."),
    ParamSpec("can.bitrate", p.BITRATE,
              "bus bit rate (bit/s); socketcan takes it from 'ip link' instead",
              10_000, 1_000_000),
    ParamSpec("can.emulate", False,
              "emulate the boards on a private virtual bus: no hardware needed"),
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
              "the board cuts the motor when duty commands stop this long (s); "
              "0: 0.1, or 0.5 when emulating", 0.0, 1.0),
    ParamSpec("board_current_limit", DEFAULT_SETTINGS["current_limit"],
              "the board latches OVERCURRENT above this motor current (A)", 0.1, 30.0),
)
"""Per-actuator parameters, declared as ``<actuator>.<name>``. The board also enforces
the node's ``<actuator>.max_duty`` as its duty limit."""


def from_parameters(names: Sequence[str], get: Callable[[str], Any],
                    **extra: Any) -> CanBackend:
    """Build an unopened CanBackend from a node's parameter values.

    `get(name)` returns the value of a parameter of `BUS_PARAMETERS`, of ``control_rate``,
    or of ``<actuator>.<name>`` for `ACTUATOR_PARAMETERS` and ``<actuator>.max_duty``,
    ``.control_location`` and ``.state_rate``; this
    keeps rclpy out of this module (pass ``lambda n: node.get_parameter(n).value``).
    `extra` are further `CanBackend` keyword arguments that no parameter sets
    (``emulator_options``, ``bus_factory``), for tools and tests.
    """
    ids = [int(get(f"{a}.node_id")) or i + 1 for i, a in enumerate(names)]
    emulate = bool(get("can.emulate"))
    timeout = float(get("can.status_timeout")) or None
    be = CanBackend(names, ids, interface=str(get("can.interface")),
                    channel=get("can.channel"), bitrate=int(get("can.bitrate")),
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
        if watchdog > 0.0:
            settings["watchdog_timeout"] = watchdog
        be.configure_actuator(i, settings)
    return be

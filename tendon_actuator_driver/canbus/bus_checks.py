"""The checks of a `CanBackend`'s arguments and of its bus budget: one-line refusals."""

from __future__ import annotations

import math
from typing import Any, List, Optional, Sequence, Tuple

from . import protocol as p
from ..core.errors import ConfigurationError

INTERFACES = ("socketcan", "pcan", "slcan", "gs_usb", "virtual", "kvaser", "vector",
              "ixxat", "neovi", "usb2can", "socketcand", "udp_multicast")
"""Interfaces known to work with classic CAN frames; any other python-can name is tried."""


def check_arguments(n: int, node_ids: Sequence[int], interface: Any,
                    locations: Optional[Sequence[str]], state_rates: Optional[Sequence[float]],
                    control_rate: float, setpoint_rate: float, *, status_timeout: float,
                    reconnect_delay: float, reconnect_max_delay: float,
                    config_retry: float) -> Tuple[List[int], List[str], List[float]]:
    """Check a backend's arguments; return its node ids, control locations, state rates.

    :raises ConfigurationError: naming what is wrong.
    """
    ids = [int(k) for k in node_ids]
    if len(ids) != n:
        raise ConfigurationError(
            f"{n} actuators but {len(ids)} node ids: give one node id per actuator")
    for k in ids:
        try:
            p.check_node_id(k)
        except ValueError as e:
            raise ConfigurationError(str(e)) from None
    if len(set(ids)) != len(ids):
        raise ConfigurationError(f"node ids must be distinct, got {ids}")
    for name, value in (("status_timeout", status_timeout),
                        ("reconnect_delay", reconnect_delay),
                        ("reconnect_max_delay", reconnect_max_delay),
                        ("config_retry", config_retry)):
        if not (value > 0 and math.isfinite(value)):
            raise ConfigurationError(f"{name} must be positive and finite, got {value}")
    if reconnect_max_delay < reconnect_delay:
        raise ConfigurationError("reconnect_max_delay must be at least reconnect_delay")
    if not isinstance(interface, str) or not interface:
        raise ConfigurationError(f"interface must be a python-can interface name, "
                                 f"e.g. {', '.join(INTERFACES[:5])}")
    locations = list(locations) if locations is not None else [p.HOST] * n
    rates = (list(state_rates) if state_rates is not None else [control_rate] * n)
    if len(locations) != n or len(rates) != n:
        raise ConfigurationError("give one control location and state rate per actuator")
    for loc in locations:
        if loc not in p.CONTROL_LOCATIONS:
            raise ConfigurationError(f"control location must be one of "
                                     f"{', '.join(p.CONTROL_LOCATIONS)}, got {loc!r}")
    if not (control_rate > 0 and setpoint_rate > 0):
        raise ConfigurationError("control_rate and setpoint_rate must be positive")
    return ids, locations, rates


def check_budget(budget: p.BusBudget, n: int, bitrate: Optional[int],
                 data_bitrate: Optional[int]) -> None:
    """Refuse a bus whose worst-case load is above 100 %, saying what to change.

    `data_bitrate`: the FD data-phase bit rate, None on a classic bus.
    """
    if budget.load > 1.0:
        f = budget.frames_per_s
        rates = f"{(bitrate or p.BITRATE) / 1e6:g} Mbit/s" + (
            f" FD ({(data_bitrate or 0) / 1e6:g} Mbit/s data)" if data_bitrate else "")
        raise ConfigurationError(
            f"worst-case CAN bus load {budget.load:.0%} of {rates} is above 100 %: "
            f"{budget.total_frames_per_s:.0f} frames/s ({f['status']:.0f} status, "
            f"{f['duty'] + f['setpoint']:.0f} commands) for {n} actuators; lower "
            f"their state_rate (in board mode the status follows it), move host-mode "
            f"ones to control_location 'board', or put some on another bus "
            f"(can.buses, <actuator>.bus)")

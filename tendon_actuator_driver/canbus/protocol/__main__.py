r"""Print a configuration's worst-case bus budget (``python -m ...canbus.protocol --help``).

For example the goal of issue 12 (16 actuators at 1 kHz state on one FD bus)::

    python -m tendon_actuator_driver.canbus.protocol --fd --actuators 16 \
        --state-rate 1000 --location board --status group
"""

from __future__ import annotations

import argparse
from typing import Optional, Sequence

from .budget import (ActuatorTraffic, BOARD, budget_table, bus_budget, CONTROL_LOCATIONS,
                     FD_DATA_BITRATE, status_rate)
from .wire import BITRATE


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Print the worst-case budget of n actuators on one bus."""
    ap = argparse.ArgumentParser(
        prog="python -m tendon_actuator_driver.canbus.protocol",
        description="Worst-case CAN bus load of n actuators (node ids 1..n) on one bus, "
                    "as doc/can_protocol.md computes it.")
    ap.add_argument("--actuators", type=int, default=4, help="how many (default 4)")
    ap.add_argument("--state-rate", type=float, default=1000.0,
                    help="status rate per board (Hz; default 1000)")
    ap.add_argument("--control-rate", type=float, default=1000.0, help="Hz (default 1000)")
    ap.add_argument("--location", choices=CONTROL_LOCATIONS, default=BOARD,
                    help="where the tension loop runs (default board)")
    ap.add_argument("--bitrate", type=float, default=BITRATE,
                    help="nominal bit rate (bit/s; default 1e6)")
    ap.add_argument("--fd", action="store_true", help="a CAN FD bus")
    ap.add_argument("--data-bitrate", type=float, default=FD_DATA_BITRATE,
                    help="FD data bit rate (bit/s; default 5e6)")
    ap.add_argument("--status", choices=("board", "group"), default="board",
                    help="FD status frames per board or per group of four (default board)")
    args = ap.parse_args(argv)
    if not 1 <= args.actuators <= 63:
        ap.error("--actuators must be in 1..63")
    rate = status_rate(args.location, args.state_rate, args.control_rate)
    b = bus_budget([ActuatorTraffic(k, args.location, rate)
                    for k in range(1, args.actuators + 1)], args.control_rate,
                   bitrate=args.bitrate, fd=args.fd, data_bitrate=args.data_bitrate,
                   group_status=args.status == "group")
    print(f"{args.actuators} actuators, control_location {args.location}, status "
          f"{rate:g} Hz each, control {args.control_rate:g} Hz")
    print(budget_table(b))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``python -m tendon_actuator_driver.canbus.conformance``: check one board, rule by rule."""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Dict, Optional, Sequence

import can

from .. import protocol as p
from . import BoardPort, exit_code, run, summary

EPILOG = """\
The board is configured (zero gains, DUTY_LIMIT 0.1, SP_HOLD_MS 100 with CUT) and
enabled only at tension 0 N or duty 0: its motor stage is energised, never driven. The
fault-clear and reset rules need the board to latch a fault or reset: with
--prompt-fault / --prompt-reset the tool asks you to (unplug its Hall sensor and keep it
unplugged until asked to plug it back and press Enter; cycle its power) and waits up to
--prompt-time; without them those rules are skipped.

Exit status: 0 every rule passed or was skipped, 1 a rule failed, 2 bad arguments or
the bus could not be opened.

Example (a board at node 3 on SocketCAN; the emulator on vcan0 answers the same):
  python -m tendon_actuator_driver.canbus.conformance --interface socketcan \\
      --channel can0 --node-id 3
"""


def _option(text: str) -> Any:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(
        prog="python -m tendon_actuator_driver.canbus.conformance",
        description="Play the driver's side of the protocol v2 conformance sequences "
                    "(doc/can_protocol.md, Conformance) against one board; print PASS, "
                    "FAIL or SKIP per rule.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--interface", default="socketcan", help="python-can interface")
    ap.add_argument("--channel", default="can0", help="python-can channel")
    ap.add_argument("--node-id", type=int, required=True, help="the board's node id, 1-63")
    ap.add_argument("--bitrate", type=int, default=None, help="bit/s (socketcan: ip link)")
    ap.add_argument("--fd", action="store_true", help="a CAN FD bus")
    ap.add_argument("--data-bitrate", type=int, default=None, help="FD data bit rate")
    ap.add_argument("--fd-status", choices=("board", "group"), default="board",
                    help="on an FD bus: FRAME_FORMAT 1 (board) or 2 (group)")
    ap.add_argument("--bus-option", type=_option, action="append", default=[],
                    metavar="KEY=VALUE", help="more python-can bus arguments (e.g. port=43113)")
    ap.add_argument("--tolerance", type=float, default=0.2,
                    help="s added to every time the document states (default 0.2)")
    ap.add_argument("--prompt-fault", action="store_true",
                    help="ask for a fault to be provoked, then check its report and clear")
    ap.add_argument("--prompt-reset", action="store_true",
                    help="ask for the board to be reset, then check its boot")
    ap.add_argument("--prompt-time", type=float, default=30.0,
                    help="s to wait for a prompted fault or reset (default 30)")
    return ap


def _prompt(text: str, wait_for_enter: bool = False) -> Callable[[], None]:
    def ask() -> None:
        print(text, flush=True)
        if wait_for_enter:
            try:
                input()
            except EOFError:  # no terminal: go on
                pass
    return ask


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Check one board; 0 when no rule failed, 1 otherwise, 2 on bad arguments."""
    args = parser().parse_args(argv)
    try:
        p.check_node_id(args.node_id)
    except ValueError as e:
        print(f"conformance: {e}", file=sys.stderr)
        return 2
    if args.tolerance < 0 or args.prompt_time <= 0:
        print("conformance: --tolerance must be >= 0 and --prompt-time > 0", file=sys.stderr)
        return 2
    kwargs: Dict[str, Any] = dict(args.bus_option)
    if args.bitrate:
        kwargs["bitrate"] = args.bitrate
    if args.fd:
        kwargs["fd"] = True
        if args.data_bitrate:
            kwargs["data_bitrate"] = args.data_bitrate
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel, ignore_config=True,
                      **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError,
            TypeError) as e:
        print(f"conformance: cannot open {args.interface} {args.channel}: {e}",
              file=sys.stderr)
        return 2
    fmt = (p.FrameFormat.FD_GROUP if args.fd_status == "group" else p.FrameFormat.FD) \
        if args.fd else None
    wait = args.prompt_time
    try:
        port = BoardPort(bus, args.node_id, fd=args.fd)
        outcomes = run(port, tolerance=args.tolerance, event_wait=wait,
                       frame_format=None if fmt is None else int(fmt),
                       fault=_prompt(f"provoke a fault on node {args.node_id} now and keep "
                                     f"its cause (waiting {wait:g} s)")
                       if args.prompt_fault else None,
                       cause_gone=_prompt("now remove the fault's cause, then press Enter",
                                          True) if args.prompt_fault else None,
                       reset=_prompt(f"reset node {args.node_id} now (waiting {wait:g} s)")
                       if args.prompt_reset else None)
    except can.CanError as e:
        print(f"conformance: bus error: {e}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
    for o in outcomes:
        print(o.line())
    print(f"node {args.node_id}: {summary(outcomes)}")
    return exit_code(outcomes)


if __name__ == "__main__":
    raise SystemExit(main())

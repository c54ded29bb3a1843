"""A lab tool's ROS session: its node and executor, signals as KeyboardInterrupt, teardown.

`experiment` and `autotune` drive a running node from the command line, and must leave
its actuators as they found them even when interrupted. So Ctrl-C (and SIGTERM) reach
them as KeyboardInterrupt while the context is still up, their own clean-up runs, and
`close_session` comes last.
"""

from __future__ import annotations

import signal
import sys
from typing import Iterable, List, Optional, Tuple

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

#: The exit status of a tool stopped by Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130


def raise_keyboard_interrupt(signum, frame) -> None:
    """A signal handler: the signal arrives as KeyboardInterrupt."""
    raise KeyboardInterrupt


def open_session(argv: Optional[List[str]], node_name: str,
                 signals: Iterable[int]) -> Tuple[Node, SingleThreadedExecutor]:
    """Initialise rclpy without its signal handlers; node `node_name` on its executor.

    Each of `signals` raises KeyboardInterrupt (rclpy's own handler would shut the
    context down first, and the tool could then not restore what it changed).
    """
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    for signum in signals:
        signal.signal(signum, raise_keyboard_interrupt)
    node = rclpy.create_node(node_name)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    return node, executor


def interrupted(tool: str) -> int:
    """Say on stderr that `tool` was interrupted; its exit status."""
    print(f'{tool}: interrupted', file=sys.stderr, flush=True)
    return EXIT_INTERRUPTED


def close_session(node: Node, executor: SingleThreadedExecutor) -> None:
    """Undo `open_session`: the executor, the node, then rclpy (safe if already down)."""
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()

"""A stop by Ctrl-C or SIGTERM, told apart from a failure, around rclpy's executors."""

from __future__ import annotations

import contextlib
import signal
from typing import Iterator

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


@contextlib.contextmanager
def stop_on_signal() -> Iterator[None]:
    """End the block quietly when a signal stopped it; let any other error through.

    rclpy's signal handler shuts the context down, then raises KeyboardInterrupt. A
    spinning executor therefore ends in one of three ways: KeyboardInterrupt,
    ExternalShutdownException, or, when the signal lands while it builds its wait set,
    RCLError 'the given context is not valid'. The last is a stop only if the default
    context was up when the block began and went down during it.
    """
    was_up = rclpy.ok()
    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if not was_up or rclpy.ok():
            raise


def ignore_signals() -> None:
    """Ignore SIGINT and SIGTERM from now on: a second Ctrl-C must not cut teardown short.

    A terminal's Ctrl-C goes to the whole process group, and a parent that stops its
    child sends one more; the second would raise KeyboardInterrupt half-way through
    closing a bag or a bus. Teardown is bounded (every join has a timeout), and SIGKILL
    still works.
    """
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)


__all__ = ['ignore_signals', 'stop_on_signal']

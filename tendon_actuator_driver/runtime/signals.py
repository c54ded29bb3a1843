"""A stop by Ctrl-C or SIGTERM, told apart from a failure, around rclpy's executors."""

from __future__ import annotations

import contextlib
import signal
from typing import Iterator

import rclpy
from rclpy.executors import ExternalShutdownException


@contextlib.contextmanager
def stop_on_signal() -> Iterator[None]:
    """End the block quietly when a signal stopped it; let any other error through.

    rclpy's signal handler shuts the context down, then raises KeyboardInterrupt. A
    spinning executor therefore ends in one of four ways: KeyboardInterrupt,
    ExternalShutdownException, RCLError 'the given context is not valid' when the signal
    lands while it builds its wait set, or a plain RuntimeError when it lands inside a
    pybind11 call (pybind11 turns the KeyboardInterrupt into 'Unable to convert call
    argument'; seen in `take_message`). The last two (RCLError is a RuntimeError) are a
    stop only if the default context was up when the block began and went down during it.
    """
    was_up = rclpy.ok()
    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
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

"""A stop by Ctrl-C or SIGTERM, told apart from a failure, around rclpy's executors."""

from __future__ import annotations

import contextlib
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
    RCLError 'the given context is not valid'. The last is a stop only if the context
    did go down.
    """
    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok():
            raise


__all__ = ['stop_on_signal']

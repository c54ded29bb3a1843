"""stop_on_signal: a stop by signal ends quietly, a failure does not."""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: E402
from tendon_actuator_driver.runtime.signals import stop_on_signal  # noqa: E402


@pytest.fixture
def default_context(ros_domain):
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.mark.parametrize('error', [KeyboardInterrupt, ExternalShutdownException])
def test_a_signals_own_exceptions_end_the_block_quietly(default_context, error):
    with stop_on_signal():
        raise error()


def test_an_invalid_context_is_a_stop_only_once_the_context_went_down(default_context):
    with pytest.raises(_rclpy.RCLError):
        with stop_on_signal():
            raise _rclpy.RCLError('a real failure, the context still up')
    with stop_on_signal():
        rclpy.shutdown()  # as rclpy's SIGINT handler does
        raise _rclpy.RCLError('the given context is not valid')


def test_a_signal_inside_a_pybind11_call_is_a_stop_once_the_context_went_down(
        default_context):
    # Seen in the demo: SIGINT inside rclpy's take_message came out as this RuntimeError.
    with pytest.raises(RuntimeError):
        with stop_on_signal():
            raise RuntimeError('a real failure, the context still up')
    with stop_on_signal():
        rclpy.shutdown()  # as rclpy's SIGINT handler does
        raise RuntimeError("Unable to convert call argument '0' to Python object")


def test_an_error_before_the_context_was_up_goes_through(ros_domain):
    with pytest.raises(_rclpy.RCLError):
        with stop_on_signal():
            raise _rclpy.RCLError('rcl_init failed')


def test_other_errors_go_through(default_context):
    with pytest.raises(ValueError):
        with stop_on_signal():
            raise ValueError('a bug')

"""CommandIntake, the commands' own node and thread, with real rclpy nodes over DDS.

It survives a bad callback, and it closes cleanly while commands stream in.
"""

from __future__ import annotations

import threading
import time

import pytest
from conftest import Client

rclpy = pytest.importorskip('rclpy')
from std_msgs.msg import Float64  # noqa: E402
from tendon_actuator_driver.command_intake import CommandIntake  # noqa: E402


@pytest.fixture
def parent(ros_domain):
    """The node an intake serves, in a context of its own, and a thread-error record."""
    errors = []
    previous = threading.excepthook
    threading.excepthook = lambda args: errors.append(args)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('parent', namespace='/ns', context=context)
    node.thread_errors = errors
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    threading.excepthook = previous


def test_a_failing_callback_is_logged_and_the_intake_goes_on(parent, client: Client):
    got = []

    def callback(msg):
        got.append(msg.data)
        if msg.data == 1.0:
            raise ValueError('a bug in a command callback')

    intake = CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', callback)
    intake.start()
    try:
        pub = client.node.create_publisher(Float64, '/ns/x/tension_command', 10)
        client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'intake subscriber')
        for value in (1.0, 2.0):
            deadline = time.monotonic() + 5.0
            while value not in got:  # best effort: resend until it arrives
                assert time.monotonic() < deadline, f'{value} never reached the callback'
                pub.publish(Float64(data=value))
                client.spin_for(0.05)
    finally:
        intake.close()
    assert parent.thread_errors == []  # the exception ended no thread


def test_close_while_commands_stream_is_clean(parent, client: Client):
    pub = client.node.create_publisher(Float64, '/ns/x/tension_command', 10)
    stop = threading.Event()

    def stream():
        while not stop.is_set():
            pub.publish(Float64(data=1.0))
            time.sleep(0.0005)
    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    try:
        for _ in range(20):
            received = []
            intake = CommandIntake(parent)
            intake.subscribe(Float64, 'x/tension_command', received.append)
            intake.start()
            deadline = time.monotonic() + 5.0
            while not received:  # close while callbacks are running, not before
                assert time.monotonic() < deadline, 'no command reached the intake'
                time.sleep(0.001)
            intake.close()
            assert not intake._thread.is_alive()
    finally:
        stop.set()
        streamer.join()
    assert parent.thread_errors == []

"""What configure/cleanup cycles must not leave behind in the node (issue #16, item 8).

RSS itself is measured by tools/bench_memory.py; here, in-process with a private
Context and no executor, what grew on every cycle and that a test can count exactly:
dead weak references in the default callback group, QoS event handlers of the
publishers made on configure (which also raced the executor on cleanup), and (issue 21,
item 14) the driver's threads and its CAN backend, which must go with cleanup itself.
"""

from __future__ import annotations

import contextlib

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.parameter import Parameter  # noqa: E402


@contextlib.contextmanager
def _actuator_node(factory, *extra: Parameter):
    """An unconfigured ActuatorNode with actuators a and b on a private Context."""
    from tendon_actuator_driver.runtime.node import ActuatorNode
    context = rclpy.Context()
    rclpy.init(context=context)
    made = None
    try:
        made = ActuatorNode(factory, context=context, parameter_overrides=[
            Parameter('actuators', value=['a', 'b']), Parameter('autostart', value=False),
            Parameter('length_store', value='')] + list(extra))
        yield made
    finally:
        if made is not None:
            made.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture
def node():
    from tendon_actuator_sim.sim_backend import SimBackendFactory
    with _actuator_node(SimBackendFactory()) as made:
        yield made


def test_cycles_leave_no_weakrefs_and_publishers_have_no_event_handlers(node):
    group = node.default_callback_group
    sizes = []
    for _ in range(4):
        node.trigger_configure()
        assert node.loop is not None
        publishers = node._state_pubs + [node._diag_pub] + (
            [node._joint_pub] if node._joint_pub else [])
        assert [p.event_handlers for p in publishers] == [[]] * len(publishers)
        node.trigger_cleanup()
        assert node.loop is None
        sizes.append(len(group.entities))
    assert sizes == [sizes[0]] * len(sizes)
    assert all(ref() is not None for ref in group.entities)


def _native_threads() -> int:
    import os
    return len(os.listdir('/proc/self/task'))


def test_driver_cycles_join_every_thread():
    """Cleanup joins what configure and activate started: the driver on emulated boards.

    One actuator's loop on its board, one's in the node (host). Configure starts the CAN
    backend's I/O thread (and the boards' process) and the intake's executor thread; activate
    the control loop's and the state publisher's. After each configure, activate,
    deactivate, cleanup the process has no more threads (native ones included) than before
    the first configure. (The node's own MultiThreadedExecutor, absent here, grows its
    pool on demand up to `num_threads`: bounded, not a thread per cycle.) And the backend
    is freed by cleanup itself, not at the cyclic collector's next full pass: its boards
    are held in reference cycles, with their native memory (issue 21, item 14).
    """
    import gc
    import threading
    import time
    import weakref
    from tendon_actuator_driver.main import CanBackendFactory
    with _actuator_node(CanBackendFactory(), Parameter('can.emulate', value=True),
                        Parameter('a.control_location', value='host'),
                        Parameter('b.control_location', value='board')) as made:
        gc.collect()  # what an earlier test left to the collector goes first
        before = (_native_threads(), sorted(t.name for t in threading.enumerate()))
        during = []
        for _ in range(4):
            made.trigger_configure()
            assert made.loop is not None
            made.trigger_activate()
            assert made.loop.running
            during.append({t.name for t in threading.enumerate()})
            backend = weakref.ref(made.backend)
            made.trigger_deactivate()
            gc.disable()  # no collection by chance: cleanup itself must free it
            try:
                made.trigger_cleanup()
            finally:
                gc.enable()
            assert backend() is None  # its reference cycles and their native memory too
            end = time.monotonic() + 10.0  # a join that timed out on a loaded machine
            while _native_threads() > before[0] and time.monotonic() < end:
                time.sleep(0.05)
            # Fewer is fine: a collection may end what an earlier test left to the collector.
            assert _native_threads() <= before[0]
            assert sorted(t.name for t in threading.enumerate()) == before[1]
        # The emulated boards run in a process of their own (one per bus, can.emulate).
        live = {'command_intake', 'can_backend_io', 'state_publisher', 'control_loop'}
        assert all(live <= names for names in during)  # threads were started: the check is live

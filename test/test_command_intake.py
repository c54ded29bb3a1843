"""CommandIntake, the commands' own node and thread, with real rclpy nodes over DDS.

It takes every publisher's commands, reliable or best effort: a one-shot setpoint and
the last of a burst always arrive, each message once and in order, with the time it was
sent. It survives a bad callback, closes cleanly while commands stream in, and its
memory does not grow with the number of messages.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tracemalloc

import pytest
from conftest import Client, LineProcess, stop_process

rclpy = pytest.importorskip('rclpy')
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from tendon_actuator_driver.runtime.command_intake import (  # noqa: E402
    PUBLISHERS_KEPT, CommandIntake, _CommandStream)

TOPIC = '/ns/x/tension_command'
BURST = 50  # messages
RELIABLE = QoSProfile(depth=10)  # the default: `ros2 topic pub`, most user nodes
BEST_EFFORT = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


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


class Received:
    """A command callback that keeps (value, sent_ns, time received) and wakes waiters.

    `times` keeps each command's `CommandTime`.
    """

    def __init__(self) -> None:
        self.items = []
        self.times = []
        self._cond = threading.Condition()
        self.block = None  # an Event the callback waits for, once, if set

    def __call__(self, msg, when) -> None:
        block, self.block = self.block, None
        if block is not None:
            block.wait(10.0)
        with self._cond:
            self.items.append((msg.data, when.source_ns, time.time_ns()))
            self.times.append(when)
            self._cond.notify_all()

    @property
    def values(self):
        return [v for v, _, _ in self.items]

    def wait_for(self, value: float, timeout: float) -> bool:
        """True once `value` has been received; False after `timeout` s without it."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not any(v == value for v, _, _ in self.items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True


@pytest.fixture
def intake(parent):
    """An intake subscribed to x/tension_command (`TOPIC`), started; closed afterwards."""
    received = Received()
    intake = CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', received)
    intake.start()
    intake.received = received
    yield intake
    intake.close()
    assert parent.thread_errors == []


@pytest.fixture
def cpu_load():
    """A busy process per core: the commands must get through a loaded host."""
    burners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
               for _ in range(os.cpu_count() or 1)]
    yield
    for p in burners:
        stop_process(p, timeout=2.0)


def wait_matched(pub, count: int, timeout: float = 10.0) -> None:
    """Wait until `pub` has matched `count` subscriptions (no spinning needed)."""
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() < count:
        assert time.monotonic() < deadline, f'{count} subscriptions not matched in {timeout} s'
        time.sleep(0.001)


#: A publisher process, as a user's is: between processes, a reader may match a writer
#: some milliseconds after the writer matched it, and then drops what came before (within
#: one process, Fast DDS delivers directly, and nothing of that shows). On stdin:
#: `once K`  as `ros2 topic pub --once -w 2 --keep-alive 1` (README's first ten
#:           minutes): a fresh reliable publisher waits for both of the intake's
#:           subscriptions to match, publishes K, and is destroyed ONCE_KEEP_ALIVE s later
#:           (meanwhile the next command is served). Its writer has matched the readers,
#:           but a reader may match the writer later, and drops what came before; the
#:           writer resends it then, if it still exists. With ros2's default keep-alive
#:           of 0.1 s, 11 of 100 were lost so at a load of 18 (with `-w 1` as well, 3-4 at a
#:           load of 9: doc/driver.md); that is DDS discovery under load, not the intake;
#: `burst B` BURST messages B*1000 + j at full speed from one reliable publisher that
#:           has long matched every subscription;
#: `fresh_burst B`  the same from a fresh one, as `once` (a script that sends and ends).
#: Each is answered `sent` on stdout.
ONCE_KEEP_ALIVE = 1.0
"""How long (s) a one-shot publisher lives after its message: `--keep-alive 1`."""
PUBLISHER = r"""
import os, select, sys, time
import rclpy
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64

def matched(pub, count):
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < count:
        if time.monotonic() > deadline:
            sys.exit(f'{count} subscriptions not matched in 10 s')
        time.sleep(0.001)


topic = sys.argv[1]
BURST = int(sys.argv[3])
rclpy.init()
node = rclpy.create_node('command_publisher')
burst_pub = None
alive = []  # (destroy at, publisher)
buffer = b''
print('ready', flush=True)
while True:
    now = time.monotonic()
    while alive and alive[0][0] <= now:
        node.destroy_publisher(alive.pop(0)[1])
    if b'\n' not in buffer:
        wait = alive[0][0] - now if alive else None
        if select.select([0], [], [], wait)[0]:
            data = os.read(0, 4096)
            if not data:
                break
            buffer += data
        continue
    line, buffer = buffer.split(b'\n', 1)
    command, arg = line.decode().split()
    if command == 'once':
        pub = node.create_publisher(Float64, topic, QoSProfile(depth=10))
        matched(pub, int(sys.argv[2]))
        pub.publish(Float64(data=float(arg)))
        alive.append((time.monotonic() + float(sys.argv[4]), pub))
    elif command == 'burst':  # from one publisher, long matched to every subscription
        if burst_pub is None:
            burst_pub = node.create_publisher(Float64, topic, QoSProfile(depth=10))
            matched(burst_pub, int(sys.argv[2]))
        for j in range(BURST):
            burst_pub.publish(Float64(data=int(arg) * 1000.0 + j))
    elif command == 'fresh_burst':  # as a script that starts, sends a burst and ends
        pub = node.create_publisher(Float64, topic, QoSProfile(depth=10))
        matched(pub, 1)
        for j in range(BURST):
            pub.publish(Float64(data=int(arg) * 1000.0 + j))
        alive.append((time.monotonic() + 0.1, pub))
    print('sent', flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


@pytest.fixture
def publisher_process(ros_domain):
    """The PUBLISHER process on `TOPIC`: `send(line)` returns once it answered."""
    # The intake's two subscriptions: the burst's publisher waits for both to match.
    proc = LineProcess([sys.executable, '-c', PUBLISHER, TOPIC, '2', str(BURST),
                        str(ONCE_KEEP_ALIVE)], 'sent')
    yield proc.send
    proc.close()


def test_every_one_shot_reliable_setpoint_arrives_under_cpu_load(intake, publisher_process,
                                                                 cpu_load):
    lost = []
    for k in range(100):
        publisher_process(f'once {k}')
        if not intake.received.wait_for(float(k), 2.0):
            lost.append(k)
    assert lost == [], f'{len(lost)} of 100 one-shot setpoints lost: {lost}'
    assert intake.received.values == [float(k) for k in range(100)]  # each once, in order


def test_the_last_of_every_burst_arrives_under_cpu_load(intake, publisher_process, cpu_load):
    missed = []
    for b in range(20):
        publisher_process(f"{'fresh_burst' if b % 2 else 'burst'} {b}")
        if not intake.received.wait_for(b * 1000.0 + BURST - 1, 5.0):
            missed.append(b)
    assert missed == [], f'the last setpoint of bursts {missed} never arrived'
    got = intake.received.values
    assert got == sorted(set(got)), 'a setpoint delivered twice or out of order'


def test_a_best_effort_stream_is_delivered(intake, client: Client):
    pub = client.node.create_publisher(Float64, TOPIC, BEST_EFFORT)
    wait_matched(pub, 1)  # a best-effort writer matches the best-effort reader only
    deadline = time.monotonic() + 10.0
    k = 0
    while len(intake.received.items) < 100:
        assert time.monotonic() < deadline, \
            f'{len(intake.received.items)} of {k} streamed setpoints arrived in 10 s'
        pub.publish(Float64(data=float(k)))
        k += 1
        time.sleep(0.001)
    got = intake.received.values
    assert got == sorted(set(got))


def test_a_message_on_both_subscriptions_is_delivered_once(intake, client: Client):
    pub = client.node.create_publisher(Float64, TOPIC, RELIABLE)
    wait_matched(pub, 2)  # the reliable and the best-effort subscription
    for k in range(200):
        pub.publish(Float64(data=float(k)))
        time.sleep(0.002)
    assert intake.received.wait_for(199.0, 5.0)
    got = intake.received.values
    assert got == sorted(set(got)), 'a setpoint delivered twice or out of order'
    stream = intake.streams[0]
    assert stream.delivered == len(got)
    assert stream.copies > 0  # copies did come in on both, and were merged
    assert stream.dropped == 0


def test_sent_ns_is_the_publishers_source_timestamp(intake, client: Client):
    pub = client.node.create_publisher(Float64, TOPIC, RELIABLE)
    wait_matched(pub, 2)
    for k in range(20):
        before = time.time_ns()
        pub.publish(Float64(data=float(k)))
        after = time.time_ns()
        assert intake.received.wait_for(float(k), 5.0)
        _, sent_ns, received_ns = intake.received.items[-1]
        # The middleware stamps the message inside publish(), by the same system clock.
        assert before - 1_000_000 <= sent_ns <= after + 1_000_000
        assert sent_ns <= received_ns


def test_received_ns_is_when_dds_received_it_not_when_the_callback_ran(
        intake, client: Client):
    # A command that arrived while the intake's thread was held up is as old as its
    # receipt says, not as fresh as the moment it is handled (issue 21, 4: the node's
    # own stall). The first callback waits; the second message arrives meanwhile.
    pub = client.node.create_publisher(Float64, TOPIC, RELIABLE)
    wait_matched(pub, 2)
    gate = threading.Event()
    intake.received.block = gate
    pub.publish(Float64(data=1.0))
    time.sleep(0.3)  # the callback of 1.0 is waiting (or about to)
    sent = time.time_ns()
    pub.publish(Float64(data=2.0))
    time.sleep(0.5)
    opened = time.time_ns()
    gate.set()
    assert intake.received.wait_for(2.0, 5.0)
    when = intake.received.times[-1]
    assert sent <= when.source_ns <= when.received_ns < opened
    assert when.publisher and when.topic == TOPIC


def test_each_publisher_is_named_by_its_gid(intake, client: Client):
    pubs = [client.node.create_publisher(Float64, TOPIC, RELIABLE) for _ in range(2)]
    for pub in pubs:
        wait_matched(pub, 2)
    for k, pub in enumerate(pubs):
        pub.publish(Float64(data=float(k)))
        assert intake.received.wait_for(float(k), 5.0)
    first, second = intake.received.times[-2:]
    assert len(first.publisher) == 32 and first.publisher != second.publisher
    gids = {p.gid for p in intake.streams[0].publishers()}
    assert gids == {first.publisher, second.publisher}


def test_without_rcls_take_copies_are_still_merged(parent, client: Client, monkeypatch):
    # Where rcl_take_serialized_message cannot be reached, rclpy's own subscriptions
    # (no GID) take over: exact copies are merged by timestamp and sequence number.
    from tendon_actuator_driver.runtime import sample_take
    monkeypatch.setattr(sample_take, 'available', lambda: False)
    received = Received()
    intake = CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', received)
    intake.start()
    try:
        pub = client.node.create_publisher(Float64, TOPIC, RELIABLE)
        wait_matched(pub, 2)
        for k in range(50):
            pub.publish(Float64(data=float(k)))
            time.sleep(0.002)
        assert received.wait_for(49.0, 5.0)
    finally:
        intake.close()
    assert received.values == sorted(set(received.values))
    assert intake.streams[0].copies > 0 and received.times[-1].publisher == ''


def test_a_header_stamp_on_simulated_time_is_read_on_the_nodes_clock():
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.clock import ROSClock
    from rclpy.time import Time
    from tendon_actuator_driver.runtime.command_intake import stamp_ns
    clock = ROSClock()
    assert stamp_ns(TimeMsg(sec=12, nanosec=5), clock) == 12 * 10**9 + 5  # system time
    clock._set_ros_time_is_active(True)  # as use_sim_time does, /clock at 12.5 s
    clock.set_ros_time_override(Time(seconds=12.5))
    before = time.time_ns()
    got = stamp_ns(TimeMsg(sec=12, nanosec=0), clock)  # 0.5 s before the node's now
    assert before - 500_000_000 <= got <= time.time_ns() - 500_000_000
    assert stamp_ns(TimeMsg(), clock) == 0  # unstamped stays so


A, B = bytes(16), bytes(15) + b'\x01'  # two publishers' GIDs
MS = 1_000_000


def info(gid, seq, source, received=None):
    """A sample's info as a subscription gives it."""
    return {'publisher_gid': gid, 'publication_sequence_number': seq,
            'source_timestamp': source,
            'received_timestamp': source if received is None else received}


@pytest.mark.parametrize('case, infos, delivered, copies, dropped', [
    ('in order', [info(A, 1, 10), info(A, 2, 20)], [1, 2], 0, 0),
    ('a copy from the other subscription',
     [info(A, 1, 10), info(A, 1, 10), info(A, 2, 20), info(A, 2, 20)], [1, 2], 2, 0),
    ('overtaken on the way', [info(A, 1, 10), info(A, 3, 30), info(A, 2, 20),
                              info(A, 3, 30)], [1, 3], 1, 1),
    # Reproduction (issue 21, 5): B's clock 50 ms ahead blocked A on the same topic.
    ('another publisher, its clock 50 ms ahead',
     [info(B, 1, 1000 * MS + 50 * MS, 1000 * MS), info(A, 7, 1010 * MS),
      info(A, 7, 1010 * MS), info(B, 2, 1070 * MS, 1020 * MS), info(A, 8, 1030 * MS)],
     [1, 7, 2, 8], 1, 0),
    ('a clock stepped back: its sequence still rises', [info(A, 1, 500), info(A, 2, 5)],
     [1, 2], 0, 0),
    ('no GID (another middleware): only exact copies are merged',
     [info(None, 1, 10), info(None, 1, 10), info(None, 2, 5), info(None, 1, 20)],
     [1, 2, 1], 1, 0),
])
def test_a_stream_delivers_each_publishers_messages_once_in_order(case, infos, delivered,
                                                                  copies, dropped):
    got, drops = [], []
    stream = _CommandStream('/t', lambda msg, when: got.append(msg), on_drop=drops.append)
    for i in infos:
        stream.receive(i['publication_sequence_number'], i)
    assert got == delivered, case
    assert (stream.delivered, stream.copies, stream.dropped) == (
        len(delivered), copies, dropped)
    assert len(drops) == dropped
    if dropped:  # the publisher is named
        assert A.hex() in drops[0] and A.hex() in stream.last_dropped


def test_the_operators_zero_after_a_fast_clocks_120_n_is_delivered():
    # Reproduction (issue 21, 5): the operator's 0 N sent right after the 120 N of a
    # publisher 50 ms ahead was dropped, and the actuator kept 120 N.
    got = []
    stream = _CommandStream('/t', lambda msg, when: got.append((msg, when.publisher)))
    now = 2_000_000 * MS
    stream.receive(120.0, info(B, 40, now + 50 * MS, now))
    stream.receive(0.0, info(A, 3, now + 1 * MS, now + 2 * MS))
    stream.receive(120.0, info(B, 40, now + 50 * MS, now + 3 * MS))  # its reliable copy
    assert got == [(120.0, B.hex()), (0.0, A.hex())]


def test_publishers_are_forgotten_beyond_the_bound():
    stream = _CommandStream('/t', lambda msg, when: None)
    for k in range(3 * PUBLISHERS_KEPT):
        stream.receive(k, info(k.to_bytes(16, 'big'), 1, 10 + k))
    assert len(stream.publishers()) == PUBLISHERS_KEPT
    assert stream.delivered == 3 * PUBLISHERS_KEPT


def test_memory_does_not_grow_with_the_message_count(parent, client: Client):
    # Each message is sent once the previous one is in, so each costs the intake at
    # least one wait of its executor: about 250 bytes a wait stayed behind while the
    # intake used spin_until_future_complete (a done callback on its stop future per
    # wait; 1 MB over these 4000 messages). Only what rclpy's executor and tasks and the
    # intake allocate is counted; the callback keeps nothing.
    last = [None]
    arrived = threading.Condition()

    def callback(msg, sent_ns):
        with arrived:
            last[0] = msg.data
            arrived.notify_all()
    intake = CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', callback)
    intake.start()
    pub = client.node.create_publisher(Float64, TOPIC, RELIABLE)
    wait_matched(pub, 2)

    def send(first: int, count: int) -> None:
        for k in range(first, first + count):
            pub.publish(Float64(data=float(k)))
            with arrived:
                assert arrived.wait_for(lambda: last[0] == k, 5.0), f'setpoint {k} lost'
    where = [tracemalloc.Filter(True, f'*{os.sep}rclpy{os.sep}executors.py'),
             tracemalloc.Filter(True, f'*{os.sep}rclpy{os.sep}task.py'),
             tracemalloc.Filter(True, '*command_intake.py')]

    def traced() -> int:
        snapshot = tracemalloc.take_snapshot().filter_traces(where)
        return sum(stat.size for stat in snapshot.statistics('filename'))
    tracemalloc.start()
    try:
        send(0, 1000)  # warm-up: the executor's caches fill
        before = traced()
        send(1000, 4000)
        growth = traced() - before
    finally:
        tracemalloc.stop()
        intake.close()
    assert growth < 4000 * 10, f'{growth} bytes more after 4000 messages'


def test_a_failing_callback_is_logged_and_the_intake_goes_on(parent, client: Client):
    got = []

    def callback(msg, sent_ns):
        got.append(msg.data)
        if msg.data == 1.0:
            raise ValueError('a bug in a command callback')

    intake = CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', callback)
    intake.start()
    try:
        pub = client.node.create_publisher(Float64, TOPIC, 10)
        wait_matched(pub, 2)
        for value in (1.0, 2.0):
            deadline = time.monotonic() + 5.0
            while value not in got:  # a matched reader may not have matched us yet
                assert time.monotonic() < deadline, f'{value} never reached the callback'
                pub.publish(Float64(data=value))
                client.spin_for(0.05)
    finally:
        intake.close()
    assert parent.thread_errors == []  # the exception ended no thread


def test_close_while_commands_stream_is_clean(parent, client: Client):
    pub = client.node.create_publisher(Float64, TOPIC, 10)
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
            intake.subscribe(Float64, 'x/tension_command',
                             lambda msg, sent_ns: received.append(msg))
            intake.start()
            deadline = time.monotonic() + 5.0
            while not received:  # close while callbacks are running, not before
                assert time.monotonic() < deadline, 'no command reached the intake'
                time.sleep(0.001)
            intake.close()
            assert not intake._thread.is_alive()
            intake.close()  # a second close does nothing
    finally:
        stop.set()
        streamer.join()
    assert parent.thread_errors == []


def test_close_before_start(parent):
    intake = CommandIntake(parent)
    intake.subscribe(Float64, 'x/tension_command', lambda msg, sent_ns: None)
    intake.close()
    assert not intake._thread.is_alive()

"""Stops that stick under concurrency: requests in flight at once, beside the lifecycle.

Two halves. A model-based test (Hypothesis) runs the real ControlLoop with the node's
own admission of requests (`runtime.requests`: the gate its services use, and the
enabling on activation its `on_activate` runs) from several client threads at once:
queued procedures, enable and disable and emergency stops racing activation, stops and
deactivation; after every step the invariants of README's Safety section must hold. And
reproductions of the safety review against the real node over DDS: a stop ends every
queued request of its actuator, and no request in flight during cleanup kills the node.
"""

from __future__ import annotations

from dataclasses import replace
import threading
import time

import numpy as np
import pytest

hypothesis = pytest.importorskip('hypothesis')
from hypothesis import HealthCheck, settings, strategies as st  # noqa: E402
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule  # noqa: E402

from tendon_actuator_driver.runtime.control_loop import (  # noqa: E402
    MODE_DISABLED, MODE_TENSION, ControlLoop, Refused)
from tendon_actuator_driver.runtime.params import default_settings  # noqa: E402
from tendon_actuator_driver.runtime.requests import (  # noqa: E402
    QUEUE_DEPTH, RequestGate, enable_all_when_measured, serve_in_turn)
from tendon_actuator_sim.sim_backend import SimBackend  # noqa: E402

N = 2
actuator = st.integers(0, N - 1)


class Request:
    """One client's slow request, served by a thread of its own as the node's executor does.

    A sweep holds its turn until released or cancelled; a pretension until it ends.
    """

    def __init__(self, model, index, kind) -> None:
        self.index, self.kind = index, kind
        self.arrived_at = None
        """The model's stop count of the actuator once the request had arrived."""
        self.began_at = None
        """The model's stop count when its procedure began (None: it never began)."""
        self.release = threading.Event()
        self.answer = None
        self._model = model
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def _serve(self) -> None:
        m = self._model
        try:
            self.answer = serve_in_turn(m.gate, m.loop, self.index, self._work)
        except Refused as e:
            self.answer = f'refused: {e}'

    def _work(self, since) -> str:
        m, i = self._model, self.index
        loop = m.loop
        if self.kind == 'pretension':
            reason = loop.start_pretension(i, since)
            if reason is not None:
                return f'refused: {reason}'
            self.began_at = m.stops[i]
            while loop.pretension_result(i) is None and not self.release.wait(0.002):
                pass
            return loop.pretension_result(i) or 'released'
        ticket = loop.begin_procedure(i, 'calibration', since)
        self.began_at = m.stops[i]
        try:
            loop.set_open_loop(ticket, 0.2, 50.0)
            while not self.release.wait(0.002):
                loop.safety.check(ticket)
        except Refused as e:
            return f'cancelled: {e}'
        finally:
            loop.finish_procedure(ticket)
        return 'done'

    def join(self, timeout: float = 5.0) -> str:
        self.release.set()
        self._thread.join(timeout)
        assert self.done, f'a {self.kind} request never answered'
        return self.answer


class ConcurrentSafetyModel(RuleBasedStateMachine):
    """The loop, requests in flight from several clients, and what the operator expects."""

    def __init__(self) -> None:
        super().__init__()
        backend = SimBackend([f'a{i}' for i in range(N)], dt=0.001, seed=5, slack=[0.0, 0.004])
        backend.open()
        self.loop = ControlLoop(backend, [replace(default_settings())] * N)
        self.loop.on_state = lambda snap: None
        self.loop.activate()
        self.loop.step()
        self.gate = RequestGate(N)
        self.requests = []
        self.stops = [0] * N
        """The stops the operator (this model) made, counted after each was answered."""
        self.armed = [False] * N
        """An enable was accepted after the actuator's last stop."""

    def teardown(self) -> None:
        for r in self.requests:
            r.join()

    def _stopped(self, i) -> None:
        """Stop `i` was answered: every request of i that arrived before it must end now."""
        self.stops[i] += 1
        self.armed[i] = False
        for r in self.requests:
            if r.index == i and not r.done:
                r._thread.join(5.0)
                # A sweep or pretension that began is cancelled; a queued one is refused.
                assert r.done, f'a {r.kind} request of {i} outlived a stop: {r.answer}'
                assert r.answer and ('refused' in r.answer or 'cancelled' in r.answer
                                     or 'failed' in r.answer), r.answer

    # ------------------------------------------------------------- the clients
    @rule(i=actuator, kind=st.sampled_from(['calibration', 'calibration', 'pretension']))
    def request(self, i, kind) -> None:
        before = self.gate.waiting(i)
        if before > QUEUE_DEPTH:
            return  # it would be refused as busy: checked by test_the_gate_...
        r = Request(self, i, kind)
        self.requests.append(r)
        # Until it has arrived (queued, begun or answered): its stops are bound then.
        deadline = time.monotonic() + 5.0
        while not (self.gate.waiting(i) > before or r.began_at is not None or r.done):
            assert time.monotonic() < deadline, 'a request never arrived'
            time.sleep(0.0005)
        r.arrived_at = self.stops[i]

    @rule(data=st.data())
    def release_one(self, data) -> None:
        running = [r for r in self.requests if r.began_at is not None and not r.done]
        if running:
            r = data.draw(st.sampled_from(running))
            r.join()

    @rule(i=actuator, how=st.sampled_from(['disable', 'estop']))
    def stop(self, i, how) -> None:
        if how == 'disable':
            assert self.loop.enable(i, False) is None
        else:
            self.loop.emergency_stop(i)
        self._stopped(i)

    @rule(i=actuator)
    def clear_fault(self, i) -> None:
        self.loop.clear_fault(i)

    @rule(i=actuator)
    def enable(self, i) -> None:
        if self.loop.enable(i, True) is None:
            self.armed[i] = True

    @rule()
    def deactivate(self) -> None:
        self.loop.stop('deactivated by the test')
        for i in range(N):
            self._stopped(i)
        self.loop.activate()

    @rule(disable=st.lists(actuator, max_size=N, unique=True))
    def activate_racing_disable(self, disable) -> None:
        """Activation enables every actuator while operators disable some of them.

        As the node does (`on_activate`): the stop counts are taken when activation
        begins, then it waits for the first readings. The disables are answered while it
        waits; the readings come after.
        """
        loop = self.loop
        loop.stop('deactivated before activation')
        for i in range(N):
            self._stopped(i)
        loop._measured[:] = False  # a fresh start: no reading yet
        since = [loop.stops(i) for i in range(N)]
        loop.activate()
        warnings = []
        activation = threading.Thread(
            target=enable_all_when_measured, args=(loop, loop.names, since, warnings.append),
            daemon=True)
        activation.start()
        for i in disable:
            assert loop.enable(i, False) is None  # answered while activation waits
            self._stopped(i)
        loop.step()  # the first readings
        activation.join(10.0)
        assert not activation.is_alive()
        for i in range(N):
            if i in disable:
                assert loop.modes[i] != MODE_TENSION, (
                    f'activation overrode the disable of {i} answered before it enabled')
            elif loop.modes[i] == MODE_TENSION:
                self.armed[i] = True

    @rule(cycles=st.sampled_from([1, 5, 20]))
    def run(self, cycles) -> None:
        for _ in range(cycles):
            self.loop.step()
            assert self.loop.error is None
            self.check_duty()

    # ------------------------------------------------------------- the checks
    def check_duty(self) -> None:
        """A duty only after an enable or a procedure start since the last stop."""
        duty = self.loop._duty
        for i in range(N):
            began = any(r.index == i and r.began_at == self.stops[i] for r in self.requests)
            if duty[i] != 0.0:
                assert self.armed[i] or began, (
                    f'actuator {i} driven ({duty[i]}) with no request since its last stop')

    @invariant()
    def no_request_begins_after_a_stop_that_followed_its_arrival(self) -> None:
        for r in self.requests:
            if r.began_at is not None and r.arrived_at is not None:
                assert r.began_at == r.arrived_at, (
                    f'{r.kind} of {r.index} began after {r.began_at - r.arrived_at} stop(s) '
                    f'that followed its arrival')

    @invariant()
    def queues_bounded(self) -> None:
        for i in range(N):
            assert self.gate.waiting(i) <= QUEUE_DEPTH + 1


TestConcurrentSafetyModel = ConcurrentSafetyModel.TestCase
TestConcurrentSafetyModel.settings = settings(
    max_examples=40, stateful_step_count=25, deadline=None,
    suppress_health_check=[HealthCheck.too_slow])


def test_the_gate_refuses_a_stopped_request_at_once_and_keeps_the_order():
    gate = RequestGate(1, depth=1)
    order = []
    stop = threading.Event()
    hold = threading.Event()

    def first():
        with gate.turn(0, lambda: None):
            order.append('first')
            hold.wait(5.0)
    t1 = threading.Thread(target=first)
    t1.start()
    while gate.waiting(0) < 1:
        time.sleep(0.001)
    answers = []

    def second():
        try:
            with gate.turn(0, lambda: 'stopped' if stop.is_set() else None):
                order.append('second')
        except Refused as e:
            answers.append(str(e))
    t2 = threading.Thread(target=second)
    t2.start()
    while gate.waiting(0) < 2:
        time.sleep(0.001)
    with pytest.raises(Refused, match='busy'):
        with gate.turn(0, lambda: None):
            pass
    stop.set()
    t2.join(2.0)
    assert answers == ['stopped'] and order == ['first']  # refused while the first runs
    hold.set()
    t1.join(2.0)
    assert gate.waiting(0) == 0
    np.testing.assert_equal(order, ['first'])
    assert MODE_DISABLED == 0


# ----------------------------------------------------------------- the real node, over DDS
rclpy = pytest.importorskip('rclpy')
from conftest import StateWatcher  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402
from tendon_actuator_msgs.srv import CalibrateFeedforward, SetLengthReference  # noqa: E402
from test_safety_node import TWO, BackgroundCall, enable, undriven_since  # noqa: E402


def test_a_stop_ends_every_queued_request_of_its_actuator(node_process, client):
    # Reproduction: a pretension or calibrate_feedforward queued behind a running sweep
    # started after `enable false` and drove (a queued calibration swept open loop up to
    # 105-111 N; a queued pretension left the actuator in TENSION with no enable).
    node_process('sim', params=TWO)
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured()
    assert enable(client, 'a', False).success  # a sweep starts from disabled
    sweep = BackgroundCall(CalibrateFeedforward, '/a/calibrate_feedforward',
                           CalibrateFeedforward.Request(duties=[0.1, 0.2], hold_time=10.0))
    client.spin_until(lambda: w.last('a').mode == ActuatorState.MODE_OPEN_LOOP
                      and w.last('a').duty > 0.05, 15.0, 'the sweep driving')
    queued = [BackgroundCall(Trigger, '/a/pretension', Trigger.Request()),
              BackgroundCall(CalibrateFeedforward, '/a/calibrate_feedforward',
                             CalibrateFeedforward.Request(duties=[0.1, 0.15], hold_time=0.5))]
    for q in queued:
        assert q.sent.wait(20.0)
    client.spin_for(0.5)  # delivered: they wait in the node behind the sweep
    assert w.last('a').mode == ActuatorState.MODE_OPEN_LOOP
    assert enable(client, 'a', False).success
    answers = [call.join(10.0) for call in [sweep] + queued]
    for r in answers:
        assert r is not None and not r.success, r
        assert 'cancelled' in r.message and 'disabled by request' in r.message, r.message
    w.wait_state('a', lambda m: m.mode == ActuatorState.MODE_DISABLED, 2.0, 'a disabled')
    count = len(w.states['a'])
    client.spin_for(1.5)  # a queued sweep would start within this
    assert undriven_since(w, 'a', count), 'a queued request drove after enable false'
    assert w.last('a').mode == ActuatorState.MODE_DISABLED
    # The state machine answers an emergency stop's queued requests the same way: the
    # model-based test above runs both stops.


class Hammer:
    """A client that keeps requests to every kind of service in flight, on a thread."""

    def __init__(self) -> None:
        from conftest import Client
        self.client = Client('hammer')
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        node = self.client.node
        calls = [(node.create_client(SetBool, '/a/enable'), SetBool.Request(data=True)),
                 (node.create_client(SetBool, '/a/enable'), SetBool.Request(data=False)),
                 (node.create_client(Trigger, '/b/emergency_stop'), Trigger.Request()),
                 (node.create_client(Trigger, '/b/clear_fault'), Trigger.Request()),
                 (node.create_client(Trigger, '/a/tare'), Trigger.Request()),
                 (node.create_client(Trigger, '/a/pretension'), Trigger.Request()),
                 (node.create_client(SetLengthReference, '/b/set_length_reference'),
                  SetLengthReference.Request(length=0.3))]
        while not self._stop.is_set():
            for cli, request in calls:
                if cli.service_is_ready():
                    cli.call_async(request)  # answered or not: we only keep them coming
                    self.sent += 1
                self.client.executor.spin_once(timeout_sec=0.0005)
            for cli, _ in calls:  # forget what is still pending: no unbounded growth
                for future in list(getattr(cli, '_pending_requests', {}).values()):
                    cli.remove_pending_request(future)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.client.close()


def test_requests_in_flight_during_cleanup_never_kill_the_node(node_process, client):
    # Reproduction: a service request being served while cleanup destroyed the services
    # raised InvalidHandle in the executor and killed the node (the sim in its first
    # deactivate/cleanup/configure/activate cycle, the driver in its third).
    proc = node_process('sim', params=TWO)
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured()
    hammer = Hammer()
    try:
        client.spin_until(lambda: hammer.sent > 50, 20.0, 'requests flowing')
        for cycle in range(3):
            for tid in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP,
                        Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                r = client.call(ChangeState, '/tendon_actuator/change_state',
                                ChangeState.Request(transition=Transition(id=tid)))
                assert r.success, (cycle, tid)
                assert proc.proc.poll() is None, proc.output()[-3000:]
                client.spin_for(0.1)
        sent = hammer.sent
    finally:
        hammer.close()
    print(f'{sent} requests sent during 3 lifecycle cycles')
    assert proc.proc.poll() is None, proc.output()[-3000:]
    assert 'InvalidHandle' not in proc.output()
    assert enable(client, 'a', False).success

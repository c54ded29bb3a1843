"""Admission of requests: each is bound to the stops its actuator had when it arrived.

The slow requests of one actuator (tare, pretension, the feedforward calibration,
clear_fault) run one at a time, in the order they arrived. rclpy cannot tell when a
request arrived if it waits in a mutually exclusive callback group: the executor does not
even take it from the middleware until the group is free. So they run in a reentrant
group, and `RequestGate` orders them: a request records its actuator's stop count
(`ControlLoop.stops`) the moment its callback starts, then waits for its turn. A stop
meanwhile (disable, emergency stop, a fault, deactivation) ends the wait at once, and the
request is refused with what stopped it; the state machine checks the same count again
when the procedure begins, under the loop's lock, so a stop between the turn and the
start refuses it too. At most `QUEUE_DEPTH` requests wait per actuator; more are refused
as busy, so waiting requests cannot take every executor thread (an emergency stop always
finds one: `executor_threads`).

Enabling on activation is such a request too (`enable_all_when_measured`): it is bound to
the stops seen when activation began, so an operator's `enable false` answered while
activation is still enabling wins.
"""

from __future__ import annotations

import collections
from contextlib import contextmanager
import threading
import time
from typing import Callable, Deque, Iterator, List, Optional, TypeVar

from ..core.safety import Refused

T = TypeVar('T')

#: Requests of one actuator that may wait behind the one it runs (more are refused).
QUEUE_DEPTH = 2
#: How often a waiting request looks for a stop (s).
POLL = 0.01


def executor_threads(n: int) -> int:
    """Threads the node's executor needs for `n` actuators.

    The running request and QUEUE_DEPTH waiting ones of each actuator, and three more: the
    default group (lifecycle, parameters, timers), and enable and the stops.
    """
    return 3 + n * (1 + QUEUE_DEPTH)


class RequestGate:
    """One request at a time per actuator, in order of arrival, each bound to its stops."""

    def __init__(self, n: int, depth: int = QUEUE_DEPTH) -> None:
        self.depth = depth
        self._cond = threading.Condition()
        self._queues: List[Deque[object]] = [collections.deque() for _ in range(n)]

    def waiting(self, index: int) -> int:
        """Requests of actuator `index` admitted and not yet ended (the running one too)."""
        with self._cond:
            return len(self._queues[index])

    @contextmanager
    def turn(self, index: int, stopped: Callable[[], Optional[str]],
             timeout: Optional[float] = None) -> Iterator[None]:
        """Wait for this request's turn on actuator `index`, then hold it until the end.

        `stopped()` returns what stopped the actuator since the request arrived, or None;
        a stop while waiting raises Refused with it, at once. Raises Refused when
        QUEUE_DEPTH requests wait already, or after `timeout` s.
        """
        me = object()
        queue = self._queues[index]
        with self._cond:
            if len(queue) > self.depth:
                raise Refused(f'busy: {len(queue) - 1} requests of this actuator wait already '
                              f'behind the one it runs (at most {self.depth})')
            queue.append(me)
        try:
            end = None if timeout is None else time.monotonic() + timeout
            with self._cond:
                while queue[0] is not me:
                    reason = stopped()
                    if reason is not None:
                        raise Refused(reason)
                    if end is not None and time.monotonic() >= end:
                        raise Refused(f'still queued after {timeout:g} s')
                    self._cond.wait(POLL)
            reason = stopped()
            if reason is not None:
                raise Refused(reason)
            yield
        finally:
            with self._cond:
                queue.remove(me)
                self._cond.notify_all()


def serve_in_turn(gate: RequestGate, loop, index: int, work: Callable[[int], T]) -> T:
    """Run `work(since)` in this request's turn on actuator `index`; raises Refused.

    `since` is the actuator's stop count read now, on the request's arrival: `work`
    passes it on to the procedure's start, which the state machine refuses after a stop.
    """
    since = loop.stops(index)
    with gate.turn(index, lambda: loop.stopped_since(index, since)):
        return work(since)


def enable_all_when_measured(loop, names: List[str], since: List[int],
                             warn: Callable[[str], None], timeout: float = 2.0) -> None:
    """Enable every actuator once its first reading is in (at most `timeout` s each).

    `since`: each actuator's stop count when activation began (`loop.stops`): an actuator
    stopped since (an operator's `enable false`, an emergency stop) is not enabled.
    """
    pause = threading.Event()
    for i, n in enumerate(names):
        reason = loop.enable(i, True, since[i])
        waited = 0.0
        while reason == 'cannot enable before the first sensor reading' and waited < timeout:
            pause.wait(0.005)
            waited += 0.005
            reason = loop.enable(i, True, since[i])
        if reason is not None:
            warn(f'{n}: not enabled on activation: {reason}')


__all__ = ['POLL', 'QUEUE_DEPTH', 'RequestGate', 'enable_all_when_measured',
           'executor_threads', 'serve_in_turn']

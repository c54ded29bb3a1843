"""A python-can bus that fails on demand, for tests and drills of the backend's recovery."""

from __future__ import annotations

import threading
from typing import Any, Optional

import can


class FaultInjectingBus(can.BusABC):
    """A bus wrapper that fails on demand: send/receive errors and bus-off.

    ``fail_sends`` / ``fail_recvs`` make the next n calls raise ``can.CanOperationError``;
    setting ``state = can.BusState.ERROR`` reports bus-off. Everything else goes to the
    wrapped bus, which is shut down with the wrapper.
    """

    def __init__(self, inner: can.BusABC, **kwargs: object) -> None:
        self._inner = inner
        self._state = can.BusState.ACTIVE
        self._fail_lock = threading.Lock()
        self.fail_sends = 0
        self.fail_recvs = 0
        self.sent = 0
        self.channel_info = f"fault-injecting {inner.channel_info}"
        super().__init__(channel=getattr(inner, "channel", None), **kwargs)

    def fail_next_send(self, n: int = 1) -> None:
        """Make the next `n` sends raise."""
        with self._fail_lock:
            self.fail_sends += n

    def fail_next_recv(self, n: int = 1) -> None:
        """Make the next `n` receives raise."""
        with self._fail_lock:
            self.fail_recvs += n

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        with self._fail_lock:
            if self.fail_sends > 0:
                self.fail_sends -= 1
                raise can.CanOperationError("injected send failure")
        self._inner.send(msg, timeout)
        self.sent += 1

    def _recv_internal(self, timeout: Optional[float]) -> Any:
        with self._fail_lock:
            if self.fail_recvs > 0:
                self.fail_recvs -= 1
                raise can.CanOperationError("injected receive failure")
        return self._inner.recv(timeout), True

    @property
    def state(self) -> can.BusState:
        return self._state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._state = new_state

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()

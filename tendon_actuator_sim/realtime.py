"""How fast a simulation keeps up: simulated seconds per wall-clock second, recently.

`RealTimeMeter.tick(sim_time)` once a control cycle (a clock read and a comparison);
`factor()` when asked (diagnostics, 1-2 Hz): the simulated time gained over the last
`window` seconds of wall-clock time, divided by that wall time. A stall counts up to the
moment of asking, so a sim that has stopped advancing reads 0, not its last good rate.
"""

from __future__ import annotations

import collections
import time
from typing import Callable, Deque, Optional, Tuple


class RealTimeMeter:
    """The achieved real-time factor over the last `window` s of wall time."""

    def __init__(self, window: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 marks: int = 10) -> None:
        if not window > 0.0:
            raise ValueError(f'window must be positive, got {window}')
        self.window = window
        self.clock = clock
        self._every = window / marks
        self._marks: Deque[Tuple[float, float]] = collections.deque(maxlen=marks + 2)
        self._next = -float('inf')
        self._last = -float('inf')
        self._sim = 0.0

    def tick(self, sim_time: float) -> None:
        """Note that simulated time has reached `sim_time` (s), now."""
        now = self.clock()
        if now - self._last > self.window:   # stopped for longer than a window: anew
            self._marks.clear()
            self._next = now
        self._last = now
        self._sim = sim_time
        if now >= self._next:
            self._marks.append((now, sim_time))
            self._next = now + self._every

    def factor(self) -> Optional[float]:
        """Simulated seconds per wall second over the last window; None until half a one."""
        if not self._marks:
            return None
        now = self.clock()
        start = self._marks[0]
        for mark in self._marks:
            if now - mark[0] >= self.window:
                start = mark
        wall = now - start[0]
        if wall < 0.5 * self.window:
            return None
        return (self._sim - start[1]) / wall

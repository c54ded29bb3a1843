"""Which command frames go out in a cycle: the duty and setpoint frames of each group.

A group of host-mode actuators gets a v1 duty frame every cycle. A group with a board-mode
actuator gets a setpoint frame when its content changed (at most ``setpoint_rate`` per
second), at least every ``SETPOINT_KEEPALIVE``, every cycle while one of its actuators is
host-mode and enabled, and at once when it stops an actuator (a stop is never rate
limited: it may be the last write of all). On an FD bus the same holds per FD group of
sixteen, each in one SETPOINT_FD frame (no duty frames: a host-mode slot carries its duty).
Pure bookkeeping, no I/O: the backend sends what `CommandSchedule.frames` returns.
"""

from __future__ import annotations

from functools import partial
import math
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import protocol as p
from .link import BoardLink

Outgoing = List[Tuple[p.CanFrame, Optional[Callable[[], p.CanFrame]]]]
"""Command frames to send, each with what builds its stand-in should it leave too late:
the same frame with every slot disabled at zero (None: it enables nothing)."""


class CommandSchedule:
    """The command frames of the groups of `acts`: per group its counter and last setpoint.

    :param acts: the backend's board links (their ``node_id``, ``index`` and
        ``location``). A slot with no board goes out disabled, as duty 0 (duty mode).
    :param setpoint_rate: most setpoint frames per second of a board-mode group (Hz).
    :param fd: an FD bus: SETPOINT_FD frames, one per FD group of sixteen.
    """

    def __init__(self, acts: Sequence[BoardLink], setpoint_rate: float,
                 fd: bool = False) -> None:
        self.acts = list(acts)
        self.setpoint_rate = float(setpoint_rate)
        self.fd = bool(fd)
        of = p.fd_group_of if self.fd else p.group_of
        self._place = [of(a.node_id) for a in self.acts]
        self._slots = p.FD_SLOTS_PER_GROUP if self.fd else p.SLOTS_PER_GROUP
        self.groups = sorted({g for g, _ in self._place})
        self.counter = {g: 0 for g in self.groups}
        self.host_groups = {g for g in self.groups
                            if all(a.location == p.HOST for a, (ga, _) in
                                   zip(self.acts, self._place) if ga == g)}
        self._sent: Dict[int, tuple] = {}
        self._sent_at: Dict[int, float] = {g: -math.inf for g in self.groups}

    def forget(self) -> None:
        """Send every group its next frame, due or not (what was sent is not known)."""
        self._sent.clear()

    def frames(self, tension: np.ndarray, duty: np.ndarray, duty_mode: np.ndarray,
               enable: np.ndarray, now: float, may_enable: Callable[[BoardLink], bool],
               force: bool = False) -> Outgoing:
        """Command frames of every group that is due one; `force`: of every group.

        Sets each link's ``duty`` and ``enable`` to what is sent: an actuator that
        `may_enable` refuses is sent zero, disabled, as is a non-finite command.
        """
        n = self._slots
        slots = {g: [[0.0] * n, [0.0] * n, [True] * n, [False] * n] for g in self.groups}
        every_cycle = set(self.host_groups)
        for a, (group, slot) in zip(self.acts, self._place):
            i = a.index
            on = bool(enable[i]) and may_enable(a)
            dm = bool(duty_mode[i])
            d = float(duty[i]) if on and dm else 0.0
            t = float(tension[i]) if on and not dm else 0.0
            if not (math.isfinite(d) and math.isfinite(t)):
                d, t, on = 0.0, 0.0, False
            a.duty, a.enable = d, on
            row = slots[group]
            row[0][slot], row[1][slot], row[2][slot], row[3][slot] = t, d, dm, on
            if a.location == p.HOST and on:
                every_cycle.add(group)
        frames: Outgoing = []
        for g in self.groups:
            t, d, dm, on = slots[g]
            c = self.counter[g]
            if g in self.host_groups and all(dm) and not self.fd:  # v1: nothing on board
                frame = p.make_duty_command(g, d, on, c)
                stand_in = partial(p.make_duty_command, g, [0.0] * n, [False] * n, c)
            else:
                content = (tuple(t), tuple(d), tuple(dm), tuple(on))
                since = now - self._sent_at[g]
                sent = self._sent.get(g)
                # A stop is never rate limited: an actuator enabled in the last frame sent
                # and disabled now goes out at once (it may be the last write of all).
                stopping = sent is not None and any(was and not now_on for was, now_on
                                                    in zip(sent[3], on))
                due = (force or stopping or g in every_cycle or since >= p.SETPOINT_KEEPALIVE
                       or (content != sent and since >= 1.0 / self.setpoint_rate))
                if not due:
                    continue
                self._sent[g] = content
                self._sent_at[g] = now
                make = p.make_setpoint_fd if self.fd else p.make_setpoint_command
                frame = make(g, t, d, dm, on, c)
                stand_in = partial(make, g, [0.0] * n, [0.0] * n, dm, [False] * n, c)
            frames.append((frame, stand_in if any(on) else None))
            self.counter[g] = (self.counter[g] + 1) & 0xFF
        return frames

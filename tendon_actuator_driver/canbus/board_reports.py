"""What a board's reports tell its link: status, fault and heartbeat frames.

A status frame brings the link up (or back from a timeout), counts the status frames lost
from the gaps of its 6-bit counter, extends the board's wrapping 8-bit turn count to the
multi-turn spool angle, and shows by its CONFIGURED flag a board that lost its settings
(a reset: it is identified and configured again). A heartbeat counts the commands the
board missed and shows, by its uptime going back, a reboot the status did not. Pure
bookkeeping on a :class:`~.link.BoardLink`, no I/O: each function returns the frames to
send (the connection check's), and the backend sends them.
"""

from __future__ import annotations

import logging
import math
from typing import List

from . import connection, protocol as p
from .link import BoardLink, LINK_TIMEOUT, LINK_UP

_LOG = logging.getLogger(__name__)


def on_status(a: BoardLink, st: p.Status, now: float) -> List[p.CanFrame]:
    """Take a status frame of board `a`: lost frames, turns, link up, configuration."""
    frames: List[p.CanFrame] = []
    lost_config = not (st.flags & p.StatusFlag.CONFIGURED)
    was = a.status
    if lost_config and was is not None and was.flags & p.StatusFlag.CONFIGURED:
        _LOG.warning("node %d lost its configuration (reset); sending it again",
                     a.node_id)
        frames += board_reset(a, now)
        a.reset_seen = True
    m = p.STATUS_COUNTER_MODULO
    if a.counter is not None and a.link == LINK_UP:
        gap = (st.counter - a.counter - 1) % m
        if gap < m // 2:  # a larger one is a restart or a repeat, not frames lost
            a.stats.status_lost += gap
    # The board's turn count wraps at 256: a step is the nearest of its aliases.
    if st.hall_error:
        pass
    elif a.turns_wire is None and math.isfinite(a.multi_turn):
        # The board's count restarted (a reset): carry on from the angle we had, as a
        # single-turn observer would, by the nearest alias of the new reading.
        prev = a.multi_turn / p.HALL_RAD_PER_COUNT
        a.turns = int(round((prev - st.hall_counts) / p.HALL_COUNTS))
    elif a.turns_wire is None:
        a.turns = st.turns - 256 if st.turns >= 128 else st.turns
    else:
        a.turns += (st.turns - a.turns_wire + 128) % 256 - 128
    a.turns_wire = None if st.hall_error else st.turns
    a.multi_turn = (math.nan if st.hall_error else
                    (a.turns * p.HALL_COUNTS + st.hall_counts) * p.HALL_RAD_PER_COUNT)
    a.counter = st.counter
    a.stats.status_frames += 1
    a.last_rx = now
    a.status = st
    if a.link != LINK_UP:
        if a.link == LINK_TIMEOUT:
            _LOG.info("node %d: status frames back", a.node_id)
        a.link = LINK_UP
        if not a.awaiting and a.identity is not None:
            # It may have reset while we did not hear it.
            frames += connection.push_config(a, now)
    if lost_config:
        if not a.awaiting:
            frames += connection.push_config(a, now)
    elif not a.awaiting and not a.reading and a.identity is not None and not a.refused:
        a.configured = True
    return frames


def on_fault(a: BoardLink, f: p.Fault) -> None:
    """Take a fault report of board `a`."""
    a.stats.fault_frames += 1
    if f.active and f.active != a.faults:
        _LOG.error("node %d reports device fault 0x%08X %s", a.node_id, f.active,
                   p.fault_names(f.active))
    a.faults = f.active
    if f.active:
        a.stats.last_fault = f.active


def on_heartbeat(a: BoardLink, hb: p.Heartbeat, now: float) -> List[p.CanFrame]:
    """Take a heartbeat of board `a`: commands it lost, a reboot its uptime shows."""
    frames: List[p.CanFrame] = []
    prev = a.heartbeat
    a.stats.heartbeats += 1
    if prev is not None:
        if hb.uptime_ms < prev.uptime_ms:  # rebooted: its counters restarted
            a.stats.commands_lost_at_board += hb.cmd_lost
            if a.reset_seen:  # the status flags told first: the same reset
                a.reset_seen = False
            else:  # not seen in the status flags (a board that restores its settings)
                _LOG.warning("node %d rebooted (heartbeat uptime went back)", a.node_id)
                frames += board_reset(a, now)
                a.status = None  # its flags from before the reset tell nothing now
        else:
            a.stats.commands_lost_at_board += (hb.cmd_lost - prev.cmd_lost) & 0xFFFF
    a.heartbeat = hb
    return frames


def board_reset(a: BoardLink, now: float) -> List[p.CanFrame]:
    """Board `a` rebooted: count it once, identify and configure it again."""
    a.stats.board_resets += 1
    a.configured = False
    a.counter = None  # its counters restarted: no gap to count
    a.turns_wire = None
    a.awaiting = set()
    a.reading = set()
    return connection.identify(a, now)

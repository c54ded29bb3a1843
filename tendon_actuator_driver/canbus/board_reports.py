"""What a board's reports tell its link: counters, turns, faults, a reboot's uptime.

A STATUS counts the frames lost from the gaps of its 6-bit counter and extends the
board's wrapping 8-bit turn count to the multi-turn spool angle (`count_turns`); a
HEARTBEAT counts the commands the board missed and tells, by its uptime going back, when
the board booted. Pure bookkeeping on a :class:`~.link.BoardLink`, no state changes: the
link's state is :mod:`.link_machine`'s alone.
"""

from __future__ import annotations

import logging
import math
from typing import Tuple

from . import protocol as p
from .link import BoardLink
from ..runtime.loop_types import MAX_SPOOL_SPEED

_LOG = logging.getLogger(__name__)

HC = p.HALL_COUNTS
TURN_MARGIN = HC / 8
"""Counts beyond what MAX_SPOOL_SPEED allows that a turn count may still step (noise,
frame latency): an eighth of a turn."""


def take_status(a: BoardLink, st: p.Status, rx: float, restarted: bool = False) -> None:
    """Take a STATUS of board `a` received at `rx` (s); `restarted`: it shows a reset."""
    m = p.STATUS_COUNTER_MODULO
    if restarted:
        a.counter = None  # its counters restarted: no gap to count
    if a.counter is not None:
        gap = (st.counter - a.counter - 1) % m
        if gap < m // 2:  # a larger one is a restart or a repeat, not frames lost
            a.stats.status_lost += gap
    a.counter = st.counter
    a.stats.status_frames += 1
    a.last_rx = rx
    a.status = st
    count_turns(a, st, rx, restarted)


def count_turns(a: BoardLink, st: p.Status, rx: float, restarted: bool) -> None:
    """Extend the board's turn count to the multi-turn angle, or say why it cannot be.

    The board's count is taken when its step since the last good reading is one the
    spool can make (at most MAX_SPOOL_SPEED, plus `TURN_MARGIN`). After a reset (its count
    restarted) or an implausible step (a corrupt count, a reset not seen yet) the angle
    carries on by the nearest alias of the Hall reading, when the time since that
    reading is short enough for the alias to be unambiguous (under half a turn at top
    speed); else the length is lost, with the reason, for the loop to unreference. A
    reading with ``hall_error`` changes nothing: it reads NaN, and the next good one
    is judged against the last good one.
    """
    if st.hall_error:
        a.hall_ok = False
        return
    a.hall_ok = True
    counts, wire = st.hall_counts, st.turns
    if restarted:
        a.turns_wire = None
    if not math.isfinite(a.count):
        turns = wire - 256 if wire >= 128 else wire
        chosen = turns * HC + counts
    else:
        gap = max(rx - a.count_rx, 0.0)
        reach = MAX_SPOOL_SPEED * gap / p.HALL_RAD_PER_COUNT + TURN_MARGIN
        nearest = a.count + ((counts - a.count + HC // 2) % HC - HC // 2)
        can_carry = reach < HC / 2
        if a.turns_wire is None:
            chosen = nearest
            if not can_carry:
                lose(a, f"the board reset after {gap * 1e3:.0f} ms without a reading: "
                        "its turns since are unknown")
        else:
            board = (a.turns + (wire - a.turns_wire + 128) % 256 - 128) * HC + counts
            chosen = board
            if abs(board - a.count) > reach:
                a.stats.turns_implausible += 1
                if can_carry:
                    chosen = nearest
                    _LOG.warning("node %d: turn count stepped %+.1f turns in %.0f ms; "
                                 "carried on from the Hall angle", a.node_id,
                                 (board - a.count) / HC, gap * 1e3)
                else:
                    lose(a, f"the board's turn count stepped {(board - a.count) / HC:+.1f} "
                            f"turns over {gap * 1e3:.0f} ms without a reading")
            elif not can_carry:
                a.trusted_gap_at = rx  # taken on the board's word across a long gap
    a.turns = int((chosen - counts) // HC)
    a.turns_wire = wire
    a.count = float(a.turns * HC + counts)
    a.count_rx = rx


def reset_unseen(a: BoardLink, booted: float) -> None:
    """The heartbeat shows a reset at `booted` that no STATUS showed (settings restored).

    The readings since were judged by `count_turns`: a reset among close readings was
    carried (its count steps by whole turns); one that fell in a long gap was taken on the
    board's word, and is lost.
    """
    if booted >= a.count_rx - 0.005:  # no reading since (or too close to tell)
        a.turns_wire = None  # the next one starts its count
    if a.trusted_gap_at >= booted - 0.005:
        lose(a, "the board reset (heartbeat uptime went back) while no reading came: its "
                "turns since are unknown")


def lose(a: BoardLink, why: str) -> None:
    """The length of `a` cannot be trusted any more: say why (the loop unreferences it)."""
    a.stats.turns_lost += 1
    a.turns_lost = why
    _LOG.warning("node %d: length lost: %s", a.node_id, why)


def on_fault(a: BoardLink, f: p.Fault) -> None:
    """Take a fault report of board `a`."""
    a.stats.fault_frames += 1
    if f.active and f.active != a.faults:
        _LOG.error("node %d reports device fault 0x%08X %s", a.node_id, f.active,
                   p.fault_names(f.active))
    a.faults = f.active
    if f.active:
        a.stats.last_fault = f.active


def take_heartbeat(a: BoardLink, hb: p.Heartbeat, rx: float) -> Tuple[float, bool, bool]:
    """Take a heartbeat of board `a` received at `rx`.

    Returns when the board booted (s, from its uptime: late by the frame's latency),
    whether this is its first heartbeat, and whether its uptime went back (it booted
    since the previous one).
    """
    prev = a.heartbeat
    a.stats.heartbeats += 1
    a.heartbeat = hb
    if prev is not None and hb.uptime_ms < prev.uptime_ms:  # rebooted: counters restarted
        a.stats.commands_lost_at_board += hb.cmd_lost
    elif prev is not None:
        a.stats.commands_lost_at_board += (hb.cmd_lost - prev.cmd_lost) & 0xFFFF
    return rx - hb.uptime_ms / 1e3, prev is None, prev is not None and (
        hb.uptime_ms < prev.uptime_ms)

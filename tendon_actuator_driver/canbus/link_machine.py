"""The board link as one state machine: one rule for every frame in every state.

Pure, like ``core/safety.py``: no python-can, no threads, no clock of its own. Frames in
(decoded), frames out (to send); the backend holds the lock, sends what comes back and
wakes its waiters. ``doc/can_protocol.md`` ("The driver's side: the link state machine")
states the same states, rules, invariants and timeouts.

States of one board's link (:class:`~.link.LinkState`)::

    DOWN --bus opens--> UNKNOWN --any frame--> IDENTIFYING --IDENTITY ok--> CONFIGURING
    CONFIGURING --COMMIT ok--> VERIFYING --every key read back, CONFIGURED--> READY
    any heard state --no STATUS for status_timeout--> LOST --STATUS--> IDENTIFYING
    any heard state --reset (STATUS CONFIGURED 0, HEARTBEAT uptime back, an IDENTITY
        unasked)--> IDENTIFYING
    IDENTIFYING/CONFIGURING/VERIFYING --bad identity, refused key, wrong read-back--> REFUSED

The invariants, enforced here and nowhere else:

1. `may_enable`: no enable bit reaches a board unless its link is READY (identity, sign
   conventions and every key verified since it last appeared or reset), its comms latch
   is released, and the command was computed after it became READY;
2. a reset is detected from whichever of its STATUS, HEARTBEAT or IDENTITY comes first,
   and its turn count is carried across it, or the length is declared lost with the
   reason (`board_reports.count_turns`);
3. a board that is heard but not READY within `setup_timeout` faults its actuator
   (``COMM_TIMEOUT``) with the reason in ``comms fault``.

Stale commands (computed before a host stall) are refused by the backend just before
``bus.send``: that is where the time a frame leaves is known.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Dict, Iterable, List, Optional, Tuple, Type

from . import board_reports, protocol as p
from .link import BoardLink, LinkState as S

_LOG = logging.getLogger(__name__)

HEARD = frozenset({S.IDENTIFYING, S.CONFIGURING, S.VERIFYING, S.READY, S.REFUSED})
"""States of a board whose frames are coming."""
SETUP = frozenset({S.IDENTIFYING, S.CONFIGURING, S.VERIFYING})
"""States of a board being checked: it must leave them within `setup_timeout`."""
RESET_DEDUPE = 0.05
"""A board being identified after a reset counted this recently, whose STATUS then shows
CONFIGURED 0, shows that same reset (s); so does its first STATUS since, however late."""
SETUP_TIMEOUT = 1.0
"""A heard board not READY after this long faults its actuator (s; 5 s when emulating)."""
SAME_RESET = 0.005
"""A boot time (from a heartbeat's uptime) within this long (or the status timeout, if
longer) of a reset already counted, or of the board's identity, is not a new reset (s):
the heartbeat's latency."""

Frames = List[p.CanFrame]


class LinkMachine:
    """The rules of every board link of one bus, with the bus's timeouts (s).

    :param status_timeout: no STATUS for this long: the link is LOST.
    :param config_retry: an unanswered IDENTIFY, configuration or read-back is sent again
        after this long.
    :param setup_timeout: a heard board not READY after this long faults its actuator.
    """

    def __init__(self, status_timeout: float, config_retry: float,
                 setup_timeout: float = SETUP_TIMEOUT) -> None:
        self.status_timeout = float(status_timeout)
        self.config_retry = float(config_retry)
        self.setup_timeout = float(setup_timeout)

    # ------------------------------------------------------------------ the invariant

    @staticmethod
    def may_enable(a: BoardLink, computed_at: float) -> bool:
        """Whether a command computed at `computed_at` may carry an enable bit to `a`."""
        return a.state is S.READY and not a.latched and computed_at >= a.ready_since

    # ------------------------------------------------------------------ events

    def on_frame(self, a: BoardLink, frame: object, now: float) -> Frames:
        """Apply the rule of (`a`'s state, `frame`'s type); return the frames to send."""
        rule = TABLE[(a.state, type(frame))]
        return rule(self, a, frame, now)

    def tick(self, a: BoardLink, now: float, heard_until: float) -> Frames:
        """Timeouts and retries at `now`; `heard_until`: frames before it are all taken."""
        if (a.state in HEARD and a.status is not None
                and heard_until - a.last_rx > self.status_timeout):
            _LOG.warning("node %d: no status for %.0f ms, duty forced to zero", a.node_id,
                         (heard_until - a.last_rx) * 1e3)
            return self.enter(a, S.LOST, now)
        out: Frames = []
        if a.state in SETUP and not a.comms_fault and now - a.setup_since > self.setup_timeout:
            a.comms_fault = (f"heard but not ready after {self.setup_timeout:g} s: "
                             f"{self._waiting_for(a)}")
            _LOG.error("node %d: %s", a.node_id, a.comms_fault)
        if a.state is S.IDENTIFYING and now - a.identity_sent_at > self.config_retry:
            out += self._ask_identity(a, now)
        elif a.state in (S.CONFIGURING, S.VERIFYING) and (
                now - a.config_sent_at > self.config_retry):
            # Nothing answered for config_retry: lost frames, or a board that reset
            # meanwhile. Either way the check starts again from its identity.
            out += self.enter(a, S.IDENTIFYING, now)
        elif a.state is S.READY and a.awaiting and now - a.config_sent_at > self.config_retry:
            out += self._push(a, now, a.awaiting - {int(p.ConfigKey.COMMIT)})
        return out

    def bus_opened(self, a: BoardLink, now: float) -> Frames:
        """The bus (re)opened: every board is identified again."""
        if a.state in (S.DOWN, S.UNKNOWN):
            self.enter(a, S.UNKNOWN, now)
            return self._ask_identity(a, now)
        # A heard board stays heard: if it is silent on the new bus it times out.
        return self.enter(a, S.IDENTIFYING, now)

    def bus_failed(self, a: BoardLink, now: float) -> None:
        """The bus failed: a board not heard yet is down with it."""
        if a.state is S.UNKNOWN:
            self.enter(a, S.DOWN, now)

    def closed(self, a: BoardLink, now: float) -> None:
        """The backend closed."""
        self.enter(a, S.DOWN, now)

    @staticmethod
    def commanded(a: BoardLink, zero: bool) -> None:
        """The loop commanded `a` (`zero`: duty 0, tension 0 or disabled): may release."""
        if a.latched and zero and a.state in HEARD:
            a.latched = False
            _LOG.info("node %d: status back, link fault released", a.node_id)

    def live_change(self, a: BoardLink, keys: Iterable[int], now: float) -> Frames:
        """Settings `keys` changed: sent now to a READY board, later to one not heard.

        A board being configured or verified starts its configuration again with every
        setting: its read-back would otherwise compare it with values it was never sent.
        """
        if a.state is S.READY:
            return self._push(a, now, keys)
        if a.state in (S.CONFIGURING, S.VERIFYING):
            a.awaiting, a.reading, a.batch_full = set(), set(), False
            return self.enter(a, S.CONFIGURING, now)
        return []

    # ------------------------------------------------------------------ transitions

    def enter(self, a: BoardLink, state: S, now: float, why: str = "") -> Frames:
        """Enter `state` with its entry actions; the only place a state is set."""
        was, a.state = a.state, state
        if state is not S.READY:
            a.configured = False
            a.ready_since = math.inf
        out: Frames = []
        if state is S.IDENTIFYING:
            a.identity = a.refused_identity = None
            a.refused = ""
            a.awaiting, a.reading, a.batch_full = set(), set(), False
            if was not in SETUP:
                a.setup_since = now
            out += self._ask_identity(a, now)
        elif state is S.CONFIGURING:
            out += self._push(a, now)
        elif state is S.VERIFYING:
            a.config_sent_at = now
            a.batch_full = False
            a.reading = set(a.settings)
            out += [p.make_config(a.node_id, k | p.READ_FLAG, 0.0) for k in sorted(a.reading)]
        elif state is S.READY:
            a.configured = True
            a.config_error = ""
            a.comms_fault = ""
            a.ready_since = now
        elif state is S.LOST:
            a.latched = True
            a.counter = None
            a.stats.timeouts += 1
        elif state is S.REFUSED:
            if not a.refused:
                _LOG.error("node %d refused: %s", a.node_id, why)
            a.refused = why
            a.config_error = why
            a.awaiting, a.reading, a.batch_full = set(), set(), False
            a.comms_fault = ""
        return out

    def _reset(self, a: BoardLink, now: float, what: str) -> Frames:
        """The board rebooted (`what` showed it): count it, identify it again."""
        if what.startswith("it sent IDENTITY"):
            a.turns_wire = None  # its count restarted at boot
        a.stats.board_resets += 1
        a.reset_at = now
        a.status_since_reset = False
        _LOG.warning("node %d reset (%s); identifying and configuring it again",
                     a.node_id, what)
        return self.enter(a, S.IDENTIFYING, now)

    def _ready_if_done(self, a: BoardLink, now: float) -> Frames:
        st = a.status
        if (a.state is S.VERIFYING and not a.awaiting and not a.reading
                and st is not None and st.flags & p.StatusFlag.CONFIGURED):
            return self.enter(a, S.READY, now)
        return []

    @staticmethod
    def _waiting_for(a: BoardLink) -> str:
        if a.state is S.IDENTIFYING:
            return "no answer to IDENTIFY (no IDENTITY frame)"
        if a.state is S.CONFIGURING:
            keys = ", ".join(key_name(k) for k in sorted(a.awaiting))
            return f"configuration unacknowledged ({keys or 'STATUS CONFIGURED 0'})"
        keys = ", ".join(key_name(k) for k in sorted(a.reading))
        return f"read-back unanswered ({keys or 'STATUS CONFIGURED 0'})"

    # ------------------------------------------------------------------ what is sent

    @staticmethod
    def _ask_identity(a: BoardLink, now: float) -> Frames:
        a.identity_sent_at = now
        return [p.make_config(a.node_id, p.ConfigKey.IDENTIFY, 0.0)]

    @staticmethod
    def _push(a: BoardLink, now: float, keys: Optional[Iterable[int]] = None) -> Frames:
        """Settings `keys` (default: all, then read back), then a COMMIT counting them."""
        full = keys is None
        keys = sorted(set(a.settings if keys is None else keys))
        frames = [p.make_config(a.node_id, k, a.settings[k]) for k in keys]
        frames.append(p.make_config(a.node_id, p.ConfigKey.COMMIT, float(len(keys))))
        a.awaiting |= set(keys) | {int(p.ConfigKey.COMMIT)}
        a.batch_full = a.batch_full or full
        a.config_sent_at = now
        a.stats.config_pushes += 1
        return frames

    # ------------------------------------------------------------------ the rules

    def _status(self, a: BoardLink, st: p.Status, now: float) -> Frames:
        was = a.status
        lost_config = not st.flags & p.StatusFlag.CONFIGURED
        # It lost its configuration: it was configured (its last STATUS said so, or it
        # accepted our COMMIT), and is not now.
        restarted = lost_config and was is not None and bool(
            was.flags & p.StatusFlag.CONFIGURED)
        # Its first STATUS since a reset counted is that reset's, however late it comes.
        first_since_reset, a.status_since_reset = not a.status_since_reset, True
        board_reports.take_status(a, st, now, restarted=restarted)
        if lost_config and (a.state in (S.VERIFYING, S.READY) or restarted and not (
                a.state in SETUP
                and (first_since_reset or now - a.reset_at < RESET_DEDUPE))):
            return self._reset(a, now, "its STATUS shows CONFIGURED 0")
        if a.state in (S.UNKNOWN, S.LOST):
            if a.state is S.LOST:
                _LOG.info("node %d: status frames back; identifying it again", a.node_id)
            return self.enter(a, S.IDENTIFYING, now)
        return self._ready_if_done(a, now)

    def _ignore_status(self, a: BoardLink, st: p.Status, now: float) -> Frames:
        return []

    def _heartbeat(self, a: BoardLink, hb: p.Heartbeat, now: float) -> Frames:
        booted, first, back = board_reports.take_heartbeat(a, hb, now)
        # It booted after it told us who it is, and no reset since was counted: all that
        # was verified is void. Its uptime going back proves a boot, verified before it
        # unless its identity came after that boot; a first heartbeat's boot time is late
        # by the frame's latency, and only a boot `slack` after the identity counts.
        # Its uptime going back proves a boot whether or not an identity is in effect (a
        # refused board, one being identified): its turn count restarted all the same.
        slack = max(SAME_RESET, self.status_timeout)
        if ((back and a.identified_at < booted and a.reset_at < booted - SAME_RESET)
                or (first and math.isfinite(a.identified_at)
                    and booted > a.identified_at + slack and a.reset_at < booted - slack)):
            board_reports.reset_unseen(a, booted)
            a.status = None  # its flags from before the reset tell nothing now
            a.identified_at = -math.inf
            if a.state is S.LOST:  # it is identified again when its status is back
                a.stats.board_resets += 1
                a.reset_at = now
                a.status_since_reset = False
                return []
            return self._reset(a, now, "its HEARTBEAT shows it booted since it identified")
        if a.state is S.UNKNOWN:
            return self.enter(a, S.IDENTIFYING, now)
        return []

    def _identity(self, a: BoardLink, ident: p.Identity, now: float) -> Frames:
        """The answer to IDENTIFY (UNKNOWN, IDENTIFYING)."""
        if a.state is S.UNKNOWN:
            a.setup_since = now
        a.refused_identity = ident
        if ident.protocol != p.PROTOCOL_VERSION:
            return self.enter(a, S.REFUSED, now, (
                f"identity: board speaks protocol {ident.protocol}, the driver "
                f"{p.PROTOCOL_VERSION}; update its firmware or the driver"))
        if ident.conventions != p.REQUIRED_CONVENTIONS:
            missing = p.Convention(p.REQUIRED_CONVENTIONS & ~ident.conventions)
            names = "|".join(c.name for c in p.Convention if c & missing)
            return self.enter(a, S.REFUSED, now, (
                f"sign conventions 0x{ident.conventions:02X} differ from the protocol's "
                f"0x{p.REQUIRED_CONVENTIONS:02X} (not: {names}); fix the board's wiring "
                "or firmware signs"))
        a.identity, a.refused_identity = ident, None
        a.identified_at = now
        return self.enter(a, S.CONFIGURING, now)

    def _identity_unasked(self, a: BoardLink, ident: p.Identity, now: float) -> Frames:
        """CONFIGURING, VERIFYING, READY, REFUSED: a repeat, or the board (re)booted."""
        known = a.identity or a.refused_identity
        if ident == known and a.state is not S.READY:
            return []  # a late answer to one of our IDENTIFYs
        a.stats.unsolicited_identities += 1
        # A board sends IDENTITY unasked when it boots: it is identified from it anew.
        out = self._reset(a, now, "it sent IDENTITY unasked")
        return out + self._identity(a, ident, now)

    def _identity_lost(self, a: BoardLink, ident: p.Identity, now: float) -> Frames:
        a.stats.unsolicited_identities += 1  # it is identified when its status is back
        return []

    def _ack(self, a: BoardLink, ack: p.ConfigAck, now: float) -> Frames:
        key = ack.key
        if key in a.awaiting or key & ~p.READ_FLAG in a.reading:
            a.config_sent_at = now  # progress: the retry runs from the last answer
        if key == p.ConfigKey.CLEAR_FAULTS:
            a.clear_acked = True
            a.clear_left = int(ack.value) if math.isfinite(ack.value) else -1
            return []
        if key == p.ConfigKey.IDENTIFY and a.state in (S.UNKNOWN, S.IDENTIFYING):
            return self.enter(a, S.REFUSED, now, (
                f"identity: the board does not answer IDENTIFY ({ack.result.name}); it "
                "does not speak protocol 2"))
        if key & p.READ_FLAG and a.state is S.VERIFYING and key & ~p.READ_FLAG in a.reading:
            k = key & ~p.READ_FLAG
            want = a.settings[k]
            a.reading.discard(k)
            if not (ack.result == p.ConfigResult.OK and p.to_float32(want) == ack.value):
                return self.enter(a, S.REFUSED, now, (
                    f"read-back of {key_name(k)}: the board holds {ack.value:g}, the "
                    f"driver sent {want:g}"))
            return self._ready_if_done(a, now)
        if key in a.awaiting and key == p.ConfigKey.COMMIT:
            if ack.result != p.ConfigResult.OK:  # a write lost, or a reset: start again
                a.stats.commits_refused += 1
                return self.enter(a, S.IDENTIFYING, now)
            a.awaiting.discard(key)
            if a.state is S.CONFIGURING and a.batch_full and not a.awaiting:
                return self.enter(a, S.VERIFYING, now)
            return []
        if key in a.awaiting:
            a.awaiting.discard(key)
            if ack.result != p.ConfigResult.OK:
                a.stats.config_rejected += 1
                return self.enter(a, S.REFUSED, now, (
                    f"the board refused {key_name(key)} = "
                    f"{a.settings.get(key, math.nan):g}: {ack.result.name}"))
            return []
        a.stats.unsolicited_acks += 1  # asked for nothing (or answered already): ignored
        return []

    def _ack_refused(self, a: BoardLink, ack: p.ConfigAck, now: float) -> Frames:
        """REFUSED: the rest of the check's answers change nothing; CLEAR_FAULTS still counts."""
        if ack.key == p.ConfigKey.CLEAR_FAULTS:
            return self._ack(a, ack, now)
        return []

    def _fault(self, a: BoardLink, f: p.Fault, now: float) -> Frames:
        board_reports.on_fault(a, f)
        return []

    def _control(self, a: BoardLink, terms: p.ControlTerms, now: float) -> Frames:
        a.terms = terms
        a.stats.control_frames += 1
        return []


Rule = Callable[[LinkMachine, BoardLink, object, float], Frames]
_M = LinkMachine
_FRAMES: Tuple[Type, ...] = (p.Status, p.Heartbeat, p.Identity, p.ConfigAck, p.Fault,
                             p.ControlTerms)

TABLE: Dict[Tuple[S, Type], Rule] = {}
"""(state, frame type) -> the rule that answers it: every frame in every state."""
for _s in S:
    TABLE.update({(_s, p.Status): _M._status, (_s, p.Heartbeat): _M._heartbeat,
                  (_s, p.ConfigAck): _M._ack, (_s, p.Fault): _M._fault,
                  (_s, p.ControlTerms): _M._control})
    TABLE[(_s, p.Identity)] = {
        S.UNKNOWN: _M._identity, S.IDENTIFYING: _M._identity, S.LOST: _M._identity_lost,
        S.DOWN: _M._identity_lost,
    }.get(_s, _M._identity_unasked)
TABLE[(S.DOWN, p.Status)] = _M._ignore_status  # no bus: a frame from a closed one
TABLE[(S.REFUSED, p.ConfigAck)] = _M._ack_refused


def receive_time(stamp: float, now: float, wall_now: float) -> float:
    """When a frame stamped `stamp` (s since the epoch) was received, on the clock of `now`.

    python-can stamps a frame on arrival (the kernel's receive time on socketcan, the send
    time on virtual); `wall_now` is the epoch time at `now`. A stamp missing, from the
    future or from another time base (more than 10 s old) is taken as `now`.
    """
    if not stamp:
        return now
    rx = now - (wall_now - stamp)
    return rx if now - 10.0 < rx <= now else now


def key_name(key: int) -> str:
    """The ConfigKey name of `key`, or its number."""
    try:
        return p.ConfigKey(key).name
    except ValueError:
        return f"key 0x{key:02X}"

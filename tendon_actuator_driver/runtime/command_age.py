"""What a command's age is judged by: its publisher's stamps and when DDS received it.

Pure (no rclpy), so the policy is tested with explicit times. Three times can be known
of a command, all as ns since the epoch:

* ``source_ns``: the publisher's DDS source timestamp, by *its* system clock;
* ``stamp_ns``: a header stamp (JointState commands), by the publisher's ROS clock,
  already brought to this host's system clock when this node runs on simulated time;
* ``received_ns``: when DDS in this process received the sample (its
  ``received_timestamp``), by *this* host's system clock, taken by the middleware's own
  thread: a command that arrived before this process stalled is old after the stall,
  however late the intake's thread gets round to it.

The age the control loop checks against ``command_max_age`` is measured from the
earliest of them (`CommandTime.basis_ns`): a publisher stamp that is earlier than the
receipt says how long the command travelled (or waited while this process was stopped,
DDS included), and the receipt says how long it waited here. A publisher stamp *later*
than the receipt (the publisher's clock is ahead of this host's) cannot say how long
the command travelled: by up to `CLOCK_AHEAD_LIMIT_NS` it is taken on the receipt's
word, so an age is judged at most that much short; further ahead, the command is refused
(`judge`), since a clock 10 s ahead would otherwise make any delayed command look fresh.
A command delayed by about as much as its publisher's clock is ahead looks in step, so
each publisher's clock is watched (`PublisherClock`): once seen ahead, its commands are
refused until it has been in step for `CLOCK_TRUST_AFTER_S`.
A publisher whose clock is behind by more than ``command_max_age`` has its commands
refused as stale, rightly so: their age cannot be told from a delay either.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Tuple

#: A publisher stamp at most this much later than the command's receipt is taken as
#: clock jitter (ns): two hosts kept in step by NTP or PTP agree to well under this.
#: Later still, the command is refused: its age cannot be judged.
CLOCK_AHEAD_LIMIT_NS = 50_000_000
#: A publisher seen ahead is trusted again after this long (s, steady time here) of
#: messages all within the limit.
CLOCK_TRUST_AFTER_S = 10.0


@dataclass(frozen=True)
class CommandTime:
    """When one command was sent and received, and by whom (every time in ns; 0: unknown)."""

    source_ns: int = 0
    """The publisher's DDS source timestamp (its system clock)."""
    received_ns: int = 0
    """When DDS in this process received it (this host's system clock)."""
    publisher: str = ''
    """The publisher's GID, hex; empty if the middleware gave none."""
    topic: str = ''
    stamp_ns: int = 0
    """A header stamp, on this host's system clock's time line; 0: unstamped."""
    ahead_seen_ns: int = 0
    """How far ahead the publisher's clock was seen lately (`PublisherClock`); 0: not."""

    def with_stamp(self, stamp_ns: int) -> 'CommandTime':
        """This time with a header stamp (0 stays unstamped)."""
        return replace(self, stamp_ns=stamp_ns)

    @property
    def basis_ns(self) -> int:
        """The time the command's age is measured from: the earliest known; 0 if none."""
        known = [t for t in (self.source_ns, self.received_ns, self.stamp_ns) if t != 0]
        return min(known) if known else 0

    @property
    def ahead_ns(self) -> int:
        """How much later than its receipt the publisher stamped it (ns; 0 if unknown)."""
        if not self.received_ns:
            return 0
        stamps = [t for t in (self.source_ns, self.stamp_ns) if t != 0]
        return max((t - self.received_ns for t in stamps), default=0)

    def who(self) -> str:
        """The publisher, for a log line: its GID, topic, and how its clock compares."""
        out = f'publisher {self.publisher}' if self.publisher else 'a publisher'
        if self.topic:
            out += f' on {self.topic}'
        if self.source_ns and self.received_ns:
            offset = (self.source_ns - self.received_ns) * 1e-9
            out += f', source timestamp {offset:+.3f} s from its receipt here'
        return out


#: A command of which nothing is known.
NO_TIME = CommandTime()


def judge(t: CommandTime, max_age: float) -> Tuple[int, Optional[str]]:
    """(the time to measure the command's age from, why it is refused or None).

    `max_age` is the actuator's ``command_max_age`` (s); 0 turns every check off (and
    then the time returned is 0: no age).
    """
    if max_age <= 0.0:
        return 0, None
    ahead = t.ahead_ns
    limit = f'more than {CLOCK_AHEAD_LIMIT_NS * 1e-9:g} s'
    if ahead > CLOCK_AHEAD_LIMIT_NS:
        what = 'header stamp' if t.stamp_ns and t.stamp_ns - t.received_ns == ahead \
            else 'source timestamp'
        return 0, (f"publisher's clock ahead: its {what} is {ahead * 1e-9:.3f} s later "
                   f'than this host received the command ({limit}), so its age cannot '
                   'be judged')
    if t.ahead_seen_ns > CLOCK_AHEAD_LIMIT_NS:
        return 0, (f"publisher's clock ahead: it was seen {t.ahead_seen_ns * 1e-9:.3f} s "
                   f"ahead of this host's ({limit}) and has not been in step for "
                   f'{CLOCK_TRUST_AFTER_S:g} s since, so its age cannot be judged')
    return t.basis_ns, None


class PublisherClock:
    """How far ahead of this host one publisher's clock has been seen lately.

    Fed each of its messages' source timestamp and receipt (`observe`): a message more
    than CLOCK_AHEAD_LIMIT_NS ahead makes it suspect, and it stays so until its messages
    have all been within the limit for CLOCK_TRUST_AFTER_S. So a command it sent while
    this process was stopped, delayed by about as much as its clock is ahead, is refused
    with the others rather than taken as fresh.
    """

    __slots__ = ('ahead_ns', '_in_step_since')

    def __init__(self) -> None:
        self.ahead_ns = 0  # as far ahead as it was last seen; 0: in step
        self._in_step_since: Optional[float] = None

    def observe(self, source_ns: int, received_ns: int, now_s: float) -> int:
        """Note one message (ns since the epoch; `now_s` steady time); return `ahead_ns`."""
        if not source_ns or not received_ns:
            return self.ahead_ns
        ahead = source_ns - received_ns
        if ahead > CLOCK_AHEAD_LIMIT_NS:
            self.ahead_ns, self._in_step_since = ahead, None
        elif self.ahead_ns:
            if self._in_step_since is None:
                self._in_step_since = now_s
            elif now_s - self._in_step_since >= CLOCK_TRUST_AFTER_S:
                self.ahead_ns, self._in_step_since = 0, None
        return self.ahead_ns


__all__ = ['CLOCK_AHEAD_LIMIT_NS', 'CLOCK_TRUST_AFTER_S', 'CommandTime', 'NO_TIME',
           'PublisherClock', 'judge']

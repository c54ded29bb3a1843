"""What a command's age is judged by (`command_age`), with explicit times: no DDS, no clock.

A command's age runs from the earliest of its publisher's source timestamp, its header
stamp (JointState) and its receipt by DDS here; a publisher stamp more than
CLOCK_AHEAD_LIMIT_NS later than the receipt is refused, since no age can be told from
it. The reproductions are issue 21, item 4's: a publisher 10 s ahead had a command sent
during a stall applied on resume; header stamps were not looked at.
"""

from __future__ import annotations

from hypothesis import given, settings, strategies as st
import pytest

from tendon_actuator_driver.runtime.command_age import (
    CLOCK_AHEAD_LIMIT_NS, CommandTime, judge, PublisherClock)

S = 1_000_000_000  # ns
MS = 1_000_000
T0 = 1_800_000_000 * S  # an epoch time, this host's clock


def judged_age(when: CommandTime, max_age: float, now_ns: int):
    """Return the age (s) the control loop checks, or the refusal (as ControlLoop.command)."""
    basis, reason = judge(when, max_age)
    if reason is not None:
        return reason
    return (now_ns - basis) * 1e-9 if basis else 0.0


def taken(when: CommandTime, max_age: float, now_ns: int) -> bool:
    a = judged_age(when, max_age, now_ns)
    return not isinstance(a, str) and not a > max_age


def test_a_publisher_10_s_ahead_sending_during_a_2_s_stall_is_refused():
    # Sent at T0 (by this host's clock) while the node was stopped; DDS here receives it
    # on resume, 2 s later. Before: age = now - source = -8 s, applied.
    when = CommandTime(source_ns=T0 + 10 * S, received_ns=T0 + 2 * S, publisher='ab')
    reason = judged_age(when, 0.5, T0 + 2 * S + MS)
    assert isinstance(reason, str) and "clock ahead" in reason and '8.000 s' in reason


def test_a_publisher_ahead_within_the_limit_sending_during_a_stall_is_stale():
    # The board/host case: a 0.35 s stall, command_max_age 0.1 s, the publisher 30 ms ahead.
    when = CommandTime(source_ns=T0 + 30 * MS, received_ns=T0 + 350 * MS)
    assert judged_age(when, 0.1, T0 + 351 * MS) == pytest.approx(0.321)
    assert not taken(when, 0.1, T0 + 351 * MS)


def test_a_command_received_before_the_nodes_stall_is_stale_after_it():
    # Received by DDS at once, processed 2 s later (the intake's thread was stopped):
    # its receipt says how long it waited here, even from a clock 40 ms ahead.
    for offset in (0, 40 * MS):
        when = CommandTime(source_ns=T0 + offset, received_ns=T0 + MS // 2)
        assert judged_age(when, 0.5, T0 + 2 * S) == pytest.approx(2.0, abs=0.001)


def test_a_fresh_command_is_taken_from_a_clock_in_step_or_slightly_ahead():
    for offset in (-10 * MS, 0, CLOCK_AHEAD_LIMIT_NS):
        when = CommandTime(source_ns=T0 + offset, received_ns=T0 + MS // 10)
        assert taken(when, 0.5, T0 + MS), offset


def test_a_publisher_2_s_behind_has_every_command_refused_as_stale():
    when = CommandTime(source_ns=T0 - 2 * S, received_ns=T0)
    assert judged_age(when, 0.5, T0 + MS) == pytest.approx(2.001)


@pytest.mark.parametrize('stamp, refused', [
    (T0 - 1_000_000 * S, 'stale'),     # now - 1e6 s
    (T0 + 3600 * S, 'clock ahead'),    # now + 1 h
    (0, None),                         # unstamped: the DDS timestamps alone count
    (T0 - 10 * MS, None),              # stamped just before it was sent
    (-5 * S, 'stale'),                 # before the epoch
])
def test_joint_state_header_stamps_are_checked(stamp, refused):
    # Reproduction: stamps of now - 1e6 s, now + 1 h and 0 were all taken before.
    when = CommandTime(source_ns=T0, received_ns=T0 + MS // 10).with_stamp(stamp)
    a = judged_age(when, 0.5, T0 + MS)
    if refused is None:
        assert a < 0.5
    elif refused == 'stale':
        assert a > 0.5
    else:
        assert isinstance(a, str) and 'header stamp' in a and refused in a


def test_max_age_zero_checks_nothing():
    when = CommandTime(source_ns=T0 + 3600 * S, received_ns=T0).with_stamp(1)
    assert judge(when, 0.0) == (0, None)


def test_a_command_delayed_as_much_as_its_clock_is_ahead_is_refused():
    # 2 s ahead, and this command waited 2 s (the node was stopped): its source
    # timestamp and receipt agree, but the publisher's earlier commands gave it away.
    clock = PublisherClock()
    assert clock.observe(T0 - S + 2 * S, T0 - S, now_s=100.0) == 2 * S
    seen = clock.observe(T0 + 2 * S, T0 + 2 * S, now_s=103.0)
    when = CommandTime(source_ns=T0 + 2 * S, received_ns=T0 + 2 * S, ahead_seen_ns=seen)
    reason = judged_age(when, 0.5, T0 + 2 * S + MS)
    assert isinstance(reason, str) and 'seen 2.000 s ahead' in reason


def test_a_publisher_is_trusted_again_after_its_clock_kept_in_step():
    clock = PublisherClock()
    clock.observe(T0 + 2 * S, T0, now_s=0.0)
    for k in range(1, 12):  # a message a second, its clock now in step
        seen = clock.observe(T0 + k * S, T0 + k * S + MS, now_s=float(k))
    assert seen == 0
    assert clock.observe(T0 + 3 * S + 20 * S, T0 + 20 * S, now_s=20.0) == 3 * S


@settings(max_examples=300, deadline=None)
@given(offset=st.integers(-5 * S, 20 * S), delay=st.integers(0, 5 * S),
       waited=st.integers(0, 3 * S), max_age=st.sampled_from([0.05, 0.1, 0.5, 2.0]),
       earlier_delay=st.integers(0, 2 * MS))
def test_no_command_older_than_max_age_plus_the_limit_is_taken(
        offset, delay, waited, max_age, earlier_delay):
    # The publisher's clock is `offset` from this host's. It sent a command 1 s before
    # (received `earlier_delay` later), then this one at T0 (by this host's clock),
    # received by DDS here `delay` later (in transit, or while this process was
    # stopped), taken by the loop `waited` after that.
    clock = PublisherClock()
    clock.observe(T0 - S + offset, T0 - S + earlier_delay, now_s=0.0)
    seen = clock.observe(T0 + offset, T0 + delay, now_s=1.0 + delay * 1e-9)
    when = CommandTime(source_ns=T0 + offset, received_ns=T0 + delay, ahead_seen_ns=seen)
    now = T0 + delay + waited
    true_age = (delay + waited) * 1e-9
    if true_age > max_age + (CLOCK_AHEAD_LIMIT_NS + 2 * MS) * 1e-9:
        assert not taken(when, max_age, now)
    if 0 <= -offset < max_age * S - (delay + waited) - 1000 or (
            0 <= offset <= CLOCK_AHEAD_LIMIT_NS and true_age < max_age - 1e-6):
        # a fresh enough command from a clock in step within the limits is taken
        assert taken(when, max_age, now)

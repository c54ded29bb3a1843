"""The board link as one state machine: its invariants, bug by bug and by a model.

Every test drives the real `CanBackend` over a python-can virtual bus, step by step on a
clock of its own (`link_rig.Rig`), against adversarial boards written from
``doc/can_protocol.md`` alone. The invariants checked after every step:

- no enable bit reaches a board until its identity, sign conventions and every key have
  been verified since it last booted or reappeared (`Rig.violations`);
- no command older than the board's watchdog is sent enabled (host stall);
- the length is the spool's, or the backend said why it cannot be (`turns_lost`).
"""

import math
import os

import pytest
from hypothesis import HealthCheck, Phase, settings, strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from link_rig import HC, Rig, RigBus
from tendon_actuator_driver.canbus import protocol as p


@pytest.fixture
def rig():
    made = []

    def make(**kw) -> Rig:
        r = Rig(**kw)
        made.append(r)
        return r
    yield make
    for r in made:
        r.close()


def ready(r: Rig, seconds: float = 0.2) -> None:
    """Run until every board is driven (enabled), and check it is."""
    r.run(seconds)
    for k in r.boards:
        assert r.enabled(k, since=r.t - 0.01), f"node {k} not driven"
    assert r.violations == []


def lost_turns(r: Rig) -> dict:
    """Why the backend says each length cannot be trusted, since the last call."""
    r.read()
    lost, r.lost = r.lost, {}
    return lost


# ------------------------------------------------------------------ issue 23, bugs 1-8

def test_bug1_a_board_back_after_a_timeout_is_identified_again(rig):
    r = rig()
    ready(r)
    r.silence(1)
    r.run(0.3, enable=False)
    assert r.backend.link_state(0) == "timeout"
    r.boards[1].conventions = 0x03  # another board (or firmware) answers now
    r.silence(1, False)
    r.run(0.1, enable=False)
    r.run(0.3)
    assert not r.enabled(1, since=r.t - 0.3)
    assert r.violations == []
    assert "DUTY_REELS_IN" in r.backend.diagnostics()[0]["board refused"]


@pytest.mark.parametrize("status_first", [True, False])
def test_bug2_a_reset_keeps_the_turns_whatever_frame_comes_first(rig, status_first):
    r = rig()
    r.boards[1].restores = True
    ready(r)
    want = r.length() - r.true_length(1)
    r.reset(1, announce=False)
    r.step(status=status_first, heartbeat=not status_first)
    r.step(status=True, heartbeat=True)
    r.run(0.2)
    assert lost_turns(r) == {} and r.length() - r.true_length(1) == pytest.approx(want)
    assert r.violations == []
    assert r.backend.link_stats(0).board_resets == 1


def test_bug3_a_hall_error_after_a_reset_keeps_the_turns(rig):
    r = rig()
    ready(r)
    want = r.length() - r.true_length(1)
    r.reset(1)
    r.step()
    r.boards[1].hall_error = True
    r.step()
    r.boards[1].hall_error = False
    r.run(0.3)
    assert lost_turns(r) == {} and r.length() - r.true_length(1) == pytest.approx(want)
    assert r.violations == []


@pytest.mark.parametrize("lie", [False, True])
def test_bug4_no_enable_before_the_read_back_is_verified(rig, lie):
    r = rig()
    ready(r)
    if lie:
        r.boards[1].lie = {int(p.ConfigKey.WATCHDOG_TIMEOUT_MS): 1234.0}
    r.reset(1)
    r.run(0.3)
    assert r.violations == []
    assert r.enabled(1, since=r.t - 0.01) is not lie
    if lie:
        assert "read-back of WATCHDOG_TIMEOUT_MS" in r.backend.diagnostics()[0]["board refused"]


@pytest.mark.parametrize("location", ["board", "host"])
def test_bug5_a_command_computed_before_a_stall_is_never_sent_enabled(rig, location):
    r = rig(locations=[location])
    ready(r, 0.3)
    r.cycle(duty_mode=location == "host", stall_after_read=2.0)
    assert r.violations == []
    assert r.sent[-1].enable is False and r.backend.bus_stats().stale_commands == 1


def test_bug6_a_board_that_never_identifies_faults_its_actuator_with_the_reason(rig):
    r = rig()
    r.boards[1].deaf = {int(p.ConfigKey.IDENTIFY)}
    r.run(0.5)
    assert not r.backend.read().device_faults[0] & p.DeviceFault.COMM_TIMEOUT
    r.run(1.0)
    assert r.backend.read().device_faults[0] & p.DeviceFault.COMM_TIMEOUT
    assert "IDENTIFY" in r.backend.diagnostics()[0].get("comms fault", "")
    assert not r.enabled(1)
    r.boards[1].deaf = set()  # it answers at last: the reason goes, the fault is the loop's
    r.run(0.3)
    assert "comms fault" not in r.backend.diagnostics()[0]
    assert not r.backend.read().device_faults[0] & p.DeviceFault.COMM_TIMEOUT


def test_bug7_an_implausible_turn_count_is_not_taken(rig):
    r = rig()
    ready(r)
    want = r.length() - r.true_length(1)
    b = r.boards[1]
    b.base -= 100 * HC  # one STATUS says turns + 100
    r.step()
    b.base += 100 * HC
    r.run(0.1)
    assert r.length() - r.true_length(1) == pytest.approx(want)
    assert r.backend.link_stats(0).turns_implausible >= 1


def test_bug8_diagnostics_counters_and_messages(rig):
    r = rig()
    b = r.boards[1]
    b.refuse = {int(p.ConfigKey.CURRENT_LIMIT_A): 1}
    r.run(0.3)
    d = r.backend.diagnostics()[0]
    assert "CURRENT_LIMIT_A" in d["config error"] and not r.enabled(1)
    r.reset(1)  # accepted after the reset: the old error goes
    r.run(0.3)
    assert r.backend.diagnostics()[0]["config error"] == "" and r.enabled(1, r.t - 0.01)
    # An unsolicited CONFIG_ACK is counted, and changes nothing.
    r.emit(p.make_config_ack(1, p.ConfigKey.KP, p.ConfigResult.OK, 99.0))
    r.run(0.05)
    assert r.backend.link_stats(0).unsolicited_acks == 1 and r.enabled(1, r.t - 0.01)
    # An unsolicited IDENTITY of another protocol: the board announced a reboot as
    # another board; it is identified from it, and refused, by the stated rule.
    b.protocol = 1
    r.emit(b.identity())
    r.run(0.05)
    assert "protocol 1" in r.backend.diagnostics()[0]["board refused"]
    assert not r.enabled(1, r.t - 0.04) and r.violations == []


def test_bug8_conventions_are_named_not_a_python_enum(rig):
    r = rig()
    r.boards[1].conventions = 0x01
    r.run(0.2)
    why = r.backend.diagnostics()[0]["board refused"]
    assert "CURRENT_WITH_DUTY|DUTY_REELS_IN" in why and "<" not in why


def test_bug8_own_frames_echoed_back_are_not_unknown(rig):
    r = rig(bus_kwargs={"receive_own_messages": True})
    ready(r)
    s = r.backend.bus_stats()
    assert s.unknown == 0 and s.driver_frames > 0


# ------------------------------------------------------------------ issue 22, item 4

class LateBus(RigBus):
    """The rig's bus, whose reader is descheduled right after a recv found nothing."""

    late = 0.0

    def _recv_internal(self, timeout):
        msg, filtered = super()._recv_internal(timeout)
        if msg is None and self.late:
            # Late by `late`: the boards kept talking meanwhile, the frames wait.
            self.rig.t += self.late
            self.late = 0.0
            for b in self.rig.boards.values():
                self.rig.emit(b.status())
        return msg, filtered


def test_issue22_a_late_reader_does_not_time_a_talking_board_out(rig):
    r = rig(bus_class=LateBus)
    ready(r)
    r.backend._bus.late = 0.3
    r.step()
    r.backend.poll()
    assert r.backend.link_state(0) == "up" and r.backend.link_stats(0).timeouts == 0


# ------------------------------------------------------------------ the model

class LinkModel(RuleBasedStateMachine):
    """Random sequences of what a board, the bus and the host can do to the link."""

    @initialize(host=st.booleans())
    def start(self, host):
        self.rig = Rig(locations=["host" if host else "board"])
        self.host = host
        self.rig.run(0.02, duty_mode=host)
        self.offset = None
        self.unreferenced = False
        self.told = -math.inf

    def space_boot(self):
        """Let 10 ms pass since the last boot the driver was told of, then reboot now.

        Two boots within SAME_RESET (5 ms: a heartbeat's latency) are one reset by the
        document's rule; a board whose second boot shows in nothing else is not seen.
        """
        if self.rig.t - self.told < 0.01:
            self.rig.run(0.01, duty_mode=self.host)
        self.told = self.rig.t

    def teardown(self):
        self.rig.close()

    @rule(ms=st.integers(1, 60), enable=st.booleans())
    def run(self, ms, enable):
        self.rig.run(ms / 1000, enable=enable, duty_mode=self.host)

    @rule(turns=st.integers(-3, 3))
    def move(self, turns):
        # Slowly: at most a quarter turn per step of 1 ms... spread over steps.
        b = self.rig.boards[1]
        for _ in range(abs(turns) * 8):
            b.true_count += (HC // 8) * (1 if turns > 0 else -1)
            self.rig.step(heartbeat=False)
            self.rig.cycle(duty_mode=self.host)

    @rule(restores=st.booleans(), announce=st.booleans(), status_first=st.booleans(),
          hall_error=st.booleans())
    def reset(self, restores, announce, status_first, hall_error):
        b = self.rig.boards[1]
        b.restores = restores
        self.space_boot()
        self.rig.reset(1, announce=announce)
        self.rig.step(status=status_first, heartbeat=not status_first)
        if hall_error:
            self.hall_error()
        self.rig.run(0.01, duty_mode=self.host)

    @rule(ms=st.integers(50, 300), swap=st.booleans())
    def silence(self, ms, swap):
        b = self.rig.boards[1]
        self.rig.silence(1)
        self.rig.run(ms / 1000, enable=False, duty_mode=self.host)
        self.rig.silence(1, False)
        if swap:  # another board (or firmware) was plugged in meanwhile: it booted
            self.space_boot()
            b.conventions ^= 0x04
            self.rig.reset(1, announce=False)
        # The loop commands zero while the link is faulted, then drives again.
        self.rig.run(0.01, enable=False, duty_mode=self.host)
        self.rig.run(0.02, duty_mode=self.host)

    @rule(stall=st.floats(0.05, 3.0))
    def host_stall(self, stall):
        self.rig.cycle(duty_mode=self.host, stall_after_read=stall)

    @rule(lie=st.booleans())
    def lie(self, lie):
        b = self.rig.boards[1]
        b.lie = {int(p.ConfigKey.DUTY_LIMIT): 0.5} if lie else {}

    @rule(conventions=st.sampled_from([p.REQUIRED_CONVENTIONS, 0x03]),
          protocol=st.sampled_from([2, 1]))
    def identity_change(self, conventions, protocol):
        b = self.rig.boards[1]
        self.space_boot()
        b.conventions, b.protocol = conventions, protocol
        self.rig.reset(1)

    @rule(kind=st.sampled_from(["identity", "ack", "fault", "commit"]))
    def unsolicited(self, kind):
        b = self.rig.boards[1]
        frame = {"identity": b.identity(),
                 "ack": p.make_config_ack(1, p.ConfigKey.KP, p.ConfigResult.OK, 1.0),
                 "commit": p.make_config_ack(1, p.ConfigKey.COMMIT, p.ConfigResult.OK, 0.0),
                 "fault": p.make_fault(1, 0, 0)}[kind]
        self.rig.emit(frame)
        if kind == "identity":  # the driver takes it as a boot
            self.told = self.rig.t

    @rule()
    def duplicate_and_reorder(self):
        b = self.rig.boards[1]
        self.rig.pending = [b.status(), b.heartbeat(self.rig.t), b.status()]

    @rule()
    def hall_error(self):
        b = self.rig.boards[1]
        b.hall_error = True
        self.rig.step()
        b.hall_error = False

    @invariant()
    def no_violation(self):
        assert self.rig.violations == []

    @invariant()
    def length_is_right_or_unreferenced(self):
        r = self.rig
        if lost_turns(r):
            self.offset = None  # the driver said why: a new reference is needed
        got = r.length()
        if math.isnan(got):
            return
        diff = got - r.true_length(1)
        if self.offset is None:
            self.offset = diff
        assert abs(diff - self.offset) < HC / 2, "the length is silently wrong"


TestLinkModel = LinkModel.TestCase
TestLinkModel.settings = settings(
    max_examples=int(os.environ.get("LINK_MODEL_EXAMPLES", 30)), stateful_step_count=10,
    deadline=None, derandomize=not os.environ.get("LINK_MODEL_RANDOM"),
    # No shrinking in CI (its time); LINK_MODEL_SHRINK=1 shrinks what a random run finds.
    phases=[Phase.explicit, Phase.reuse, Phase.generate]
    + ([Phase.shrink] if os.environ.get("LINK_MODEL_SHRINK") else []),
    suppress_health_check=list(HealthCheck))


@pytest.mark.parametrize("during", ["CONFIGURING", "VERIFYING"])
def test_a_setting_changed_while_the_board_is_checked_is_sent_not_refused(rig, during):
    # Found under load at integration: the node sets its gains while a board is still
    # being checked; the read-back then compared the board with a value it was never
    # sent ("read-back of KP: the board holds 0, the driver sent 0.02") and refused it.
    r = rig()
    a = r.backend._acts[0]
    for _ in range(200):
        if a.state.name == during:
            break
        r.step()
    assert a.state.name == during
    r.backend.configure_actuator(0, {"kp": 0.05})
    ready(r, 0.3)
    assert r.backend.diagnostics()[0]["board refused"] == ""
    assert r.boards[1].config[int(p.ConfigKey.KP)] == p.to_float32(0.05)


# ------------------------------------------------------------------ the model's findings

def _check(m: "LinkModel") -> None:
    m.no_violation()
    m.length_is_right_or_unreferenced()


def test_model_finding_a_board_swapped_in_twice_while_silent():
    """Found by the random model (shrunk): the length came back one turn wrong.

    The second swap's reboot showed only in its heartbeat's uptime, and the board was
    refused (no identity in effect): the reboot was not counted, and its restarted turn
    count was taken on its word across the silence.
    """
    m = LinkModel()
    try:
        m.start(host=False)
        _check(m)
        m.silence(ms=50, swap=True)
        _check(m)
        m.move(turns=1)
        _check(m)
        m.silence(ms=91, swap=True)
        _check(m)
    finally:
        m.teardown()


def test_model_finding_a_restored_reset_after_a_host_stall():
    """Found by the random model (shrunk): one reboot counted twice.

    The boot's STATUS (CONFIGURED 0) came a second after its IDENTITY and counted it again,
    which put the count of that reset a second late; a second boot, restored and
    unannounced, then fell within SAME_RESET of it.
    """
    m = LinkModel()
    try:
        m.start(host=False)
        _check(m)
        m.identity_change(conventions=7, protocol=2)
        _check(m)
        m.host_stall(stall=1.0)
        _check(m)
        m.hall_error()
        _check(m)
        assert m.rig.backend.link_stats(0).board_resets == 1
        m.reset(announce=False, hall_error=False, restores=True, status_first=False)
        _check(m)
    finally:
        m.teardown()


def test_model_finding_verified_after_an_unseen_reset_is_verified():
    """Found by the random model (shrunk): the rig voided a check made after the boot.

    An IDENTITY stamped a second before a restored, unannounced reboot left the driver
    configuring on it; its retry identified and verified the board after the boot, which
    the rig's heartbeat then voided with what came before it.
    """
    m = LinkModel()
    try:
        m.start(host=False)
        m.move(turns=1)
        m.duplicate_and_reorder()
        m.hall_error()
        m.unsolicited(kind="identity")
        m.host_stall(stall=1.0)
        m.reset(announce=False, hall_error=False, restores=True, status_first=True)
        _check(m)
    finally:
        m.teardown()


@pytest.mark.parametrize("back", ["rebooted unseen", "reappeared"])
def test_model_finding_a_board_that_lied_then_came_back(back):
    """Found by the random model (shrunk): the rig held a lie told before the board came back.

    Refused for a read-back it lied on, the board rebooted (restored, unannounced: seen in
    its heartbeat) or went silent for the status timeout, and came back telling the truth:
    it was identified and verified again, as it must be.
    """
    m = LinkModel()
    try:
        m.start(host=False)
        m.lie(lie=True)
        m.silence(ms=100, swap=False)
        m.lie(lie=False)
        if back == "reappeared":
            m.silence(ms=100, swap=False)
        else:
            m.reset(announce=False, hall_error=False, restores=True, status_first=False)
        _check(m)
    finally:
        m.teardown()

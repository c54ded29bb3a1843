"""The conformance rules by name, their verdicts, and the settings the tool commits. Pure.

`RULES` is the catalogue ``doc/can_protocol.md`` ("Conformance") tabulates: every rule a
board must keep at connection, under commands, at a fault clear and at a reset, named as
the tool prints it. `Outcome` is one verdict (PASS, FAIL or SKIP with its detail).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Tuple

from .. import protocol as p

K = p.ConfigKey


@dataclass(frozen=True)
class Rule:
    """One rule of the conformance section."""

    name: str
    sequence: str
    statement: str


RULES: Tuple[Rule, ...] = (
    Rule("board-heard", "connection",
         "the board sends STATUS and HEARTBEAT frames, none malformed"),
    Rule("status-counter", "connection", "consecutive STATUS counters differ by 1 (mod 64)"),
    Rule("identity-answers-identify", "connection",
         "IDENTIFY is answered by one IDENTITY within 100 ms, and by no CONFIG_ACK"),
    Rule("identity-protocol", "connection", "IDENTITY says protocol 2"),
    Rule("identity-conventions", "connection", "IDENTITY says conventions 7"),
    Rule("heartbeat-fw-version", "connection",
         "HEARTBEAT's fw_version is IDENTITY's fw_major"),
    Rule("heartbeat-state", "connection",
         "HEARTBEAT's state agrees with the STATUS flags (FAULT, ENABLED, CONFIGURED)"),
    Rule("unknown-key", "connection",
         "a write of an unknown key is answered UNKNOWN_KEY with the value 0x7FC00000"),
    Rule("read-unknown-key", "connection",
         "a read of an unknown or command key (0x00, 0x7D, 0x7F) is answered UNKNOWN_KEY, "
         "0x7FC00000, key echoed with bit 7"),
    Rule("malformed-config-ignored", "connection",
         "a CONFIG with a reserved bit set or DLC 7 gets no answer"),
    Rule("out-of-range-refused", "connection",
         "DUTY_LIMIT = 2 is answered OUT_OF_RANGE with the value in effect"),
    Rule("frame-format-classic", "connection",
         "on a classic bus FRAME_FORMAT = 1 is answered OUT_OF_RANGE with 0"),
    Rule("commit-mismatch", "connection",
         "COMMIT 3 after 2 staged writes: COMMIT_MISMATCH with 2, nothing takes effect"),
    Rule("commit-zero-unconfigured", "connection",
         "on an unconfigured board COMMIT 0 is answered COMMIT_MISMATCH with 0, and the "
         "board stays unconfigured"),
    Rule("enable-needs-configured", "connection",
         "an unconfigured board does not enable on enable = 1"),
    Rule("commit-counts-distinct-writes", "connection",
         "COMMIT counts distinct keys staged: a key written twice counts once; reads, "
         "IDENTIFY, CLEAR_FAULTS, refused and unknown writes count none"),
    Rule("commit-applies", "connection",
         "COMMIT with the count is answered OK with it; STATUS CONFIGURED and HEARTBEAT "
         "READY follow"),
    Rule("read-back", "connection", "every setting reads back OK as the float32 written"),
    Rule("control-frame", "commands",
         "CONTROL comes every CONTROL_PERIOD_MS, all terms 0 while the loop is open"),
    Rule("tension-enable", "commands",
         "a tension slot with enable = 1: STATUS ENABLED, TENSION, no WATCHDOG"),
    Rule("setpoint-watchdog", "commands",
         "setpoints stop: not before SP_HOLD_MS, within it plus a loop step, WATCHDOG set "
         "and (CUT) ENABLED clear"),
    Rule("malformed-setpoint-ignored", "commands",
         "a SETPOINT_CMD with duty -2048 in another board's slot is ignored as a whole"),
    Rule("setpoint-resumes", "commands",
         "the next valid setpoint clears WATCHDOG and enables again"),
    Rule("cmd-lost-counts-gaps", "commands",
         "a gap of 3 in the setpoint counter adds 3 to HEARTBEAT cmd_lost"),
    Rule("disabled-no-watchdog", "commands",
         "a disabled tension slot whose setpoints stop sets no WATCHDOG"),
    Rule("duty-mode", "commands",
         "a duty slot with enable = 1: ENABLED, not TENSION, CONTROL terms 0"),
    Rule("duty-watchdog", "commands",
         "duty commands stop: WATCHDOG set and ENABLED clear within WATCHDOG_TIMEOUT_MS; "
         "the next valid duty command clears WATCHDOG"),
    Rule("clear-without-fault", "fault clear",
         "CLEAR_FAULTS with no fault latched: ack OK with 0, no FAULT frame"),
    Rule("fault-report", "fault clear",
         "a fault: FAULT frame with its bits, STATUS FAULT, ENABLED clear, HEARTBEAT FAULT"),
    Rule("fault-repeat", "fault clear", "FAULT is repeated every 100 ms while set"),
    Rule("clear-with-cause-left", "fault clear",
         "CLEAR_FAULTS while the cause stays: ack OK with the bits left as a number, "
         "STATUS FAULT kept, FAULT repeating"),
    Rule("clear-faults", "fault clear",
         "CLEAR_FAULTS: FAULT frame with 0 before the ack, ack OK with 0, STATUS FAULT "
         "clear, no more FAULT frames"),
    Rule("clear-repeated", "fault clear",
         "a second CLEAR_FAULTS: ack OK with 0, no FAULT frame"),
    Rule("reset-identity-first", "reset",
         "after a reset the board's first frame is IDENTITY"),
    Rule("reset-counters-restart", "reset",
         "the first STATUS after it has counter 0; HEARTBEAT uptime went back"),
    Rule("reset-power-on-state", "reset",
         "after a reset: WATCHDOG set, ENABLED clear; CONFIGURED clear unless the board "
         "restored its settings (then HEARTBEAT READY)"),
    Rule("reset-power-on-values", "reset",
         "after a reset every setting reads its power-on value (or, restored, the value "
         "committed)"),
)
RULE_NAMES = {r.name: r for r in RULES}

PASS, FAIL, SKIP = "PASS", "FAIL", "SKIP"

#: Times the tool configures (ms) and relies on.
HOLD_MS = 100.0
WATCHDOG_MS = 100.0
CONTROL_MS = 100.0
HEARTBEAT_MS = 100.0
#: Raw float32 bits of the quiet NaN an UNKNOWN_KEY ack carries.
QUIET_NAN = bytes.fromhex("0000c07f")


@dataclass(frozen=True)
class Outcome:
    """The verdict on one rule."""

    rule: str
    verdict: str
    detail: str

    def line(self) -> str:
        """One line of the report: verdict, rule, sequence, detail."""
        seq = RULE_NAMES[self.rule].sequence if self.rule in RULE_NAMES else ""
        return f"{self.verdict:4}  {self.rule:30} [{seq}] {self.detail}"


def judge(rule: str, ok: bool, detail: str) -> Outcome:
    """PASS or FAIL `rule` with `detail`."""
    if rule not in RULE_NAMES:
        raise KeyError(f"no conformance rule {rule!r}")
    return Outcome(rule, PASS if ok else FAIL, detail)


def skip(rule: str, why: str) -> Outcome:
    """SKIP `rule`: its precondition does not hold, or the sequence was not run."""
    if rule not in RULE_NAMES:
        raise KeyError(f"no conformance rule {rule!r}")
    return Outcome(rule, SKIP, why)


def exit_code(outcomes: Iterable[Outcome]) -> int:
    """0 when no rule failed, 1 otherwise."""
    return 1 if any(o.verdict == FAIL for o in outcomes) else 0


def summary(outcomes: List[Outcome]) -> str:
    """`n passed, m failed, k skipped`."""
    n = {v: sum(o.verdict == v for o in outcomes) for v in (PASS, FAIL, SKIP)}
    return f"{n[PASS]} passed, {n[FAIL]} failed, {n[SKIP]} skipped"


def settings(frame_format: Optional[int]) -> Dict[int, float]:
    """Return the configuration the tool commits, in wire units.

    The power-on values (zero gains: a tension slot's duty stays 0), with DUTY_LIMIT 0.1,
    the watchdogs, CONTROL and heartbeat at the times above, SP_ACTION CUT; FRAME_FORMAT
    only on an FD bus.
    """
    out = {int(k): v[2] for k, v in p.CONFIG_RANGES.items() if k != K.FRAME_FORMAT}
    out.update({int(K.DUTY_LIMIT): 0.1, int(K.WATCHDOG_TIMEOUT_MS): WATCHDOG_MS,
                int(K.HEARTBEAT_PERIOD_MS): HEARTBEAT_MS, int(K.STATUS_PERIOD_US): 1000.0,
                int(K.CONTROL_PERIOD_MS): CONTROL_MS, int(K.SP_HOLD_MS): HOLD_MS,
                int(K.SP_ACTION): float(p.SetpointAction.CUT)})
    if frame_format is not None:
        out[int(K.FRAME_FORMAT)] = float(frame_format)
    return out


def power_on_values() -> Dict[int, float]:
    """Every setting's power-on value (wire units)."""
    return {int(k): v[2] for k, v in p.CONFIG_RANGES.items()}


def same_f32(a: float, b: float) -> bool:
    """`a` and `b` are the same float32 (NaN equals NaN)."""
    x, y = p.to_float32(a), p.to_float32(b)
    return x == y or (math.isnan(x) and math.isnan(y))


def state_agrees(flags: int, state: int) -> Tuple[bool, str]:
    """Whether a HEARTBEAT state agrees with the STATUS flags sent at the same time."""
    f = p.StatusFlag(flags)
    if f & p.StatusFlag.FAULT:
        want = p.BoardState.FAULT
    elif f & p.StatusFlag.ENABLED:
        want = p.BoardState.ENABLED
    elif f & p.StatusFlag.CONFIGURED:
        want = p.BoardState.READY
    else:
        want = p.BoardState.UNCONFIGURED
    got = p.BoardState(state)
    return got == want, f"state {got.name}, flags {p.flag_names(flags) or '0'}"


def counter_gaps(counters: List[int], modulo: int = p.STATUS_COUNTER_MODULO) -> int:
    """Frames missing between consecutive `counters` by the gap rule."""
    lost = 0
    for a, b in zip(counters, counters[1:]):
        gap = (b - a - 1) % modulo
        if gap < modulo // 2:
            lost += gap
    return lost

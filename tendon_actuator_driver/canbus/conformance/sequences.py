"""The driver's side of the conformance sequences, played against one board.

`run` plays, in order, the connection, command, fault-clear and (when it is given a way
to reset the board) reset sequences of ``doc/can_protocol.md`` ("Conformance") through a
`port.BoardPort`, and returns one `rules.Outcome` per rule. Each check waits at most its
document time plus `tolerance` (a loaded host's scheduling, or a bus's latency).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable, Dict, List, Optional

from .. import protocol as p
from .port import BoardPort, Command, Rx
from .rules import (counter_gaps, FAIL, HOLD_MS, judge, Outcome, power_on_values,
                    QUIET_NAN, RULE_NAMES, RULES, same_f32, settings, skip, state_agrees,
                    WATCHDOG_MS)

K = p.ConfigKey
F = p.FrameKind
S = p.StatusFlag
UNKNOWN = 0x7D
"""A key no version of the protocol uses."""


class _Refused(Exception):
    """The driver would refuse the board here: the later rules are skipped."""


class Conformance:
    """The sequences against one board; `outcomes` collects the verdicts."""

    def __init__(self, port: BoardPort, tolerance: float = 0.2,
                 frame_format: Optional[int] = None, event_wait: float = 5.0) -> None:
        self.port = port
        self.event_wait = float(event_wait)
        self.tol = float(tolerance)
        self.settings = settings(frame_format)
        self.outcomes: List[Outcome] = []
        self.identity: Optional[p.Identity] = None
        self.after_reset = False

    # ------------------------------------------------------------------ helpers
    def add(self, o: Outcome) -> bool:
        if self.after_reset and RULE_NAMES[o.rule].sequence != "reset":
            o = replace(o, detail=f"after the reset: {o.detail}")
        self.outcomes.append(o)
        return o.verdict != FAIL

    def ask(self, key: int, value: float = 0.0, wait: float = 0.1) -> Optional[Rx]:
        """Write (or read) `key`; return its CONFIG_ACK (None: none in time)."""
        mark = self.port.mark()
        self.port.config(key, value)
        return self.port.pump(wait + self.tol, since=mark, until=lambda rx: (
            rx.kind == F.CONFIG_ACK and rx.frame is not None and rx.frame.key == key))

    def status(self, pred: Callable[[p.Status], bool], wait: float) -> Optional[p.Status]:
        """The first STATUS from now on for which `pred` holds (None: none in time)."""
        rx = self.port.pump(wait + self.tol, until=lambda r: (
            r.kind == F.STATUS and r.frame is not None and pred(r.frame)))
        return rx.frame if rx else None

    def latest(self, kind: p.FrameKind, wait: float = 0.05) -> Optional[Rx]:
        """The next well-formed frame of `kind`."""
        return self.port.pump(wait + self.tol,
                              until=lambda r: r.kind == kind and r.frame is not None)

    def quiet(self, kind: p.FrameKind, seconds: float, key: Optional[int] = None) -> List[Rx]:
        """Frames of `kind` (with `key`, for acks) that arrived within `seconds`."""
        mark = self.port.mark()
        self.port.pump(seconds)
        return [r for r in self.port.frames(kind, mark)
                if key is None or (r.frame is not None and r.frame.key == key)]

    def configured(self) -> Optional[bool]:
        st = self.status(lambda s: True, 0.05)
        return None if st is None else bool(st.flags & S.CONFIGURED)

    # ------------------------------------------------------------------ connection
    def connection(self) -> None:
        """Listen, identify, the CONFIG rules, then configure and read back."""
        port = self.port
        mark = port.mark()
        port.pump(0.3 + self.tol)
        st, hb = port.frames(F.STATUS, mark), port.frames(F.HEARTBEAT, mark)
        bad = [r for r in st + hb if r.frame is None]
        if not self.add(judge("board-heard", bool(st) and bool(hb) and not bad,
                              f"{len(st)} STATUS, {len(hb)} HEARTBEAT in 0.3 s"
                              + (f", malformed: {bad[0].error}" if bad else ""))):
            raise _Refused("the board is not heard")
        counters = [r.frame.counter for r in st if r.frame is not None]
        lost = counter_gaps(counters)
        self.add(judge("status-counter", lost == 0, f"{lost} missing in {len(counters)}"))
        self.identify()
        hb_frames = [r.frame for r in port.frames(F.HEARTBEAT, mark) if r.frame is not None]
        fw = hb_frames[-1].fw_version
        self.add(judge("heartbeat-fw-version", fw == self.identity.fw_major,
                       f"heartbeat {fw}, identity {self.identity.fw_major}."
                       f"{self.identity.fw_minor}"))
        self.heartbeat_state()
        self.config_answers()
        was = self.configured()
        if was is False:
            self.unconfigured_rules()
        else:
            for name in ("commit-zero-unconfigured", "enable-needs-configured"):
                self.add(skip(name, "the board is configured already (reset it to check)"))
        self.distinct_writes()
        self.configure()

    def identify(self) -> None:
        mark = self.port.mark()
        t = self.port.config(K.IDENTIFY, 0.0)
        rx = self.port.pump(0.1 + self.tol, since=mark, until=lambda r: r.kind == F.IDENTITY)
        self.port.pump(0.05)
        acks = [r for r in self.port.frames(F.CONFIG_ACK, mark)
                if r.frame is not None and r.frame.key == K.IDENTIFY]
        idents = self.port.frames(F.IDENTITY, mark)
        ok = rx is not None and rx.frame is not None and not acks and len(idents) == 1
        self.add(judge("identity-answers-identify", ok,
                       (f"IDENTITY after {(rx.t - t) * 1e3:.1f} ms" if rx else "no IDENTITY")
                       + (f", {len(acks)} CONFIG_ACK" if acks else "")
                       + (f", {len(idents)} IDENTITY frames" if len(idents) > 1 else "")))
        if rx is None or rx.frame is None:
            raise _Refused("no identity")
        ident = rx.frame
        self.identity = ident
        ok_p = self.add(judge("identity-protocol", ident.protocol == p.PROTOCOL_VERSION,
                              f"protocol {ident.protocol}"))
        ok_c = self.add(judge("identity-conventions",
                              ident.conventions == p.REQUIRED_CONVENTIONS,
                              f"conventions {ident.conventions}"))
        if not (ok_p and ok_c):
            raise _Refused("the driver refuses this identity and configures nothing")

    def heartbeat_state(self) -> None:
        st = self.status(lambda s: True, 0.05)
        hb = self.latest(F.HEARTBEAT, 2 * 0.1)
        if st is None or hb is None:
            self.add(judge("heartbeat-state", False, "no STATUS or HEARTBEAT"))
            return
        ok, why = state_agrees(int(st.flags), int(hb.frame.state))
        self.add(judge("heartbeat-state", ok, why))

    def config_answers(self) -> None:
        ack = self.ask(UNKNOWN, 1.0)
        self.add(judge("unknown-key", ack is not None and ack.frame.result == p.ConfigResult
                       .UNKNOWN_KEY and ack.data[4:8] == QUIET_NAN, _ack_text(ack)))
        texts, ok = [], True
        for key in (0x00, UNKNOWN, int(K.COMMIT)):
            ack = self.ask(key | p.READ_FLAG)
            ok &= (ack is not None and ack.frame.result == p.ConfigResult.UNKNOWN_KEY
                   and ack.data[4:8] == QUIET_NAN)
            texts.append(f"0x{key | p.READ_FLAG:02X}: {_ack_text(ack)}")
        self.add(judge("read-unknown-key", ok, "; ".join(texts)))
        node = self.port.node_id
        good = p.make_config(node, K.DUTY_LIMIT | p.READ_FLAG, 0.0).data
        mark = self.port.mark()
        self.port.send_raw(p.CONFIG_BASE + node, good[:1] + b"\x01" + good[2:])
        self.port.send_raw(p.CONFIG_BASE + node, good[:7])
        self.port.pump(0.1 + self.tol)
        acks = self.port.frames(F.CONFIG_ACK, mark)
        self.add(judge("malformed-config-ignored", not acks,
                       f"{len(acks)} answers to 2 malformed CONFIG"))
        held = self.ask(K.DUTY_LIMIT | p.READ_FLAG)
        ack = self.ask(K.DUTY_LIMIT, 2.0)
        self.add(judge("out-of-range-refused",
                       held is not None and ack is not None
                       and ack.frame.result == p.ConfigResult.OUT_OF_RANGE
                       and same_f32(ack.frame.value, held.frame.value),
                       f"{_ack_text(ack)}; in effect {_value(held)}"))
        if not self.port.fd:
            ack = self.ask(K.FRAME_FORMAT, 1.0)
            self.add(judge("frame-format-classic", ack is not None and ack.frame.result ==
                           p.ConfigResult.OUT_OF_RANGE and ack.frame.value == 0.0,
                           _ack_text(ack)))
        else:
            self.add(skip("frame-format-classic", "an FD bus"))
        kp = self.ask(K.KP | p.READ_FLAG)
        self.ask(K.KP, 0.5)
        self.ask(K.KI, 0.25)
        ack = self.ask(K.COMMIT, 3.0)
        after = self.ask(K.KP | p.READ_FLAG)
        self.add(judge("commit-mismatch", ack is not None
                       and ack.frame.result == p.ConfigResult.COMMIT_MISMATCH
                       and ack.frame.value == 2.0 and kp is not None and after is not None
                       and same_f32(after.frame.value, kp.frame.value),
                       f"{_ack_text(ack)}; KP {_value(kp)} before, {_value(after)} after"))

    def unconfigured_rules(self) -> None:
        ack = self.ask(K.COMMIT, 0.0)
        still = self.configured()
        self.add(judge("commit-zero-unconfigured", ack is not None and ack.frame.result ==
                       p.ConfigResult.COMMIT_MISMATCH and ack.frame.value == 0.0
                       and still is False, f"{_ack_text(ack)}; CONFIGURED {still}"))
        self.port.stream = Command(0.0, None, True)
        mark = self.port.mark()
        self.port.pump(0.1 + self.tol)
        self.stop_stream()
        on = [r for r in self.port.frames(F.STATUS, mark)
              if r.frame is not None and r.frame.flags & S.ENABLED]
        n = len(self.port.frames(F.STATUS, mark))
        self.add(judge("enable-needs-configured", n > 0 and not on,
                       f"{len(on)} of {n} STATUS ENABLED while enable = 1 unconfigured"))

    def distinct_writes(self) -> None:
        kp = self.settings[int(K.KP)]
        self.ask(K.KP, 0.5)
        self.ask(K.KP, kp)
        self.ask(K.KI | p.READ_FLAG)
        self.port.config(K.IDENTIFY, 0.0)
        self.ask(K.CLEAR_FAULTS, 1.0)
        self.ask(K.DUTY_LIMIT, 2.0)
        self.ask(UNKNOWN, 1.0)
        ack = self.ask(K.COMMIT, 1.0)
        self.add(judge("commit-counts-distinct-writes", ack is not None
                       and ack.frame.result == p.ConfigResult.OK and ack.frame.value == 1.0,
                       f"COMMIT 1: {_ack_text(ack)}"))

    def configure(self, rules: bool = True) -> None:
        """The full configuration, COMMIT with its count, the read-back."""
        for key, value in self.settings.items():
            self.ask(key, value)
        n = float(len(self.settings))
        ack = self.ask(K.COMMIT, n)
        st = self.status(lambda s: bool(s.flags & S.CONFIGURED), 0.05)
        hb = self.port.pump(2 * 0.1 + self.tol, until=lambda r: (
            r.kind == F.HEARTBEAT and r.frame is not None
            and r.frame.state == p.BoardState.READY))
        ok = (ack is not None and ack.frame.result == p.ConfigResult.OK
              and ack.frame.value == n and st is not None and hb is not None)
        self.add(judge("commit-applies", ok, f"COMMIT {n:g}: {_ack_text(ack)}; CONFIGURED "
                       f"{st is not None}, HEARTBEAT READY {hb is not None}"))
        if not ok:
            raise _Refused("the board did not take the configuration")
        self.read_back(self.settings, "read-back")

    def read_back(self, want: Dict[int, float], rule: str) -> None:
        wrong = []
        for key, value in want.items():
            ack = self.ask(key | p.READ_FLAG)
            if ack is None or ack.frame.result != p.ConfigResult.OK \
                    or not same_f32(ack.frame.value, value):
                wrong.append(f"{p.ConfigKey(key).name} {_value(ack)} (want {value:g})")
        self.add(judge(rule, not wrong, "; ".join(wrong) or f"{len(want)} settings"))

    # ------------------------------------------------------------------ commands
    def stop_stream(self) -> float:
        """Stop the command stream; return when its last frame was sent (s, monotonic)."""
        self.port.stream = None
        return self.port.last_command_at

    def commands(self) -> None:
        port = self.port
        mark = port.mark()
        port.pump(2 * 0.1 + self.tol)
        terms = [r.frame for r in port.frames(F.CONTROL, mark) if r.frame is not None]
        self.add(judge("control-frame", len(terms) >= 2 and all(_zero_terms(c) for c in terms),
                       f"{len(terms)} CONTROL in {0.2 + self.tol:.2f} s, terms "
                       f"{'all 0' if all(_zero_terms(c) for c in terms) else 'not 0'}"))
        port.stream = Command(0.0, None, True)
        st = self.status(lambda s: bool(s.flags & S.ENABLED and s.flags & S.TENSION
                                        and not s.flags & S.WATCHDOG), 0.05)
        self.add(judge("tension-enable", st is not None,
                       "ENABLED|TENSION" if st else "not enabled in tension mode"))
        last = self.stop_stream()
        st_rx = port.pump(HOLD_MS * 1e-3 + 0.005 + self.tol, until=lambda r: (
            r.kind == F.STATUS and r.frame is not None and bool(r.frame.flags & S.WATCHDOG)))
        ok = st_rx is not None and not st_rx.frame.flags & S.ENABLED
        dt = (st_rx.t - last) * 1e3 if st_rx else math.nan
        self.add(judge("setpoint-watchdog", ok and dt >= HOLD_MS - 5.0,
                       f"WATCHDOG {dt:.0f} ms after the last setpoint (hold {HOLD_MS:g} ms)"
                       + ("" if ok or st_rx is None else ", still ENABLED")))
        frame = port.command_frame(Command(0.0, None, True))
        if port.fd:  # SETPOINT_FD: slot s is 14 bits at 14 s, duty_mode its bit 13
            other, width, mode_bit = (port.fd_slot + 1) % p.FD_SLOTS_PER_GROUP, 14, 13
        else:  # SETPOINT_CMD: value s at 12 s, duty_mode s at bit 52 + s
            other, width, mode_bit = (port.slot + 1) % p.SLOTS_PER_GROUP, 12, None
        word = int.from_bytes(frame.data, "little") & ~(0xFFF << width * other)
        word |= 0x800 << width * other
        word |= 1 << (width * other + mode_bit if mode_bit else 52 + other)
        port.send_raw(frame.arbitration_id, word.to_bytes(len(frame.data), "little"), frame.fd)
        mark = port.mark()
        port.pump(0.06)
        sts = [r.frame for r in port.frames(F.STATUS, mark) if r.frame is not None]
        self.add(judge("malformed-setpoint-ignored", bool(sts) and all(
            s.flags & S.WATCHDOG and not s.flags & S.ENABLED for s in sts),
            f"{len(sts)} STATUS after it, WATCHDOG kept in "
            f"{sum(bool(s.flags & S.WATCHDOG) for s in sts)}"))
        port.stream = Command(0.0, None, True)
        st = self.status(lambda s: bool(s.flags & S.ENABLED and not s.flags & S.WATCHDOG),
                         0.05)
        self.add(judge("setpoint-resumes", st is not None,
                       "enabled, WATCHDOG clear" if st else "still cut"))
        self.cmd_lost()
        port.stream = Command(0.0, None, False)
        port.pump(0.05)
        self.stop_stream()
        mark = port.mark()
        port.pump(HOLD_MS * 1e-3 + 0.1)
        sts = [r.frame for r in port.frames(F.STATUS, mark) if r.frame is not None]
        self.add(judge("disabled-no-watchdog", bool(sts) and not any(
            s.flags & (S.WATCHDOG | S.ENABLED) for s in sts),
            f"{sum(bool(s.flags & S.WATCHDOG) for s in sts)} of {len(sts)} STATUS WATCHDOG"))
        self.duty()

    def cmd_lost(self) -> None:
        port = self.port
        hb = self.latest(F.HEARTBEAT, 0.2)
        before = hb.frame.cmd_lost if hb else None
        port.counter = (port.counter + 3) & 0xFF  # three frames never sent
        t = time.monotonic()
        rx = port.pump(0.2 + self.tol, until=lambda r: (
            r.kind == F.HEARTBEAT and r.frame is not None and r.t > t + 0.02
            and before is not None and r.frame.cmd_lost != before))
        port.pump(0.12)
        after = [r.frame.cmd_lost for r in port.frames(F.HEARTBEAT) if r.t > t][-1:]
        delta = (after[0] - before) & 0xFFFF if after and before is not None else None
        self.add(judge("cmd-lost-counts-gaps", rx is not None and delta == 3,
                       f"cmd_lost {before} -> {after[0] if after else None}"))

    def duty(self) -> None:
        port = self.port
        port.stream = Command(0.0, 0.0, True)
        st = self.status(lambda s: bool(s.flags & S.ENABLED and not s.flags & S.TENSION
                                        and not s.flags & S.WATCHDOG), 0.05)
        c = self.latest(F.CONTROL, 0.15)
        self.add(judge("duty-mode", st is not None and c is not None and _zero_terms(c.frame),
                       f"ENABLED in duty mode {st is not None}, CONTROL terms "
                       f"{'0' if c and _zero_terms(c.frame) else c and c.frame}"))
        last = self.stop_stream()
        rx = port.pump(WATCHDOG_MS * 1e-3 + 0.005 + self.tol, until=lambda r: (
            r.kind == F.STATUS and r.frame is not None and bool(r.frame.flags & S.WATCHDOG)
            and not r.frame.flags & S.ENABLED))
        dt = (rx.t - last) * 1e3 if rx else math.nan
        port.command(Command(0.0, 0.0, False))
        back = self.status(lambda s: not s.flags & S.WATCHDOG, 0.05)
        self.add(judge("duty-watchdog", rx is not None and back is not None,
                       f"cut {dt:.0f} ms after the last duty (timeout {WATCHDOG_MS:g} ms), "
                       f"cleared by the next: {back is not None}"))

    # ------------------------------------------------------------------ fault clear
    def fault_clear(self, fault: Optional[Callable[[], None]],
                    cause_gone: Optional[Callable[[], None]] = None) -> None:
        port = self.port
        st = self.status(lambda s: True, 0.05)
        if st is not None and st.flags & S.FAULT:
            self.add(skip("clear-without-fault", "a fault is latched"))
        else:
            mark = port.mark()
            ack = self.ask(K.CLEAR_FAULTS, 1.0)
            port.pump(0.1)
            faults = port.frames(F.FAULT, mark)
            self.add(judge("clear-without-fault", ack is not None and ack.frame.result ==
                           p.ConfigResult.OK and ack.frame.value == 0.0 and not faults,
                           f"{_ack_text(ack)}, {len(faults)} FAULT frames"))
        names = ("fault-report", "fault-repeat", "clear-with-cause-left", "clear-faults",
                 "clear-repeated")
        if fault is None:
            for name in names:
                self.add(skip(name, "no way to provoke a fault given (--prompt-fault)"))
            return
        mark = port.mark()
        fault()
        first = port.pump(self.event_wait + self.tol, since=mark, until=lambda r: (
            r.kind == F.FAULT and r.frame is not None and r.frame.active != 0))
        if first is None:
            for name in names:
                self.add(judge(name, False, "no FAULT frame"))
            return
        st = self.status(lambda s: bool(s.flags & S.FAULT), 0.05)
        hb = port.pump(0.2 + self.tol, until=lambda r: (
            r.kind == F.HEARTBEAT and r.frame is not None
            and r.frame.state == p.BoardState.FAULT))
        self.add(judge("fault-report", st is not None and not st.flags & S.ENABLED
                       and hb is not None, f"FAULT {p.fault_names(first.frame.active)}, "
                       f"STATUS FAULT {st is not None}, HEARTBEAT FAULT {hb is not None}"))
        again = port.pump(0.1 + self.tol, since=port.log.index(first) + 1,
                          until=lambda r: r.kind == F.FAULT and r.frame is not None)
        gap = (again.t - first.t) * 1e3 if again else math.nan
        self.add(judge("fault-repeat", again is not None and 50.0 <= gap,
                       f"repeated after {gap:.0f} ms"))
        if cause_gone is None:
            self.add(skip("clear-with-cause-left", "the fault's cause cannot be kept"))
        else:
            self.cause_left(first.frame.active)
            cause_gone()
        for name in names[3:]:
            mark = port.mark()
            ack = self.ask(K.CLEAR_FAULTS, 1.0)
            clean = self.status(lambda s: not s.flags & S.FAULT, 0.05)
            port.pump(0.25)
            fr = port.frames(F.FAULT, mark)
            at = port.log.index(ack) if ack is not None else len(port.log)
            before = [r for r in fr if port.log.index(r) < at]
            later = [r for r in fr if port.log.index(r) > at]
            if name == "clear-faults":
                order = (len(before) == 1 and before[0].frame is not None
                         and before[0].frame.active == 0)
            else:
                order = not before
            self.add(judge(name, ack is not None and ack.frame.result == p.ConfigResult.OK
                           and ack.frame.value == 0.0 and clean is not None and order
                           and not later, f"{_ack_text(ack)}; FAULT frames before the ack "
                           f"{[r.frame.active for r in before if r.frame]}, after "
                           f"{len(later)}; STATUS FAULT clear {clean is not None}"))

    def cause_left(self, bits: int) -> None:
        """CLEAR_FAULTS while the fault's cause is still there."""
        port = self.port
        mark = port.mark()
        ack = self.ask(K.CLEAR_FAULTS, 1.0)
        port.pump(0.15 + self.tol)
        sts = [r.frame for r in port.frames(F.STATUS, mark) if r.frame is not None]
        reps = [r for r in port.frames(F.FAULT, mark) if r.frame is not None and r.frame.active]
        kept = bool(sts) and all(s.flags & S.FAULT for s in sts)
        self.add(judge("clear-with-cause-left", ack is not None
                       and ack.frame.result == p.ConfigResult.OK
                       and ack.frame.value == float(bits) and kept and bool(reps),
                       f"{_ack_text(ack)} (latched: {bits}); FAULT repeated {len(reps)}, "
                       f"STATUS FAULT kept {kept}"))

    # ------------------------------------------------------------------ reset
    def reset(self, reset: Optional[Callable[[], None]]) -> None:
        port = self.port
        names = ("reset-identity-first", "reset-counters-restart", "reset-power-on-state",
                 "reset-power-on-values")
        if reset is None:
            for name in names:
                self.add(skip(name, "no way to reset the board given (--prompt-reset)"))
            return
        hb = self.latest(F.HEARTBEAT, 0.2)
        uptime = hb.frame.uptime_ms if hb else None
        mark = port.mark()
        reset()
        ident = port.pump(self.event_wait + self.tol, since=mark,
                          until=lambda r: r.kind == F.IDENTITY)
        port.pump(0.25 + self.tol)
        if ident is None:
            for name in names:
                self.add(judge(name, False, "no IDENTITY after the reset"))
            return
        at = port.log.index(ident)
        # Frames before the IDENTITY must all be from before the reset: a restarted
        # heartbeat or status counter there would come before the identity.
        early = [r for r in port.log[mark:at] if r.frame is not None and (
            r.kind == F.HEARTBEAT and uptime is not None and r.frame.uptime_ms < uptime
            or r.kind in (F.CONFIG_ACK, F.CONTROL))]
        self.add(judge("reset-identity-first", not early,
                       f"{len(early)} frames of the new boot before IDENTITY"))
        st = [r.frame for r in port.frames(F.STATUS, at) if r.frame is not None]
        hbs = [r.frame for r in port.frames(F.HEARTBEAT, at) if r.frame is not None]
        ok = (bool(st) and st[0].counter == 0 and bool(hbs) and uptime is not None
              and hbs[0].uptime_ms < uptime)
        self.add(judge("reset-counters-restart", ok, f"first counter "
                       f"{st[0].counter if st else None}, uptime {uptime} -> "
                       f"{hbs[0].uptime_ms if hbs else None} ms"))
        restored = bool(st) and bool(st[0].flags & S.CONFIGURED)
        ok = (bool(st) and bool(st[0].flags & S.WATCHDOG) and not st[0].flags & S.ENABLED
              and (not restored or (bool(hbs) and hbs[0].state == p.BoardState.READY)))
        flags = (p.flag_names(int(st[0].flags)) or "0") if st else "no STATUS"
        self.add(judge("reset-power-on-state", ok,
                       flags + (" (settings restored)" if restored else "")))
        self.read_back(self.settings if restored else power_on_values(),
                       "reset-power-on-values")
        self.after_reset = True
        if not restored:
            self.unconfigured_rules()
        self.configure()


def run(port: BoardPort, *, tolerance: float = 0.2, frame_format: Optional[int] = None,
        fault: Optional[Callable[[], None]] = None,
        cause_gone: Optional[Callable[[], None]] = None,
        reset: Optional[Callable[[], None]] = None,
        event_wait: float = 5.0) -> List[Outcome]:
    """Play every sequence against the board behind `port`; one outcome per rule.

    `fault` and `reset` (optional) make the board latch a fault and reset; without them
    those sequences' rules are skipped; after calling one the tool waits `event_wait` (s)
    for its first frame. With `cause_gone` the fault's cause stays until it is called
    (a clear first leaves the fault latched); without it the cause is gone at once. The
    board is left disabled.
    """
    c = Conformance(port, tolerance, frame_format, event_wait)
    try:
        c.connection()
        c.commands()
        c.fault_clear(fault, cause_gone)
        c.reset(reset)
    except _Refused as e:
        done = {o.rule for o in c.outcomes}
        c.outcomes += [skip(r.name, f"not reached: {e}") for r in RULES if r.name not in done]
    finally:
        port.stream = None
        try:
            port.command(Command(0.0, None, False))
            port.pump(0.05)  # taken before the caller looks or closes the bus
        except Exception:  # noqa: BLE001 - the bus may be gone; the outcomes stand
            pass
    return c.outcomes


def _ack_text(rx: Optional[Rx]) -> str:
    if rx is None:
        return "no answer"
    a = rx.frame
    return f"{a.result.name} {a.value:g}"


def _value(rx: Optional[Rx]) -> str:
    return "none" if rx is None else f"{rx.frame.value:g}"


def _zero_terms(c: p.ControlTerms) -> bool:
    return c.p == c.i == c.d == c.damping == c.ff == 0.0

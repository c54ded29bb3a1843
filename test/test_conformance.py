"""The conformance tool against the emulated boards, right and deliberately wrong.

`python -m tendon_actuator_driver.canbus.conformance` plays the driver's side of the
document's conformance sequences over any python-can bus; here a `virtual` one, with
the emulator behind it. It passes every rule against our emulator, and fails the right
rule against a board that reports other sign conventions or acks any COMMIT. The
emulator rules the document decided are checked here too (they failed before).
"""

import math
import time
import uuid

import can
import pytest

from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.canbus.conformance import BoardPort, exit_code, RULES, run
from tendon_actuator_driver.canbus.conformance.__main__ import main
from tendon_actuator_driver.canbus.emulator import ActuatorBoardEmulator
from tendon_actuator_driver.core.plant import Plant, PlantParams

DOC = __import__('pathlib').Path(__file__).resolve().parents[1] / 'doc' / 'can_protocol.md'
NODE = 3
#: Added to every time the document states: CI's host is loaded (the tool's default 0.2 s
#: is for a bench); the waits are upper bounds, so a larger one costs time only on a miss.
TOLERANCE = '0.5'


def channel():
    return f'conformance_{uuid.uuid4().hex}'


def test_every_rule_passes_against_the_emulator_by_name():
    ch = channel()
    with ActuatorBoardEmulator([1, 2, NODE], channel=ch, seed=0) as emu:
        bus = can.Bus(interface='virtual', channel=ch)
        try:
            outcomes = run(BoardPort(bus, NODE), tolerance=float(TOLERANCE),
                           fault=lambda: emu.raise_fault(NODE, p.DeviceFault.HALL_SENSOR,
                                                         persistent=True),
                           cause_gone=lambda: emu.remove_fault_cause(
                               NODE, p.DeviceFault.HALL_SENSOR),
                           reset=lambda: emu.reset_board(NODE))
        finally:
            bus.shutdown()
        board = emu.board(NODE)
    failed = [o.line() for o in outcomes if o.verdict != 'PASS']
    assert not failed, '\n'.join(failed)
    assert {o.rule for o in outcomes} == {r.name for r in RULES}
    assert exit_code(outcomes) == 0
    # Left disabled, configured as the tool committed it, the reset counted.
    assert not board.commanded_enable and board.configured and board.resets == 1
    assert board.config['SP_ACTION'] == 0.0 and board.config['DUTY_LIMIT'] == pytest.approx(0.1)


def test_every_rule_is_in_the_document_by_name():
    text = DOC.read_text()
    missing = [r.name for r in RULES if f'`{r.name}`' not in text]
    assert not missing


def test_a_board_with_other_conventions_fails_that_rule_and_is_not_configured(capsys):
    ch = channel()
    with ActuatorBoardEmulator([NODE], channel=ch, seed=0, conventions=5) as emu:
        code = main(['--interface', 'virtual', '--channel', ch, '--node-id', str(NODE),
                     '--tolerance', TOLERANCE])
        board = emu.board(NODE)
    out = capsys.readouterr().out
    assert code == 1
    assert 'FAIL  identity-conventions' in out and 'PASS  identity-protocol' in out
    assert 'SKIP  commit-applies' in out and out.count('FAIL') == 1
    assert board.commits == 0 and not board.configured  # the driver configures nothing


class LaxCommitBoards(ActuatorBoardEmulator):
    """Boards that take any COMMIT as if it counted what they staged."""

    def _on_config(self, b, msg, now):
        try:
            w = p.parse_config(b.node_id, bytes(msg.data))
        except p.MalformedFrameError:
            w = None
        if w is not None and w.key == p.ConfigKey.COMMIT:
            msg = can.Message(arbitration_id=msg.arbitration_id,
                              data=p.make_config(b.node_id, w.key,
                                                 float(len(b.staged))).data)
        super()._on_config(b, msg, now)


def test_a_board_that_acks_any_commit_fails_commit_mismatch(capsys):
    ch = channel()
    with LaxCommitBoards([NODE], channel=ch, seed=0):
        code = main(['--interface', 'virtual', '--channel', ch, '--node-id', str(NODE),
                     '--tolerance', TOLERANCE])
    out = capsys.readouterr().out
    assert code == 1
    failed = {line.split()[1] for line in out.splitlines() if line.startswith('FAIL')}
    assert failed == {'commit-mismatch'}, out
    assert 'PASS  read-back' in out and 'SKIP  reset-identity-first' in out


def test_bad_arguments_exit_2_with_one_line(capsys):
    assert main(['--interface', 'virtual', '--channel', 'x', '--node-id', '64']) == 2
    assert main(['--interface', 'no_such_interface', '--node-id', '1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith('conformance: ') for line in err)


class HallFailing(Plant):
    """The plant with a Hall sensor that can fail (its reading NaN: `hall_error`)."""

    failing = False

    def sensors(self):
        s = super().sensors()
        if self.failing:
            s.hall_angle[:] = math.nan
        return s


def test_a_status_with_hall_error_carries_the_last_valid_count():
    ch = channel()
    plant = HallFailing(1, PlantParams(), dt=1e-3, seed=0)
    with ActuatorBoardEmulator([NODE], channel=ch, plant=plant):
        bus = can.Bus(interface='virtual', channel=ch)
        try:
            port = BoardPort(bus, NODE)
            port.pump(0.1)
            good = [r.frame for r in port.frames(p.FrameKind.STATUS) if r.frame][-1]
            plant.failing = True
            mark = port.mark()
            rx = port.pump(1.0, until=lambda r: r.frame is not None and r.kind ==
                           p.FrameKind.STATUS and r.frame.hall_error)
            held = [r.frame for r in port.frames(p.FrameKind.STATUS, mark)
                    if r.frame and r.frame.hall_error]
        finally:
            bus.shutdown()
    assert rx is not None and good.hall_counts != 0
    # The count the board held (within the plant's noise of the last frame before).
    assert all(abs(s.hall_counts - good.hall_counts) <= 8 and s.turns == good.turns
               for s in held)


def test_commit_zero_never_configures_and_a_classic_board_refuses_fd_formats():
    ch = channel()
    with ActuatorBoardEmulator([NODE], channel=ch) as emu:
        bus = can.Bus(interface='virtual', channel=ch)
        try:
            port = BoardPort(bus, NODE)
            acks = []
            for key, value in ((p.ConfigKey.COMMIT, 0.0), (p.ConfigKey.FRAME_FORMAT, 1.0),
                               (p.ConfigKey.FRAME_FORMAT, 2.0), (p.ConfigKey.KP, 0.01),
                               (p.ConfigKey.COMMIT, 1.0), (p.ConfigKey.COMMIT, 0.0)):
                mark = port.mark()
                port.config(key, value)
                rx = port.pump(1.0, since=mark, until=lambda r: r.kind ==
                               p.FrameKind.CONFIG_ACK and r.frame is not None)
                acks.append((rx.frame.result.name, rx.frame.value))
                time.sleep(0.002)
            board = emu.board(NODE)
        finally:
            bus.shutdown()
    assert acks == [('COMMIT_MISMATCH', 0.0), ('OUT_OF_RANGE', 0.0), ('OUT_OF_RANGE', 0.0),
                    ('OK', pytest.approx(0.01)), ('OK', 1.0), ('OK', 0.0)]
    assert board.configured and board.config['FRAME_FORMAT'] == 0.0

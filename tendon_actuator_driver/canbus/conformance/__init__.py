"""Conformance of a board to protocol v2: the driver's side of the test sequences.

``python -m tendon_actuator_driver.canbus.conformance --interface socketcan --channel can0
--node-id 3`` plays, against one board on any python-can bus, the sequences of
``doc/can_protocol.md`` ("Conformance"): connection (identity, every CONFIG answer, COMMIT
and its count, the read-back), commands (tension and duty mode, both watchdogs, a
malformed setpoint frame, the command counter), fault clear and reset. It prints PASS,
FAIL or SKIP per rule by name and exits 0 when none failed, 1 otherwise.

It uses the protocol codec and python-can only: `port` is its I/O (one board's frames),
`rules` the catalogue and its pure verdicts, `sequences` the order it plays them in. The
board is configured with zero gains and DUTY_LIMIT 0.1, and driven only at tension 0 or
duty 0: the motor is energised but not driven.
"""

from .port import BoardPort, Command, Rx  # noqa: F401
from .rules import exit_code, Outcome, Rule, RULES, summary  # noqa: F401
from .sequences import run  # noqa: F401

"""CAN protocol of the tendon actuator board: pure frame builders and decoders.

The reference is ``doc/can_protocol.md`` and, for tools, ``data/tendon_actuator.dbc``.
This package holds no I/O: `wire` says what the fields mean (identifiers, scaling, flags,
fault bits, CONFIG keys), `frames` holds every frame (each ``make_*`` returns a
:class:`CanFrame`, an 11-bit identifier and eight data bytes, each ``parse_*`` turns eight
bytes back into a dataclass, and :func:`decode` classifies a received frame by its
identifier), `budget` the bus load. All of it is re-exported here (``from
tendon_actuator_driver.canbus import protocol as p``). Nothing here imports python-can;
the backend and the emulator adapt frames to ``can.Message``.

Every frame has a standard 11-bit identifier; the classic ones carry 8 bytes, the FD
ones 8 or 32 (an FD bus, `fd_frames`). Every field is an
Intel (little-endian) bit field of the 64-bit word ``int.from_bytes(data, "little")``:
a field starting at bit ``b`` of width ``w`` is ``(word >> b) & (2**w - 1)``, which is
exactly how a DBC ``start|length@1`` signal reads.

Protocol version 2 (`PROTOCOL_VERSION`). Identifiers are a function base plus the board's
node id (1..63), except the duty and setpoint commands: one frame carries a group of four
boards, so four actuators cost one command frame per cycle instead of four (see the bus
budget in the document). Node ``k`` is slot ``(k - 1) % 4`` of group ``(k - 1) // 4``.
`frames` holds the v1 frames (status in its v2 layout), `board_frames` the frames v2
adds for board-side control, `fd_frames` those of an FD bus (``CanFrame.fd``: SETPOINT_FD
for sixteen boards, STATUS_GROUP for four), `decode` the reading of any of them.
"""

from .board_frames import *  # noqa: F401,F403
from .budget import *  # noqa: F401,F403
from .decode import *  # noqa: F401,F403
from .fd_frames import *  # noqa: F401,F403
from .frames import *  # noqa: F401,F403
from .wire import *  # noqa: F401,F403

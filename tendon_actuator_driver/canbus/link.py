"""The CAN backend's bookkeeping of each board's link: its state, counters and report.

The rules that change a link's state are :mod:`.link_machine`'s; this is the data.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import enum
import math
from typing import Dict, Optional, Set

from . import protocol as p

# What `CanBackend.link_state` says of a link: whether its STATUS frames are coming.
LINK_DOWN = "bus down"
LINK_WAITING = "waiting for status"
LINK_UP = "up"
LINK_TIMEOUT = "timeout"


class LinkState(enum.Enum):
    """The state of one board's link (:mod:`.link_machine` has the rules)."""

    DOWN = "bus down"
    """The bus is not open."""
    UNKNOWN = "unknown"
    """The bus is open; the board has not been heard since."""
    IDENTIFYING = "identifying"
    """Heard; IDENTIFY sent, its IDENTITY awaited."""
    CONFIGURING = "configuring"
    """Identity and conventions right; every setting and a COMMIT sent, acks awaited."""
    VERIFYING = "verifying"
    """COMMIT accepted; every setting read back, the answers awaited."""
    READY = "ready"
    """Verified since it last appeared or reset: the only state that may be enabled."""
    LOST = "lost"
    """No STATUS for the status timeout: latched until the loop commands zero once."""
    REFUSED = "refused"
    """Wrong identity or conventions, a setting refused, or a wrong read-back."""


_LINK_OF = {LinkState.DOWN: LINK_DOWN, LinkState.UNKNOWN: LINK_WAITING,
            LinkState.LOST: LINK_TIMEOUT}


@dataclass
class LinkStats:
    """Counters of one actuator's link (monotonic since `open()`)."""

    status_frames: int = 0
    status_lost: int = 0
    """Status frames missed, from gaps of their counter."""
    malformed: int = 0
    """Frames with this board's identifiers but an invalid payload."""
    fault_frames: int = 0
    heartbeats: int = 0
    timeouts: int = 0
    board_resets: int = 0
    """Times the board was seen to have lost its configuration (reboot)."""
    config_pushes: int = 0
    config_rejected: int = 0
    commands_lost_at_board: int = 0
    """Duty commands the board missed, from its heartbeat (wrapping at 65536)."""
    last_fault: int = 0
    """The latest nonzero fault bits the board reported."""
    unsolicited_acks: int = 0
    """CONFIG_ACKs for nothing asked (or answered already): ignored."""
    unsolicited_identities: int = 0
    """IDENTITY frames not asked for: a board announcing a (re)boot."""
    turns_implausible: int = 0
    """Turn counts that stepped more than the spool can turn between two readings."""
    turns_lost: int = 0
    """Times the length could not be carried on (the loop unreferences it)."""
    commits_refused: int = 0
    """COMMITs the board answered COMMIT_MISMATCH (a write of the batch was lost)."""
    clears_sent: int = 0
    """CLEAR_FAULTS writes sent, repeats included."""
    control_frames: int = 0
    classic_status: int = 0
    """Classic-format STATUS frames on an FD bus (a board not yet told FRAME_FORMAT, or
    one that ignores it: they cost the bus more than the budget counts)."""


@dataclass
class BusStats:
    """Counters of the bus as a whole."""

    opens: int = 0
    reconnects: int = 0
    errors: int = 0
    """Bus errors that made the bus reopen (send/receive errors, bus-off)."""
    error_frames: int = 0
    unknown: int = 0
    """Frames whose identifier is not ours (foreign, extended, other nodes)."""
    tx_errors: int = 0
    tx_dropped: int = 0
    """Frames not sent because the bus was down."""
    stale_commands: int = 0
    """Command frames computed longer ago than a board's watchdog when they were due to
    leave (a host stall): sent disabled instead."""
    driver_frames: int = 0
    """Frames of a driver (commands, CONFIG) received: our own, echoed by interfaces such
    as udp_multicast, or another master's."""
    last_error: str = ""


@dataclass
class BoardLink:
    """What the backend knows of one board: its address, settings, link state and counters."""

    index: int
    node_id: int
    group: int
    slot: int
    settings: Dict[int, float]
    stats: LinkStats = field(default_factory=LinkStats)
    state: LinkState = LinkState.DOWN
    latched: bool = False
    last_rx: float = -math.inf
    counter: Optional[int] = None
    status: Optional[p.Status] = None
    faults: int = 0
    heartbeat: Optional[p.Heartbeat] = None
    configured: bool = False
    awaiting: Set[int] = field(default_factory=set)
    config_sent_at: float = -math.inf
    config_error: str = ""
    clear_acked: bool = False
    clear_left: int = -1
    duty: float = 0.0
    enable: bool = False
    location: str = "host"
    identity: Optional[p.Identity] = None
    identity_sent_at: float = -math.inf
    refused: str = ""
    """Why the driver refuses this board (identity, conventions, a refused setting, a
    failed read-back); empty: it does not. Set, the actuator reports CONFIG_REFUSED."""
    batch_full: bool = False
    reading: Set[int] = field(default_factory=set)
    """Keys whose read-back is awaited."""
    refused_identity: Optional[p.Identity] = None
    ready_since: float = math.inf
    """When it became READY; commands computed before are sent disabled."""
    setup_since: float = -math.inf
    """When it was last heard outside READY (its setup timeout runs from there)."""
    comms_fault: str = ""
    """Why its actuator is faulted COMM_TIMEOUT while heard (not READY in time)."""
    identified_at: float = -math.inf
    """When the identity in effect was received."""
    reset_at: float = -math.inf
    """When its latest reset was counted."""
    status_since_reset: bool = True
    """A STATUS came since its latest reset was counted."""
    turns_wire: Optional[int] = None
    turns: int = 0
    count: float = math.nan
    """Its multi-turn angle (Hall counts) at the last good reading."""
    count_rx: float = -math.inf
    hall_ok: bool = False
    trusted_gap_at: float = -math.inf
    """The last reading whose turn count was taken across a gap too long to check."""
    turns_lost: str = ""
    """Why its length cannot be trusted, until the backend reports it."""
    terms: Optional[p.ControlTerms] = None

    @property
    def link(self) -> str:
        """Whether its STATUS frames come: LINK_DOWN, LINK_WAITING, LINK_UP, LINK_TIMEOUT."""
        return _LINK_OF.get(self.state, LINK_UP)

    @property
    def multi_turn(self) -> float:
        """The multi-turn spool angle it counted (rad); NaN without a good reading."""
        return self.count * p.HALL_RAD_PER_COUNT if self.hall_ok else math.nan

    @property
    def fault_bits(self) -> int:
        """The faults this actuator reports to the loop: the board's and the driver's."""
        return (self.faults | (int(p.DeviceFault.COMM_TIMEOUT)
                               if self.latched or self.comms_fault else 0)
                | (int(p.DeviceFault.CONFIG_REFUSED) if self.refused else 0))

    def diagnostics(self, b: "BusStats", interface: str, bus_state: str,
                    now: float) -> Dict[str, str]:
        """This board's key/values for /diagnostics, with the bus's counters `b`."""
        s = self.stats
        st = self.status
        hb = self.heartbeat
        faults = self.fault_bits
        ident = self.identity
        out = {
            "can interface": interface,
            "can node id": str(self.node_id),
            "can bus": bus_state,
            "can link": self.link + (" (latched)" if self.latched else ""),
            "link state": self.state.value,
            "status age (ms)": (f"{(now - self.last_rx) * 1e3:.1f}"
                                if math.isfinite(self.last_rx) else "never"),
            "status frames": str(s.status_frames),
            "status frames lost": str(s.status_lost),
            "malformed frames": str(s.malformed),
            "classic status frames on FD bus": str(s.classic_status),
            "unknown frames (bus)": str(b.unknown),
            "driver frames (bus)": str(b.driver_frames),
            "stale commands (bus)": str(b.stale_commands),
            "unsolicited acks": str(s.unsolicited_acks),
            "unsolicited identities": str(s.unsolicited_identities),
            "turn counts implausible": str(s.turns_implausible),
            "bus reconnects": str(b.reconnects),
            "bus errors": str(b.errors),
            "last bus error": b.last_error,
            "tx errors (bus)": str(b.tx_errors),
            "link timeouts": str(s.timeouts),
            "board resets": str(s.board_resets),
            "board state": hb.state.name if hb is not None else "unknown",
            "board configured": str(self.configured).lower(),
            "board flags": p.flag_names(st.flags) if st is not None else "",
            "commands lost at board": str(s.commands_lost_at_board),
            "config pushes": str(s.config_pushes),
            "config error": self.config_error,
            "board refused": self.refused,
            "control location": self.location,
            "board identity": (f"protocol {ident.protocol}, firmware {ident.fw_major}."
                               f"{ident.fw_minor}, serial 0x{ident.serial:08X}"
                               if ident is not None else "unknown"),
            "status period (ms)":
                f"{self.settings.get(int(p.ConfigKey.STATUS_PERIOD_US), 0) / 1e3:g}",
            "commits refused": str(s.commits_refused),
            "device faults": f"0x{faults:08X} {p.fault_names(faults)}".strip(),
            "last device fault": (f"0x{s.last_fault:08X} {p.fault_names(s.last_fault)}"
                                  .strip()),
            "fault frames": str(s.fault_frames),
        }
        if self.comms_fault:  # the node shows it in the actuator's message
            out["comms fault"] = self.comms_fault
        return out

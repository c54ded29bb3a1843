"""The CAN backend's bookkeeping of each board's link: its state, counters and report."""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Dict, Optional, Set

from . import protocol as p

# Link states of one actuator.
LINK_DOWN = "bus down"
LINK_WAITING = "waiting for status"
LINK_UP = "up"
LINK_TIMEOUT = "timeout"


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
    link: str = LINK_DOWN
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
    turns_wire: Optional[int] = None
    turns: int = 0
    multi_turn: float = math.nan
    terms: Optional[p.ControlTerms] = None
    reset_seen: bool = False
    """A reset was counted from the status flags; the heartbeat showing it is not another."""

    @property
    def fault_bits(self) -> int:
        """The faults this actuator reports to the loop: the board's and the driver's."""
        return (self.faults | (int(p.DeviceFault.COMM_TIMEOUT) if self.latched else 0)
                | (int(p.DeviceFault.CONFIG_REFUSED) if self.refused else 0))

    def diagnostics(self, b: "BusStats", interface: str, bus_state: str,
                    now: float) -> Dict[str, str]:
        """This board's key/values for /diagnostics, with the bus's counters `b`."""
        s = self.stats
        st = self.status
        hb = self.heartbeat
        faults = self.fault_bits
        ident = self.identity
        return {
            "can interface": interface,
            "can node id": str(self.node_id),
            "can bus": bus_state,
            "can link": self.link + (" (latched)" if self.latched else ""),
            "status age (ms)": (f"{(now - self.last_rx) * 1e3:.1f}"
                                if math.isfinite(self.last_rx) else "never"),
            "status frames": str(s.status_frames),
            "status frames lost": str(s.status_lost),
            "malformed frames": str(s.malformed),
            "classic status frames on FD bus": str(s.classic_status),
            "unknown frames (bus)": str(b.unknown),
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

"""A python-can bus between two processes of this host, over a Unix socket pair.

`IpcBus` is one end of an ``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair: every frame sent
at one end is received at the other, whole and in order, with the time it was sent
(``time.time()``, as python-can's ``virtual`` bus stamps it), so a frame's timestamp
says when it was on the bus, not when a late thread got round to reading it. It needs no
root, no network and no namespace (python-can's ``virtual`` interface joins the buses of
one process only; ``udp_multicast`` needs a multicast route). The emulated boards'
process (`emulator_process`) is at the other end.

When the other process is gone (it exited or crashed: the socket reads end-of-file), the
bus stays up and carries nothing, like a bus whose boards lost power: their status stops
and the driver's status timeout faults them; `peer_gone` tells.
"""

from __future__ import annotations

import errno
import select
import socket
import struct
import time
from typing import Any, Optional, Tuple

import can

_HEAD = struct.Struct("<dIBB")
"""A frame on the socket: send time (s, epoch), identifier, flags, length; then data."""
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_MAX = _HEAD.size + 64


def encode(msg: can.Message, stamp: float) -> bytes:
    """One frame as its datagram, stamped `stamp`."""
    flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
             | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
    data = bytes(msg.data or b"")
    return _HEAD.pack(stamp, msg.arbitration_id, flags, msg.dlc) + data


def decode(packet: bytes, channel: Any = None) -> can.Message:
    """The frame a datagram of `encode` carries, its send time as its timestamp."""
    stamp, ident, flags, dlc = _HEAD.unpack_from(packet)
    return can.Message(timestamp=stamp, arbitration_id=ident, is_extended_id=bool(flags & _EXT),
                       is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR),
                       is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                       error_state_indicator=bool(flags & _ESI), dlc=dlc,
                       data=packet[_HEAD.size:], channel=channel, is_rx=True,
                       check=False)


def socket_pair() -> Tuple[socket.socket, socket.socket]:
    """Two connected ends for two `IpcBus`; each end's file descriptor is not inherited."""
    return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)


class IpcBus(can.BusABC):
    """One end of a socket pair as a python-can bus.

    :param sock: a connected ``SOCK_SEQPACKET`` socket; the bus uses a duplicate of it,
        so shutting the bus down leaves `sock` (and the other end) open: the owner of
        `sock` ends the link by closing it.
    :param channel: a name for the bus (messages and logs).
    :param fd: the bus carries CAN FD frames (python-can's ``protocol``).
    """

    def __init__(self, sock: socket.socket, channel: Any = "ipc", fd: bool = False,
                 **kwargs: Any) -> None:
        self._sock = sock.dup()
        self._sock.setblocking(False)
        self.channel_info = f"ipc {channel}"
        self._channel = channel
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.peer_gone = False
        """The other end is closed (its process exited): nothing comes or goes any more."""
        super().__init__(channel=channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: Optional[float]) -> Tuple[Optional[can.Message], bool]:
        if self.peer_gone:
            if timeout:
                time.sleep(timeout)
            return None, False
        try:
            packet = self._sock.recv(_MAX)
        except BlockingIOError:
            if timeout == 0.0:
                return None, False
            try:
                ready, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError) as e:  # shut down meanwhile
                raise can.CanOperationError(f"ipc bus receive failed: {e}") from e
            if not ready:
                return None, False
            try:
                packet = self._sock.recv(_MAX)
            except BlockingIOError:
                return None, False
            except OSError as e:
                return self._gone(e)
        except OSError as e:
            return self._gone(e)
        if not packet:
            self.peer_gone = True
            return None, False
        return decode(packet, self._channel), False

    def _gone(self, e: OSError) -> Tuple[None, bool]:
        if e.errno in (errno.ECONNRESET, errno.EPIPE, errno.ENOTCONN):
            self.peer_gone = True
            return None, False
        raise can.CanOperationError(f"ipc bus receive failed: {e}") from e

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        """Send `msg`; waits up to `timeout` for room (CanOperationError after it)."""
        if self.peer_gone:
            return
        packet = encode(msg, time.time())
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                self._sock.send(packet)
                return
            except BlockingIOError:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise can.CanOperationError("ipc bus: transmit buffer full") from None
                select.select([], [self._sock], [], left)
            except OSError as e:
                if e.errno in (errno.ECONNRESET, errno.EPIPE, errno.ENOTCONN):
                    self.peer_gone = True
                    return
                raise can.CanOperationError(f"ipc bus send failed: {e}") from e

    def shutdown(self) -> None:
        """Close this bus's duplicate of the socket."""
        super().shutdown()
        self._sock.close()

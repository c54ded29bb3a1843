"""A python-can bus between two processes of this host, over a Unix socket pair.

`IpcBus` is one end of an ``AF_UNIX`` socket pair: every frame sent at one end is
received at the other, whole and in order (fixed-size records), with the time it was sent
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
import threading
import time
from typing import Any, Optional, Tuple

import can

_HEAD = struct.Struct("<dIBBB")
"""A frame's record: send time (s, epoch), identifier, flags, DLC, data length; then the
data, padded to 64 bytes: every record is `RECORD` bytes long."""
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
RECORD = 80
BUFFER = 2 << 20
"""Send and receive buffer asked for each end (bytes)."""


def encode(msg: can.Message, stamp: float) -> bytes:
    """One frame as its record, stamped `stamp`."""
    flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
             | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
    data = bytes(msg.data or b"")[:64]
    head = _HEAD.pack(stamp, msg.arbitration_id, flags, msg.dlc, len(data))
    return (head + data).ljust(RECORD, b"\0")


def decode(record: bytes, channel: Any = None) -> can.Message:
    """The frame a record of `encode` carries, its send time as its timestamp."""
    stamp, ident, flags, dlc, size = _HEAD.unpack_from(record)
    return can.Message(timestamp=stamp, arbitration_id=ident, is_extended_id=bool(flags & _EXT),
                       is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR),
                       is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                       error_state_indicator=bool(flags & _ESI), dlc=dlc,
                       data=bytes(record[_HEAD.size:_HEAD.size + size]), channel=channel,
                       is_rx=True, check=False)


def socket_pair() -> Tuple[socket.socket, socket.socket]:
    """Two connected ends for two `IpcBus`; each end's file descriptor is not inherited.

    A stream socket of fixed-size records, with `BUFFER` each way: about 5400 frames
    here, 1.4 s of eight boards' status at 500 Hz (the kernel counts some 770 bytes a
    send; at its default 208 KiB the pair held 278 frames, and a receiver late by 70 ms
    held its sender up).
    """
    ends = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    for end in ends:  # the kernel caps them at net.core.wmem_max / rmem_max
        end.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, BUFFER)
        end.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, BUFFER)
    return ends


_GONE = (errno.ECONNRESET, errno.EPIPE, errno.ENOTCONN)


class IpcBus(can.BusABC):
    """One end of a socket pair as a python-can bus.

    :param sock: a connected stream socket (`socket_pair`); the bus uses a duplicate of
        it, so shutting the bus down leaves `sock` (and the other end) open: the owner of
        `sock` ends the link by closing it. One bus at a time on an end.
    :param channel: a name for the bus (messages and logs).
    :param fd: the bus carries CAN FD frames (python-can's ``protocol``).
    :param rx: the end's receive buffer, shared by the buses made on it one after another,
        so a bus made after one that read part of a record goes on from there.
    """

    def __init__(self, sock: socket.socket, channel: Any = "ipc", fd: bool = False,
                 rx: Optional[bytearray] = None, **kwargs: Any) -> None:
        self._sock = sock.dup()
        self._sock.setblocking(False)
        self._rx = rx if rx is not None else bytearray()
        self._tx_lock = threading.Lock()
        self.channel_info = f"ipc {channel}"
        self._channel = channel
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.peer_gone = False
        """The other end is closed (its process exited): nothing comes or goes any more."""
        super().__init__(channel=channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def _take(self) -> Optional[can.Message]:
        if len(self._rx) < RECORD:
            return None
        record = bytes(self._rx[:RECORD])
        del self._rx[:RECORD]
        return decode(record, self._channel)

    def _read(self) -> bool:
        """Read what is waiting (never waits); False if nothing was."""
        try:
            chunk = self._sock.recv(RECORD * 256)
        except BlockingIOError:
            return False
        except OSError as e:
            if e.errno in _GONE:
                self.peer_gone = True
                return False
            raise can.CanOperationError(f"ipc bus receive failed: {e}") from e
        if not chunk:
            self.peer_gone = True
            return False
        self._rx += chunk
        return True

    def _recv_internal(self, timeout: Optional[float]) -> Tuple[Optional[can.Message], bool]:
        msg = self._take()
        if msg is not None:
            return msg, False
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.peer_gone:
            if self._read():
                msg = self._take()
                if msg is not None:
                    return msg, False
                continue
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            try:
                select.select([self._sock], [], [], left)
            except (OSError, ValueError) as e:  # shut down meanwhile
                raise can.CanOperationError(f"ipc bus receive failed: {e}") from e
        if timeout:
            time.sleep(max(deadline - time.monotonic(), 0.0))
        return None, False

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        """Send `msg`; waits up to `timeout` for room (CanOperationError after it).

        A record once begun is finished whatever the timeout, so the stream stays whole.
        """
        if self.peer_gone:
            return
        view = memoryview(encode(msg, time.time()))
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._tx_lock:
            while view:
                try:
                    view = view[self._sock.send(view):]
                    continue
                except BlockingIOError:
                    pass
                except OSError as e:
                    if e.errno in _GONE:
                        self.peer_gone = True
                        return
                    raise can.CanOperationError(f"ipc bus send failed: {e}") from e
                left = None if deadline is None else deadline - time.monotonic()
                if len(view) == RECORD and left is not None and left <= 0:
                    raise can.CanOperationError("ipc bus: transmit buffer full")
                select.select([], [self._sock], [], None if len(view) < RECORD else left)

    def shutdown(self) -> None:
        """Close this bus's duplicate of the socket."""
        super().shutdown()
        self._sock.close()

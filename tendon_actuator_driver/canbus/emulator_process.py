"""The emulated boards of one bus in a process of their own (`can.emulate:=true`).

`EmulatorProcess` starts ``python -m tendon_actuator_driver.canbus.emulator_process`` with
one end of an `ipc_bus.socket_pair`; in it an
:class:`~tendon_actuator_driver.canbus.emulator.ActuatorBoardEmulator` runs the boards'
1 kHz tick on an `ipc_bus.IpcBus`, with its own interpreter and GIL, so the node's
callbacks no longer delay the boards and the boards no longer delay the node. The driver
gets the other end (`bus`).

The child never outlives the node: it exits when its end of the socket reads
end-of-file, which the kernel gives as soon as the node's process is gone however it
ended (closed, SIGINT, SIGTERM, SIGKILL, crash), and also when its parent process changes
(``getppid``). It ignores SIGINT (a Ctrl-C in the terminal reaches the whole process
group): the node closes first, sends its zero-duty commands, then closes the socket. A
crash of the child is no fault of the node: its boards' status stops, and the driver's
status timeout faults their actuators (COMM_TIMEOUT), as for boards that lost power.
"""

from __future__ import annotations

import os
import pickle
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, List, Mapping, Optional, Sequence

from .ipc_bus import IpcBus, socket_pair

START_TIMEOUT = 60.0
"""Longest wait for the child to say it runs (s): imports are slow on a loaded host."""
READY = b"ready\n"


class EmulatorProcess:
    """Boards at `node_ids` emulated in a child process, linked by an `IpcBus`.

    :param node_ids: board addresses, as for ``ActuatorBoardEmulator``.
    :param fd: a CAN FD bus.
    :param options: further ``ActuatorBoardEmulator`` keyword arguments (``seed``,
        ``params``, ``record_commands``...; pickled to the child).
    :param name: the bus's name, in the child's command line and the bus's channel.

    `command_log()` gives the boards' recorded commands once the process is closed.
    """

    def __init__(self, node_ids: Sequence[int], *, fd: bool = False,
                 options: Optional[Mapping[str, Any]] = None, name: str = "emulated") -> None:
        self.node_ids = [int(k) for k in node_ids]
        self.fd = bool(fd)
        self.options = dict(options or {})
        self.name = str(name)
        self.proc: Optional[subprocess.Popen] = None
        self._sock: Any = None
        self._tmp: Optional[Path] = None
        self._log: List[Any] = []
        self._rx = bytearray()

    @property
    def pid(self) -> Optional[int]:
        return self.proc.pid if self.proc is not None else None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self) -> "EmulatorProcess":
        """Start the child and wait until its boards run (OSError if they do not)."""
        if self.proc is not None:
            return self
        mine, theirs = socket_pair()
        self._tmp = Path(tempfile.mkdtemp(prefix="tendon_emulator_"))
        config = {"node_ids": self.node_ids, "fd": self.fd, "options": self.options,
                  "log": str(self._tmp / "commands.pickle"), "parent": os.getpid()}
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", __name__, str(theirs.fileno()), self.name],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        self._sock = mine
        self._rx = bytearray()
        try:
            self.proc.stdin.write(pickle.dumps(config))
            self.proc.stdin.close()
            ready, _, _ = select.select([self.proc.stdout], [], [], START_TIMEOUT)
            line = self.proc.stdout.readline() if ready else b""
        except OSError:
            line = b""
        self.proc.stdout.close()
        if line != READY:
            self.close()
            raise OSError(f"the emulated boards' process did not start (exit code "
                          f"{self.proc.returncode})")
        return self

    def bus(self) -> IpcBus:
        """A new bus on the driver's end (each reopening of the driver's bus gets one)."""
        if self._sock is None:
            raise OSError("the emulated boards' process is not running")
        return IpcBus(self._sock, channel=self.name, fd=self.fd, rx=self._rx)

    def close(self, timeout: float = 5.0) -> None:
        """End the link (the child takes what is on it, then exits); idempotent."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self.proc is not None and self.proc.returncode is None:
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._tmp is not None:
            log = self._tmp / "commands.pickle"
            if log.exists():
                self._log = pickle.loads(log.read_bytes())
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    stop = close

    def command_log(self) -> List[Any]:
        """The boards' recorded command changes (``record_commands``), once closed."""
        return list(self._log)

    def __enter__(self) -> "EmulatorProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def child_pids(pid: int) -> List[int]:
    """The process ids of the children of process `pid` (those of every thread; Linux)."""
    out: List[int] = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def boards_processes(pid: int) -> List[int]:
    """The emulated boards' processes that process `pid` (a driver node) started."""
    found = []
    for k in child_pids(pid):
        try:
            if __name__.encode() in Path(f"/proc/{k}/cmdline").read_bytes():
                found.append(k)
        except OSError:
            pass
    return found


def child(fd: int, name: str) -> int:
    """Run the boards on socket `fd` until the other end closes or the parent is gone."""
    import socket
    from .emulator import ActuatorBoardEmulator
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    config = pickle.loads(sys.stdin.buffer.read())
    sock = socket.socket(fileno=fd)
    bus = IpcBus(sock, channel=name, fd=config["fd"])
    sock.close()
    emu = ActuatorBoardEmulator(config["node_ids"], name, bus=bus, fd=config["fd"],
                                **config["options"])
    with emu:
        sys.stdout.buffer.write(READY)
        sys.stdout.flush()
        while not (stop.is_set() or bus.peer_gone or os.getppid() != config["parent"]):
            stop.wait(0.05)
    if emu.command_log():
        tmp = config["log"] + ".part"
        Path(tmp).write_bytes(pickle.dumps(emu.command_log()))
        os.replace(tmp, config["log"])
    return 0


if __name__ == "__main__":
    raise SystemExit(child(int(sys.argv[1]), sys.argv[2]))

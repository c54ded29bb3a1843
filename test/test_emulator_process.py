"""`can.emulate:=true` runs the emulated boards in a process of their own (issue 22, item 3).

The transport (`canbus.ipc_bus`) and the child's lifetime (`canbus.emulator_process`) are
checked without ROS; one driver node with two emulated buses checks the rest: a process
per bus, a killed one faults only its own actuators (comms timeout), and none outlives a
SIGKILL of the node.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
import yaml

from tendon_actuator_driver.canbus.emulator_process import boards_processes, child_pids
from tendon_actuator_driver.canbus.ipc_bus import IpcBus, socket_pair

ROOT = Path(__file__).resolve().parents[1]


def alive(pid: int) -> bool:
    """Process `pid` exists and is not a zombie."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def wait_gone(pid: int, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_frames_pass_whole_with_their_send_time_and_a_closed_end_carries_nothing():
    a_sock, b_sock = socket_pair()
    a_rx = bytearray()
    a, b = IpcBus(a_sock, rx=a_rx), IpcBus(b_sock, fd=True)
    sent = [can.Message(arbitration_id=0x123, data=b'\x01\x02\x03', is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE, data=b'', is_extended_id=True,
                        is_remote_frame=True, dlc=4),
            can.Message(arbitration_id=0x42, data=bytes(range(64)), is_fd=True,
                        bitrate_switch=True, is_extended_id=False)]
    try:
        before = time.time()
        for m in sent:
            a.send(m, timeout=0.1)
        after = time.time()
        time.sleep(0.05)  # received late: the stamp still says when each was sent
        got = [b.recv(1.0) for _ in sent]
        for m, g in zip(sent, got):
            fields = ('arbitration_id', 'is_extended_id', 'is_remote_frame', 'is_fd',
                      'bitrate_switch', 'dlc', 'data')
            assert [getattr(g, k) for k in fields] == [getattr(m, k) for k in fields]
            assert before <= g.timestamp <= after
        assert b.recv(0.0) is None and b.protocol == can.CanProtocol.CAN_FD
        # A receiver late by a second of eight boards' status at 500 Hz loses nothing,
        # and its sender is not held up (a Unix datagram socket queues 10 frames here).
        for k in range(4000):
            b.send(can.Message(arbitration_id=0x100 + k % 8, data=k.to_bytes(4, 'little')),
                   timeout=0.0)
        assert [int.from_bytes(a.recv(1.0).data, 'little') for _ in range(4000)] == \
            list(range(4000))
        b.send(sent[0])
        b.send(sent[2])
        assert a.recv(1.0).arbitration_id == 0x123
        # A bus shut down leaves the link to its owner (the driver reopens its bus on it),
        # and the next one on that end goes on where it stopped.
        a.shutdown()
        a = IpcBus(a_sock, rx=a_rx)
        assert a.recv(1.0).data == bytes(range(64))
        a.send(sent[0])
        assert b.recv(1.0).data == b'\x01\x02\x03'
        a.shutdown()
        a_sock.close()  # the other process gone: nothing comes, nothing fails
        assert b.recv(0.1) is None and b.peer_gone
        b.send(sent[0])
    finally:
        a.shutdown()
        b.shutdown()
        b_sock.close()


PARENT = '''
import sys
from tendon_actuator_driver.canbus.emulator_process import EmulatorProcess
emu = EmulatorProcess([1, 2]).start()
print(emu.pid, flush=True)
sys.stdin.read()
'''


@pytest.mark.parametrize('how', ['close', 'sigint to the group', 'sigkill'])
def test_the_boards_process_ends_with_its_parent(how):
    parent = subprocess.Popen([sys.executable, '-c', PARENT], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, cwd=str(ROOT),
                              start_new_session=True)
    try:
        pid = int(parent.stdout.readline())
        assert alive(pid) and boards_processes(parent.pid) == [pid]
        if how == 'close':
            parent.stdin.close()  # the parent exits without closing anything itself
        elif how == 'sigint to the group':  # a Ctrl-C: the parent and its child get it
            os.killpg(parent.pid, signal.SIGINT)
        else:
            parent.kill()
        parent.wait(20)
        assert wait_gone(pid), f'the boards\' process {pid} outlived its parent ({how})'
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_the_driver_runs_each_emulated_bus_apart_and_a_dead_one_faults_only_its_own(
        client, tmp_path):
    from conftest import NodeProcess, StateWatcher
    from tendon_actuator_driver.core.safety import FAULT_COMMS_TIMEOUT
    params = {'actuators': ['a', 'h'], 'can': {'buses': ['arm', 'hand'], 'emulate': True},
              'a': {'bus': 'arm', 'control_location': 'board', 'state_rate': 100.0},
              'h': {'bus': 'hand', 'control_location': 'board', 'state_rate': 100.0}}
    path = tmp_path / 'two_buses.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    node = NodeProcess('driver', params_file=path)
    try:
        watcher = StateWatcher(client, ['a', 'h'], qos_depth=10)
        watcher.wait_measured(60.0)
        boards = boards_processes(node.proc.pid)
        assert len(boards) == 2, f'one boards\' process per bus, got {child_pids(node.proc.pid)}'
        os.kill(boards[0], signal.SIGKILL)
        client.spin_until(lambda: any(watcher.last(n).faults for n in 'ah'), 20.0,
                          'an actuator of the killed boards\' process faulted')
        client.spin_for(1.0)
        dead, live = sorted('ah', key=lambda n: not watcher.last(n).faults)
        assert watcher.last(dead).faults == FAULT_COMMS_TIMEOUT
        assert not watcher.last(live).faults and watcher.last(live).measured
        assert node.proc.poll() is None, node.output()
        node.proc.kill()
        node.proc.wait(10)
        assert wait_gone(boards[1]), 'the boards\' process outlived a SIGKILL of the node'
    except BaseException:
        print(node.output())
        raise
    finally:
        node.stop()

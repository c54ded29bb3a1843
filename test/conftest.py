"""Shared fixtures: DDS kept on this machine, node processes, rclpy clients.

Every test run gets its own ROS_DOMAIN_ID (from the pid) and discovery on localhost only,
so parallel runs on one machine never see each other and nothing leaves the machine.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
sys.path.insert(0, str(Path(__file__).resolve().parent))


def executable(name: str) -> List[str]:
    """Command line of an installed executable of the package, as `ros2 run` finds it."""
    try:
        from ament_index_python.packages import get_package_prefix
        exe = Path(get_package_prefix('tendon_actuator')) / 'lib' / 'tendon_actuator' / name
        if exe.exists():
            return [str(exe)]
    except (ImportError, LookupError):
        pass
    module = {'sim': 'tendon_actuator_sim.main', 'driver': 'tendon_actuator_driver.main',
              'recorder': 'tendon_actuator_driver.recorder'}[name]
    return [sys.executable, '-m', module]


class NodeProcess:
    """A node in its own process, stopped by SIGINT (then SIGKILL) on exit."""

    def __init__(self, name: str, params: Optional[Dict] = None, args: List[str] = (),
                 params_file: Optional[Path] = None) -> None:
        self.log = tempfile.NamedTemporaryFile('w+', prefix=f'{name}-', suffix='.log',
                                               delete=False)
        cmd = executable(name) + list(args) + ['--ros-args']
        if params_file is not None:
            cmd += ['--params-file', str(params_file)]
        for key, value in (params or {}).items():
            cmd += ['-p', f'{key}:={_ros_value(value)}']
        self.cmd = cmd
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT,
                                     cwd=str(ROOT), env=os.environ.copy())

    def output(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def __enter__(self) -> 'NodeProcess':
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        if exc[0] is not None:
            print(f'--- output of {" ".join(self.cmd)}:\n{self.output()}')


def _ros_value(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_ros_value(v) for v in value) + ']'
    return str(value)


class Client:
    """An rclpy node in a private context, with an executor to spin it by hand."""

    def __init__(self, name: str = 'test_client') -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float,
                   what: str = 'condition') -> None:
        """Spin until `predicate()` holds; fail the test after `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        cli = self.node.create_client(srv_type, name)
        self.spin_until(lambda: cli.service_is_ready(), 15.0, f'service {name}')
        future = cli.call_async(request)
        self.spin_until(future.done, timeout, f'response of {name}')
        self.node.destroy_client(cli)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def client():
    c = Client()
    yield c
    c.close()


@pytest.fixture
def node_process():
    """Factory fixture: start node processes that are always stopped afterwards."""
    procs: List[NodeProcess] = []

    def start(*args, **kwargs) -> NodeProcess:
        p = NodeProcess(*args, **kwargs)
        procs.append(p)
        return p
    yield start
    for p in procs:
        code = p.stop()
        print(f'--- {" ".join(p.cmd)} exited {code}:\n{p.output()}')

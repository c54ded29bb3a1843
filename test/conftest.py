"""Shared fixtures: DDS kept on this machine, node processes, rclpy clients.

Every test run gets its own ROS_DOMAIN_ID (from the pid) and discovery on localhost only,
so parallel runs on one machine never see each other and nothing leaves the machine.
"""

from __future__ import annotations

import fcntl
import itertools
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
    except (ImportError, LookupError, OSError):
        pass
    module = {'sim': 'tendon_actuator_sim.main', 'driver': 'tendon_actuator_driver.main',
              'recorder': 'tendon_actuator_driver.lab.recorder',
              'demo': 'tendon_actuator_sim.demo'}[name]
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
            cmd += ['-p', f'{key}:={ros_value(value)}']
        self.cmd = cmd
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT,
                                     cwd=str(ROOT), env=os.environ.copy())

    def output(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        return stop_process(self.proc, sig, timeout)

    def __enter__(self) -> 'NodeProcess':
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        if exc[0] is not None:
            print(f'--- output of {" ".join(self.cmd)}:\n{self.output()}')


def one_line_refusal(code, out, *words):
    """Exit 2, no traceback, one configuration-error line holding every one of `words`."""
    assert code == 2, out
    assert 'Traceback' not in out, out
    lines = [line for line in out.splitlines() if 'configuration error' in line]
    assert len(lines) == 1, out
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


#: Paths that are not regular files, as `not_a_regular_file` makes them.
SPECIAL_FILES = ['/dev/zero', '/dev/null', 'directory', 'fifo']


def not_a_regular_file(tmp_path: Path, special: str) -> str:
    """A path of SPECIAL_FILES: a device as named, or a directory or a FIFO in tmp_path."""
    if special == 'directory':
        return str(tmp_path)
    if special == 'fifo':
        os.mkfifo(tmp_path / 'fifo')
        return str(tmp_path / 'fifo')
    return special


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT,
                 timeout: float = 10.0) -> int:
    """Signal a process and wait for it (SIGKILL after `timeout` s); its exit code.

    A process that hangs is first asked for its threads' stacks (SIGUSR1, which our
    nodes answer through faulthandler), so the test's output shows where it hung.
    """
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
            proc.kill()
            proc.wait(5)
    return proc.returncode


class LineProcess:
    """A helper process told what to do a line at a time on stdin, answering each on stdout.

    It must print 'ready' once started; `send(line)` returns once it answered `answer`.
    """

    def __init__(self, cmd: List[str], answer: str, env: Optional[Dict] = None) -> None:
        self.answer = answer
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=env or os.environ.copy())
        assert self.proc.stdout.readline().strip() == 'ready', f'{cmd[:3]} did not start'

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + '\n')
        self.proc.stdin.flush()
        got = self.proc.stdout.readline().strip()
        assert got == self.answer, f'{line!r}: {got or "the process ended"}'

    def close(self) -> None:
        self.proc.stdin.close()
        stop_process(self.proc, timeout=5.0)


def ros_value(value) -> str:
    """A Python value as a `-p name:=value` argument spells it."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_value(v) for v in value) + ']'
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

    def change_state(self, node: str, transition: int, label: str = '') -> bool:
        """Ask lifecycle node `node` for a transition: True when it reached the goal state.

        `call` resends a request left unanswered for 3 s, and a transition can take that
        long on a loaded host (activate waits for the first readings): the resent request
        then meets the node already in the goal state and is refused. What counts is the
        state reached, asked for afterwards.
        """
        from lifecycle_msgs.msg import State, Transition
        from lifecycle_msgs.srv import ChangeState, GetState
        goal = {Transition.TRANSITION_CONFIGURE: State.PRIMARY_STATE_INACTIVE,
                Transition.TRANSITION_ACTIVATE: State.PRIMARY_STATE_ACTIVE,
                Transition.TRANSITION_DEACTIVATE: State.PRIMARY_STATE_INACTIVE,
                Transition.TRANSITION_CLEANUP: State.PRIMARY_STATE_UNCONFIGURED}
        request = ChangeState.Request(transition=Transition(id=transition, label=label))
        if self.call(ChangeState, f'{node}/change_state', request).success:
            return True
        now = self.call(GetState, f'{node}/get_state', GetState.Request()).current_state.id
        return transition in goal and now == goal[transition]

    def call(self, srv_type, name: str, request, timeout: float = 20.0, resend: float = 3.0):
        """Call a service; resend after `resend` s without an answer.

        A server that has just been discovered may not yet have matched our response
        reader, and DDS then drops its first answer; every service of the node is safe
        to repeat. `resend=0` sends once (for long-running calls).
        """
        cli = self.node.create_client(srv_type, name)
        self.spin_until(lambda: cli.service_is_ready(), 15.0, f'service {name}')
        deadline = time.monotonic() + timeout
        try:
            while True:
                future = cli.call_async(request)
                left = deadline - time.monotonic()
                self._spin_for_future(future, min(resend, left) if resend > 0 else left)
                if future.done():
                    return future.result()
                if time.monotonic() >= deadline:
                    raise AssertionError(f'timed out after {timeout} s waiting for a '
                                         f'response of {name}')
                cli.remove_pending_request(future)
        finally:
            self.node.destroy_client(cli)

    def _spin_for_future(self, future, seconds: float) -> None:
        end = time.monotonic() + seconds
        while not future.done() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


_DOMAINS = itertools.count(os.getpid())
DOMAIN_LOCKS = Path(tempfile.gettempdir()) / 'tendon_actuator_test_domains'


def claim_domain():
    """A ROS domain ID (1-100) no other test on this machine holds, and its lock file.

    Each test takes the next free one, so two test runs at once (two clones, or CI beside
    a developer) never see each other's nodes. The lock goes with the file's closing, even
    when the process is killed.
    """
    DOMAIN_LOCKS.mkdir(exist_ok=True)
    for _ in range(1000):
        domain = 1 + next(_DOMAINS) % 100
        f = open(DOMAIN_LOCKS / f'{domain}.lock', 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            continue
        return domain, f
    raise RuntimeError(f'no free ROS domain ID: all 100 are locked under {DOMAIN_LOCKS}')


@pytest.fixture(autouse=True)
def ros_domain(monkeypatch, tmp_path):
    """A ROS_DOMAIN_ID and ROS_HOME of its own per test: no test sees another's nodes or files."""
    domain, lock = claim_domain()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    yield domain
    lock.close()


@pytest.fixture
def client(ros_domain):
    c = Client()
    yield c
    c.close()


@pytest.fixture
def node_process(ros_domain):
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


class StateWatcher:
    """Keeps every ActuatorState and DiagnosticArray the node publishes."""

    def __init__(self, client: Client, names, qos_depth: int = 100) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from tendon_actuator_msgs.msg import ActuatorState
        self.client = client
        self.states = {n: [] for n in names}
        self.diagnostics: Dict[str, list] = {}
        for n in names:
            client.node.create_subscription(
                ActuatorState, f'/{n}/state', lambda m, n=n: self.states[n].append(m),
                qos_depth)
        client.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            self.diagnostics.setdefault(st.hardware_id, []).append(st)

    def last(self, name):
        return self.states[name][-1] if self.states[name] else None

    def wait_measured(self, timeout: float = 20.0) -> None:
        self.client.spin_until(
            lambda: all(m and m[-1].measured for m in self.states.values()), timeout,
            'a measured state from every actuator')

    def wait_state(self, name, predicate, timeout: float, what: str):
        self.client.spin_until(lambda: self.states[name] and predicate(self.states[name][-1]),
                               timeout, what)
        return self.states[name][-1]

    def diag(self, name):
        """The newest diagnostic status of actuator `name`, values as a dict."""
        st = self.diagnostics[name][-1]
        return st, {kv.key: kv.value for kv in st.values}

    def wait_diag(self, name, predicate, timeout: float, what: str):
        def ok():
            if not self.diagnostics.get(name):
                return False
            return predicate(*self.diag(name))
        try:
            self.client.spin_until(ok, timeout, what)
        except AssertionError as e:
            last = self.diag(name) if self.diagnostics.get(name) else None
            raise AssertionError(f'{e}; last diagnostics: {last}') from None
        return self.diag(name)

    def settled(self, name, target, tolerance, hold) -> bool:
        """True once the last `hold` seconds of tension all lie within tolerance."""
        import numpy as np
        msgs = self.states[name]
        if len(msgs) < 2:
            return False
        t = stamps(msgs)
        y = np.array([m.tension for m in msgs])
        recent = t >= t[-1] - hold
        return t[-1] - t[0] > hold and bool(np.all(np.abs(y[recent] - target) <= tolerance))

    def window_mean(self, name, hold) -> float:
        """The mean tension of the last `hold` seconds of state."""
        import numpy as np
        msgs = self.states[name]
        t, y = stamps(msgs), np.array([m.tension for m in msgs])
        return float(np.mean(y[t >= t[-1] - hold]))


def commander(client, name, watcher=None):
    """A function that publishes one tension command to actuator `name`.

    With a watcher, valid commands are repeated until the state shows them taken: the
    node's best-effort subscription may miss a message sent before it matched us.
    """
    from std_msgs.msg import Float64
    pub = client.node.create_publisher(Float64, f'/{name}/tension_command', 10)
    client.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, 'command subscriber')

    def send(value, taken=True):
        pub.publish(Float64(data=float(value)))
        if watcher is None or not taken:
            return
        deadline = time.monotonic() + 5.0
        while not (watcher.last(name) and watcher.last(name).tension_command == value):
            assert time.monotonic() < deadline, f'{name} did not take command {value}'
            client.spin_for(0.05)
            pub.publish(Float64(data=float(value)))
    return send


def stamp(msg) -> float:
    """A message's header stamp in seconds."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def spin_node_time(client, watcher, name, seconds: float, timeout: float = 30.0) -> None:
    """Spin until `seconds` of the node's own time (its state stamps) have passed.

    A sim that falls behind real time on a loaded host needs longer than `seconds` of
    wall time; what a test waits for (the motor unpowered for 1 s) is in the node's time.
    """
    start = stamp(watcher.last(name))
    watcher.wait_state(name, lambda m: stamp(m) >= start + seconds, timeout,
                       f'{seconds} s of node time')


def stamps(msgs):
    """The header stamps of messages, in seconds, as an array."""
    import numpy as np
    return np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])


def intact_messages(mcap_path: Path) -> list:
    """Messages of a possibly cut-short MCAP file, read front to back until the cut."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    messages = []
    with open(mcap_path, 'rb') as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    messages.append(record)
        except McapError:  # EndOfFile at the cut
            pass
    return messages


def set_params(client: Client, node_name: str, values: Dict):
    """Set parameters through the node's standard service; returns the results.

    Through `Client.call`, so a request lost to a discovery race is sent again (setting
    the same values twice is harmless).
    """
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return client.call(SetParameters, f'{node_name}/set_parameters', request).results


def get_params(client: Client, node_name: str, names: List[str]):
    """Get parameters' values through the node's standard service, resent as set_params."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    response = client.call(GetParameters, f'{node_name}/get_parameters',
                           GetParameters.Request(names=names))
    return [parameter_value_to_python(v) for v in response.values]

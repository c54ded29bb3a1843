"""What the `sim` and `driver` executables do before a node exists: help, files, errors.

`ros2 run tendon_actuator sim --help` prints what the node runs, the configuration it
needs and examples (exit 0). Parameter files named by `--params-file` are read here
first, so that a file that is not valid YAML, or not a ROS parameter file, is refused
with one line naming the file and the place (exit 2) instead of rcl's traceback. A
configuration error raised later names the file (or `-p`) its value came from.
"""

from __future__ import annotations

import faulthandler
import os
import re
import signal
import sys
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import yaml

#: The exit code of every configuration error (as argparse uses for usage errors).
EXIT_CONFIGURATION = 2

_WHAT = {
    'sim': 'the tendon actuator node over the plant model (no hardware)',
    'can': 'the tendon actuator node over CAN (python-can): one board per actuator',
}
_EXE = {'sim': 'sim', 'can': 'driver'}
_BACKEND_LINES = {
    'sim': (
        '  sim.real_time_factor (0: as fast as possible), sim.seed, sim.noise,\n'
        '  sim.publish_clock, <a>.sim.slack (m), <a>.sim.spring_stiffness (N/m); the\n'
        "  driver's can.* and <a>.node_id keys are accepted and ignored (one file, both)."),
    'can': (
        '  can.interface (socketcan, pcan, slcan, gs_usb, virtual, ...), can.channel,\n'
        '  can.bitrate, can.emulate (true: emulated boards in a process per bus, no\n'
        "  hardware), <a>.node_id (board id 1-63); the sim's sim.* keys are ignored."),
}


def config_dir() -> str:
    """Where the package's example configuration files are installed."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory('tendon_actuator'), 'config')
    except (ImportError, LookupError, ValueError):
        return 'config'


def usage(kind: str) -> str:
    """The `--help` text of the executable of backend `kind` ('sim' or 'can')."""
    exe = _EXE.get(kind, kind)
    emulate = ' -p can.emulate:=true' if kind == 'can' else ''
    return f"""\
usage: ros2 run tendon_actuator {exe} [-h] --ros-args --params-file FILE [-p NAME:=VALUE ...]

Runs {_WHAT.get(kind, kind)}.
Per actuator <a> (names relative to the node's namespace): <a>/tension_command
(std_msgs/msg/Float64, N) in, <a>/state (tendon_actuator_msgs/msg/ActuatorState) out,
the services <a>/enable, <a>/emergency_stop, <a>/clear_fault, <a>/tare, <a>/pretension,
<a>/set_length_reference, <a>/calibrate_feedforward, parameters <a>.kp,
<a>.max_tension, ... and /diagnostics.
A lifecycle node that configures and activates itself (autostart: true).

Configuration (required): the parameter 'actuators', a list of names, from a ROS
parameters file or -p; any other parameter is optional:
  /**:
    ros__parameters:
      actuators: [biceps, triceps]
      control_rate: 1000.0            # Hz, 10 to 5000
      biceps: {{max_tension: 300.0, kp: 0.004}}
Examples of such files (two_actuators.yaml, eight_actuators.yaml) are in
  {config_dir()}
Backend parameters:
{_BACKEND_LINES.get(kind, '')}
Every parameter with its unit and range: README (Parameters), or
`ros2 param describe /tendon_actuator <name>` while the node runs. A value out of range,
of the wrong type or a misspelt key stops the node with one line and exit code 2.
length_store:=off keeps no length reference across restarts.

Examples:
  ros2 run tendon_actuator {exe} --ros-args \\
      --params-file {config_dir()}/two_actuators.yaml{emulate}
  ros2 run tendon_actuator {exe} --ros-args -p 'actuators:=[biceps]'{emulate}
  ros2 run tendon_actuator {exe} --ros-args -p 'actuators:=[biceps]' \\
      -r __node:=left -r __ns:=/arm{emulate}

Exit codes: 0 stopped normally, 1 configure failed (see the log), 2 configuration error.
"""


def split_ros_args(argv: Sequence[str]) -> Tuple[List[str], List[str]]:
    """(the program's own arguments, the ROS arguments) of a command line."""
    own: List[str] = []
    ros: List[str] = []
    inside = False
    for arg in list(argv)[1:]:
        if arg == '--ros-args':
            inside = True
        elif arg == '--' and inside:
            inside = False
        elif inside:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def wants_help(argv: Sequence[str]) -> bool:
    """True when the program's own arguments ask for help."""
    own, _ = split_ros_args(argv)
    return any(a in ('-h', '--help') for a in own)


def params_files(argv: Sequence[str]) -> List[str]:
    """The `--params-file` arguments, in order."""
    _, ros = split_ros_args(argv)
    return [ros[i + 1] for i, a in enumerate(ros[:-1]) if a == '--params-file']


def command_line_params(argv: Sequence[str]) -> Dict[str, str]:
    """The `-p NAME:=VALUE` arguments, by name (the text of each value)."""
    _, ros = split_ros_args(argv)
    found = {}
    for i, a in enumerate(ros[:-1]):
        if a in ('-p', '--param'):
            name, sep, value = ros[i + 1].partition(':=')
            if sep:
                found[name] = value
    return found


def node_name(argv: Sequence[str], default: str = 'tendon_actuator') -> str:
    """The node's name after a `-r __node:=NAME` (or `__name`) remap, else `default`."""
    _, ros = split_ros_args(argv)
    name = default
    for i, a in enumerate(ros[:-1]):
        if a in ('-r', '--remap'):
            key, sep, value = ros[i + 1].partition(':=')
            if sep and key.rsplit(':', 1)[-1] in ('__node', '__name'):
                name = value
    return name


def check_params_file(path: str) -> Optional[str]:
    """Why `path` cannot be a ROS parameters file, in one line; None if it can."""
    try:
        with open(path) as f:
            document = yaml.safe_load(f)
    except OSError as e:
        return f'parameters file {path}: cannot read it ({e.strerror or e})'
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(e, 'problem', None) or str(e).splitlines()[0]
        return f'parameters file {path}: not valid YAML{where}: {problem}'
    if not isinstance(document, dict) or not document:
        return (f'parameters file {path}: expected node names, each with ros__parameters '
                "(e.g. '/**: {ros__parameters: {actuators: [biceps]}}')")
    for section, body in document.items():
        if not isinstance(body, dict) or 'ros__parameters' not in body:
            return (f"parameters file {path}: section '{section}' has no ros__parameters "
                    "(write '/**:', then 'ros__parameters:' indented under it)")
        if not isinstance(body['ros__parameters'], dict):
            return f"parameters file {path}: '{section}.ros__parameters' must be a mapping"
    return None


def _flatten(values: dict, prefix: str = '') -> Iterator[str]:
    for key, value in values.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            yield from _flatten(value, f'{name}.')
        else:
            yield name


def _section_applies(section: str, node_name: str) -> bool:
    last = str(section).rstrip('/').rsplit('/', 1)[-1]
    return last in ('**', '*', node_name)


def source_of(parameter: str, argv: Sequence[str], node_name: str) -> Optional[str]:
    """Where the value of `parameter` came from: '-p', a file's path, or None (a default)."""
    if parameter in command_line_params(argv):
        return '-p'
    for path in reversed(params_files(argv)):  # the last file given wins, as in rcl
        try:
            with open(path) as f:
                document = yaml.safe_load(f)
        except (OSError, yaml.YAMLError):
            continue
        for section, body in (document or {}).items():
            if isinstance(body, dict) and _section_applies(section, node_name) and \
                    parameter in _flatten(body.get('ros__parameters') or {}):
                return path
    return None


_NAMED = re.compile(r"parameters? '([^']+)'")


def locate(message: str, argv: Sequence[str], node_name: str) -> str:
    """A configuration error's message, prefixed with where its first parameter was set."""
    match = _NAMED.search(message)
    if match is None:
        return message
    where = source_of(match.group(1), argv, node_name)
    if where == '-p':
        return f'{message} (set with -p)'
    if where is not None:
        return f'{where}: {message}'
    return message


def run(factory, args: Optional[List[str]] = None) -> int:
    """Entry point shared by the driver and the sim executables: the node, spun.

    Returns the exit code: 0 after a normal stop, 1 when configure failed, 2
    (EXIT_CONFIGURATION) for a configuration error, said in one line on stderr.
    """
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    from ..core.errors import ConfigurationError
    from .discovery import use_discovery_profile
    from .node import ActuatorNode
    from .signals import ignore_signals, stop_on_signal
    # The control loop thread must get the interpreter promptly after each sleep, even
    # while the executor or the state publisher is busy: hand the GIL over every 0.1 ms.
    sys.setswitchinterval(1e-4)
    # `kill -USR1 <pid>` prints every thread's stack: the first thing to ask of a hang.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    args = list(args if args is not None else sys.argv)
    if wants_help(args):
        try:
            print(usage(factory.kind), flush=True)
        except BrokenPipeError:  # `driver --help | head`
            pass
        return 0
    problem = next(filter(None, map(check_params_file, params_files(args))), None)
    if problem is None:
        use_discovery_profile()  # before the process's participant exists (README: Start-up)
        try:
            rclpy.init(args=args)
        except _rclpy.RCLError as e:  # a -p value or a file rcl's own parser refuses
            problem = f'cannot parse the ROS arguments: {str(e).splitlines()[0]}'
    if problem is not None:
        print(f'tendon_actuator: configuration error: {problem}', file=sys.stderr)
        return EXIT_CONFIGURATION
    node = None
    executor = None
    try:
        with stop_on_signal():
            try:
                node = ActuatorNode(factory)
            except ConfigurationError as e:
                where = locate(str(e), args, node_name(args))
                print(f'tendon_actuator: configuration error: {where}', file=sys.stderr)
                return EXIT_CONFIGURATION
            if node.get_parameter('autostart').value:
                node.trigger_configure()
                if node.loop is None:
                    return 1
                node.trigger_activate()
            # A thread per actuator for its slow services, and three more: the default
            # group (lifecycle, parameters, timers), and enable and the stops (two may
            # run at once).
            executor = MultiThreadedExecutor(num_threads=3 + len(node.names))
            executor.add_node(node)
            executor.spin()
    finally:
        ignore_signals()
        if node is not None:
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
            # Jazzy's MultiThreadedExecutor never shuts its thread pool down; an idle
            # worker then kept the interpreter from exiting after Ctrl-C now and then
            # (faulthandler: main thread in threading._shutdown, a worker in _worker).
            pool = getattr(executor, '_executor', None)
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
        rclpy.try_shutdown()
    return 0


def make_main(factory_builder: Callable[[], object]) -> Callable[[], int]:
    """A console-script `main` for a backend factory."""
    def main(args: Optional[List[str]] = None) -> int:
        return run(factory_builder(), args if args is not None else sys.argv)
    return main


__all__ = ['EXIT_CONFIGURATION', 'check_params_file', 'command_line_params', 'config_dir',
           'locate', 'make_main', 'node_name', 'params_files', 'run', 'source_of',
           'split_ros_args', 'usage', 'wants_help']

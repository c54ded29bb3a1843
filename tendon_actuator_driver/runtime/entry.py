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
import stat
import sys
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import yaml

from ..core.errors import ConfigurationError

#: The exit code of every configuration error (as argparse uses for usage errors).
EXIT_CONFIGURATION = 2

#: The most actuators one node takes. The sim node runs 64 in real time at 1 kHz on
#: about half of one core of the reference machine and falls behind at 96 (README,
#: Performance); the driver holds 32 on four buses. 128 is a whole core's worth at best:
#: beyond it no node keeps its rate, and configuring 1000 took 100 s and 1.1 GB.
MAX_ACTUATORS = 128

#: The longest fully qualified ROS topic or service name (rmw's RMW_TOPIC_MAX_NAME_LENGTH:
#: 255 less 8 reserved for the DDS prefixes), and the longest of an actuator's own names.
MAX_ROS_NAME = 247
LONGEST_INTERFACE = 'calibrate_feedforward'
ACTUATOR_NAME = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')

#: The largest parameters file read (bytes): ours are a few kB; /dev/zero never ends.
MAX_PARAMS_FILE = 4 << 20
#: The deepest nesting read: a ROS parameters file is four or five levels deep.
MAX_NESTING = 32

_WHAT = {
    'sim': 'the tendon actuator node over the plant model (no hardware)',
    'can': 'the tendon actuator node over CAN (python-can): one board per actuator',
}
_EXE = {'sim': 'sim', 'can': 'driver'}
_BACKEND_LINES = {
    'sim': (
        '  sim.model (a robot: elbow, wrist, hand16 or an MJCF file; each actuator pulls\n'
        "  the model's tendon <a>.sim.tendon, its name by default; '': the bench's\n"
        '  springs), sim.real_time_factor (0: as fast as possible), sim.seed, sim.noise,\n'
        '  sim.publish_clock, <a>.sim.slack (m), <a>.sim.spring_stiffness (N/m); with a\n'
        '  model: sim.viewer (MuJoCo\'s viewer, needs a display), sim.record_video (FILE:\n'
        '  .gif, .mp4 with ffmpeg, else a folder of PNGs), sim.strip_actuators (drop the\n'
        "  model's own actuators); the driver's can.* and <a>.node_id keys are accepted\n"
        '  and ignored (one file, both).'),
    'can': (
        '  can.interface (socketcan, pcan, slcan, gs_usb, virtual, ...), can.channel,\n'
        '  can.bitrate, can.emulate (true: emulated boards in a process per bus, no\n'
        "  hardware), <a>.node_id (board id 1-63); the sim's sim.* keys are ignored.\n"
        '  On hardware the actuators stay disabled after activation until <a>/enable\n'
        '  (enable_on_activate defaults to false unless can.emulate is true).'),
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


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key given twice in one mapping.

    PyYAML keeps the last of two equal keys and rcl does the same, silently: a second
    `biceps:` section would replace the first whole. Merge keys (`<<`) are left alone.
    """

    _depth = 0

    def compose_node(self, parent, index):
        """Compose as PyYAML does, refusing nesting beyond MAX_NESTING at once.

        PyYAML recurses per level (20,000 levels: RecursionError) and its scanner's cost
        grows with the depth of every token: a bound keeps both short.
        """
        if self._depth >= MAX_NESTING:
            raise yaml.composer.ComposerError(
                None, None, f'nested deeper than {MAX_NESTING} levels', self.peek_event()
                .start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == 'tag:yaml.org,2002:merge':
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                except TypeError:  # an unhashable key: the constructor says so itself
                    break
                if duplicate:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'duplicate key {key!r} (given twice in one mapping)',
                        key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


class FileRefused(Exception):
    """A parameters file that cannot be read as one; the message is one line."""


def read_params_file(path: str):
    """The YAML document of a parameters file; FileRefused saying why, in one line.

    Only a regular file of at most MAX_PARAMS_FILE bytes, in UTF-8 (rcl reads nothing
    else), with no key twice in one mapping; nesting Python cannot follow is refused too.
    """
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise FileRefused(f'parameters file {path}: not a regular file')
        with open(path, 'rb') as f:
            data = f.read(MAX_PARAMS_FILE + 1)
    except OSError as e:
        raise FileRefused(f'parameters file {path}: cannot read it ({e.strerror or e})'
                          ) from None
    if len(data) > MAX_PARAMS_FILE:
        raise FileRefused(f'parameters file {path}: larger than {MAX_PARAMS_FILE} bytes')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as e:
        raise FileRefused(f'parameters file {path}: {_not_utf8(data, e.start)}') from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(e, 'problem', None) or str(e).splitlines()[0]
        raise FileRefused(f'parameters file {path}: not valid YAML{where}: {problem}'
                          ) from None
    except RecursionError:  # not reached while MAX_NESTING is far below Python's limit
        raise FileRefused(f'parameters file {path}: nested too deeply') from None


def _not_utf8(data: bytes, at: int) -> str:
    """Where and how `data` stops being UTF-8, in words."""
    if data.startswith((b'\xff\xfe', b'\xfe\xff')):
        return 'UTF-16 (it starts with a UTF-16 byte-order mark): save it as UTF-8'
    line = data.count(b'\n', 0, at) + 1
    column = at - (data.rfind(b'\n', 0, at) + 1) + 1
    return (f'not UTF-8 at line {line}, column {column} (byte 0x{data[at]:02x}): save it '
            'as UTF-8')


def check_params_file(path: str) -> Optional[str]:
    """Why `path` cannot be a ROS parameters file, in one line; None if it can."""
    try:
        document = read_params_file(path)
    except FileRefused as e:
        return str(e)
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
            document = read_params_file(path)
        except FileRefused:
            continue
        for section, body in (document or {}).items():
            if isinstance(body, dict) and _section_applies(section, node_name) and \
                    parameter in _flatten(body.get('ros__parameters') or {}):
                return path
    return None


def check_actuator_names(names: Optional[Sequence[str]], namespace: str = '/') -> List[str]:
    """The actuator names of parameter 'actuators'; ConfigurationError saying what is wrong.

    At least one and at most MAX_ACTUATORS, distinct, each a letter then letters, digits
    or '_', and short enough that its topics and services in `namespace` stay within ROS's
    MAX_ROS_NAME characters.
    """
    if not names:
        unset = 'empty' if names is not None else 'not set (or empty)'
        raise ConfigurationError(
            f"parameter 'actuators' is {unset}: "
            'a list of at least one name is required, from a parameters file '
            "(actuators: [biceps, triceps]) or -p 'actuators:=[biceps]' (see --help)")
    names = list(names)
    if len(names) > MAX_ACTUATORS:
        raise ConfigurationError(
            f"parameter 'actuators' lists {len(names)} actuators: one node takes at most "
            f'{MAX_ACTUATORS} (README, Parameters); run several nodes')
    room = MAX_ROS_NAME - len(f"{namespace.rstrip('/')}//{LONGEST_INTERFACE}")
    for n in names:
        if not ACTUATOR_NAME.match(n):
            raise ConfigurationError(
                f"actuator name '{n}' must start with a letter and hold only letters, "
                'digits and underscores (it becomes part of topic and parameter names)')
        if len(n) > room:
            raise ConfigurationError(
                f"actuator name '{n[:20]}...' has {len(n)} characters: at most {room} here "
                f"(ROS names are at most {MAX_ROS_NAME} characters, and "
                f"'{namespace.rstrip('/')}/<name>/{LONGEST_INTERFACE}' is one)")
    if len(set(names)) != len(names):
        raise ConfigurationError(f'actuator names must be unique: {names}')
    return names


def topic_clash(topics: Sequence[Tuple[str, str]], names: Sequence[str] = (),
                resolve: Callable[[str], str] = str) -> Optional[str]:
    """Why two of a node's own topics clash, in one line; None when every name is its own.

    `topics`: (what names it, e.g. "parameter 'joint_states_topic'", the topic; '': none),
    in the order to blame, then the node's own /diagnostics and each of `names`' state
    and command topics. `resolve` gives a topic's fully qualified name after remapping
    (the node's `resolve_topic_name`). `joint_states_topic:=joint_states` beside the
    twin's own /joint_states gave two different JointState streams on one topic.
    """
    topics = list(topics) + [('/diagnostics', '/diagnostics')] + [
        (f'{n}/{leaf}', f'{n}/{leaf}') for n in names for leaf in ('state', 'tension_command')]
    seen: Dict[str, str] = {}
    for what, topic in topics:
        if not topic:
            continue
        try:
            name = resolve(topic)
        except RuntimeError as e:  # rclpy's RCLError: not a valid topic name
            why = str(e).split(': ', 1)[-1].split(', at ')[0]
            return f'{what} = {topic!r} refused: not a valid topic name ({why})'
        if name in seen:
            return (f'{seen[name]} and {what} are both the topic {name}: one node may not '
                    'publish or take two streams on one topic; give one another name')
        seen[name] = what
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
    from .requests import executor_threads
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
            # Threads for each actuator's running and waiting slow requests, the default
            # group, and enable and the stops (requests.executor_threads).
            executor = MultiThreadedExecutor(num_threads=executor_threads(len(node.names)))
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


__all__ = ['EXIT_CONFIGURATION', 'FileRefused', 'MAX_ACTUATORS', 'check_actuator_names',
           'check_params_file', 'command_line_params', 'config_dir', 'locate', 'make_main',
           'node_name', 'params_files', 'read_params_file', 'run', 'source_of',
           'split_ros_args', 'topic_clash', 'usage', 'wants_help']

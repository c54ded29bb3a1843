"""The launch file: there is no launch package here, so check what can be checked.

It must compile, name only executables the package installs and a configuration that
exists, be installed where `ros2 launch tendon_actuator ...` finds it, and pass its
`emulate` argument to the node as the driver's `can.emulate`.
"""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch' / 'tendon_actuator.launch.py'


def entry_points():
    text = (ROOT / 'setup.py').read_text()
    return set(re.findall(r"'(\w+) = tendon_actuator_\w+(?:\.\w+)+:main'", text))


def test_launch_file_names_installed_executables_and_config():
    tree = ast.parse(LAUNCH.read_text())
    compile(tree, str(LAUNCH), 'exec')
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str)}
    installed = entry_points()
    assert {'sim', 'driver', 'recorder'} <= installed
    backends = next(kw.value for n in ast.walk(tree) if isinstance(n, ast.Call)
                    for kw in n.keywords if kw.arg == 'choices')
    assert {e.value for e in backends.elts} == {'sim', 'driver'}
    assert 'recorder' in strings and 'two_actuators.yaml' in strings
    assert (ROOT / 'config' / 'two_actuators.yaml').exists()
    assert "glob('launch/*.py')" in (ROOT / 'setup.py').read_text()


def launch_arguments(tree):
    """Each DeclareLaunchArgument of the file: name -> its keyword arguments (AST)."""
    return {n.args[0].value: {kw.arg: kw.value for kw in n.keywords}
            for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', '') == 'DeclareLaunchArgument'}


def test_emulate_is_passed_to_the_driver_as_can_emulate():
    from tendon_actuator_driver.canbus.parameters import BUS_PARAMETERS
    from tendon_actuator_sim.sim_backend import SimBackendFactory
    tree = ast.parse(LAUNCH.read_text())
    emulate = launch_arguments(tree)['emulate']
    assert emulate['default_value'].value == 'false'
    assert {e.value for e in emulate['choices'].elts} == {'true', 'false'}
    node = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and getattr(n.func, 'id', '') == 'Node' and any(
                    kw.arg == 'executable' and isinstance(kw.value, ast.Call)
                    for kw in n.keywords))  # the node whose executable is `backend`
    params = next(kw.value for kw in node.keywords if kw.arg == 'parameters')
    # The file first, then the argument: a later entry wins in launch_ros.
    assert ast.unparse(params.elts[0]) == "LaunchConfiguration('config')"
    given = params.elts[1]
    assert [k.value for k in given.keys] == ['can.emulate']
    # Typed: launch_ros would otherwise guess the type from the text.
    assert ast.unparse(given.values[0]) == (
        "ParameterValue(LaunchConfiguration('emulate'), value_type=bool)")
    # A driver parameter, which the sim (given the same parameters) accepts and ignores.
    assert 'can.emulate' in {s.name for s in BUS_PARAMETERS}
    assert 'can.emulate' in SimBackendFactory.foreign_parameters(['a'])

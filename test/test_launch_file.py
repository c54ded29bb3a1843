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


def load_with_stand_ins():
    """The launch file's module, over minimal stand-ins of launch and launch_ros.

    Not on PyPI, so not here: the stand-ins record what the file builds, which is all
    `actuator_node` does with them (resolve arguments, make a Node).
    """
    import types

    class Recorded:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class LaunchConfiguration(Recorded):
        def perform(self, context):
            return context[self.args[0]]

    mods = {name: types.ModuleType(name) for name in (
        'launch', 'launch.actions', 'launch.conditions', 'launch.substitutions', 'launch_ros',
        'launch_ros.actions', 'launch_ros.parameter_descriptions', 'launch_ros.substitutions')}
    mods['launch'].LaunchDescription = Recorded
    mods['launch.actions'].DeclareLaunchArgument = Recorded
    mods['launch.actions'].OpaqueFunction = Recorded
    mods['launch.conditions'].IfCondition = Recorded
    mods['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    mods['launch.substitutions'].PathJoinSubstitution = Recorded
    mods['launch_ros.actions'].Node = Recorded
    mods['launch_ros.parameter_descriptions'].ParameterValue = Recorded
    mods['launch_ros.substitutions'].FindPackageShare = Recorded
    import importlib.util
    import sys
    saved = {k: sys.modules.get(k) for k in mods}
    sys.modules.update(mods)
    try:
        spec = importlib.util.spec_from_file_location('launch_file', LAUNCH)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return module


def test_emulate_is_passed_to_the_driver_as_can_emulate_only_when_given():
    from tendon_actuator_driver.canbus.parameters import BUS_PARAMETERS
    from tendon_actuator_sim.sim_backend import SimBackendFactory
    emulate = launch_arguments(ast.parse(LAUNCH.read_text()))['emulate']
    assert emulate['default_value'].value == ''
    assert {e.value for e in emulate['choices'].elts} == {'', 'true', 'false'}
    module = load_with_stand_ins()

    def parameters(value):
        [node] = module.actuator_node({'emulate': value, 'backend': 'driver'})
        return node.kwargs['parameters']
    # Not given: only the file, so its can.emulate holds; the argument never turns a
    # file meant for emulated boards onto real hardware.
    [config] = parameters('')
    assert config.args == ('config',)
    for value, want in (('true', True), ('false', False)):
        config, given = parameters(value)
        assert config.args == ('config',)  # the file first: a later entry wins in launch_ros
        assert list(given) == ['can.emulate']
        # Typed: launch_ros would otherwise guess the type from the text.
        assert given['can.emulate'].args == (want,)
        assert given['can.emulate'].kwargs == {'value_type': bool}
    # A driver parameter, which the sim (given the same parameters) accepts and ignores.
    assert 'can.emulate' in {s.name for s in BUS_PARAMETERS}
    assert 'can.emulate' in SimBackendFactory.foreign_parameters(['a'])

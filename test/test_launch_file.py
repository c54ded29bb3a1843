"""The launch file: there is no launch package here, so check what can be checked.

It must compile, name only executables the package installs and a configuration that
exists, and be installed where `ros2 launch tendon_actuator ...` finds it.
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

"""The rooms of the package and which way their imports point, read from the source.

An AST walk of `tendon_actuator_driver` and `tendon_actuator_sim` (every import, at the
top of a module or inside a function) builds the graph of the package's own modules; a
room's rule applies to everything its modules reach through that graph, so a pure module
cannot pick up rclpy through a helper either. README's Layout section states the same
rules for readers.
"""

from __future__ import annotations

import ast
import sys
import textwrap
from pathlib import Path
from typing import Dict, List, Set

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('tendon_actuator_driver', 'tendon_actuator_sim')
DRIVER = 'tendon_actuator_driver'
ROOMS = ('core', 'runtime', 'canbus', 'lab')
MAX_LINES = 600

#: The rooms each room may import from (its own included). 'executables' are the
#: driver's top-level modules (main.py: the `driver` executable); 'sim' is the sim.
MAY_IMPORT = {
    'core': {'core'},
    'runtime': {'core', 'runtime'},
    'canbus': {'core', 'runtime', 'canbus'},
    'lab': {'core', 'runtime', 'lab'},
    'executables': {'core', 'runtime', 'canbus', 'lab', 'executables'},
    'sim': {'core', 'runtime', 'canbus', 'lab', 'executables', 'sim'},
}
#: Beyond the standard library, the only outside packages each room may reach (None:
#: any); through its own imports and those of every package module it imports.
ROS = ('rclpy', 'rcl_interfaces', 'lifecycle_msgs', 'rosgraph_msgs', 'std_msgs', 'std_srvs',
       'sensor_msgs', 'diagnostic_msgs', 'tendon_actuator_msgs', 'launch', 'launch_ros')
FORBIDDEN = {
    'core': None,  # whitelist below
    'canbus': set(ROS) | {'mcap', 'matplotlib', 'yaml'},
}
CORE_ALLOWED = {'numpy'}

#: Files allowed above MAX_LINES, with the reason (README's Layout says the same).
LONG_FILES: Dict[str, str] = {
    'tendon_actuator_driver/runtime/control_loop.py':
        'one cycle under one lock: read, faults, observer, controller, limit, write; its '
        'procedures (procedures.py) and its data (loop_types.py) are out already',
    'tendon_actuator_driver/canbus/can_backend.py':
        'the bus (classic or FD), its I/O thread and the backend seam over it; the link '
        'bookkeeping (link.py), the command-frame schedule (command_schedule.py), the '
        'link state machine (link_machine.py), what board reports do to a link '
        '(board_reports.py) and the node parameters (parameters.py) are out already',
    'tendon_actuator_driver/runtime/node.py':
        'the lifecycle node: transitions, parameters, publishers; its commands, services, '
        'diagnostics and guards are modules of their own',
}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def room_of(module: str) -> str:
    parts = module.split('.')
    if parts[0] != DRIVER:
        return 'sim'
    if len(parts) > 1 and parts[1] in ROOMS:
        return parts[1]
    return 'executables'


def imports_of(path: Path, module: str) -> Set[str]:
    """Every module `path` imports, absolute (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == '__init__.py'
    found: Set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split('.')
                if not is_package:
                    base = base[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            found.add(target)
            # `from pkg import module` imports the module too.
            found.update(f'{target}.{alias.name}' for alias in node.names)
    return found


def scan(root: Path) -> Dict[str, Set[str]]:
    graph: Dict[str, Set[str]] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob('*.py')):
            name = module_name(path, root)
            graph[name] = imports_of(path, name)
    return graph


def violations(root: Path) -> List[str]:
    """Every import that breaks a room's rule, as 'module: reason' lines."""
    graph = scan(root)
    internal = {m: {i for i in imps if i in graph} for m, imps in graph.items()}
    external = {m: {i.split('.')[0] for i in imps
                    if i.split('.')[0] not in PACKAGES} for m, imps in graph.items()}
    found: List[str] = []
    for module in sorted(graph):
        room = room_of(module)
        for target in sorted(internal[module]):
            if room_of(target) not in MAY_IMPORT[room]:
                found.append(f'{module}: imports {target} ({room} may not import '
                             f'{room_of(target)})')
        # What the module reaches: its own imports and, transitively, its modules'.
        reach, todo = {module}, [module]
        while todo:
            for nxt in internal[todo.pop()] - reach:
                reach.add(nxt)
                todo.append(nxt)
        outside = set().union(*(external[m] for m in reach))
        if room == 'core':
            bad = {x for x in outside
                   if x not in CORE_ALLOWED and x not in sys.stdlib_module_names}
        else:
            bad = outside & FORBIDDEN.get(room, set())
        for x in sorted(bad):
            via = sorted(m for m in reach if x in external[m])
            found.append(f'{module}: reaches {x} (via {", ".join(via)}), '
                         f'which {room} may not use')
    return found


def test_every_import_points_the_way_its_room_allows():
    assert violations(ROOT) == []


def test_every_room_holds_modules():
    graph = scan(ROOT)
    for room in ROOMS:
        assert any(m.startswith(f'{DRIVER}.{room}.') for m in graph), room


@pytest.mark.parametrize('room, source, expected', [
    ('core', 'import rclpy\n', 'reaches rclpy'),
    ('core', 'from mcap.writer import Writer\n', 'reaches mcap'),
    ('core', 'def f():\n    from ..runtime import helper\n', 'core may not import runtime'),
    ('canbus', 'from ..runtime import node\n',
     'reaches rclpy (via tendon_actuator_driver.runtime.node)'),
    ('runtime', 'from tendon_actuator_sim import sim\n', 'runtime may not import sim'),
    ('lab', 'from ..canbus import board\n', 'lab may not import canbus'),
])
def test_a_forbidden_import_is_found(tmp_path, room, source, expected):
    """A small package shaped like ours, with one forbidden import added in `room`."""
    files = {
        f'{DRIVER}/__init__.py': '',
        f'{DRIVER}/core/__init__.py': '',
        f'{DRIVER}/core/plant.py': 'import math\nimport numpy\n',
        f'{DRIVER}/runtime/__init__.py': '',
        f'{DRIVER}/runtime/helper.py': 'from ..core import plant\n',
        f'{DRIVER}/runtime/node.py': 'import rclpy\nfrom . import helper\n',
        f'{DRIVER}/canbus/__init__.py': '',
        f'{DRIVER}/canbus/board.py': 'import can\nfrom ..runtime import helper\n',
        f'{DRIVER}/lab/__init__.py': '',
        f'{DRIVER}/lab/tool.py': 'import mcap\nfrom ..runtime import node\n',
        'tendon_actuator_sim/__init__.py': '',
        'tendon_actuator_sim/sim.py': f'from {DRIVER}.runtime import node\n',
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert violations(tmp_path) == []
    (tmp_path / DRIVER / room / 'added.py').write_text(textwrap.dedent(source))
    found = violations(tmp_path)
    assert found and all(line.startswith(f'{DRIVER}.{room}.added:') for line in found), found
    assert any(expected in line for line in found), found


def test_no_module_is_long_without_a_stated_reason():
    long = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob('*.py'):
            lines = len(path.read_text().splitlines())
            if lines > MAX_LINES:
                long[str(path.relative_to(ROOT))] = lines
    unexplained = {p: n for p, n in long.items() if p not in LONG_FILES}
    assert unexplained == {}, f'over {MAX_LINES} lines, with no reason in LONG_FILES'
    stale = set(LONG_FILES) - set(long)
    assert not stale, f'LONG_FILES names files no longer long: {stale}'

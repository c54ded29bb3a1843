"""The ament linters every ros2/examples package runs, over all of our Python.

flake8 with ament's configuration (99 columns), and pep257 with ament's convention plus
two deliberate choices: the summary sits on the first line (D213 off, as PEP 257's own
examples have it) and properties are documented by what they are (D401 off). The third
ament linter, ament_copyright, is not published on PyPI, so it runs only where ROS is
installed from its own packages.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / p) for p in ('tendon_actuator_driver', 'tendon_actuator_sim', 'test',
                                 'tools', 'launch', 'setup.py')]


@pytest.mark.linter
def test_flake8():
    pytest.importorskip('ament_flake8.main')
    # In a fresh interpreter: flake8 forks its workers, and a fork of this test process,
    # which earlier tests left with DDS threads running, hung in the child.
    code = ('import sys\n'
            'from ament_flake8.main import main_with_errors\n'
            'rc, errors = main_with_errors(argv=sys.argv[1:])\n'
            'print("\\n".join(map(str, errors)), file=sys.stderr)\n'
            'sys.exit(rc)\n')
    done = subprocess.run([sys.executable, '-c', code, *PATHS], capture_output=True,
                          text=True, timeout=150, cwd=str(ROOT))
    assert done.returncode == 0, f'flake8 errors:\n{done.stderr}'


@pytest.mark.linter
def test_pep257():
    main = pytest.importorskip('ament_pep257.main').main
    ignore = ['D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106', 'D107', 'D203', 'D212',
              'D404', 'D213', 'D401']
    assert main(argv=['--ignore', *ignore, '--', *PATHS]) == 0


@pytest.mark.linter
def test_copyright():
    main = pytest.importorskip('ament_copyright.main', reason='ament_copyright is not on '
                               'PyPI; it runs where ROS comes from its own packages').main
    assert main(argv=PATHS) == 0

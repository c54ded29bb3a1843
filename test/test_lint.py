"""The ament linters every ros2/examples package runs, over all of our Python.

flake8 with ament's configuration (99 columns), and pep257 with ament's convention plus
two deliberate choices: the summary sits on the first line (D213 off, as PEP 257's own
examples have it) and properties are documented by what they are (D401 off). The third
ament linter, ament_copyright, is not published on PyPI, so it runs only where ROS is
installed from its own packages.
"""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / p) for p in ('tendon_actuator_driver', 'tendon_actuator_sim', 'test',
                                 'tools', 'launch', 'setup.py')]


@pytest.mark.linter
def test_flake8():
    main_with_errors = pytest.importorskip('ament_flake8.main').main_with_errors
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, f'{len(errors)} flake8 errors:\n' + '\n'.join(map(str, errors))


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

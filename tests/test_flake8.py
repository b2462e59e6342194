"""
The ROS flake8 check of ament_python packages, on every Python file of the repository.

``ament_flake8`` with its own configuration (99 columns), as a ROS 2
package's ``test/test_flake8.py`` runs it; ``colcon test`` and ``make test``
run it with the rest of the suite.
"""

from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / p) for p in ('lqgame_ros', 'tests', 'examples', 'setup.py')]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)

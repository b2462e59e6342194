"""
The ROS pep257 check of ament_python packages, on every Python file of the repository.

``ament_pep257`` with its default convention (``ament``: pydocstyle's checks
less D100-D107, D203, D212 and D404), as a ROS 2 package's
``test/test_pep257.py`` runs it; ``colcon test`` and ``make test`` run it
with the rest of the suite.
"""

from pathlib import Path

from ament_pep257.main import main
import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / p) for p in ('lqgame_ros', 'tests', 'examples', 'setup.py')]


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=PATHS)
    assert rc == 0, 'Found code style errors / warnings'

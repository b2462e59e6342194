"""
The ROS pep257 check of ament_python packages, on every Python file of the repository.

``ament_pep257`` with its default convention (``ament``: pydocstyle's checks
less D100-D107, D203, D212 and D404), as a ROS 2 package's
``test/test_pep257.py`` runs it; ``colcon test`` and ``make test`` run it
with the rest of the suite. Files that passed with the same content, linter
and configuration are not checked again (``lint_cache``).
"""

from pathlib import Path

import ament_pep257.main
from ament_pep257.main import main
import pydocstyle
import pytest

from lint_cache import LintCache, python_files, ROOT, tool_key


def pep257_cache():
    """Return the cache of the files that passed this pydocstyle and ament convention."""
    return LintCache('pep257', tool_key([ament_pep257.main, pydocstyle], [ROOT / 'setup.cfg']))


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    files = python_files()
    assert Path(__file__).resolve() in files
    cache = pep257_cache()
    todo = cache.unchecked(files)
    if todo:
        rc = main(argv=list(todo))
        assert rc == 0, 'Found code style errors / warnings'
        cache.record_pass(todo)

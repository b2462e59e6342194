"""
The ROS flake8 check of ament_python packages, on every Python file of the repository.

``ament_flake8`` with its own configuration (99 columns), as a ROS 2
package's ``test/test_flake8.py`` runs it; ``colcon test`` and ``make test``
run it with the rest of the suite. Files that passed with the same content,
linter and configuration are not checked again (``lint_cache``).
"""

from pathlib import Path

import ament_flake8.main
from ament_flake8.main import main_with_errors
import flake8
import mccabe
import pycodestyle
import pyflakes
import pytest

from lint_cache import LintCache, python_files, ROOT, tool_key

CONFIG = Path(ament_flake8.main.__file__).parent / 'configuration' / 'ament_flake8.ini'


def flake8_cache():
    """Return the cache of the files that passed this flake8, its checks and configuration."""
    key = tool_key([ament_flake8.main, flake8, pycodestyle, pyflakes, mccabe],
                   [CONFIG, ROOT / 'setup.cfg'], plugin_groups=['flake8.extension'])
    return LintCache('flake8', key)


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    files = python_files()
    assert Path(__file__).resolve() in files
    cache = flake8_cache()
    todo = cache.unchecked(files)
    if todo:
        rc, errors = main_with_errors(argv=list(todo))
        assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)
        cache.record_pass(todo)

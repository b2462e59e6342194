"""
Which files the ROS linters must check again: a cache of the files that passed, by content.

``ament_flake8`` and ``ament_pep257`` check each file on its own (pycodestyle, pyflakes,
mccabe and pydocstyle have no check across files), so a file whose bytes, linter versions and
configuration are those of a pass passes again. The cache (``.cache/lint/`` of the checkout,
never committed) keeps, per linter, one digest per file that passed; the tests run the linter
on every other file. A clean clone, or a changed linter, configuration or file, checks afresh;
``rm -rf .cache/lint`` forces a full check.
"""

import hashlib
import json
import os
from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ('lqgame_ros', 'tests', 'examples', 'setup.py')


def python_files(root=ROOT, paths=CHECKED):
    """
    Return every Python file the ROS linters check under ``paths``, sorted.

    As ``ament_flake8`` and ``ament_pep257`` find them: files ending in ``.py``, in directories
    whose names start with neither ``.`` nor ``_``.
    """
    found = []
    for name in paths:
        path = root / name
        if path.is_file():
            found.append(path)
            continue
        for top, dirs, files in os.walk(path):
            dirs[:] = [d for d in dirs if d[0] not in '._']
            found.extend(Path(top) / f for f in files if f.endswith('.py'))
    return sorted(found)


def tool_key(modules, files=(), plugin_groups=()):
    """
    Return a digest of the linter: its modules' versions and files, its plugins, Python's version.

    ``plugin_groups``: entry-point groups whose installed plugins check files too (flake8's
    ``flake8.extension``): each plugin's name, object and distribution version.
    """
    from importlib.metadata import entry_points
    h = hashlib.sha256(sys.version.encode())
    for module in modules:
        h.update(f'{module.__name__} {getattr(module, "__version__", "")}\n'.encode())
        h.update(Path(module.__file__).read_bytes())
    for path in files:
        h.update(Path(path).read_bytes())
    for group in plugin_groups:
        for e in sorted(entry_points(group=group), key=lambda e: (e.name, e.value)):
            version = e.dist.version if e.dist else ''
            h.update(f'{group} {e.name} {e.value} {version}\n'.encode())
    return h.hexdigest()


class LintCache:
    """
    The files that passed one linter, by content.

    Parameters
    ----------
    name : str
        The linter (the cache file's name).
    key : str
        :func:`tool_key` of the linter: a different key starts an empty cache.
    directory : Path, optional
        Where the cache lives (default ``.cache/lint`` of the checkout).

    """

    def __init__(self, name, key, directory=None):
        self.path = Path(directory or ROOT / '.cache' / 'lint') / f'{name}.json'
        self.key = key
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            data = {}
        self.passed = data.get('files', {}) if data.get('key') == key else {}

    def _digest(self, path):
        return hashlib.sha256(self.key.encode() + Path(path).read_bytes()).hexdigest()

    def unchecked(self, files):
        """
        Return the files of ``files`` whose content has not passed, with their digests.

        The digests are of the content as read now, before the linter reads it: a file
        changed while it is checked is checked again next time.
        """
        digests = {str(f): self._digest(f) for f in files}
        return {f: d for f, d in digests.items() if self.passed.get(f) != d}

    def record_pass(self, digests):
        """Keep the files of ``digests`` (from :meth:`unchecked`) as passed by one run."""
        self.passed.update(digests)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f'{self.path.name}.{os.getpid()}.tmp')
        tmp.write_text(json.dumps({'key': self.key, 'files': self.passed}, indent=0))
        os.replace(tmp, self.path)

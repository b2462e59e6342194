"""
The linters' cache (``lint_cache``): it checks every file the linters find, and a changed one.

The cache must never keep a file from being checked: its list of files is the one
``ament_flake8`` and ``ament_pep257`` find in the same directories, and a file, linter or
configuration that changed is checked again.
"""

import json
import os
from pathlib import Path
import sys
import textwrap

from flake8.defaults import EXCLUDE
from flake8.discover_files import expand_paths
from pydocstyle.config import ConfigurationParser

from lint_cache import CHECKED, LintCache, python_files, ROOT, tool_key


def test_the_files_are_those_ament_flake8_finds():
    # ament_flake8 excludes the directories below the working directory whose names start
    # with . or _, and flake8 its defaults
    excludes = list(EXCLUDE)
    for _, dirs, _ in os.walk(ROOT):
        excludes.extend(d for d in dirs if d[0] in '._')
    found = expand_paths(paths=[str(ROOT / p) for p in CHECKED], stdin_display_name='stdin',
                         filename_patterns=['*.py'], exclude=sorted(set(excludes)))
    assert sorted(Path(f) for f in found) == python_files()


def test_the_files_are_those_ament_pep257_finds(monkeypatch):
    # ament_pep257's arguments to pydocstyle's file finder (ament_pep257.main)
    monkeypatch.setattr(sys, 'argv', ['main', '--match', r'.*\.py', '--match-dir', r'[^\._].*']
                        + [str(ROOT / p) for p in CHECKED])
    conf = ConfigurationParser()
    conf.parse()
    found = sorted(Path(entry[0]) for entry in conf.get_files_to_check())
    assert found == python_files()


def test_a_changed_file_or_linter_is_checked_again(tmp_path):
    a, b = tmp_path / 'a.py', tmp_path / 'b.py'
    a.write_text('x = 1\n')
    b.write_text('y = 2\n')
    cache = LintCache('tool', 'key-1', directory=tmp_path / 'cache')
    todo = cache.unchecked([a, b])
    assert set(todo) == {str(a), str(b)}
    cache.record_pass(todo)
    assert LintCache('tool', 'key-1', directory=tmp_path / 'cache').unchecked([a, b]) == {}
    b.write_text('y = 3\n')
    assert set(LintCache('tool', 'key-1', tmp_path / 'cache').unchecked([a, b])) == {str(b)}
    fresh = LintCache('tool', 'key-2', tmp_path / 'cache')
    assert set(fresh.unchecked([a, b])) == {str(a), str(b)}


def test_a_file_changed_while_it_is_checked_is_checked_again(tmp_path):
    a = tmp_path / 'a.py'
    a.write_text('x = 1\n')
    cache = LintCache('tool', 'key', directory=tmp_path / 'cache')
    todo = cache.unchecked([a])
    a.write_text('x = 2\n')   # after the digest, before the linter read it
    cache.record_pass(todo)
    assert set(LintCache('tool', 'key', tmp_path / 'cache').unchecked([a])) == {str(a)}


def test_the_key_follows_the_linter_and_its_configuration(tmp_path):
    config = tmp_path / 'lint.ini'
    config.write_text('[flake8]\nmax-line-length = 99\n')
    first = tool_key([json], [config])
    assert tool_key([json], [config]) == first
    config.write_text('[flake8]\nmax-line-length = 100\n')
    assert tool_key([json], [config]) != first
    assert tool_key([json, textwrap], []) != tool_key([json], [])


def test_the_key_follows_the_installed_plugins(monkeypatch):
    import importlib.metadata as md
    real = md.entry_points

    def more(group=None, **kw):
        found = list(real(group=group, **kw))
        if group == 'flake8.extension':
            found.append(md.EntryPoint('Q0', 'flake8_quotes:QuoteChecker', group))
        return found

    before = tool_key([json], [], plugin_groups=['flake8.extension'])
    monkeypatch.setattr(md, 'entry_points', more)
    assert tool_key([json], [], plugin_groups=['flake8.extension']) != before

"""
Foxglove's own JavaScript stack for the tests (tests/js): installed once with ``npm ci``.

``tests/js/package.json`` and ``package-lock.json`` pin ``@foxglove/ws-protocol`` (a WebSocket
protocol client, the one the Foxglove app's is built on), ``@mcap/core`` and
``@foxglove/rosmsg2-serialization`` (how the app reads MCAP and CDR). :func:`node_tools` runs
``npm ci`` the first time a test needs them (a fresh clone: ``make test`` installs them itself),
under a lock so that parallel tests install once; ``tests/js/node_modules`` is git-ignored.
"""

import fcntl
import json
import shutil
import subprocess
from pathlib import Path

import pytest

JS = Path(__file__).resolve().parent / 'js'
NPM_TIMEOUT_S = 600


def node_tools():
    """Return ``tests/js`` with its packages installed; skip the test without node and npm."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        pytest.skip(
            'node and npm are needed for Foxglove\'s JavaScript client (apt install nodejs npm)'
        )
    modules = JS / 'node_modules'
    with open(JS / 'package-lock.json', 'rb') as lock_file:
        fcntl.flock(lock_file, fcntl.LOCK_EX)
        try:
            installed = modules / '.package-lock.json'
            wanted = json.loads((JS / 'package-lock.json').read_text())['packages']
            have = json.loads(installed.read_text())['packages'] if installed.is_file() else None
            if have is None or {k: v.get('version') for k, v in have.items()} != {
                k: v.get('version') for k, v in wanted.items() if k
            }:
                subprocess.run(
                    [npm, 'ci', '--no-audit', '--no-fund', '--loglevel=error'],
                    cwd=JS,
                    check=True,
                    timeout=NPM_TIMEOUT_S,
                    capture_output=True,
                )
        finally:
            fcntl.flock(lock_file, fcntl.LOCK_UN)
    return JS


def node_command(script, *args):
    """``['node', tests/js/<script>, *args]`` with the packages installed."""
    return [shutil.which('node'), str(node_tools() / script), *map(str, args)]

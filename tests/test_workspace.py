"""
The package in a ROS 2 workspace, as docs/workspace.md describes it.

Colcon build, colcon test, the installed executables and params file used from a directory outside
the workspace.

The workspace is a temporary copy of the tracked files (``tmp_path/ws/src/lqgame_ros``), built and
tested with the colcon of this Python environment (``requirements.txt``) in an environment of its
own: no PYTHONPATH, AMENT_PREFIX_PATH or ROS variables from the caller, a HOME without colcon
defaults.
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime_helpers import PAPER, rel_close, ROOT, stop_processes

from lqgame_ros.core import FiniteHorizonStrategy, limit_fne, simulate
from lqgame_ros.gamefile import load_game

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DOC = ROOT / 'docs' / 'workspace.md'
COLCON = Path(sys.executable).with_name('colcon')
EXECUTABLES = ('lqgame', 'lqgame-plant', 'lqgame-player', 'lqgame-recorder')
# inside `colcon test`: ROS-free test files that exercise what an install changes (game and message
# definition lookup, the CLI, recordings); the whole ROS-free suite (about 850 tests, 68 s on 2
# cores) would not fit the suite's time budget, and the ROS tests run in the suite itself
# a part of the suite that covers the installed paths, the CLI and recordings; the whole suite
# is `make test`'s
COLCON_TEST_FILES = ('tests/test_installed_paths.py', 'tests/test_bag_cleanup.py',
                     'tests/test_cli.py')
IGNORE = shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log', 'runs', '__pycache__',
                                '*.egg-info',
                                '.pytest_cache')


def doc_blocks():
    """Return the ```sh blocks of docs/workspace.md, each a list of lines."""
    return [block.strip('\n').splitlines()
            for block in re.findall(r'```sh\n(.*?)```', DOC.read_text(), re.S)]


def doc_has(command):
    lines = [line.split('#', 1)[0].strip() for block in doc_blocks() for line in block]
    assert command in lines, f'docs/workspace.md does not show: {command}'
    return command


def copy_package(dst):
    """
    Return the tracked files of the checkout.

    ``git ls-files``; else the tree without build products.
    """
    try:
        names = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True,
                               check=True,
                               timeout=60).stdout.decode().split('\0')
    except (OSError, subprocess.SubprocessError):
        shutil.copytree(ROOT, dst, ignore=IGNORE)
        return
    for name in filter(None, names):
        src = ROOT / name
        if src.is_file():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / name)


def isolated_env(home):
    """
    Return a login-like environment.

    This Python's bin directory first, nothing of the caller's ROS setup.

    The ROS wheels' library path (set by the venv at interpreter start) is kept: it belongs to the
    Python environment, not to the caller.
    """
    env = {'PATH': os.pathsep.join([str(Path(sys.executable).parent), '/usr/bin', '/bin']),
           'HOME': str(home),
           'LANG': 'C.UTF-8', 'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1',
           'PYTHONUNBUFFERED': '1'}
    for name in ('LD_LIBRARY_PATH', '_ROS_WHEELS_BOOTSTRAP_COMPLETE', 'TMPDIR'):
        if name in os.environ:
            env[name] = os.environ[name]
    return env


def sourced_env(ws, env, *lines):
    """
    Return the environment after ``source install/setup.bash``.

    And ``lines``; in ``ws``, as a shell has it.
    """
    script = '\n'.join(['set -e', f'cd {ws}', doc_has('source install/setup.bash'), *lines,
                        'env -0'])
    out = subprocess.run(['bash', '-c', script], env=env, capture_output=True, check=True,
                         timeout=60).stdout
    return dict(item.split('=', 1) for item in out.decode().split('\0') if '=' in item)


def run(args, cwd, env, timeout=600):
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert (
        proc.returncode == 0
    ), f'{args}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}'
    return proc


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """``(ws, env)``: a built workspace holding a copy of this package."""
    if not COLCON.is_file():
        pytest.skip(f'no colcon beside {sys.executable}; pip install -r requirements.txt')
    base = tmp_path_factory.mktemp('colcon')
    ws, home = base / 'ws', base / 'home'
    home.mkdir()
    copy_package(ws / 'src' / 'lqgame_ros')
    env = isolated_env(home)
    assert doc_has('colcon build')
    run([str(COLCON), 'build'], ws, env)
    return ws, env


@pytest.mark.timeout(600)
def test_colcon_build_installs_the_executables_and_the_shared_files(workspace):
    ws, _env = workspace
    lib = ws / 'install' / 'lqgame_ros' / 'lib' / 'lqgame_ros'
    for name in EXECUTABLES:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), name
    share = ws / 'install' / 'lqgame_ros' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'lqgame_ros').is_file()
    assert (share / 'lqgame_ros' / 'package.xml').read_bytes() == (ROOT
                                                                   / 'package.xml').read_bytes()
    shipped = sorted(p.name for p in (ROOT / 'config').glob('*.yaml'))
    assert sorted(p.name for p in (share / 'lqgame_ros' / 'config').glob('*.yaml')) == shipped


@pytest.mark.timeout(600)
def test_colcon_test_runs_the_pytest_suite_and_passes(workspace):
    ws, env = workspace
    doc_has('colcon test --pytest-args -m "not ros"')
    run([str(COLCON), 'test', '--pytest-args', '-m', 'not ros', *COLCON_TEST_FILES], ws, env)
    res = run([str(COLCON), 'test-result', '--verbose'], ws, env)
    doc_has('colcon test-result --verbose')
    m = re.search(r'^Summary: (\d+) tests, (\d+) errors, (\d+) failures, (\d+) skipped$',
                  res.stdout, re.M)
    assert m, res.stdout
    tests, errors, failures, _skipped = map(int, m.groups())
    assert tests >= 80 and errors == 0 and failures == 0, res.stdout
    # pytest's report, not unittest's
    assert (ws / 'build' / 'lqgame_ros' / 'pytest.xml').is_file()


@pytest.mark.timeout(120)
def test_installed_cli_names_a_shipped_game_from_any_directory(workspace, tmp_path):
    ws, env = workspace
    path_line = doc_has('export PATH=$PWD/install/lqgame_ros/lib/lqgame_ros:$PATH')
    shell = sourced_env(ws, env, path_line)
    where = run(['python', '-c', 'import lqgame_ros; print(lqgame_ros.__file__)'], tmp_path,
                shell).stdout
    assert where.startswith(str(ws / 'install')), where   # the installed package, not the checkout
    out = run(['lqgame', 'limit', doc_has('lqgame limit paper_example').split()[-1], '--json'],
              tmp_path, shell)
    game = load_game(PAPER)
    lim = limit_fne(game)
    players = json.loads(out.stdout)['players']
    for i, name in enumerate(game.names):   # the checkout's game, solved here: the same gains
        np.testing.assert_allclose(players[name]['K'], lim.K[i:i + 1], rtol=1e-12)


@pytest.mark.timeout(180)
def test_installed_nodes_with_the_installed_params_file_from_any_directory(workspace, tmp_path):
    """
    The node block of the docs.

    Inside ``lqgame domain --``; run as printed in a directory outside the workspace: a complete
    recording.
    """
    from lqgame_ros.protocol.evaluate import evaluate

    block = next(b for b in doc_blocks() if any('lqgame-plant' in line for line in b))
    setup = [line for line in block if line.startswith('export PARAMS=')]
    assert len(setup) == 1 and block[1].startswith('lqgame domain -- bash -c')
    assert [line.split()[0] for line in block[1:]] == [
        'lqgame',
        'lqgame-player',
        'lqgame-player',
        'lqgame-plant',
    ]
    path_line = doc_has('export PATH=$PWD/install/lqgame_ros/lib/lqgame_ros:$PATH')
    ws, env = workspace
    shell = sourced_env(ws, env, path_line, *setup)
    assert Path(shell['PARAMS']).is_file() and shell['PARAMS'].startswith(str(ws / 'install'))
    shell['ROS_LOG_DIR'] = str(tmp_path / 'ros_logs')
    log = tmp_path / 'nodes.log'
    with open(log, 'wb') as fh:
        proc = subprocess.Popen(['bash', '-c', 'set -e\n' + '\n'.join(block[1:])], cwd=tmp_path,
                                env=shell, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            code = proc.wait(timeout=150)
        finally:
            stop_processes([proc])
    assert code == 0, log.read_text(errors='replace')[-3000:]
    shown = run(doc_has('lqgame evaluate runs/paper_example_nodes').split(), tmp_path,
                shell).stdout
    assert '60 stages recorded of 60 requested, completed' in shown, shown
    # output: relative to the working directory
    ev = evaluate(tmp_path / 'runs' / 'paper_example_nodes')
    assert ev.stages == 60 and ev.outcome == 'completed' and not ev.truncated
    assert ev.horizons == {'p1': 3, 'p2': 8}
    game = load_game(PAPER).with_horizons(ev.horizons)
    core = simulate(game, FiniteHorizonStrategy(game), 60).cost
    assert rel_close([ev.costs['p1'], ev.costs['p2']], core)


@pytest.mark.timeout(180)
def test_installed_demo_runs_outside_the_source_tree(workspace, tmp_path):
    """
    ``python -m lqgame_ros.demo`` from the install, in a directory that is not the checkout.

    It finds the installed paper example, runs it through the ROS nodes, records and evaluates it.
    """
    from lqgame_ros.launcher import allocate_domain
    ws, env = workspace
    path_line = doc_has('export PATH=$PWD/install/lqgame_ros/lib/lqgame_ros:$PATH')
    with allocate_domain() as lease:
        shell = sourced_env(ws, env, path_line, f'export ROS_DOMAIN_ID={lease.domain_id}')
        shell['ROS_LOG_DIR'] = str(tmp_path / 'ros_logs')
        out = run(['python', '-m', 'lqgame_ros.demo', '--stages', '20', '--record',
                   str(tmp_path / 'demo')], tmp_path,
                  shell)
    assert (tmp_path / 'demo' / 'metadata.yaml').is_file(), out.stdout
    assert 'p1' in out.stdout and 'p2' in out.stdout

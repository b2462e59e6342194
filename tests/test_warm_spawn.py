"""
The fork server (``lqgame_ros.launcher.warm``): what a forked node gets and how it is watched.

A forked node must look to the launcher like a plain one: its own session,
its stdout and stderr where the launcher points them, the run's environment,
working directory and command line, its exit code (also a signal's), and it
must not outlive a launcher that is killed outright. The ROS-free cases fork
the nodes' ``--help``, their refusal of a stray argument and the container's
of a bad spec; the others start a player that waits for its plant (that the
run's environment reaches a forked node is shown by every launched run: its
domain, its ROS_LOG_DIR).
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from runtime_helpers import assert_gone, PAPER, PY, ROOT, stop_processes

from lqgame_ros.launcher import warm
from lqgame_ros.launcher.supervisor import WARM_MODULES
from lqgame_ros.protocol import wire

pytestmark = pytest.mark.skipif(not warm.available(), reason='needs Linux with pidfd_open')

PLAYER = 'lqgame_ros.runtime.player'


def _fork(argv, tmp_path, env=None, split=False, module=PLAYER):
    out = open(tmp_path / 'out.log', 'wb')
    err = open(tmp_path / 'err.log', 'wb') if split else None
    try:
        proc = warm.spawn(module, argv, dict(os.environ if env is None else env), str(tmp_path),
                          out.fileno(), err.fileno() if err else None, modules=WARM_MODULES)
    finally:
        out.close()
        if err:
            err.close()
    assert proc is not None, 'the fork server did not start'
    return proc


def _text(path):
    return path.read_text(encoding='utf-8', errors='replace')


def test_forked_node_writes_where_it_is_told_and_exits_with_its_code(tmp_path):
    ok = _fork([PLAYER, '--help'], tmp_path)
    assert ok.wait(timeout=60) == 0
    out = _text(tmp_path / 'out.log')
    assert 'parameters:' in out and 'horizon' in out
    bad = _fork([PLAYER, 'horizon:=3'], tmp_path, split=True)
    assert bad.wait(timeout=60) == wire.EXIT_BAD_INPUT
    assert 'did you forget --ros-args' in _text(tmp_path / 'err.log')
    assert 'did you forget' not in _text(tmp_path / 'out.log')
    assert ok.pid != bad.pid and bad.poll() == wire.EXIT_BAD_INPUT


def test_forked_node_runs_in_the_given_directory(tmp_path):
    # the container reads its spec by a path relative to the node's working directory
    container = 'lqgame_ros.runtime.container'
    proc = _fork(['container', 'spec.json'], tmp_path, module=container)
    assert proc.wait(timeout=60) == wire.EXIT_BAD_INPUT
    assert 'cannot read spec.json' in _text(tmp_path / 'out.log')
    spec = {'nodes': [{'node': 'plnt', 'name': 'lqgame_plant'}]}
    (tmp_path / 'spec.json').write_text(json.dumps(spec))
    proc = _fork(['container', 'spec.json'], tmp_path, module=container)
    assert proc.wait(timeout=60) == wire.EXIT_BAD_INPUT
    assert "nodes[0].node: 'plnt' is no node kind" in _text(tmp_path / 'out.log')


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_forked_node_leads_its_session_and_reports_its_signal(tmp_path):
    from lqgame_ros.launcher import isolated_domain
    with isolated_domain(network=False):
        argv = [PLAYER, '--ros-args', '-p', f'game_file:={PAPER}', '-p', 'player:=p1']
        proc = _fork(argv, tmp_path)
        try:
            with open(f'/proc/{proc.pid}/stat', 'rb') as fh:
                fields = fh.read().rsplit(b')', 1)[1].split()
            assert int(fields[2]) == proc.pid and int(fields[3]) == proc.pid  # group, session
            with pytest.raises(subprocess.TimeoutExpired):
                proc.wait(timeout=0.5)  # it waits for its plant
            os.killpg(proc.pid, signal.SIGKILL)
            assert proc.wait(timeout=60) == -signal.SIGKILL
        except BaseException:
            print(_text(tmp_path / 'out.log'))
            raise
        finally:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:  # exited, its code not reported yet
                    pass
                proc.wait(timeout=60)
    assert_gone([proc.pid])


LAUNCHER = """
import sys, time
from lqgame_ros.launcher import isolated_domain, warm
from lqgame_ros.launcher.supervisor import WARM_MODULES
with isolated_domain(network=False):
    log = open(sys.argv[1], 'wb')
    argv = [sys.argv[2], '--ros-args', '-p', 'game_file:=' + sys.argv[3], '-p', 'player:=p1']
    p = warm.spawn(sys.argv[2], argv, dict(__import__('os').environ), '.', log.fileno(),
                   modules=WARM_MODULES)
    print(p.pid, warm._server.proc.pid, flush=True)
    time.sleep(600)
"""


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_killed_launcher_takes_its_server_and_nodes(tmp_path):
    args = [PY, '-c', LAUNCHER, str(tmp_path / 'node.log'), PLAYER, str(PAPER)]
    launcher = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, text=True,
                                start_new_session=True)
    try:
        node, server = map(int, launcher.stdout.readline().split())
        launcher.kill()  # SIGKILL: no clean-up of its own
        launcher.wait()
        end = time.monotonic() + 60
        while time.monotonic() < end and any(os.path.exists(f'/proc/{p}/stat') and _alive(p)
                                             for p in (node, server)):
            time.sleep(0.1)
        assert_gone([node, server])
    finally:
        stop_processes([launcher], orphans=True)


def _alive(pid):
    try:
        with open(f'/proc/{pid}/stat', 'rb') as fh:
            return fh.read().rsplit(b')', 1)[1].split()[0] != b'Z'
    except OSError:
        return False


def test_a_signal_while_nodes_start_leaves_no_node_unknown(tmp_path, monkeypatch):
    """
    Ctrl-C while the replies of several forks come (the first wait raises).

    Every fork asked for still happens: ``started`` gets each process, and then the interruption
    goes on, so that the launcher stops them all.
    """
    _fork([PLAYER, '--help'], tmp_path).wait(timeout=60)   # the server is up
    collect, calls = warm._Server.collect, []

    def interrupted_once(self, rid, argv, timeout=None):
        calls.append(timeout)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return collect(self, rid, argv, timeout)

    monkeypatch.setattr(warm._Server, 'collect', interrupted_once)
    got = []
    with open(tmp_path / 'many.log', 'wb') as log:
        requests = [(PLAYER, [PLAYER, '--help'], dict(os.environ), str(tmp_path), log.fileno(),
                     None)] * 3
        with pytest.raises(KeyboardInterrupt):
            warm.spawn_many(requests, modules=WARM_MODULES, started=got.extend)
    assert len(got) == 3 and all(p is not None for p in got), got
    assert calls[1:] == [5.0] * 3   # the interrupted reply taken again, then the others, bounded
    assert [p.wait(timeout=60) for p in got] == [0, 0, 0]
    assert_gone([p.pid for p in got])


def test_shutdown_ends_the_server():
    if warm._server is None:
        warm.spawn(PLAYER, [PLAYER, '--help'], dict(os.environ), str(ROOT), sys.stdout.fileno(),
                   modules=WARM_MODULES).wait(timeout=60)
    server = warm._server.proc
    warm.shutdown()
    assert server.poll() is not None and warm._server is None
    # it saw the socket's end and left by itself: not killed once close's patience ran out
    assert server.returncode == 0, server.returncode

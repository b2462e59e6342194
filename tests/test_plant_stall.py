"""
A plant whose executor stalls ends and says where (``stall_timeout_s``, runtime/stall.py).

The stalls are real: stderr is a pipe that nobody reads, so once the pipe is
full the next line written blocks the code that writes it, as a publish that
blocks in the middleware would.
"""

import fcntl
import os
import re
import subprocess
import textwrap

import pytest

from runtime_helpers import PAPER, PY, stop_processes

from lqgame_ros.launcher import allocate_domain, child_env
from lqgame_ros.launcher.processes import node_error_line
from lqgame_ros.protocol import wire


def _blocked_pipe():
    """Return ``(read, write)`` of the smallest pipe (4 KiB): full after ~130 lines."""
    read, write = os.pipe()
    fcntl.fcntl(write, fcntl.F_SETPIPE_SZ, 4096)
    return read, write


@pytest.mark.timeout(120)
def test_the_stall_watch_ends_a_blocked_process_and_the_launcher_names_the_stall(tmp_path):
    """No ROS: a process blocked writing to a full pipe exits 1; its last error is the stall."""
    script = textwrap.dedent("""
        import sys, time
        from lqgame_ros.runtime.stall import StallWatch
        print('[ERROR] [1.0] [lqgame_plant]: an earlier error', flush=True)
        watch = StallWatch(1.0)
        watch.arm()
        def stuck():
            while True:
                sys.stderr.write('x' * 64 + chr(10))
                sys.stderr.flush()
                watch.arm()
        stuck()
    """)
    read, write = _blocked_pipe()
    log = tmp_path / 'out.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen([PY, '-c', script], stdout=out, stderr=write,
                                stdin=subprocess.DEVNULL)
    os.close(write)
    try:
        code = proc.wait(timeout=60)  # without the watch it never ends
    finally:
        stop_processes([proc])
        os.close(read)
    assert code == 1, log.read_text()
    line = node_error_line(log)
    assert line.startswith('stalled: no callback ran for 0:00:01 (in stuck, <string> line '), line


def _node(kind, params, env, out, err=subprocess.STDOUT):
    args = [PY, '-m', 'lqgame_ros.cli', 'node', kind, '--ros-args']
    for key, value in params.items():
        args += ['-p', f'{key}:={value}']
    return subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                            start_new_session=True)


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_a_plant_blocked_in_a_callback_exits_with_its_stacks(tmp_path):
    """The plant blocks writing to a full pipe: after stall_timeout_s it exits 1, naming where."""
    read, write = _blocked_pipe()
    log = tmp_path / 'lqgame_plant.log'
    procs = []
    with allocate_domain() as lease, open(log, 'wb') as out, \
            open(tmp_path / 'players.log', 'wb') as players:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        try:
            for name in ('p1', 'p2'):
                procs.append(_node('player', {'player': name}, env, players))
            procs.append(_node('plant', {'game_file': PAPER, 'stages': 10 ** 6,
                                         'progress_period_s': 0.01, 'stall_timeout_s': 2.0},
                               env, out, err=write))
            os.close(write)
            write = None
            code = procs[-1].wait(timeout=200)  # without the watch it never ends
        finally:
            if write is not None:
                os.close(write)
            stop_processes(procs)
            os.close(read)
    text = log.read_text(encoding='utf-8', errors='replace')
    assert code == wire.EXIT_ABORTED, text[-2000:]
    assert re.search(r'^Timeout \(0:00:02(\.\d+)?\)!$', text, re.M), text[-2000:]
    line = node_error_line(log)
    # the innermost frame of the blocked thread: the progress line it could not write
    assert line.startswith('stalled: no callback ran for 0:00:02 (in _progress, plant.py line '), \
        line
    assert "every thread's Python stack is in its log" in line


@pytest.mark.parametrize('value', [-1.0, float('nan'), float('inf')])
def test_a_stall_timeout_below_zero_or_not_finite_is_refused(value):
    from lqgame_ros.runtime.params import ParameterError
    from lqgame_ros.runtime.stall import check_stall_timeout

    with pytest.raises(ParameterError) as err:
        check_stall_timeout(value)
    assert str(err.value).startswith(f'stall_timeout_s: must be a number >= 0, got {value}')
    assert 'e.g. -p stall_timeout_s:=30.0 (0: never)' in str(err.value)
    assert check_stall_timeout(0.0) == 0.0 and check_stall_timeout(30.0) == 30.0

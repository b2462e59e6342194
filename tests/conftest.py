"""Shared fixtures, constants and helpers of the test suite.

Markers (registered in setup.cfg, ``--strict-markers``):

* ``ros``: the test starts ROS processes (nodes, ``rclpy.init``, a launched
  run). ``pytest -m "not ros"`` (``make test-fast``) runs the rest alone.
* ``slow``: takes more than a few seconds even on an idle machine.

Constants and helpers are plain names: ``from conftest import PAPER, rel_close``.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
PAPER = CONFIG / 'paper_example.yaml'
ZERO = CONFIG / 'paper_example_zero_reference.yaml'
THREE = CONFIG / 'three_players.yaml'
PY = sys.executable

__all__ = ['ROOT', 'CONFIG', 'PAPER', 'ZERO', 'THREE', 'PY', 'rel_close', 'assert_rel', 'live_processes',
           'assert_gone', 'stop_processes']


# --------------------------------------------------------------------------- closeness

def rel_close(actual, expected, rtol=1e-9, floor=1.0):
    """True if ``|a_k - e_k| <= rtol * max(floor, |e_k|)`` for every element (shapes must agree).

    The default ``floor=1`` makes values below 1 compare absolutely;
    :func:`assert_rel` takes the floor from the size of the whole array.
    """
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    if a.shape != e.shape:
        return False
    return bool(np.all(np.abs(a - e) <= rtol * np.maximum(floor, np.abs(e))))


def assert_rel(actual, expected, rtol, what=''):
    """Assert ``max |a - e| <= rtol * max |e|`` (relative to the largest expected entry; exact when
    ``e == 0``), with the shapes and the relative error in the message."""
    a, e = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert a.shape == e.shape, f'{what}: shape {a.shape} != {e.shape}'
    scale = float(np.abs(e).max()) if e.size else 0.0
    err = float(np.abs(a - e).max()) if e.size else 0.0
    assert rel_close(a, e, rtol, floor=scale), \
        f'{what}: relative error {err / max(scale, np.finfo(float).tiny):.3e} > {rtol:g}'


# --------------------------------------------------------------------------- processes

def live_processes():
    """``{pid: pgid}`` of every process that is not a zombie (an exited child that a container's
    pid 1 has not reaped yet is gone, though ``kill(pid, 0)`` still succeeds on it)."""
    out = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat', 'rb') as fh:
                fields = fh.read().rsplit(b')', 1)[1].split()
        except OSError:
            continue
        if fields[0] != b'Z':
            out[int(entry)] = int(fields[2])
    return out


def assert_gone(pids):
    """Every pid (each a process-group leader we started) has exited, with no group members left."""
    live = live_processes()
    groups = set(live.values())
    left = [pid for pid in pids if pid in live or pid in groups]
    assert not left, f'processes still alive: {left}'


def _group_alive(pgid):
    return pgid in set(live_processes().values())


def _signal_group(proc, sig):
    """Send ``sig`` to the process group led by ``proc`` (started with ``start_new_session=True``),
    or to ``proc`` alone when it leads no group."""
    try:
        if os.getpgid(proc.pid) == proc.pid:
            os.killpg(proc.pid, sig)
            return
    except ProcessLookupError:  # the leader is gone (reaped): its group may live on
        pass
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        if proc.poll() is None:
            proc.send_signal(sig)


def stop_processes(procs, wait=0.0, grace=10.0, orphans=False):
    """Stop what a test started and reap it: the one cleanup helper of the suite.

    Each process still running gets SIGTERM for its whole process group, then
    SIGKILL after ``grace`` seconds.

    Parameters
    ----------
    procs : iterable of subprocess.Popen
        Processes, each best started with ``start_new_session=True`` (then
        everything in its process group is stopped with it).
    wait : float, optional
        Seconds to let them end by themselves first.
    grace : float, optional
        Seconds between SIGTERM and SIGKILL.
    orphans : bool, optional
        Also stop what is left in the group of a process that has already
        exited. Off by default, so that a cleanup before :func:`assert_gone`
        does not hide what a process left behind.
    """
    procs = list(procs)
    end = time.monotonic() + wait
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    running = [p for p in procs if p.poll() is None or (orphans and _group_alive(p.pid))]
    for sig, patience in ((signal.SIGTERM, grace), (signal.SIGKILL, 30.0)):
        if not running:
            return
        for proc in running:
            _signal_group(proc, sig)
        end = time.monotonic() + patience
        for proc in running:
            try:
                proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                continue
            while _group_alive(proc.pid) and time.monotonic() < end:
                time.sleep(0.05)
        running = [p for p in running if p.poll() is None or _group_alive(p.pid)]


@pytest.fixture
def processes():
    """A list to append the ``Popen`` objects a test starts; all stopped and reaped afterwards."""
    procs = []
    yield procs
    stop_processes(procs)


# --------------------------------------------------------------------------- the core's paths

@pytest.fixture(params=['numpy', 'compiled', 'compiled-blas'])
def recursion_path(request, monkeypatch):
    """Run a core test on the numpy recursion and on both compiled loops (numba; skipped without it).

    ``compiled-blas`` sends even a small game through the loop for larger
    games (BLAS products, fused passes).
    """
    if request.param != 'numpy':
        pytest.importorskip('numba')
    if request.param == 'compiled-blas':
        from lqgame_ros.core import _jit
        monkeypatch.setattr(_jit, 'MAX_SIZE', 0)
    monkeypatch.setenv('LQGAME_ROS_JIT', '0' if request.param == 'numpy' else 'always')
    return request.param


def takes_ctrl_c():
    """``preexec_fn`` of a child that a test interrupts with SIGINT: SIGINT back to its default disposition.

    A test runner started in the background (``cmd &`` in a non-interactive shell, some CI runners)
    ignores SIGINT, every child inherits that, and Python then installs no KeyboardInterrupt
    handler; a terminal's Ctrl-C reaches a program whose SIGINT is at its default.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)

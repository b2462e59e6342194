"""
What the ROS 2 benchmarks measure with: role processes, the raw round trip, one ``lqgame run``.

Every ROS process runs on a leased domain with LOCALHOST discovery
(:func:`lqgame_ros.launcher.allocate_domain`, :func:`lqgame_ros.launcher.child_env`)
and is waited for (or killed) before a function returns. Role processes are
``python -m lqgame_ros.benchmarks.roles <role> ...`` (:func:`spawn_role`);
each prints one JSON line on stdout (:func:`last_json`).

* :func:`raw_round_trip`: the floor of a lockstep stage (roles ``ping`` and ``echo``).
* :func:`lockstep`: one ``lqgame run`` and its figures: stages per second,
  CPU per stage and peak RSS of each process (:func:`per_kind` sums them by
  node kind).
* :func:`scaling_game`: the generated N-player game of section 8.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..launcher import allocate_domain, child_env
from ..protocol import wire
from .proc import cpu_seconds, vm_hwm_kib

__all__ = ['PING_TOPIC', 'PONG_TOPIC', 'spawn_role', 'finish', 'last_json', 'role_env',
           'raw_round_trip', 'spin_until', 'lockstep', 'cpu_per_stage', 'node_kind', 'per_kind',
           'scaling_game']

PING_TOPIC = '/lqgame_bench/ping'
PONG_TOPIC = '/lqgame_bench/pong'


# --------------------------------------------------------------------------- processes

def spawn_role(env, role, *args):
    """Start ``python -m lqgame_ros.benchmarks.roles ROLE ARGS...`` (stdout, stderr piped)."""
    return subprocess.Popen([sys.executable, '-m', 'lqgame_ros.benchmarks.roles', role,
                             *map(str, args)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE,
                            env=env, start_new_session=True)


def finish(procs, timeout):
    """
    Wait for every process (kill those still running at ``timeout``).

    Return their stdout texts.
    """
    end = time.monotonic() + timeout
    out = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, stderr = p.communicate()
        out.append((p.returncode, stdout.decode(errors='replace'),
                    stderr.decode(errors='replace')))
    return out


def last_json(text):
    """Return the last JSON object line of a role's stdout, or ``None``."""
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith('{'):
            return json.loads(line)
    return None


def role_env(lease, executor):
    """Return the environment of a role process on a leased domain, with an executor."""
    env = child_env(lease.domain_id, log_dir=tempfile.gettempdir())
    env['LQGAME_EXECUTOR'] = executor
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    env.setdefault('OMP_NUM_THREADS', '1')
    return env


# --------------------------------------------------------------------------- raw round trip

def raw_round_trip(count=5000, executor='single', size=3, timeout=120.0):
    """Round trips per second between two processes (JointState, stream QoS); a dict of figures."""
    with allocate_domain() as lease:
        env = role_env(lease, executor)
        echo = spawn_role(env, 'echo')
        ping = spawn_role(env, 'ping', count, size)
        (prc, pout, perr), = finish([ping], timeout)
        echo.terminate()
        finish([echo], 10)
    res = last_json(pout)
    if prc != 0 or res is None:
        raise RuntimeError(f'ping failed ({prc}): {perr[-2000:]}')
    res['executor'] = executor
    return res


def spin_until(executor, cond, timeout):
    """Spin ``executor`` until ``cond()`` holds; ``TimeoutError`` after ``timeout`` s."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError('not matched in time')
        executor.spin_once(timeout_sec=0.05)


# --------------------------------------------------------------------------- lockstep

def lockstep(game_file, stages=5000, record=False, executor='single', timeout=300.0, compose=False,
             authenticate=False):
    """
    Run one ``lqgame run`` and return its figures as a dict.

    Plant, players and recorder run one process each, or in one container
    with ``compose``.

    ``cpu_us_per_stage``: process name -> CPU time (user + system, all threads)
    of its process per stage, over the stages from S/5 to 4S/5 (start-up and
    the end left out); empty if the run ended before. ``peak_rss_mib``:
    process name -> peak resident memory (VmHWM) at stage 4S/5. In a composed
    run the one process is the container (named ``lqgame_plant``, the plant's
    stand-in).
    """
    import shutil

    from ..launcher import Launch
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-')
    launch = Launch(game_file, stages, record=os.path.join(tmp, 'bag') if record else None,
                    executor=executor,
                    compose=compose, authenticate=authenticate, log_dir=os.path.join(tmp, 'logs'))
    try:
        launch.start()
        cpu, rss = cpu_per_stage(launch, stages // 5, stages * 4 // 5, timeout)
        res = launch.wait(timeout=timeout)
    finally:
        launch.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    return {'stages': res.stages, 'ok': res.ok, 'stages_per_second': res.stages_per_second,
            'errors': res.errors, 'executor': executor, 'record': record, 'compose': compose,
            'authenticate': authenticate, 'cpu_us_per_stage': cpu, 'peak_rss_mib': rss}


def cpu_per_stage(launch, first, last, timeout, extra=None):
    """
    Return each process's CPU microseconds per stage between two stages, and its peak RSS (MiB).

    The stages are two that the running ``launch`` reports; the peak RSS is
    read at the second. ``extra``: name -> pid of other processes to count
    (a Foxglove client).
    """
    pids = {**{name: proc.pid for name, proc in launch.procs.items()}, **(extra or {})}
    end = time.monotonic() + timeout
    at = launch.wait_for_stage(first, timeout=timeout)
    before = {name: cpu_seconds(pid) for name, pid in pids.items()}
    reached = launch.wait_for_stage(last, timeout=max(0.0, end - time.monotonic()))
    after = {name: cpu_seconds(pid) for name, pid in pids.items()}
    rss = {name: vm_hwm_kib(pid) for name, pid in pids.items()}
    rss = {name: kib / 1024 for name, kib in rss.items() if kib}
    if at < first or reached < last or reached <= at:
        return {}, rss
    return {name: (after[name] - before[name]) / (reached - at) * 1e6 for name in before
            if before[name] is not None and after[name] is not None}, rss


def node_kind(name, compose=False):
    """
    Return the node kind of a process name: ``'plant'``, ``'player'`` or ``'recorder'``.

    ``'container'`` for a composed run's one process.
    """
    if compose:
        return 'container'
    if name == wire.PLANT_NODE:
        return 'plant'
    if name == wire.RECORDER_NODE:
        return 'recorder'
    return 'player'


def per_kind(figures, compose=False):
    """
    Process name -> figure, as node kind -> figure.

    Players: the mean of the player processes.
    """
    kinds = {}
    for name, value in figures.items():
        kinds.setdefault(node_kind(name, compose), []).append(value)
    return {kind: float(np.mean(v)) for kind, v in kinds.items()}


def scaling_game(path, N, horizon=10, seed=None):
    """
    Write a generated N-player game to ``path``.

    It has n = N + 1 states, one input each, A stable (spectral radius 0.9),
    finite horizons ``horizon``, x0 = 1.
    """
    from ..gamefile import dumps_game
    from .games import random_game
    game = random_game(N + 1, N, 1, seed=N if seed is None else seed).with_x0(np.ones(N + 1))
    game = game.with_horizons({name: horizon for name in game.names})
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(dumps_game(game))
    return path

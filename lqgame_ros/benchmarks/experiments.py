"""
Experiment throughput (``python -m lqgame_ros.benchmarks --only experiments``).

Recorded runs per minute.

:func:`experiment_throughput` runs a grid of the paper example (N = 2, 60
stages, every run recorded) through :func:`lqgame_ros.experiment.run_experiment`,
``jobs`` runs at once on separate leased domains, and reports the runs
finished per minute of wall time, with the nodes forked from the launcher's
warm server (``spawn: fork``, the default) beside plain interpreters
(``spawn: plain``) in the same run. The goal is 120 a minute on this machine.
Figures, never assertions; the machine is shared, so the load average is
reported beside each figure.
"""

import itertools
import os
import shutil
import tempfile

import numpy as np

from .games import shipped

__all__ = ['experiment_throughput', 'bench_experiments', 'cluster_throughput', 'bench_cluster',
           'DaskProcesses', 'GOAL_PER_MINUTE']

GOAL_PER_MINUTE = 120.0


def experiment_throughput(runs=8, jobs=2, stages=60, game_file=None, reuse_players=True,
                          compose=None, spawn=None):
    """
    Record runs per minute of an experiment grid; a dict of figures.

    Parameters
    ----------
    runs : int
        Cells in the grid: (T^1, T^2) in {3, 8} x {3, 8}, noise 0.05, ``runs / 4`` seeds.
    jobs : int
        Runs at once.
    stages : int
        Stages of each run.
    game_file : str, optional
        Default: the shipped paper example.
    reuse_players : bool
        Keep the players up between the runs of a worker (see
        :class:`lqgame_ros.launcher.pool.PlayerPool`).
    compose : bool, optional
        Passed to the runs when the launcher has the option (all nodes of a run in one process).
    spawn : {'fork', 'plain'}, optional
        How the runs start their node processes (default: the launcher's, fork).

    Returns
    -------
    dict
        ``runs_per_minute`` (runs that completed cleanly, per minute), ``seconds``, ``ok`` (their
        number), ``wall_s`` (per run, mean), ``jobs``, ``runs``.

    """
    from ..experiment import parse_spec, run_experiment
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-exp-')
    try:
        data = {'game': game_file or shipped('paper_example.yaml'), 'stages': stages,
                'horizons': {'p1': [3, 8], 'p2': [3, 8]}, 'noise': [0.05],
                'seeds': list(range(max(1, runs // 4))),
                'output': os.path.join(tmp, 'out'), 'reuse_players': reuse_players}
        if compose is not None:
            data['compose'] = compose
        if spawn is not None:
            data['spawn'] = spawn
        spec = parse_spec(data, base=tmp)
        res = run_experiment(spec, jobs=jobs)
        walls = [r['wall_s'] for r in res.rows]
        ok = sum(bool(r['ok']) for r in res.rows)
        return {'runs_per_minute': 60.0 * ok / res.seconds if res.seconds > 0 else None,
                'seconds': res.seconds, 'runs': res.ran,
                'ok': ok, 'wall_s': float(np.mean(walls)), 'jobs': jobs,
                'errors': [e for r in res.rows for e in (r.get('errors') or [])][:3]}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_experiments(rows, runs=8, jobs=(1, 2, 3), stages=60, reuse=(False, True), composed=(2,),
                      spawns=('fork', 'plain'), cluster_runs=4):
    """
    Record ``stages``-stage N = 2 runs per minute, at each of ``jobs`` runs at once.

    With fresh players for every run and with players kept up between runs (``reuse``), and with
    every run composed (all its nodes in one process) at each of ``composed`` runs at once.

    The separate-process cases run once for each of ``spawns`` (nodes forked from the warm
    server, plain interpreters). ``ours_us`` is the wall time per finished run (60e6 / runs per
    minute), ``reference_us`` that of the goal (120 a minute: 0.5 s), ``ratio`` their quotient
    (below 1: the goal is met).
    """
    for keep, j, spawn in itertools.product(reuse, jobs, spawns):
        fig = experiment_throughput(runs=runs, jobs=j, stages=stages, reuse_players=keep,
                                    spawn=spawn)
        rpm = fig['runs_per_minute'] or np.nan
        load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else np.nan
        how = 'forked from the warm server' if spawn == 'fork' else 'plain interpreters'
        case = (f'N=2 {stages} stages recorded, jobs={j}, '
                f'{"players kept" if keep else "fresh players"}, spawn {spawn}')
        note = (f'{rpm:.1f} clean recorded runs/min (goal {GOAL_PER_MINUTE:.0f}; {fig["ok"]} of '
                f'{fig["runs"]} ok, {fig["wall_s"]:.2f} s wall per run, {j} at once on separate '
                f'domains; nodes {how}{" (kept players too)" if keep else ""}; load average '
                f'{load:.1f})' + (f'; errors: {fig["errors"]}' if fig['errors'] else ''))
        rows.append(dict(section='8 experiment throughput', case=case, ours_us=60e6 / rpm,
                         reference_us=60e6 / GOAL_PER_MINUTE, ratio=GOAL_PER_MINUTE / rpm,
                         runs_per_minute=rpm, jobs=j, reuse_players=keep, spawn=spawn,
                         runs=fig['runs'], ok_runs=fig['ok'], note=note))
    for j in composed:
        fig = experiment_throughput(runs=runs, jobs=j, stages=stages, reuse_players=False,
                                    compose=True)
        rpm = fig['runs_per_minute'] or np.nan
        rows.append(dict(section='8 experiment throughput',
                         case=f'N=2 {stages} stages recorded, jobs={j}, composed',
                         ours_us=60e6 / rpm, reference_us=60e6 / GOAL_PER_MINUTE,
                         ratio=GOAL_PER_MINUTE / rpm,
                         runs_per_minute=rpm, jobs=j, reuse_players=False, runs=fig['runs'],
                         ok_runs=fig['ok'],
                         note=f'{rpm:.1f} clean recorded runs/min with every run in one process '
                              '(goal '
                              f'{GOAL_PER_MINUTE:.0f}; {fig["ok"]} of {fig["runs"]} ok, '
                              f'{fig["wall_s"]:.2f} s wall per run)'
                              + (f'; errors: {fig["errors"]}' if fig['errors'] else '')))
    if cluster_runs:
        bench_cluster(rows, runs=cluster_runs, stages=stages)


class DaskProcesses:
    """
    A ``dask scheduler`` and ``workers`` ``dask worker`` processes on 127.0.0.1 (for the bench).

    Each worker runs one cell at a time (``--nthreads 1``, ``--resources cpu=R``).
    """

    def __init__(self, workers, cpu):
        import socket
        import subprocess
        import sys
        with socket.socket() as s:
            s.bind(('127.0.0.1', 0))
            port = s.getsockname()[1]
        self.address = f'tcp://127.0.0.1:{port}'

        def spawn(*args):
            return subprocess.Popen([sys.executable, '-m', 'dask', *map(str, args)],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
        self.procs = [spawn('scheduler', '--host', '127.0.0.1', '--port', port, '--no-dashboard')]
        self.procs += [spawn('worker', self.address, '--host', '127.0.0.1', '--nthreads', 1,
                             '--resources', f'cpu={cpu}', '--no-dashboard')
                       for _ in range(workers)]
        from distributed import Client
        with Client(self.address, timeout=60, set_as_default=False) as client:
            client.wait_for_workers(workers, timeout=120)

    def close(self):
        """Stop every process (SIGTERM, then SIGKILL), and wait."""
        import signal
        import subprocess
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def _cpu_seconds():
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def cluster_throughput(runs=4, stages=60, workers=None, compose=False, spawn=None):
    """
    Return runs per minute of one grid with the local runner (``workers=None``) or a Dask cluster.

    Parameters
    ----------
    runs : int
        Cells: (T^1, T^2) in {3, 8} x {3, 8}, noise 0.05, ``runs / 4`` seeds.
    stages : int
        Stages per run.
    workers : int, optional
        Dask workers on 127.0.0.1, one cell at a time each (default: the
        local runner, 2 at once).
    compose : bool
        Every run in one process.
    spawn : str, optional
        The runs' ``spawn`` option (default the launcher's).

    Returns
    -------
    dict
        ``runs_per_minute``, ``ok``, ``runs``, ``cpu_s`` (CPU seconds a run:
        this process and its node processes; only for the local runner with
        ``spawn: plain``, where every node is a child this process reaps).

    """
    from ..experiment import parse_spec, run_experiment
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-dask-')
    cluster = None
    try:
        data = {'game': shipped('paper_example.yaml'), 'stages': stages, 'compose': compose,
                'horizons': {'p1': [3, 8], 'p2': [3, 8]}, 'noise': [0.05],
                'seeds': list(range(max(1, runs // 4))), 'output': os.path.join(tmp, 'out')}
        if spawn is not None:
            data['spawn'] = spawn
        spec = parse_spec(data, base=tmp)
        if workers:
            cluster = DaskProcesses(workers, 1 if compose else len(spec.players) + 2)
        cpu0 = _cpu_seconds()
        res = run_experiment(spec, jobs=2, scheduler=cluster.address if cluster else None)
        cpu = (_cpu_seconds() - cpu0) / max(1, res.ran) if spawn == 'plain' and not workers \
            else None
        ok = sum(bool(r['ok']) for r in res.rows)
        return {'runs_per_minute': 60.0 * ok / res.seconds if res.seconds > 0 else None,
                'ok': ok, 'runs': res.ran, 'cpu_s': cpu}
    finally:
        if cluster is not None:
            cluster.close()
        shutil.rmtree(tmp, ignore_errors=True)


def bench_cluster(rows, runs=4, stages=60):
    """
    Add rows: runs a minute, local / scheduler + 1 worker / + 2 workers, separate and composed.

    ``ours_us`` is the wall time per finished run, ``reference_us`` that of
    the local runner of the same kind (ratio above 1: slower than local).
    One run of each; the machine is shared, the load average is reported.
    """
    for compose in (False, True):
        kind = 'composed' if compose else 'separate'
        base = None
        for workers, spawn in ((None, None), (None, 'plain'), (1, None), (2, None)):
            fig = cluster_throughput(runs=runs, stages=stages, workers=workers, compose=compose,
                                     spawn=spawn)
            rpm = fig['runs_per_minute'] or np.nan
            base = rpm if workers is None and spawn is None else base
            load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else np.nan
            where = 'local runner, 2 at once' if workers is None else \
                f'Dask scheduler + {workers} worker{"s" if workers > 1 else ""} (one cell each)'
            where += ', nodes plain interpreters (CPU a run)' if spawn == 'plain' else ''
            cpu = f', {fig["cpu_s"]:.2f} CPU s a run' if fig['cpu_s'] is not None else ''
            rows.append(dict(section='8 experiment throughput',
                             case=f'N=2 {stages} stages, {kind}, {where}',
                             ours_us=60e6 / rpm, reference_us=60e6 / base, ratio=base / rpm,
                             runs_per_minute=rpm, workers=workers, compose=compose,
                             runs=fig['runs'], ok_runs=fig['ok'], cpu_s_per_run=fig['cpu_s'],
                             note=f'{rpm:.1f} clean recorded runs/min ({fig["ok"]} of '
                                  f'{fig["runs"]} ok{cpu}; load average {load:.1f})'))

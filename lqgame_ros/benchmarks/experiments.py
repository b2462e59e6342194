"""Experiment throughput (``python -m lqgame_ros.benchmarks --only experiments``): recorded runs per minute.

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

__all__ = ['experiment_throughput', 'bench_experiments', 'GOAL_PER_MINUTE']

GOAL_PER_MINUTE = 120.0


def experiment_throughput(runs=8, jobs=2, stages=60, game_file=None, reuse_players=True,
                          compose=None, spawn=None):
    """Recorded runs per minute of an experiment grid; a dict of figures.

    Parameters
    ----------
    runs : int
        Cells in the grid: (T^1, T^2) in {3, 8} x {3, 8}, noise 0.05, ``runs / 4`` seeds.
    jobs : int
        Runs at once.
    stages : int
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
        ``runs_per_minute`` (runs that completed cleanly, per minute), ``seconds``, ``ok`` (their number),
        ``wall_s`` (per run, mean), ``jobs``, ``runs``.
    """
    from ..experiment import parse_spec, run_experiment
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-exp-')
    try:
        data = {'game': game_file or shipped('paper_example.yaml'), 'stages': stages,
                'horizons': {'p1': [3, 8], 'p2': [3, 8]}, 'noise': [0.05], 'seeds': list(range(max(1, runs // 4))),
                'output': os.path.join(tmp, 'out'), 'reuse_players': reuse_players}
        if compose is not None:
            data['compose'] = compose
        if spawn is not None:
            data['spawn'] = spawn
        spec = parse_spec(data, base=tmp)
        res = run_experiment(spec, jobs=jobs)
        walls = [r['wall_s'] for r in res.rows]
        ok = sum(bool(r['ok']) for r in res.rows)
        return {'runs_per_minute': 60.0 * ok / res.seconds if res.seconds > 0 else None, 'seconds': res.seconds, 'runs': res.ran,
                'ok': ok, 'wall_s': float(np.mean(walls)), 'jobs': jobs,
                'errors': [e for r in res.rows for e in (r.get('errors') or [])][:3]}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_experiments(rows, runs=8, jobs=(1, 2, 3), stages=60, reuse=(False, True), composed=(2,),
                      spawns=('fork', 'plain')):
    """Recorded ``stages``-stage N = 2 runs per minute, at each of ``jobs`` runs at once, with fresh
    players for every run and with players kept up between runs (``reuse``), and with every run
    composed (all its nodes in one process) at each of ``composed`` runs at once.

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
                f'domains; nodes {how}{" (kept players: plain)" if keep else ""}; load average '
                f'{load:.1f})' + (f'; errors: {fig["errors"]}' if fig['errors'] else ''))
        rows.append(dict(section='8 experiment throughput', case=case, ours_us=60e6 / rpm,
                         reference_us=60e6 / GOAL_PER_MINUTE, ratio=GOAL_PER_MINUTE / rpm,
                         runs_per_minute=rpm, jobs=j, reuse_players=keep, spawn=spawn,
                         runs=fig['runs'], ok_runs=fig['ok'], note=note))
    for j in composed:
        fig = experiment_throughput(runs=runs, jobs=j, stages=stages, reuse_players=False, compose=True)
        rpm = fig['runs_per_minute'] or np.nan
        rows.append(dict(section='8 experiment throughput', case=f'N=2 {stages} stages recorded, jobs={j}, composed',
                         ours_us=60e6 / rpm, reference_us=60e6 / GOAL_PER_MINUTE, ratio=GOAL_PER_MINUTE / rpm,
                         runs_per_minute=rpm, jobs=j, reuse_players=False, runs=fig['runs'], ok_runs=fig['ok'],
                         note=f'{rpm:.1f} clean recorded runs/min with every run in one process (goal '
                              f'{GOAL_PER_MINUTE:.0f}; {fig["ok"]} of {fig["runs"]} ok, {fig["wall_s"]:.2f} s wall per run)'
                              + (f'; errors: {fig["errors"]}' if fig['errors'] else '')))

"""Experiment throughput (``python -m lqgame_ros.benchmarks --only experiments``): recorded runs per minute.

:func:`experiment_throughput` runs a grid of the paper example (N = 2, 60
stages, every run recorded) through :func:`lqgame_ros.experiment.run_experiment`,
``jobs`` runs at once on separate leased domains, and reports the runs
finished per minute of wall time. The goal is 60 a minute on this machine.
Figures, never assertions; the machine is shared, so the load average is
reported beside each figure.
"""

import os
import shutil
import tempfile

import numpy as np

from .games import shipped

__all__ = ['experiment_throughput', 'bench_experiments', 'GOAL_PER_MINUTE']

GOAL_PER_MINUTE = 60.0


def experiment_throughput(runs=8, jobs=2, stages=60, game_file=None, compose=None):
    """Recorded runs per minute of an experiment grid; a dict of figures.

    Parameters
    ----------
    runs : int
        Cells in the grid (p1's horizon 1..runs against p2 at 8).
    jobs : int
        Runs at once.
    stages : int
    game_file : str, optional
        Default: the shipped paper example.
    compose : bool, optional
        Passed to the runs when the launcher has the option (all nodes of a run in one process).

    Returns
    -------
    dict
        ``runs_per_minute``, ``seconds``, ``ok`` (runs that completed cleanly),
        ``wall_s`` (per run, mean), ``jobs``, ``runs``.
    """
    from ..experiment import parse_spec, run_experiment
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-exp-')
    try:
        data = {'game': game_file or shipped('paper_example.yaml'), 'stages': stages,
                'horizons': {'p1': list(range(1, runs + 1)), 'p2': [8]}, 'output': os.path.join(tmp, 'out')}
        if compose is not None:
            data['compose'] = compose
        spec = parse_spec(data, base=tmp)
        res = run_experiment(spec, jobs=jobs)
        walls = [r['wall_s'] for r in res.rows]
        return {'runs_per_minute': res.runs_per_minute, 'seconds': res.seconds, 'runs': res.ran,
                'ok': sum(bool(r['ok']) for r in res.rows), 'wall_s': float(np.mean(walls)), 'jobs': jobs,
                'errors': [e for r in res.rows for e in (r.get('errors') or [])][:3]}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_experiments(rows, runs=8, jobs=(1, 2), stages=60):
    """Section 8: recorded ``stages``-stage N = 2 runs per minute, at each of ``jobs`` runs at once.

    ``ours_us`` is the wall time per finished run (60e6 / runs per minute),
    ``reference_us`` that of the goal (60 a minute: 1 s), ``ratio`` their
    quotient (below 1: the goal is met).
    """
    for j in jobs:
        fig = experiment_throughput(runs=runs, jobs=j, stages=stages)
        rpm = fig['runs_per_minute'] or np.nan
        load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else np.nan
        rows.append(dict(section='8 experiment throughput', case=f'N=2 {stages} stages recorded, jobs={j}',
                         ours_us=60e6 / rpm, reference_us=60e6 / GOAL_PER_MINUTE, ratio=GOAL_PER_MINUTE / rpm,
                         runs_per_minute=rpm, jobs=j, runs=fig['runs'], ok_runs=fig['ok'],
                         note=f'{rpm:.1f} recorded runs/min (goal {GOAL_PER_MINUTE:.0f}; {fig["ok"]} of {fig["runs"]} '
                              f'ok, {fig["wall_s"]:.2f} s wall per run, {j} at once on separate domains; load '
                              f'average {load:.1f})' + (f'; errors: {fig["errors"]}' if fig['errors'] else '')))

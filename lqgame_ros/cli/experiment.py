"""
``lqgame experiment SPEC.yaml``: a grid of recorded runs through the ROS runtime.

Registered by :func:`lqgame_ros.cli.build_parser` through ``EXTENSIONS``; the
engine is :mod:`lqgame_ros.experiment` (docs/experiments.md).
"""

import dataclasses
import os
import sys

from .util import EXIT_FAILURE, emit, fmt_cost

__all__ = ['add_commands', 'cmd_experiment']


class _Bar:
    """A tqdm bar over the cells, at a terminal only and never under ``--json``."""

    def __init__(self, args, desc):
        self.bar = None
        self.args, self.desc = args, desc

    def __call__(self, done, total, runs_per_minute=None):
        if self.bar is None:
            if getattr(self.args, 'json', False) or not (sys.stdout.isatty()
                                                         and sys.stderr.isatty()):
                return
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=total, initial=done, unit='cell', desc=self.desc, leave=False)
        self.bar.update(done - self.bar.n)
        if runs_per_minute is not None:
            self.bar.set_postfix_str(f'{runs_per_minute:.1f} runs/min')

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _num(value, fmt=None):
    if value is None:
        return '-'
    return format(float(value), fmt) if fmt else fmt_cost(float(value))


def _text(spec, res):
    names = spec.players
    head = (f'  {"cell":<40} {"outcome":<22}'
            + ''.join(f' {"J(" + n + ")":>12} {"J~(" + n + ")":>12}' for n in names)
            + f' {"epsilon":>10} {"wall s":>7}')
    lines = [f'{len(res.rows)} cells: {res.ran} run, {res.skipped} finished before (skipped); '
             f'results in {res.output}', head]
    for r in res.rows:
        costs = ''.join(f' {_num((r.get("costs") or {}).get(n)):>12}'
                        f' {_num((r.get("analytic_costs") or {}).get(n)):>12}' for n in names)
        lines.append(f'  {r["cell"]:<40} {str(r.get("outcome")):<22}{costs} '
                     f'{_num(r.get("epsilon"), ".3e"):>10} {float(r.get("wall_s") or 0):7.2f}')
        for fault in r.get('fault_ranges') or []:
            lines.append(f'    {fault}')
    lines += _cell_lines(names, res.cells or [])
    if res.runs_per_minute is not None:
        where = (f'{res.workers} workers of {res.scheduler}' if res.scheduler
                 else f'{res.jobs} at once')
        lines.append(f'{res.runs_per_minute:.1f} recorded runs per minute ({where})')
    if res.heatmap:
        lines.append(f'heatmap: {res.heatmap}')
    return '\n'.join(lines)


def _cell_lines(names, cells):
    """Statistics over seeds, for cells of more than one run."""
    many = [c for c in cells if c.get('runs', 0) > 1]
    if not many:
        return []
    out = ['over seeds (mean, standard deviation, 95% interval; closed form, inside):']
    for c in many:
        where = ' '.join(f'{n}={c["horizons"].get(n)}' for n in names)
        for n in names:
            low, high = (c['ci95'].get(n) or [None, None])
            inside = (c.get('expected_in_ci') or {}).get(n)
            out.append(f'  {where} n={c["runs"]} J({n}) {_num(c["mean_cost"].get(n))} '
                       f'sd {_num(c["std_cost"].get(n))} [{_num(low)}, {_num(high)}]; '
                       f'{_num((c.get("expected_cost") or {}).get(n))}'
                       + ('' if inside is None else (' inside' if inside else ' OUTSIDE')))
    return out


def _heatmap(spec, res):
    """Write the heatmap (two-player grids); the result with its path, or a note why not."""
    from ..experiment import write_heatmap
    try:
        path = write_heatmap(spec, res.rows)
    except ImportError as err:
        if err.name != 'matplotlib':
            raise
        print(f'lqgame experiment: no heatmap ({err})', file=sys.stderr)
        return res
    return dataclasses.replace(res, heatmap=path)


def cmd_experiment(args):
    from ..experiment import (ExperimentInterrupted, SpecError, check_jobs, load_spec,
                              run_experiment)
    from ..experiment.cluster import SchedulerLost
    spec = load_spec(args.spec)
    if args.output:
        spec = dataclasses.replace(spec, output=os.path.abspath(args.output))
    if args.jobs is not None:
        check_jobs('--jobs', args.jobs)
    if os.path.exists(spec.output) and not os.path.isdir(spec.output):
        raise SpecError('output', f'{spec.output} is a file, not a directory',
                        'choose a directory')
    bar = _Bar(args, os.path.basename(args.spec))
    try:
        res = run_experiment(spec, jobs=args.jobs, progress=bar, rerun=args.rerun,
                             scheduler=args.scheduler)
    except ExperimentInterrupted as err:
        bar.close()
        print(f'lqgame experiment: interrupted: {err}', file=sys.stderr)
        return 130
    except SchedulerLost as err:
        bar.close()
        print(f'lqgame experiment: {err}: {err.finished} of {err.total} cells finished, results '
              f'in {spec.output}; the same command resumes', file=sys.stderr)
        return EXIT_FAILURE
    finally:
        bar.close()
    res = _heatmap(spec, res)
    emit(args, res.payload(), lambda: _text(spec, res))
    for r in res.rows:
        if r.get('fault') is None and not r.get('ok'):
            why = '; '.join(r.get('errors') or []) or f'outcome {r.get("outcome")}'
            print(f'lqgame experiment: cell {r["cell"]} did not complete cleanly: {why}'
                  + (f' (node logs in {r["logs"]})' if r.get('logs') else ''), file=sys.stderr)
        elif r.get('fault') is not None and r.get('fault_injected_at') is None:
            print(f'lqgame experiment: cell {r["cell"]}: the fault was not injected: '
                  + '; '.join(r.get('errors') or []), file=sys.stderr)
    return 0 if res.ok else EXIT_FAILURE


def add_commands(sub, command, game_arg):
    """Register ``lqgame experiment``."""
    p = command('experiment', cmd_experiment,
                'a grid of recorded runs through the ROS runtime (horizons, seeds, noise, '
                'policies, faults): results.csv, results.json, a (T^1, T^2) heatmap',
                'lqgame experiment grid.yaml --jobs 2')
    p.add_argument('spec', metavar='SPEC', help='experiment spec (YAML; see docs/experiments.md)')
    p.add_argument('--jobs', '-j', type=int, help='runs at once, each on its own ROS domain '
                                                  "(default: the spec's jobs, else 2)")
    p.add_argument('--output', '-o', metavar='DIR',
                   help="results directory (default: the spec's output)")
    p.add_argument('--rerun', action='store_true', help='run every cell again, finished or not')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help="run the cells on a Dask cluster: its scheduler's address "
                        "(tls://HOST:PORT, tcp://HOST:PORT), or local:J for J in-process workers "
                        "(default: the spec's scheduler, else the local runner)")

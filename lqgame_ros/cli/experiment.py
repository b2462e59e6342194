"""``lqgame experiment SPEC.yaml``: a grid of recorded runs through the ROS runtime.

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

    def __call__(self, done, total):
        if self.bar is None:
            if getattr(self.args, 'json', False) or not (sys.stdout.isatty() and sys.stderr.isatty()):
                return
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=total, initial=done, unit='run', desc=self.desc, leave=False)
            return
        self.bar.update(done - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _text(spec, res):
    names = spec.players
    head = (f'  {"cell":<40} {"outcome":<22}' + ''.join(f' {"J(" + n + ")":>12} {"J~(" + n + ")":>12}' for n in names)
            + f' {"epsilon":>10} {"wall s":>7}')
    lines = [f'{len(res.rows)} cells: {res.ran} run, {res.skipped} finished before (skipped); results in {res.output}',
             head]
    for r in res.rows:
        cells = ''
        for n in names:
            c, a = (r.get('costs') or {}).get(n), (r.get('analytic_costs') or {}).get(n)
            cells += f' {"-" if c is None else fmt_cost(float(c)):>12} {"-" if a is None else fmt_cost(float(a)):>12}'
        eps = r.get('epsilon')
        lines.append(f'  {r["cell"]:<40} {str(r.get("outcome")):<22}{cells} '
                     f'{"-" if eps is None else format(float(eps), ".3e"):>10} {float(r.get("wall_s") or 0):7.2f}')
    if res.runs_per_minute is not None:
        lines.append(f'{res.runs_per_minute:.1f} recorded runs per minute ({res.jobs} at once)')
    if res.heatmap:
        lines.append(f'heatmap: {res.heatmap}')
    return '\n'.join(lines)


def cmd_experiment(args):
    from ..experiment import SpecError, _check_jobs, load_spec, run_experiment
    spec = load_spec(args.spec)
    if args.output:
        spec = dataclasses.replace(spec, output=os.path.abspath(args.output))
    if args.jobs is not None:
        _check_jobs('--jobs', args.jobs)
    if os.path.exists(spec.output) and not os.path.isdir(spec.output):
        raise SpecError('output', f'{spec.output} is a file, not a directory', 'choose a directory')
    bar = _Bar(args, os.path.basename(args.spec))
    try:
        res = run_experiment(spec, jobs=args.jobs, progress=bar, rerun=args.rerun)
    finally:
        bar.close()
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
                'a grid of recorded runs through the ROS runtime (horizons, seeds, noise, policies, faults): '
                'results.csv, results.json, a (T^1, T^2) heatmap', 'lqgame experiment grid.yaml --jobs 2')
    p.add_argument('spec', metavar='SPEC', help='experiment spec (YAML; see docs/experiments.md)')
    p.add_argument('--jobs', '-j', type=int, help='runs at once, each on its own ROS domain '
                                                  "(default: the spec's jobs, else 2)")
    p.add_argument('--output', '-o', metavar='DIR', help="results directory (default: the spec's output)")
    p.add_argument('--rerun', action='store_true', help='run every cell again, finished or not')

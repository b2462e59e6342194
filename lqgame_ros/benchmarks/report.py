"""The benchmark report: run the sections, print and write ``results.md`` / ``results.json``."""

import argparse
import datetime
import json
import os

import numpy as np

from ..machine import cpu, load_average
from . import analysis, core, experiments, live, protocol, ros, startup

__all__ = ['main', 'SECTIONS']


def _markdown(rows, meta):
    load = meta.get('load_average')
    out = [f'Benchmarks, {meta["date"]}, {meta["cpu"]}, numpy {meta["numpy"]}'
           + (f', load average at the end {load[0]:.1f}' if load else '')
           + (' (--quick)' if meta.get('quick') else ''),
           '',
           '| section | case | ours (us) | reference (us) | ratio | note |',
           '|---|---|---:|---:|---:|---|']
    for r in rows:
        out.append(f'| {r["section"]} | {r["case"]} | {r["ours_us"]:.1f} | '
                   f'{r["reference_us"]:.1f} | '
                   f'{r["ratio"]:.2f} | {r["note"]} |')
    return '\n'.join(out) + '\n'


SECTIONS = ('recursion', 'scaling', 'sweep', 'nnash', 'protocol', 'latency', 'lockstep',
            'recorder', 'players',
            'startup', 'experiments', 'horizons', 'gapsweep', 'live')


def main(argv=None):
    from . import __doc__ as doc
    parser = argparse.ArgumentParser(prog='python -m lqgame_ros.benchmarks', description=doc,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', default='bench', help='output directory (default bench/)')
    parser.add_argument('--quick', action='store_true',
                        help='small sizes: scaling grid, fewer stages and round trips, '
                             '10,000-stage recorder run')
    parser.add_argument('--only', nargs='*', choices=SECTIONS,
                        help='sections: ' + ' '.join(SECTIONS) + ' (default: all)')
    args = parser.parse_args(argv)
    sections = {'recursion': core.bench_recursion, 'scaling': core.bench_scaling,
                'sweep': core.bench_sweep,
                'nnash': core.bench_nnash, 'protocol': protocol.bench_protocol,
                'latency': ros.bench_latency,
                'lockstep': ros.bench_lockstep, 'recorder': ros.bench_recorder,
                'players': ros.bench_players,
                'startup': lambda rows, **kw: rows.extend(startup.startup_rows(**kw)),
                'experiments': experiments.bench_experiments,
                'horizons': analysis.bench_horizons, 'gapsweep': analysis.bench_gap_sweep,
                'live': live.bench_live}
    quick = {'scaling': dict(ns=(3, 30, 100), Ns=(2, 8), ms=(1,)),
             'latency': dict(count=500),
             'lockstep': dict(stages=1500, roundtrips=2000, repeat=1),
             'recorder': dict(stages=10000, burst_stages=5000),
             'players': dict(players=(2, 4, 8), stages=600, roundtrips=2000, composed=(2, 4),
                             authenticated=(2,)),
             'protocol': dict(number=2000),
             'startup': dict(repeat_help=5, repeat_run=1),
             'experiments': dict(runs=4, jobs=(2,), reuse=(False, True), composed=(2,),
                                 cluster_runs=4),
             'horizons': dict(repeat=1), 'gapsweep': dict(repeat=1),
             'live': dict(stages=1000, repeat=1)}
    rows = []
    for name, fn in sections.items():
        if args.only and name not in args.only:
            continue
        start = len(rows)
        try:
            fn(rows, **(quick.get(name, {}) if args.quick else {}))
        # one failed section must not lose the others' figures
        except Exception as err:  # noqa: BLE001
            rows.append(dict(section=name, case='failed', ours_us=np.nan, reference_us=np.nan,
                             ratio=np.nan,
                             note=f'{type(err).__name__}: {err}'[:300]))
        for r in rows[start:]:
            print(f'{r["section"]:<45} {r["case"]:<36} ours {r["ours_us"]:10.1f} us  ratio '
                  f'{r["ratio"]:6.2f}',
                  flush=True)
    meta = {'date': datetime.date.today().isoformat(), 'cpu': cpu(), 'numpy': np.__version__,
            'quick': bool(args.quick), 'load_average': load_average(),
            'note': 'ROS figures: every node its own process (section 8: also composed, one '
                    'container) on this '
                    'machine, shared with other work'}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, 'results.json'), 'w') as fh:
        json.dump({'meta': meta, 'rows': rows}, fh, indent=2, default=float)
    md = _markdown(rows, meta)
    with open(os.path.join(args.out, 'results.md'), 'w') as fh:
        fh.write(md)
    print(md)
    return 0

"""
Figures of this checkout beside those of an earlier commit, alternately in one run (git needed).

``python -m lqgame_ros.benchmarks.compare --base REV`` exports commit ``REV`` of the checkout's
git repository (``git archive``, nothing in the repository changes), then measures each case
on that tree and on this checkout by turns, every measurement a fresh interpreter with its
tree first on ``PYTHONPATH``, the order swapped each round: the recursion per stage
(section 1), composed lockstep (section 8's composed recorded runs), the recorder flat out
(section 7) and ``lqgame --help`` (section 10). It prints a markdown table (the median of
each side, their ratio, every figure and the load average) and, with ``--out FILE``, appends
it to ``FILE``. Not part of ``make bench``: a clean clone without history has no base to
export.
"""

import argparse
import datetime
import io
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tarfile
import tempfile

from ..machine import cpu, load_average

__all__ = ['CASES', 'compare', 'main']

ROOT = Path(__file__).resolve().parents[2]

# What one measurement runs in a tree, with that tree's modules (names of the earliest
# commit compared kept working): prints ``FIGURES {json}``, name -> (value, unit, better).
DRIVER = r'''
import json, sys
case, arg = sys.argv[1], json.loads(sys.argv[2])
out = {}
if case == 'recursion':
    from lqgame_ros.benchmarks import bench_recursion
    rows = []
    bench_recursion(rows)
    for r in rows:
        out['recursion per stage, ' + r['case']] = (r['ours_us'], 'us', 'lower')
elif case == 'composed':
    import os, tempfile
    try:
        from lqgame_ros.benchmarks.runs import lockstep, scaling_game
    except ImportError:
        from lqgame_ros.benchmarks.ros import lockstep, scaling_game
    from lqgame_ros.runtime.common import default_executor
    with tempfile.TemporaryDirectory() as tmp:
        for N in arg['players']:
            game = scaling_game(os.path.join(tmp, f'players{N}.yaml'), N)
            res = lockstep(game, arg['stages'], record=True, executor=default_executor(),
                           compose=True)
            out[f'composed lockstep N={N} recorded'] = (res['stages_per_second'],
                                                        'stages/s', 'higher')
elif case == 'recorder':
    from lqgame_ros.benchmarks.ros import recorder_throughput
    from lqgame_ros.runtime.common import default_executor
    res = recorder_throughput(arg['stages'], executor=default_executor())
    out['recorder flat out'] = (res['recorded_per_second'], 'msgs/s', 'higher')
elif case == 'help':
    from lqgame_ros.benchmarks import startup
    res = startup.help_start(repeat=arg['repeat'])
    out['lqgame --help'] = (res['help_s'] * 1e3, 'ms', 'lower')
    out['python -c pass'] = (res['bare_s'] * 1e3, 'ms', 'lower')
    out['lqgame --help / python -c pass'] = (res['help_s'] / res['bare_s'], 'ratio', 'lower')
print('FIGURES ' + json.dumps(out))
'''

CASES = {
    'recursion': {},
    'composed': {'players': [2, 4], 'stages': 20000},
    'recorder': {'stages': 20000},
    'help': {'repeat': 9},
}


def export(rev, dest):
    """Write commit ``rev`` of the checkout's repository into ``dest``; return its short name."""
    short = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', rev], check=True,
                           capture_output=True, text=True).stdout.strip()
    data = subprocess.run(['git', '-C', str(ROOT), 'archive', '--format=tar', rev], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        if hasattr(tarfile, 'data_filter'):   # Python 3.11.4 and later
            tar.extractall(dest, filter='data')
        else:   # the repository's own commit: no member leaves dest
            tar.extractall(dest)  # noqa: S202
    return short


def measure(tree, case, arg, timeout=900.0):
    """Run one case in a fresh interpreter on ``tree``; return its figures."""
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1',
               NUMBA_CACHE_DIR=str(Path(tree) / '.cache' / 'numba'), PYTHONDONTWRITEBYTECODE='')
    proc = subprocess.run([sys.executable, '-c', DRIVER, case, json.dumps(arg)], cwd=tree,
                          env=env, capture_output=True, text=True, timeout=timeout)
    line = next((s for s in reversed(proc.stdout.splitlines()) if s.startswith('FIGURES ')),
                None)
    if proc.returncode != 0 or line is None:
        raise RuntimeError(f'{case} on {tree} exited {proc.returncode}: {proc.stderr[-1500:]}')
    return json.loads(line[len('FIGURES '):])


def compare(base_tree, cases, rounds, log=print):
    """
    Measure ``cases`` on ``base_tree`` and on this checkout by turns, ``rounds`` times.

    Returns ``{figure: {'unit', 'better', 'base': [...], 'now': [...]}}`` and the load
    averages seen (one per measurement, the 1-minute figure before it).
    """
    sides = {'base': Path(base_tree), 'now': ROOT}
    for tree in sides.values():   # both sides start from bytecode
        subprocess.run([sys.executable, '-m', 'compileall', '-q', str(tree / 'lqgame_ros')],
                       check=True, env=dict(os.environ, PYTHONDONTWRITEBYTECODE=''))
    figures, loads = {}, []
    for r in range(rounds):
        for case in cases:
            order = ('base', 'now') if r % 2 == 0 else ('now', 'base')
            for side in order:
                loads.append((load_average() or [float('nan')])[0])
                for name, (value, unit, better) in measure(sides[side], case,
                                                           CASES[case]).items():
                    fig = figures.setdefault(name, {'unit': unit, 'better': better,
                                                    'base': [], 'now': []})
                    fig[side].append(value)
                    log(f'round {r + 1} {side:<4} {name:<40} {value:10.1f} {unit} '
                        f'(load {loads[-1]:.1f})')
    return figures, loads


def markdown(figures, loads, base_name, now_name):
    """Return the comparison as a markdown block (a title line and a table)."""
    lines = [f'Comparison run, {datetime.date.today().isoformat()}, {cpu()}: commit {base_name} '
             f'(before) and {now_name} (now) measured by turns in one run, a fresh interpreter '
             f'each (`python -m lqgame_ros.benchmarks.compare`); 1-minute load average '
             f'{min(loads):.1f}-{max(loads):.1f} before the measurements', '',
             '| figure | before (median) | now (median) | now / before | before, every run '
             '| now, every run |', '|---|---:|---:|---:|---|---|']
    for name, fig in figures.items():
        base, now = statistics.median(fig['base']), statistics.median(fig['now'])
        digits = 2 if fig['unit'] == 'ratio' else 1
        lines.append(f'| {name} ({fig["unit"]}, {fig["better"]} is better) | {base:.{digits}f} | '
                     f'{now:.{digits}f} | {now / base:.2f} | '
                     + ', '.join(f'{v:.{digits}f}' for v in fig['base']) + ' | '
                     + ', '.join(f'{v:.{digits}f}' for v in fig['now']) + ' |')
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Compare this checkout with ``--base``; print the table, append it to ``--out``."""
    parser = argparse.ArgumentParser(prog='python -m lqgame_ros.benchmarks.compare',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--base', required=True, help='the earlier commit (any git revision)')
    parser.add_argument('--rounds', type=int, default=3, help='turns of each side (default 3)')
    parser.add_argument('--only', nargs='*', choices=list(CASES), default=list(CASES),
                        help='cases (default: all)')
    parser.add_argument('--out', help='append the table to this file (e.g. bench/results.md)')
    args = parser.parse_args(argv)
    now = subprocess.run(['git', '-C', str(ROOT), 'describe', '--always', '--dirty'],
                         capture_output=True, text=True).stdout.strip() or 'this checkout'
    with tempfile.TemporaryDirectory(prefix='lqgame-base-') as tmp:
        base_name = export(args.base, tmp)
        figures, loads = compare(tmp, args.only, args.rounds)
    block = markdown(figures, loads, base_name, now)
    print(block)
    if args.out:
        with open(args.out, 'a', encoding='utf-8') as fh:
            fh.write('\n' + block)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

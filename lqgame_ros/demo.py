"""
``python -m lqgame_ros.demo`` (``make demo``): the paper's example as a distributed ROS 2 run.

Players p1 and p2 use the heterogeneous horizons T^1 = 3 and T^2 = 8; the
plant, both players and the recorder are separate processes. The recording
(``runs/demo-<timestamp>``, or ``--record DIR``) is then evaluated from the
bag alone, and its costs printed next to the analytic closed-loop costs of
these horizons and the limiting-FNE costs J^i of the paper (38.78, 17.05).
"""

import argparse
import os
import sys
import time

from .cli.util import fmt_cost

PAPER_J = {'p1': 38.784, 'p2': 17.050}  # paper, Section 4 (x1 rounded to 3 decimals)


def _game_file():
    from .resources import config_path
    path = config_path('paper_example.yaml')
    if path is None:
        raise SystemExit('lqgame demo: paper_example.yaml not found in the package\'s config '
                         'directories; '
                         'reinstall lqgame_ros')
    return str(path)


def main(argv=None):
    parser = argparse.ArgumentParser(prog='python -m lqgame_ros.demo',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--stages', type=int, default=60)
    parser.add_argument('--horizon', action='append', metavar='NAME=T', help='default p1=3 p2=8')
    parser.add_argument('--record', help='recording directory (default runs/demo-<timestamp>)')
    args = parser.parse_args(argv)

    from .cli.util import parse_horizon_options
    from .core.errors import InputError, SolverError
    from .launcher import RunInterrupted, run
    from .protocol.evaluate import evaluate

    horizons = {'p1': 3, 'p2': 8}
    horizons.update(parse_horizon_options(args.horizon))
    record = args.record or os.path.join('runs', time.strftime('demo-%Y%m%d-%H%M%S'))
    game = _game_file()
    print(f'paper example ({game}): {args.stages} stages, horizons '
          + ', '.join(f'{n}={T}' for n, T in horizons.items()) + f'; recording to {record}',
          flush=True)
    try:
        res = run(game, args.stages, horizons=horizons, record=record, progress=True)
    except InputError as err:
        print(f'lqgame demo: error: {err}', file=sys.stderr)
        return 2
    except SolverError as err:
        print(f'lqgame demo: numerical failure: {err}', file=sys.stderr)
        return 1
    except RunInterrupted as stop:
        print(f'lqgame demo: interrupted: {stop.result.summary()}', file=sys.stderr)
        return stop.result.returncode
    print(f'{res.stages} stages in separate processes ('
          + ', '.join(f'{n} pid {p}' for n, p in res.nodes.items())
          + f'), {res.stages_per_second:.0f} stages/s')
    if not res.ok:
        for f in res.faults:
            print(f'lqgame demo: fault: {f}', file=sys.stderr)
        for e in res.errors:
            print(f'lqgame demo: error: {e}', file=sys.stderr)
        return res.returncode or 1
    ev = evaluate(record)  # from the recording alone
    print(f'\nevaluated from the recording {record} ({ev.stages} stages):')
    print(f'  {"player":<7}{"T":>4}  {"recorded cost":>14}  {"closed loop (inf)":>18}  '
          f'{"limiting FNE J":>15}'
          f'  {"paper J":>8}')
    for name in ev.game.names:
        T = ev.horizons[name]
        print(f'  {name:<7}{str(T):>4}  {fmt_cost(ev.costs[name]):>14}  '
              f'{fmt_cost(ev.analytic_costs[name]):>18}'
              f'  {fmt_cost(ev.limit_costs[name]):>15}  {PAPER_J.get(name, float("nan")):>8.3f}')
    print('\nrecorded cost: the discounted cost realised over the stages played; closed loop: the '
          'same strategy\n'
          'over the infinite horizon (exact); limiting FNE: every player at T = inf (the paper\'s '
          'J^i).')
    print(f'replay it with: lqgame replay {record}   evaluate it with: lqgame evaluate {record}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

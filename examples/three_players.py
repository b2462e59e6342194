"""
Three players with their own horizons: who gains when one player looks further ahead.

``config/three_players.yaml`` has N = 3 players, p1 with two inputs, three
discounts, and a time-varying reference for p3 (a ramp held at its last value
from stage 5). Each player i privately picks its horizon T^i (the game file's
defaults are 6, 10, 4).

What it shows:

1. with the numerical core only (``FiniteHorizonStrategy`` +
   ``closed_loop_costs``): one player at a time lengthens its horizon while the
   others keep theirs, and every player's exact infinite-horizon closed-loop
   cost is printed. Looking further ahead is not always better for the player
   itself, and it moves the other players' costs too;
2. the same game played by ROS 2 processes (plant, three player processes, a
   recorder) at heterogeneous horizons, and the recording compared with the
   core: every recorded control against ``K^i x_t + L^i(t)`` at the recorded
   state, the recorded costs against the core's S-stage simulation.

Run it::

    .venv/bin/python examples/three_players.py
    .venv/bin/python examples/three_players.py --horizon p3=16 --stages 40 --out runs/three
"""

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, simulate
from lqgame_ros.gamefile import load_game
from lqgame_ros.protocol.recording import read_recording
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import run

GAME_FILE = Path(__file__).resolve().parents[1] / 'config' / 'three_players.yaml'


def horizon_text(T):
    return 'inf' if T == math.inf else str(T)


def one_player_looks_further(game):
    """Part 1: vary one player's horizon, the others fixed at the game file's."""
    base = dict(zip(game.names, game.horizons))
    print(f'1. {game.name}: default horizons ' + ', '.join(f'{n}={T}' for n, T in base.items())
          + '; closed-loop costs J~ (exact, infinite horizon)')
    ref = closed_loop_costs(game, FiniteHorizonStrategy(game, base))
    for looker in game.names:
        print(
            f'\n  {looker} changes its horizon, the others keep theirs  '
            f'(* = {looker}\'s own cost)')
        print('   T^' + f'{looker:<4}'
              + ''.join(f'  {"J~(" + n + ")":>10} {"change":>9}' for n in game.names))
        for T in (1, 2, 4, 8, 16, math.inf):
            horizons = dict(base, **{looker: T})
            # one backward recursion of length max T^i serves all players; 'inf' = limiting FNE
            # gain
            cost = closed_loop_costs(game, FiniteHorizonStrategy(game, horizons))
            cells = ''.join(f'  {c:10.6f}{"*" if n == looker else " "}{c - r:+9.5f}'
                            for n, c, r in zip(game.names, cost, ref))
            print(f'  {horizon_text(T):>6}{cells}')
    print('\n  change: relative to the default horizons. Each player solves only its own '
          'auxiliary game, so a\n'
          '  longer horizon is a better model of the others, not a guaranteed lower cost for '
          'itself.')


def ros_run(game, horizons, stages, out):
    """Part 2: the distributed run, compared with the core."""
    print(f'\n2. ROS 2 run: {stages} stages, horizons '
          + ', '.join(f'{n}={horizon_text(T)}' for n, T in horizons.items())
          + f', recording to {out}')
    res = run(GAME_FILE, stages, horizons=horizons, record=out, timeout=120)
    print('  nodes: ' + ', '.join(f'{n} pid {p}' for n, p in res.nodes.items()))
    if not res.ok:
        print(f'  run failed: {res.outcome} {res.faults} {res.errors} (logs {res.logs})',
              file=sys.stderr)
        return 1

    gh = game.with_horizons(horizons)
    strat = FiniteHorizonStrategy(gh)
    # every recorded control against the core's control at the recorded state
    rec = read_recording(out)            # the run's checked messages: stage -> recorded values
    worst_u = 0.0
    for ps in strat.players:              # PlayerStrategy: u^i_t = K x_t + offset(t)
        for t, copies in rec.controls[ps.name].items():
            want = ps.control(rec.states[t][0], t)
            worst_u = max(worst_u, max(float(np.max(np.abs(u - want))) for u in copies))
    ev = evaluate(out)
    core = simulate(gh, strat, ev.stages).cost
    analytic = closed_loop_costs(gh, strat)
    print(
        f'  max |u recorded - u core| over {ev.stages} stages and {game.N} players: {worst_u:.1e}')
    print(
        f'  {"player":6} {"T":>4}  {"recorded":>12}  {"core, S stages":>14}  '
        f'{"closed loop (inf)":>17}')
    worst_c = 0.0
    for i, name in enumerate(game.names):
        worst_c = max(worst_c, abs(ev.costs[name] - core[i]) / max(1.0, abs(core[i])))
        print(f'  {name:6} {horizon_text(ev.horizons[name]):>4}  {ev.costs[name]:12.9f}  '
              f'{core[i]:14.9f}  '
              f'{analytic[i]:17.6f}')
    print(f'  recorded vs core: max relative difference {worst_c:.1e}')
    return 0 if worst_u < 1e-9 and worst_c < 1e-9 else 1


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--horizon', action='append', default=[], metavar='NAME=T',
                        help='override a player horizon for the ROS run (int or inf; repeatable)')
    parser.add_argument('--stages', type=int, default=30)
    parser.add_argument('--out', type=Path,
                        help='recording directory (default: a new temp dir, kept)')
    args = parser.parse_args(argv)

    game = load_game(GAME_FILE)
    one_player_looks_further(game)
    overrides = dict(item.split('=', 1) for item in args.horizon)
    # validates names and values
    horizons = dict(zip(game.names, game.with_horizons(overrides).horizons))
    out = args.out or Path(tempfile.mkdtemp(prefix='lqgame-three-'))
    code = ros_run(game, horizons, args.stages, out)
    print(f'\nrecording kept in {out}')
    return code


if __name__ == '__main__':
    sys.exit(main())

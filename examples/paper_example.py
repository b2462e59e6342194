"""
The paper's Section 4 example, end to end, through the Python API.

What it shows, in order:

1. the limiting feedback Nash equilibrium (K*, L*, J) of
   ``config/paper_example.yaml``, printed next to the paper's numbers;
2. a horizon sweep: the closed-loop cost of the finite-horizon strategy
   (every player at the same T) converging to the limiting FNE cost;
3. Theorem 1 on the zero-reference variant
   (``config/paper_example_zero_reference.yaml``): the gap |J~ - J| against
   the bound 1/2 |x1|^2 theta(epsilon);
4. the same game played by real ROS 2 processes (plant, one process per
   player, an MCAP recorder) with heterogeneous horizons T^1 = 3, T^2 = 8,
   via ``lqgame_ros.launcher.run``; the recording is then evaluated
   from the bag alone and compared with the numerical core.

Run it (from anywhere; the config files are found next to this script)::

    .venv/bin/python examples/paper_example.py                  # recording in a temp dir
    .venv/bin/python examples/paper_example.py --out runs/paper --stages 60 --plots figs

``--out DIR`` must not exist or be an empty directory. ``--plots DIR``
writes gains.png (the paper's Figure 1), costs.png (Figure 2 with the
Theorem 1 gap/bound panel) and run.png (the recorded run).
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from lqgame_ros.core import (FiniteHorizonStrategy, closed_loop_costs, limit_fne, simulate, sweep,
                             theorem1_bound)
from lqgame_ros.gamefile import load_game
from lqgame_ros.launcher import run
from lqgame_ros.protocol.evaluate import evaluate

CONFIG = Path(__file__).resolve().parents[1] / 'config'
GAME_FILE = CONFIG / 'paper_example.yaml'
ZERO_REF_FILE = CONFIG / 'paper_example_zero_reference.yaml'

# The paper's published numbers (Section 4; x1 is printed rounded to 3 decimals,
# so J agrees to about 3e-3).
PAPER = {'p1': {'K': [-0.527, 0.217, 0.075], 'L': 1.235, 'J': 38.784},
         'p2': {'K': [-0.160, -0.210, 0.306], 'L': -0.401, 'J': 17.050}}

RUN_HORIZONS = {'p1': 3, 'p2': 8}   # heterogeneous: each player picks its own T^i


def vec(v, digits=6):
    return '[' + ', '.join(f'{x:+.{digits}f}' for x in np.ravel(v)) + ']'


def limiting_fne(game):
    """1. The limiting FNE and the Assumption 1 diagnostics."""
    lim = limit_fne(game).require()       # raises ConvergenceError if Assumption 1 fails
    J = lim.costs()                       # J^i(x1) = 1/2 x1'P*x1 + S*'x1 + w* at the game's x0
    print(f'1. limiting FNE of {game.name} (converged after {lim.iterations} iterations, '
          f'||A + sum B K*||_2 = {lim.closed_loop_norm:.6f}, spectral radius '
          f'{lim.spectral_radius:.6f})')
    for i, name in enumerate(game.names):
        pl = lim.player(name)             # PlayerFNE: K (m_i, n), L (m_i,), P, S, w
        ref = PAPER[name]
        print(f'  {name}: K* = {vec(pl.K)}   paper {vec(ref["K"], 3)}')
        print(f'  {name}: L* = {vec(pl.L)}   paper {vec([ref["L"]], 3)}')
        print(f'  {name}: J  = {J[i]:.6f}   paper {ref["J"]:.3f}')
    return lim


def horizon_sweep(game, lim):
    """2. J~^i(T) with every player at horizon T: one backward recursion for all T."""
    horizons = [1, 2, 3, 5, 10, 20, 30, 50]
    sw = sweep(game, horizons, limit=lim)
    print('\n2. closed-loop cost of the finite-horizon strategy, all players at T '
          '(infinite-horizon game, exact)')
    print('     T' + ''.join(f'  {"J~(" + n + ")":>11}  {"|J~ - J|":>9}' for n in game.names))
    for T, cost in zip(sw.horizons, sw.cost):
        print(f'  {T:4d}'
              + ''.join(f'  {c:11.6f}  {abs(c - J):9.2e}' for c, J in zip(cost, sw.limit_cost)))
    print('   inf' + ''.join(f'  {J:11.6f}  {0:9.2e}' for J in sw.limit_cost))


def theorem1():
    """3. Theorem 1 (zero references): |J~^i - J^i| <= 1/2 |x1|^2 theta^i(epsilon)."""
    zgame = load_game(ZERO_REF_FILE)
    lim = limit_fne(zgame).require()
    print(f'\n3. Theorem 1 on {zgame.name} (all players at T)')
    for T in (3, 4, 6, 10, 14):
        tb = theorem1_bound(zgame, [T] * zgame.N, limit=lim)
        if not tb.condition:
            print(f'  T={T:2d}: epsilon = {tb.epsilon:.3e}, lambda + b*epsilon = '
                  f'{tb.lam + tb.b * tb.epsilon:.4f} >= 1: the theorem gives no bound')
            continue
        for i, name in enumerate(zgame.names):
            holds = 'holds' if tb.gap[i] <= tb.bound[i] else 'VIOLATED'
            print(f'  T={T:2d} {name}: epsilon = {tb.epsilon:.3e}  gap |J~ - J| = {tb.gap[i]:.3e} '
                  ' '
                  f'bound = {tb.bound[i]:.3e}  {holds}')
    return zgame


def ros_run(game, stages, out):
    """4. Play the game with one OS process per node, record it, evaluate the bag."""
    print(f'\n4. ROS 2 run: {stages} stages, horizons '
          + ', '.join(f'{n}={T}' for n, T in RUN_HORIZONS.items()) + f', recording to {out}')
    # run() leases a free ROS_DOMAIN_ID, uses LOCALHOST discovery, starts the
    # recorder, the players and the plant, waits for the plant and stops them all.
    res = run(GAME_FILE, stages, horizons=RUN_HORIZONS, record=out, timeout=120)
    print(f'  domain {res.domain_id}, {res.stages_per_second:.0f} stages/s, nodes: '
          + ', '.join(f'{n} pid {p}' for n, p in res.nodes.items()))
    if not res.ok:
        print(f'  run failed: outcome {res.outcome}, faults {res.faults}, errors {res.errors}, '
              f'logs {res.logs}',
              file=sys.stderr)
        return 1

    ev = evaluate(out)                    # from the recording alone: the game travels inside it
    gh = game.with_horizons(RUN_HORIZONS)
    strat = FiniteHorizonStrategy(gh)     # what each player node computes for itself
    core_S = simulate(gh, strat, ev.stages).cost     # the same S stages, in the core
    core_inf = closed_loop_costs(gh, strat)          # the whole infinite horizon
    print(f'  evaluated {ev.stages} recorded stages (outcome {ev.outcome}):')
    print(f'  {"player":6} {"T":>3}  {"recorded":>12}  {"core, S stages":>14}  {"rel. diff":>9}  '
          f'{"closed loop (inf)":>17}  {"limiting J":>10}')
    worst = 0.0
    for i, name in enumerate(game.names):
        rec, core = ev.costs[name], core_S[i]
        rel = abs(rec - core) / max(1.0, abs(core))
        worst = max(worst, rel)
        print(f'  {name:6} {ev.horizons[name]:>3}  {rec:12.9f}  {core:14.9f}  {rel:9.1e}  '
              f'{core_inf[i]:17.6f}  {ev.limit_costs[name]:10.6f}')
    print('  recorded: discounted cost over the stages played; closed loop: the same strategy '
          'over the '
          'infinite horizon')
    if worst > 1e-9 or res.costs != ev.costs:
        print(f'  MISMATCH between the recording and the core (rel. {worst:.1e})', file=sys.stderr)
        return 1
    return 0


def plots(game, zgame, record, out_dir):
    from lqgame_ros import plots as lp     # matplotlib is imported only here
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [lp.save(lp.plot_gains(game, range(1, 21)), out_dir / 'gains.png'),
               lp.save(lp.plot_costs(zgame, range(2, 31), gap=True), out_dir / 'costs.png'),
               lp.save(lp.plot_run(record), out_dir / 'run.png')]
    print('\nfigures: ' + ', '.join(written))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path,
                        help='recording directory (default: a new temp dir, kept)')
    parser.add_argument('--stages', type=int, default=60,
                        help='stages of the ROS run (default 60)')
    parser.add_argument('--plots', type=Path, metavar='DIR',
                        help='write gains/costs/run figures here')
    args = parser.parse_args(argv)

    game = load_game(GAME_FILE)
    lim = limiting_fne(game)
    horizon_sweep(game, lim)
    zgame = theorem1()
    out = args.out or Path(tempfile.mkdtemp(prefix='lqgame-paper-'))
    code = ros_run(game, args.stages, out)
    if code == 0 and args.plots:
        plots(game, zgame, out, args.plots)
    print(f'\nrecording kept in {out}: `lqgame evaluate {out}`, `lqgame replay {out}`, '
          'or open the .mcap inside in Foxglove')
    return code


if __name__ == '__main__':
    sys.exit(main())

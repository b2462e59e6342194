"""
``lqgame gap``: how much each player could gain by deviating from a horizon profile.

Registered by :func:`lqgame_ros.cli.build_parser` through ``EXTENSIONS``; the
computation is :func:`lqgame_ros.core.gap.nash_gap` (docs/analysis.md).
"""

from .util import (emit, fmt_cost, load_beliefs, load_game_with_horizons, parse_belief_options,
                   warn)
from ..core.text import format_matrix as fmt_matrix, horizon_text, horizon_value

__all__ = ['add_commands', 'cmd_gap', 'gap_payload']


def gap_payload(game, res):
    """
    Return the JSON of ``lqgame gap``.

    ``players.<name>.{cost, best_response_cost, gap, best_response}``, ``epsilon``.
    """
    players = {}
    for pg in res.players:
        br = pg.best_response
        players[pg.name] = {
            'horizon': horizon_value(pg.horizon), 'cost': pg.cost,
            'best_response_cost': pg.best_response_cost,
            'gap': pg.gap,
            'best_response': {'K': br.K, 'L': br.L, 'from_stage': br.from_stage,
                              'transient': [{'stage': t + 1, 'K': br.K_transient[t],
                                             'L': br.L_transient[t]}
                                            for t in range(br.from_stage - 1)]},
        }
    return {'horizons': {pg.name: horizon_value(pg.horizon) for pg in res.players}, 'x0': res.x0,
            'players': players, 'epsilon': res.epsilon, 'worst': res.worst}


def _text(game, res):
    hz = ', '.join(f'{pg.name}={horizon_text(pg.horizon)}' for pg in res.players)
    width = max(6, max(len(n) for n in game.names))
    lines = [f'{game.name}: epsilon-Nash gap of the horizon profile {hz}',
             f'  {"player":<{width}}  {"T":>4}  {"J~ (profile)":>14}  {"best response":>14}  '
             f'{"gap":>10}']
    for pg in res.players:
        lines.append(f'  {pg.name:<{width}}  {horizon_text(pg.horizon):>4}  '
                     f'{fmt_cost(pg.cost):>14}  '
                     f'{fmt_cost(pg.best_response_cost):>14}  {pg.gap:>10.3e}')
    lines.append(
        f'  epsilon = {res.epsilon:.3e} ({res.worst}): no player lowers its cost by more by '
        'deviating alone')
    for pg in res.players:
        br = pg.best_response
        when = '' if br.from_stage == 1 else f' from stage {br.from_stage} (time-varying before)'
        lines.append(
            f'  best response of {pg.name}{when}: K = {fmt_matrix(br.K)}  L = {fmt_matrix(br.L)}')
    return '\n'.join(lines)


def cmd_gap(args):
    # numpy and scipy load when the command runs, not to build the parser
    from ..core.gap import nash_gap
    from ..core.analytic import profile_warnings
    game = load_game_with_horizons(args)
    warnings = profile_warnings(game)
    warn('gap', warnings)
    beliefs = load_beliefs(game, args.belief)
    if beliefs:
        return _cmd_gap_beliefs(args, game, beliefs)
    res = nash_gap(game)
    emit(args, dict(gap_payload(game, res), warnings=warnings), lambda: _text(game, res))
    return 0


def _cmd_gap_beliefs(args, game, beliefs):
    """
    Print the mixed profile's costs, matched costs, their difference and the gaps.

    ``lqgame gap --belief``.
    """
    from ..core.belief import mismatch
    mm = mismatch(game, beliefs)
    payload = gap_payload(game, mm.nash_gap)
    payload['beliefs'] = parse_belief_options(args.belief)
    for i, name in enumerate(game.names):
        payload['players'][name].update(matched_cost=mm.matched_cost[i],
                                        mismatch_cost=mm.mismatch_cost[i],
                                        belief=name in mm.believers)

    def text():
        width = max(6, max(len(n) for n in game.names))
        hz = ', '.join(f'{n}={horizon_text(T)}' for n, T in zip(game.names, mm.horizons))
        lines = [f'{game.name}: horizons {hz}, planned with private models ('
                 + ', '.join(f'{n} believes {payload["beliefs"][n]}' for n in mm.believers) + ')',
                 f'  {"player":<{width}}  {"cost":>14}  {"matched cost":>14}  {"mismatch":>12}'
                 f'  {"gap":>10}']
        for i, name in enumerate(game.names):
            lines.append(f'  {name:<{width}}  {fmt_cost(mm.cost[i]):>14}  '
                         f'{fmt_cost(mm.matched_cost[i]):>14}  '
                         f'{mm.mismatch_cost[i]:>+12.6f}  {mm.gap[i]:>10.3e}')
        lines.append('  cost: the profile played on the true game; matched: every player on the '
                     'true model; gap: best-response gain against the profile played')
        return '\n'.join(lines)
    emit(args, payload, text)
    return 0


def add_commands(sub, command, game_arg):
    """Register ``lqgame gap``."""
    p = command('gap', cmd_gap,
                "epsilon-Nash gap: each player's exact best response to the others' "
                'finite-horizon strategies and what it gains',
                'lqgame gap config/paper_example.yaml '
                '--horizon p1=3 --horizon p2=8')
    game_arg(p)
    p.add_argument('--horizon', action='append', metavar='NAME=T',
                   help="player horizon T^i, int or inf (repeatable; default: the game file's)")
    p.add_argument('--belief', action='append', metavar='NAME=FILE',
                   help='player NAME plans with the game FILE as its model (repeatable; same '
                        'players and dimensions, else exit 2 naming the field); the costs are '
                        'those on GAME, beside the matched costs')

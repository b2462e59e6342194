"""
``lqgame horizons``: the horizon-selection game (docs/analysis.md).

Registered by :func:`lqgame_ros.cli.build_parser` through ``EXTENSIONS``; the
computation is :func:`lqgame_ros.core.horizon_game.horizon_game`.
"""

from .util import emit, fmt_cost, load_game_args, parse_horizon_options, parse_range

__all__ = ['add_commands', 'cmd_horizons', 'horizons_payload', 'parse_price_options']


def parse_price_options(values, game):
    """
    Return ``{name: c}`` of the ``--compute-cost NAME=C`` options.

    Parameters
    ----------
    values : list of str or None
        The ``--compute-cost`` options.
    game : Game
        The game (its player names).

    Returns
    -------
    dict

    """
    from .errors import UsageError

    out = {}
    for item in values or ():
        name, sep, value = item.partition('=')
        if not sep or not name:
            raise UsageError(
                '--compute-cost',
                f'expected NAME=C, got {item!r}',
                'e.g. --compute-cost p1=0.01 (a price per stage of look-ahead)',
            )
        if name not in game.names:
            raise UsageError('--compute-cost', f'unknown player {name!r}', game.players_hint(name))
        try:
            c = float(value)
        except ValueError:
            c = float('nan')
        if not c >= 0.0 or c == float('inf'):
            raise UsageError(
                '--compute-cost',
                f'{name}: expected a finite number >= 0, got {value!r}',
                'e.g. --compute-cost p1=0.01',
            )
        out[name] = c
    return out


def _profile(hg, prof, value):
    from ..core.text import horizon_value

    return {n: horizon_value(value(a)) for n, a in zip(hg.names, prof)}


def horizons_payload(hg):
    """
    Return the JSON of ``lqgame horizons``.

    Keys ``actions``, ``compute_cost``, ``equilibria`` (list of
    ``{horizons, costs, payoffs}``), ``best_responses`` (player -> list of
    ``{others, horizon}``), ``dynamics`` (list of profiles),
    ``dynamics_end``, ``cycle`` and ``social_optimum``.
    """
    import itertools
    from ..core.text import horizon_value

    acts = hg.actions
    N = len(hg.names)

    def hz(prof):
        return _profile(hg, prof, lambda a: acts[a])

    def block(prof):
        return {
            'horizons': hz(prof),
            'costs': dict(zip(hg.names, hg.cost[prof].tolist())),
            'payoffs': dict(zip(hg.names, hg.payoff[prof].tolist())),
        }

    best = {}
    for i, name in enumerate(hg.names):
        others = [n for j, n in enumerate(hg.names) if j != i]
        rows = []
        for rest in itertools.product(range(len(acts)), repeat=N - 1):
            rows.append(
                {
                    'others': {n: horizon_value(acts[a]) for n, a in zip(others, rest)},
                    'horizon': horizon_value(acts[int(hg.best_response[i][rest])]),
                }
            )
        best[name] = rows
    social = block(hg.social_optimum)
    social['total'] = float(hg.payoff[hg.social_optimum].sum())
    return {
        'actions': [horizon_value(a) for a in acts],
        'compute_cost': dict(zip(hg.names, hg.compute_cost.tolist())),
        'equilibria': [block(e) for e in hg.equilibria],
        'best_responses': best,
        'dynamics': [hz(p) for p in hg.dynamics],
        'dynamics_end': hg.dynamics_end,
        'cycle': [hz(p) for p in hg.cycle],
        'social_optimum': social,
    }


def _text(game, hg):
    from ..core.text import horizon_text

    acts = hg.actions

    def hz(prof):
        return '(' + ', '.join(horizon_text(acts[a]) for a in prof) + ')'

    priced = any(hg.compute_cost)
    names = ', '.join(game.names)
    lines = [
        f'{game.name}: the horizon-selection game over T in {horizon_text(acts[0])}..'
        f'{horizon_text(acts[-1])}'
        + (
            ' (with the price '
            + ', '.join(f'{n}: {c:g}/stage' for n, c in zip(game.names, hg.compute_cost))
            + ')'
            if priced
            else ''
        )
    ]
    if game.N == 2:
        for i, name in enumerate(game.names):
            other = game.names[1 - i]
            br = ' '.join(
                f'{horizon_text(acts[a])}->{horizon_text(acts[int(hg.best_response[i][a])])}'
                for a in range(len(acts))
            )
            lines.append(f"  {name}'s best response to {other}'s T: {br}")
    else:
        lines.append('  best responses of every player to every profile of the others: --json')
    if hg.equilibria:
        lines.append(
            f'  pure Nash equilibria ({names}): ' + ', '.join(hz(e) for e in hg.equilibria)
        )
        for e in hg.equilibria[:5]:
            lines.append(
                f'    {hz(e)}: '
                + ', '.join(f'{n} {fmt_cost(v)}' for n, v in zip(game.names, hg.payoff[e]))
            )
    else:
        lines.append('  no pure Nash equilibrium in the range')
    path = ' -> '.join(hz(p) for p in hg.dynamics)
    end = (
        'ends at an equilibrium'
        if hg.dynamics_end == 'equilibrium'
        else 'cycles through ' + ' -> '.join(hz(p) for p in hg.cycle)
    )
    lines.append(f'  best-response dynamics: {path} ({end})')
    s = hg.social_optimum
    lines.append(
        f'  social optimum {hz(s)}: total {fmt_cost(float(hg.payoff[s].sum()))} ('
        + ', '.join(f'{n} {fmt_cost(v)}' for n, v in zip(game.names, hg.payoff[s]))
        + ')'
    )
    return '\n'.join(lines)


def cmd_horizons(args):
    """Run ``lqgame horizons``."""
    from ..core.horizon_game import horizon_game

    game = load_game_args(args)
    hs = parse_range(args.range, '--range')
    start = parse_horizon_options(args.horizon) if args.horizon else None
    prices = parse_price_options(args.compute_cost, game)
    hg = horizon_game(game, hs, with_inf=args.with_inf, compute_cost=prices, start=start)
    emit(args, horizons_payload(hg), lambda: _text(game, hg))
    return 0


def add_commands(sub, command, game_arg):
    """Register ``lqgame horizons``."""
    p = command(
        'horizons',
        cmd_horizons,
        'the horizon-selection game: best-response horizons, '
        'pure Nash equilibria, best-response dynamics, social optimum',
        'lqgame horizons config/paper_example.yaml --range 1:30 --horizon p1=3 ' '--horizon p2=8',
    )
    game_arg(p)
    p.add_argument(
        '--range',
        default='1:30',
        help='the horizons each player may pick, FIRST:LAST[:STEP] or a comma list '
        '(default 1:30)',
    )
    p.add_argument(
        '--with-inf', action='store_true', help='also inf (the limiting FNE gain) as an action'
    )
    p.add_argument(
        '--compute-cost',
        action='append',
        metavar='NAME=C',
        help="add C per stage of look-ahead to NAME's cost (repeatable)",
    )
    p.add_argument(
        '--horizon',
        action='append',
        metavar='NAME=T',
        help="start of the best-response dynamics (default: the game file's horizons)",
    )

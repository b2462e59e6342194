"""
``lqgame plot {gains,costs,gap,horizons,run}``.

The commands over the figures of :mod:`lqgame_ros.plots`.

Registering the commands imports neither numpy nor matplotlib; the figure
code loads when a plot command runs.
"""

import argparse
import math
from pathlib import Path

from ..core.errors import GameError
from .util import EXIT_FAILURE, CliError, emit, fmt_cost, load_game_args, parse_range

__all__ = ['add_commands']


def _figure(name, *args, **kwargs):
    """
    ``lqgame_ros.plots.<name>(*args)``.

    a figure and its summary, the module imported when a command runs.
    """
    from .. import plots
    try:
        return getattr(plots, name)(*args, **kwargs)
    except ImportError as err:
        if err.name != 'matplotlib':
            raise
        raise CliError(str(err), EXIT_FAILURE) from None


def _output(args, stem, kind):
    from ..plots import figure_format
    path = args.output or f'{stem or "plot"}_{kind}.png'
    figure_format(path, '--output')
    parent = Path(path).parent
    if not parent.is_dir():
        raise GameError('--output', f'directory {str(parent)!r} does not exist',
                        f'create it first (mkdir -p {parent})')
    return path


def _write(args, fig, path, summary, lines):
    from ..plots import save
    try:
        save(fig, path)
    except OSError as err:
        raise GameError('--output', f'cannot write {path!r}: {err.strerror or err}',
                        'check that its directory is writable, or choose another --output'
                        ) from None
    emit(args, {'output': path, **summary}, lambda: '\n'.join([f'wrote {path}'] + lines))
    return 0


def cmd_gains(args):
    game = load_game_args(args)
    hs = parse_range(args.horizons)
    path = _output(args, Path(args.game).stem, 'gains')
    fig, summary = _figure('gains_figure', game, hs)
    lines = [f'  {n}: |K_1({hs[-1]}) - K*|_2 = {d["K_error"]:.3e}' for n,
             d in summary['players'].items()
             if d['K_error'] is not None]
    return _write(args, fig, path, summary, lines)


def cmd_costs(args):
    from ..core.bound import with_caveat
    game = load_game_args(args)
    hs = parse_range(args.horizons)
    path = _output(args, Path(args.game).stem, 'costs')
    fig, summary = _figure('costs_figure', game, hs, gap=args.gap)
    caveat = summary.get('bound_caveat_last')

    def bound(d):
        b = d['bound_last']
        value = with_caveat(f'{b:.3e}' if math.isfinite(b) else 'none', caveat)
        return f', |J~ - J| = {d["gap_last"]:.3e}, bound = {value}'
    lines = [f'  {n}: J~({hs[-1]}) = {fmt_cost(d["cost_last"])}, J = {fmt_cost(d["limit_cost"])}'
             + (bound(d) if 'bound_last' in d else '')
             for n, d in summary['players'].items()]
    return _write(args, fig, path, summary, lines)


def cmd_gap(args):
    game = load_game_args(args)
    hs = parse_range(args.horizons)
    path = _output(args, Path(args.game).stem, 'gap')
    fig, summary = _figure('gap_figure', game, hs)
    lines = [f'  {n}: gap at T = {hs[-1]}: {d["gap_last"]:.3e}' for n,
             d in summary['players'].items()]
    return _write(args, fig, path, summary, lines)


def cmd_horizons(args):
    from ..core.game import parse_horizon
    game = load_game_args(args)
    hs = parse_range(args.range, '--range')
    if args.selection_game:
        return _horizon_game_plot(args, game, hs)
    others = None if args.others is None else parse_horizon(args.others, '--others')
    player = args.player or game.names[0]
    path = _output(args, Path(args.game).stem, f'horizons_{player}')
    fig, summary = _figure('horizons_figure', game, player, hs, others)
    lines = []
    if summary['best_horizon'] is not None:
        lines.append(f'  {summary["player"]}: lowest own cost {fmt_cost(summary["best_cost"])} '
                     f'at T = {summary["best_horizon"]} (range {hs[0]}..{hs[-1]})')
    return _write(args, fig, path, summary, lines)


def _horizon_game_plot(args, game, hs):
    """``lqgame plot horizons --game``: the horizon-selection game's payoffs and equilibria."""
    path = _output(args, Path(args.game).stem, 'horizon_game')
    fig, summary = _figure('horizon_game_figure', game, hs, with_inf=args.with_inf)
    eq = ', '.join('(' + ', '.join(e) + ')' for e in summary['equilibria']) or 'none'
    lines = [f'  pure Nash equilibria: {eq}',
             '  social optimum: (' + ', '.join(summary['social_optimum']) + ')']
    return _write(args, fig, path, summary, lines)


def parse_scale(text):
    """
    Return ``(what, factors)`` of ``--scale WHAT=FIRST:LAST:COUNT``.

    Parameters
    ----------
    text : str
        The option's value as typed.

    Returns
    -------
    (str, list of float)

    """
    hint = "e.g. --scale A=0.8:1.2:21, --scale B.p1=0.5:1.5:11 or --scale Q.p1=0.5:2:16"
    what, sep, rng = text.partition('=')
    parts = rng.split(':')
    try:
        if not sep or not what or len(parts) != 3:
            raise ValueError
        lo, hi, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise GameError('--scale', f'expected WHAT=FIRST:LAST:COUNT, got {text!r}', hint) from None
    if not (0 < lo <= hi and math.isfinite(hi)) or count < 1 or (count == 1 and lo != hi):
        raise GameError('--scale', f'need 0 < FIRST <= LAST and COUNT >= 1 (COUNT 1 only for '
                        f'FIRST = LAST), got {text!r}', hint)
    import numpy as np
    return what, np.linspace(lo, hi, count).tolist()


def cmd_mismatch(args):
    from .util import load_game_with_horizons
    game = load_game_with_horizons(args)
    what, factors = parse_scale(args.scale)
    from ..core.belief import scaled_model
    try:
        scaled_model(game, what, 1.0)
    except GameError as err:
        raise GameError('--scale', err.reason) from None
    player = args.player or game.names[-1]
    path = _output(args, Path(args.game).stem, f'mismatch_{player}')
    fig, summary = _figure('mismatch_figure', game, player, what, factors)
    lines = [f'  {n}: cost {fmt_cost(min(d["cost"]))}..{fmt_cost(max(d["cost"]))} over the range, '
             f'matched {fmt_cost(d["matched_cost"])}' for n, d in summary['players'].items()]
    return _write(args, fig, path, summary, lines)


def cmd_run(args):
    bag = Path(args.bag)
    path = _output(args, bag.resolve().name if bag.is_dir() else bag.stem, 'run')
    fig, summary = _figure('run_figure', args.bag, reference=args.reference)
    free = summary.get('reference', {}).get('players', {})
    lines = [f'  {n}: cost over {summary["stages"]} stages = {fmt_cost(d["cost"])}'
             + (f' (noise-free run: {fmt_cost(free[n]["cost"])})' if n in free else '')
             for n, d in summary['players'].items()]
    return _write(args, fig, path, summary, lines)


def _need_kind(args):
    raise GameError('plot', 'name a figure: gains, costs, gap, horizons, mismatch or run',
                    'e.g. lqgame plot gains config/paper_example.yaml')


def add_commands(sub, command, game_arg):
    """
    Register ``lqgame plot {gains,costs,gap,horizons,run}``.

    Called by :func:`lqgame_ros.cli.build_parser`.
    """
    p = command('plot', _need_kind,
                'figures as PNG, SVG or PDF: gains, costs, gap, horizons, mismatch, run',
                'lqgame plot costs config/paper_example.yaml --horizons 2:50 --gap')
    kinds = p.add_subparsers(dest='plot_kind', metavar='FIGURE')
    kinds.required = True

    def kind(name, func, help_, example, default):
        q = kinds.add_parser(name, help=help_, description=help_, epilog=f'example:\n  {example}',
                             formatter_class=argparse.RawDescriptionHelpFormatter)
        # SUPPRESS: `lqgame plot --json gains ...` keeps the parent's --json
        q.add_argument('--json', action='store_true', default=argparse.SUPPRESS,
                       help='print {"output": path, ...summary} as JSON')
        q.add_argument('--output', '-o', metavar='PATH',
                       help=f'.png, .svg or .pdf file (default {default})')
        q.set_defaults(func=func)
        return q

    _add_horizon_figures(kind, game_arg)
    _add_model_and_run_figures(kind, game_arg)


def _add_horizon_figures(kind, game_arg):
    """Register the figures over horizons: gains, costs, gap, horizons."""
    q = kind('gains', cmd_gains,
             "K^i_1(T) and L^i_1(T) against T with the limiting FNE (the paper's Figure 1)",
             'lqgame plot gains config/paper_example.yaml --horizons 1:20', '<game>_gains.png')
    game_arg(q)
    q.add_argument('--horizons', default='1:20',
                   help='FIRST:LAST[:STEP] or a comma list (default 1:20)')

    q = kind('costs', cmd_costs, "closed-loop cost J~^i(T) against T with the limiting cost "
             "(the paper's Figure 2)",
             'lqgame plot costs config/paper_example.yaml --horizons 2:50 --gap',
             '<game>_costs.png')
    game_arg(q)
    q.add_argument('--horizons', default='2:50',
                   help='FIRST:LAST[:STEP] or a comma list (default 2:50)')
    q.add_argument('--gap', action='store_true',
                   help='add a log-scale panel of |J~^i - J^i| with the Theorem 1 bound')

    q = kind('gap', cmd_gap,
             'epsilon-Nash gap J~^i - BR^i against T (log scale) beside the Theorem 1 bound',
             'lqgame plot gap config/paper_example.yaml --horizons 1:30', '<game>_gap.png')
    game_arg(q)
    q.add_argument('--horizons', default='1:30',
                   help='FIRST:LAST[:STEP] or a comma list (default 1:30)')

    q = kind('horizons', cmd_horizons,
             "every player's cost when one player varies its own horizon",
             'lqgame plot horizons config/paper_example.yaml --player p1 --range 1:30 --others 10',
             '<game>_horizons_<player>.png')
    game_arg(q)
    q.add_argument('--player', help='the player whose horizon varies (default: the first)')
    q.add_argument('--range', default='1:30',
                   help='its horizons, FIRST:LAST[:STEP] or a comma list (default 1:30)')
    q.add_argument('--others', help="horizon of every other player, an int or 'inf' "
                   '(default: their game-file horizons)')
    q.add_argument('--game', dest='selection_game', action='store_true',
                   help='the horizon-selection game instead: each player\'s cost over (T^1, T^2) '
                        'with the best-response curves and the equilibria (two players)')
    q.add_argument('--with-inf', action='store_true',
                   help='with --game: also inf as an action')


def _add_model_and_run_figures(kind, game_arg):
    """Register the figures of a wrong model and of a recording: mismatch, run."""
    q = kind('mismatch', cmd_mismatch, "every player's cost as one player's model of one "
             'parameter moves through a range (matched cost as a line)',
             'lqgame plot mismatch config/paper_example.yaml --player p2 --scale A=0.8:1.2:21',
             '<game>_mismatch_<player>.png')
    game_arg(q)
    q.add_argument('--player', help='whose model is wrong (default: the last player)')
    q.add_argument('--scale', required=True, metavar='WHAT=FIRST:LAST:COUNT',
                   help="the parameter of that player's model scaled: A, B.<player> or "
                        'Q.<player>, over COUNT factors from FIRST to LAST')
    q.add_argument('--horizon', action='append', metavar='NAME=T',
                   help="player horizon T^i (repeatable; default: the game file's)")

    q = kind('run', cmd_run,
             'states, outputs vs references, controls and cumulative costs of a recording',
             'lqgame plot run runs/demo', '<recording>_run.png')
    q.add_argument('bag', metavar='BAG', help='recording directory or .mcap file')
    q.add_argument('--reference', action='store_true',
                   help='also draw, dotted, the noise-free run of the same profile (the recorded '
                        'game, x1 and horizons, no noise)')

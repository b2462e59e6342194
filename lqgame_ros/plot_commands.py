"""``lqgame plot {gains,costs,gap,horizons,run}``: the arguments (light) for :mod:`lqgame_ros.plots` (heavy).

Registering the commands imports neither numpy nor matplotlib; the figure
code loads when a plot command runs.
"""

import argparse

from .core.errors import GameError

__all__ = ['add_commands']


def _plots(name):
    """The command function ``lqgame_ros.plots.<name>``, imported when it runs."""
    def run(args):
        from . import plots
        return getattr(plots, name)(args)
    run.__name__ = run.__qualname__ = name
    return run


def _need_kind(args):
    raise GameError('plot', 'name a figure: gains, costs, gap, horizons or run',
                    'e.g. lqgame plot gains config/paper_example.yaml')


def add_commands(sub, command, game_arg):
    """Register ``lqgame plot {gains,costs,gap,horizons,run}`` (called by :func:`lqgame_ros.cli.build_parser`)."""
    p = command('plot', _need_kind, 'figures as PNG or SVG: gains, costs, gap, horizons, run',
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
                       help=f'.png or .svg file (default {default})')
        q.set_defaults(func=func)
        return q

    q = kind('gains', _plots('cmd_gains'),
             "K^i_1(T) and L^i_1(T) against T with the limiting FNE (the paper's Figure 1)",
             'lqgame plot gains config/paper_example.yaml --horizons 1:20', '<game>_gains.png')
    game_arg(q)
    q.add_argument('--horizons', default='1:20', help='FIRST:LAST[:STEP] or a comma list (default 1:20)')

    q = kind('costs', _plots('cmd_costs'), "closed-loop cost J~^i(T) against T with the limiting cost "
             "(the paper's Figure 2)", 'lqgame plot costs config/paper_example.yaml --horizons 2:50 --gap',
             '<game>_costs.png')
    game_arg(q)
    q.add_argument('--horizons', default='2:50', help='FIRST:LAST[:STEP] or a comma list (default 2:50)')
    q.add_argument('--gap', action='store_true',
                   help='add a log-scale panel of |J~^i - J^i| with the Theorem 1 bound')

    q = kind('gap', _plots('cmd_gap'), 'epsilon-Nash gap J~^i - BR^i against T (log scale) beside the Theorem 1 bound',
             'lqgame plot gap config/paper_example.yaml --horizons 1:30', '<game>_gap.png')
    game_arg(q)
    q.add_argument('--horizons', default='1:30', help='FIRST:LAST[:STEP] or a comma list (default 1:30)')

    q = kind('horizons', _plots('cmd_horizons'), "every player's cost when one player varies its own horizon",
             'lqgame plot horizons config/paper_example.yaml --player p1 --range 1:30 --others 10',
             '<game>_horizons_<player>.png')
    game_arg(q)
    q.add_argument('--player', help='the player whose horizon varies (default: the first)')
    q.add_argument('--range', default='1:30', help='its horizons, FIRST:LAST[:STEP] or a comma list (default 1:30)')
    q.add_argument('--others', help="horizon of every other player, an int or 'inf' "
                   '(default: their game-file horizons)')

    q = kind('run', _plots('cmd_run'), 'states, outputs vs references, controls and cumulative costs of a recording',
             'lqgame plot run runs/demo', '<recording>_run.png')
    q.add_argument('bag', metavar='BAG', help='recording directory or .mcap file')

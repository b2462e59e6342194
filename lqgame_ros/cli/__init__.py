"""
``lqgame``: the command line (reference: docs/cli.md).

Analysis commands (``solve``, ``limit``, ``sweep``, ``bound``, ``init``) live
here; the others are registered by the package's modules:
:mod:`~lqgame_ros.cli.run` (``run``, ``node``, ``evaluate``, ``replay``,
``domain``, ``key``), :mod:`~lqgame_ros.cli.plot`, :mod:`~lqgame_ros.cli.gap`
and :mod:`~lqgame_ros.cli.experiment`; :mod:`~lqgame_ros.cli.util` holds what
they share. Nothing below the command line imports it. Bad input exits 2,
numerical failure 1, each with one line on stderr and no traceback.
"""

import argparse
import importlib
import logging
import math
import sys

# Only light modules here: building the parser, --help, --version, `init` and
# argument errors import neither numpy, scipy nor rclpy. Each command imports
# its implementation inside its function (tests/test_startup.py).
from .. import __version__
from .util import (EXIT_BAD_INPUT, EXIT_FAILURE, CliError, emit, fmt_cost, load_game_args,
                   load_game_with_horizons, parse_range, progress_bar, warn)
from ..core.errors import GameError, InputError, did_you_mean, solver_hint, with_hint
from .errors import UsageError

EXAMPLES = """examples:
  lqgame solve config/paper_example.yaml --horizon 20
  lqgame limit config/paper_example.yaml --json
  lqgame sweep config/paper_example.yaml --horizons 1:50
  lqgame bound config/paper_example_zero_reference.yaml --horizon p1=10 --horizon p2=10
  lqgame run config/paper_example.yaml --stages 60 --horizon p1=3 --horizon p2=8 --record runs/demo
  lqgame evaluate runs/demo
"""

# light modules that add subcommands: each has add_commands(subparsers, command, game_arg)
EXTENSIONS = ('lqgame_ros.cli.run', 'lqgame_ros.cli.plot', 'lqgame_ros.cli.gap',
              'lqgame_ros.cli.experiment',
              'lqgame_ros.cli.horizons', 'lqgame_ros.cli.watch')


def _player_block(game, K, L, P, S, w, cost):
    out = {}
    for i, name in enumerate(game.names):
        sl = game.slices[i]
        out[name] = {'K': K[sl], 'L': None if L is None else L[sl], 'P': P[i],
                     'S': None if S is None else S[i], 'w': None if w is None else w[i],
                     'cost': None if cost is None else cost[i]}
    return out


def _table(game, K, L, cost, title):
    from ..core.text import format_matrix as fmt_matrix
    lines = [title]
    for i, name in enumerate(game.names):
        sl = game.slices[i]
        lk = '' if L is None else f'  L = {fmt_matrix(L[sl])}'
        c = '' if cost is None else f'  J = {fmt_cost(cost[i])}'
        lines.append(f'  {name}: K = {fmt_matrix(K[sl])}{lk}{c}')
    return '\n'.join(lines)


def _solve_warnings(game, K, T):
    """Return the ill-posed game warnings of ``solve``: the stage-1 closed loop, the limit."""
    from ..core import limit_fne
    from ..core.analytic import closed_loop_warning, limit_warning
    found = [closed_loop_warning(game, K, f'every player at T = {T}'),
             limit_warning(limit_fne(game))]
    return [w for w in found if w]


def _sweep_warnings(game, sw):
    """Return the ill-posed game warnings of ``sweep``: the unstable horizons, the limit."""
    from ..core.analytic import closed_loop_radius, limit_warning
    radii = {int(T): closed_loop_radius(game, sw.K[j]) for j, T in enumerate(sw.horizons)}
    unstable = [T for T, rho in radii.items() if rho >= 1]
    found = []
    if unstable:
        shown = ', '.join(map(str, unstable[:5])) + (', ...' if len(unstable) > 5 else '')
        worst = max(radii[T] for T in unstable)
        found.append(f'the closed loop is unstable at T = {shown} ({len(unstable)} of '
                     f'{len(radii)} horizons; at worst spectral radius {worst:.6g} >= 1): the '
                     'state grows without bound')
    found.append(limit_warning(sw.limit))
    return [w for w in found if w]


def cmd_solve(args):
    from ..core import solve_fne
    from ..core.game import parse_horizon
    game = load_game_args(args)
    T = parse_horizon(args.horizon, '--horizon')
    if T == math.inf:
        raise UsageError('--horizon',
                         'solve takes a finite T; use `lqgame limit` for the infinite horizon')
    fne = solve_fne(game, T)
    cost = fne.costs() if game.x0 is not None else None
    warnings = _solve_warnings(game, fne.K, T)
    payload = {'horizon': T, 'x0': game.x0,
               'players': _player_block(game, fne.K, fne.L, fne.P, fne.S, fne.w, cost),
               'warnings': warnings}
    warn('solve', warnings)
    emit(args, payload, lambda: _table(game, fne.K, fne.L, cost,
                                       f'{game.name}: stage-1 FNE of the {T}-stage game'))
    return 0


def _limit_payload(game, lim):
    # only for a limit that exists: a failed iteration's last iterate means nothing
    cost = lim.costs() if lim.ok and game.x0 is not None else None
    return {
        'converged': lim.converged, 'iterations': lim.iterations, 'change': lim.change,
        'invertible': lim.invertible, 'stable': lim.stable, 'failure': lim.failure,
        'closed_loop_norm': lim.closed_loop_norm, 'spectral_radius': lim.spectral_radius,
        'nash_residual': lim.nash_residual,
        'best_response_gap': dict(zip(game.names, lim.best_response_gap)),
        'players': _player_block(game, lim.K, lim.L, lim.P, lim.S, lim.w, cost),
    }, cost


def _limit_failure(lim, args):
    """One line: which part of Assumption 1 fails and what may help."""
    if lim.failure and 'no convergence within' in lim.failure:
        return with_hint(lim.failure,
                         'the iteration may be slow (try a larger --max-iter than '
                         f'{args.max_iter}, '
                         'or a looser --rtol) or have no limit; smaller discounts often converge '
                         'faster')
    from ..core.analytic import limit_failure_text
    return limit_failure_text(lim)


def cmd_limit(args):
    from ..core import limit_fne
    game = load_game_args(args)
    lim = limit_fne(game, rtol=args.rtol, max_iter=args.max_iter)
    payload, cost = _limit_payload(game, lim)

    def text():
        lines = [_table(game, lim.K, lim.L, cost, f'{game.name}: limiting FNE'),
                 f'  (i)   H invertible at every iteration: {"yes" if lim.invertible else "NO"}',
                 f'  (ii)  converged: {"yes" if lim.converged else "NO"} after {lim.iterations} '
                 'iterations '
                 f'(last relative change {lim.change:.2e})',
                 f'  (iii) ||A + sum B^j K^j*||_2 = {lim.closed_loop_norm:.6f} '
                 f'({"< 1" if lim.stable else ">= 1: NOT stable"}), spectral radius '
                 f'{lim.spectral_radius:.6f}',
                 f'  coupled ARE residual {lim.nash_residual:.2e}; best-response gaps '
                 + ', '.join(f'{n} {g:.1e}' for n, g in zip(game.names, lim.best_response_gap))]
        if lim.failure:
            lines.append(f'  failure: {lim.failure}')
        return '\n'.join(lines)
    emit(args, payload, text)
    if not lim.ok:
        print(f'lqgame limit: Assumption 1 fails: {_limit_failure(lim, args)}', file=sys.stderr)
        return EXIT_FAILURE
    return 0


def _or_none(values):
    """Return a list with NaN (a gap that could not be computed) as ``None`` (JSON null)."""
    return [None if v != v else v for v in values.tolist()]


def cmd_sweep(args):
    from ..core import gap_sweep, sweep
    game = load_game_args(args)
    hs = parse_range(args.horizons)
    with progress_bar(args, max(hs), 'step', f'{game.name} sweep') as bar:
        sw = sweep(game, hs, progress=bar.update)
    gs = gap_sweep(game, hs, limit=sw.limit, sweep=sw)
    players = {}
    for i, name in enumerate(game.names):
        sl = game.slices[i]
        players[name] = {'K': sw.K[:, sl], 'L': sw.L[:, sl], 'cost': sw.cost[:, i],
                         'best_response_cost': _or_none(gs.best_response_cost[:, i]),
                         'gap': _or_none(gs.gap[:, i]),
                         'dare_residual': _or_none(gs.residual[:, i])}
    payload = {'horizons': sw.horizons, 'players': players, 'epsilon': _or_none(gs.epsilon),
               'gap_failures': gs.failures,
               'limit': {name: {'cost': sw.limit_cost[i], 'K': sw.limit.K[game.slices[i]]}
                         for i, name in enumerate(game.names)},
               'limit_converged': sw.limit.ok, 'warnings': _sweep_warnings(game, sw)}
    warn('sweep', payload['warnings'])

    def text():
        head = '     T  ' + '  '.join(f'{"J~(" + n + ")":>14}'
                                      for n in game.names) + f'  {"epsilon":>10}'
        rows = [f'{game.name}: closed-loop cost of the finite-horizon strategy (all T^i = T) and '
                'its '
                'epsilon-Nash gap', head]
        for j, T in enumerate(sw.horizons):
            rows.append(f'{T:6d}  ' + '  '.join(f'{fmt_cost(c):>14}' for c in sw.cost[j])
                        + f'  {gs.epsilon[j]:>10.3e}')
        rows.append('   inf  ' + '  '.join(f'{fmt_cost(c):>14}' for c in sw.limit_cost))
        rows += [f'  no gap at T = {T}: {why}' for T, why in gs.failures.items()]
        return '\n'.join(rows)
    emit(args, payload, text)
    return 0


def cmd_bound(args):
    from ..core import theorem1_bound
    from ..core.bound import with_caveat
    game = load_game_with_horizons(args)
    tb = theorem1_bound(game)
    short = tb.stated_falls_short
    warnings = [f'{game.names[i]}: the gap {tb.gap[i]:.3e} exceeds Theorem 1\'s stated bound '
                f'{tb.bound[i]:.3e}; the bound of its proof, {tb.bound_proof[i]:.3e}, '
                + ('holds' if tb.gap[i] <= tb.bound_proof[i] else 'is exceeded too')
                + ' (the statement drops a factor 2: docs/numerics.md, "Paper errata")'
                for i in short]
    warn('bound', warnings)
    payload = {'horizons': dict(zip(game.names, tb.horizons)), 'epsilon': tb.epsilon,
               'lambda': tb.lam,
               'b': tb.b, 'd': tb.d, 'eta': tb.eta, 'G_norm': tb.g_norm, 'condition': tb.condition,
               'zero_reference': tb.zero_reference, 'applicable': tb.applicable,
               'caveat': tb.caveat, 'warnings': warnings,
               'players': {name: {'theta': tb.theta[i], 'zeta': tb.zeta[i], 'bound': tb.bound[i],
                                  'theta_proof': tb.theta_proof[i],
                                  'bound_proof': tb.bound_proof[i],
                                  'stated_bound_holds': i not in short if tb.applicable else None,
                                  'gap': tb.gap[i], 'J_tilde': tb.J_tilde[i], 'J': tb.J[i]}
                           for i, name in enumerate(game.names)}}

    def text():
        lines = [f'{game.name}: Theorem 1 at horizons '
                 + ', '.join(f'{n}={"inf" if T == math.inf else T}' for n,
                             T in zip(game.names, tb.horizons)),
                 f'  epsilon = {tb.epsilon:.3e}, lambda = {tb.lam:.6f}, b = {tb.b:.6f}, d = '
                 f'{tb.d:.6f}',
                 f'  condition lambda + b*epsilon < 1: {"holds" if tb.condition else "FAILS"}'
                 f' ({tb.lam + tb.b * tb.epsilon:.6f})']
        if not tb.zero_reference:
            lines.append(
                '  references are not zero: Theorem 1 does not cover this game (gap shown for '
                'information)')
        for i, name in enumerate(game.names):
            th = ', '.join(f'{v:.4g}' for v in tb.theta[i])
            lines.append(f'  {name}: theta = [{th}]  bound = '
                         f'{with_caveat(fmt_cost(tb.bound[i]), tb.caveat)}  '
                         f'gap |J~ - J| = {tb.gap[i]:.3e}'
                         + (f'  (above the stated bound; the proof\'s bound is '
                            f'{fmt_cost(tb.bound_proof[i])})' if i in short else ''))
        lines.append(f'  applicable: {"yes" if tb.applicable else "no: " + tb.caveat}')
        return '\n'.join(lines)
    emit(args, payload, text)
    return 0


TEMPLATE = """\
# lqgame game file, version 1 (see README "Game files").
# x[t+1] = A x[t] + sum_i B^i u^i[t];  y[t] = C x[t] + sum_i D^i u^i[t]
# J^i = 1/2 sum_t [(y-l^i)' Q^i (y-l^i) + sum_j u^j' R^{{ij}} u^j] (discount^i)^(t-1)
version: 1
name: {name}
A: [[0.9, 0.1], [0.0, 0.8]]     # n x n
C: [[1.0, 0.0], [0.0, 1.0]]     # p x n
x0: [1.0, -1.0]                 # initial state (CLI --x0 overrides)
players:
  - name: p1                    # letters, digits, _ (becomes a ROS topic name)
    B: [[1.0], [0.0]]           # n x m_1
    D: [[0.0], [0.0]]           # p x m_1
    Q: [[1.0, 0.0], [0.0, 0.0]] # p x p, symmetric positive semidefinite
    R: {{p1: 1.0, p2: 0.1}}       # R^{{1j}}: m_j x m_j; a bare number is 1x1; missing j means 0
    discount: 0.95              # in (0, 1]
    reference: [0.5, 0.0]       # constant l^1, or {{sequence: [[..], [..]]}} (last one held)
    horizon: 10                 # T^1, or inf for the limiting FNE gain
  - name: p2
    B: [[0.0], [1.0]]
    D: [[0.0], [0.0]]
    Q: [[0.0, 0.0], [0.0, 1.0]]
    R: {{p2: 1.0}}
    discount: 0.9
    reference: [0.0, -0.5]
    horizon: 5
"""


GAME_SUFFIXES = ('.yaml', '.yml')


def init_target(name, output=None):
    """
    ``(game name, path)`` of ``lqgame init NAME [--output PATH]``.

    NAME is a game name (``my_game`` writes ``my_game.yaml``) or a file name
    (``my_game.yaml`` or ``games/my_game.yml``: that file, with the game named
    after its stem).

    Raises
    ------
    GameError
        For a name that is no valid game name; the hint is in the form the user
        gave (``e.g. 'my_game.yaml'`` for ``my-game.yaml``).

    """
    import os
    from ..core.names import check_name, safe_name
    stem, suffix = os.path.splitext(os.path.basename(name))
    if suffix.lower() not in GAME_SUFFIXES:
        return check_name(name, 'NAME', prefix='game_'), output or f'{name}.yaml'
    try:
        check_name(stem, 'NAME', prefix='game_')
    except GameError as err:
        fixed = os.path.join(os.path.dirname(name), safe_name(stem, 'game_') + suffix)
        raise GameError('NAME', err.reason[:-len(err.hint) - 2], f'e.g. {fixed!r}') from None
    return stem, output or name


def cmd_init(args):
    import os
    name, path = init_target(args.name, args.output)
    if os.path.exists(path) and not args.force:
        raise CliError(f'{path} exists; pass --force to overwrite it, or choose another --output',
                       EXIT_BAD_INPUT)
    try:
        with open(path, 'w') as fh:
            fh.write(TEMPLATE.format(name=name))
    except OSError as err:
        raise CliError(f'{path}: cannot write ({err.strerror}); check that its directory exists '
                       'and is writable', EXIT_BAD_INPUT) from None
    # the template is a valid game for every valid name (tests/test_cli.py)
    emit(args, {'path': path, 'name': name}, path)
    return 0


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) that suggest the fix: a near choice, the help."""

    def parse_known_args(self, args=None, namespace=None):
        self._seen = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def misspelt_option(self):
        """Return ``did you mean --horizon?`` for the first ``--word`` that is no option here."""
        options = [o for a in self._actions for o in a.option_strings]
        commands = getattr(self, 'commands', None)
        for word in getattr(self, '_seen', ()):
            if word == '--' or (commands is not None and word in commands.choices):
                break  # the command's own options are its parser's business
            word = word.split('=', 1)[0]
            if word.startswith('--') and not any(o.startswith(word) for o in options):
                near = did_you_mean(word, options)
                if near:
                    return f'did you mean {near}? ({word} is not an option)'
        return None

    def error(self, message):
        if 'expected one argument' in message:
            message = with_hint(message,
                                'a value that starts with - needs the form --OPTION=VALUE')
        elif '; ' not in message:
            message = with_hint(message, self.misspelt_option() or f'see `{self.prog} --help`')
        self.exit(EXIT_BAD_INPUT, f'{self.prog}: error: {message}\n')

    def _check_value(self, action, value):
        if action.choices is not None and value not in action.choices:
            choices = ', '.join(map(str, action.choices))
            near = did_you_mean(value, list(action.choices))
            raise argparse.ArgumentError(action, with_hint(f'invalid choice: {value!r} (choose '
                                                           f'from {choices})',
                                                           f'did you mean {near!r}?' if near
                                                           else None))
        super()._check_value(action, value)


def _unknown_options(parser, args, extras):
    """Report ``unrecognized arguments: --horizn 3; did you mean --horizon?`` (the command's)."""
    sub = parser.commands.choices.get(getattr(args, 'command', None), parser)
    sub.error(with_hint(f'unrecognized arguments: {" ".join(extras)}', sub.misspelt_option()))


def build_parser():
    parser = Parser(
        prog='lqgame',
        description='Feedback Nash equilibria of N-player LQ games: solve, analyse, run as ROS 2 '
                    'nodes.',
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--version', action='version', version=f'lqgame_ros {__version__}')
    parser.add_argument('--log-level', default='warning',
                        choices=['debug', 'info', 'warning', 'error'])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    parser.commands = sub

    def command(name, func, help_, example):
        p = sub.add_parser(name, help=help_, description=help_, epilog=f'example:\n  {example}',
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument('--json', action='store_true', help='machine-readable output on stdout')
        p.set_defaults(func=func)
        return p

    def game_arg(p):
        p.add_argument('game', metavar='GAME', help="game file (YAML), or a shipped game's name")
        p.add_argument('--x0', help='initial state, comma separated (overrides the game file)')

    p = command('solve', cmd_solve, 'stage-1 FNE of the T-stage game (K, L, P, S, w, cost)',
                'lqgame solve config/paper_example.yaml --horizon 20')
    game_arg(p)
    p.add_argument('--horizon', '-T', required=True, help='number of stages T')

    p = command('limit', cmd_limit,
                'limiting infinite-horizon FNE with the diagnostics of Assumption 1',
                'lqgame limit config/paper_example.yaml')
    game_arg(p)
    p.add_argument('--rtol', type=float, default=1e-12,
                   help='relative convergence tolerance (default 1e-12)')
    p.add_argument('--max-iter', type=int, default=10000, help='iteration cap (default 10000)')

    p = command('sweep', cmd_sweep,
                'closed-loop cost of the finite-horizon strategy for T in a range',
                'lqgame sweep config/paper_example.yaml --horizons 1:50')
    game_arg(p)
    p.add_argument('--horizons', default='1:50',
                   help='FIRST:LAST[:STEP] or a comma list (default 1:50)')

    p = command('bound', cmd_bound, 'Theorem 1: epsilon, theta and the cost-gap bound',
                'lqgame bound config/paper_example_zero_reference.yaml --horizon p1=10 --horizon '
                'p2=10')
    game_arg(p)
    p.add_argument('--horizon', action='append', metavar='NAME=T',
                   help='player horizon (repeatable)')

    p = command('init', cmd_init, 'write a commented game-file template', 'lqgame init my_game')
    p.add_argument('name', metavar='NAME',
                   help='game name (writes NAME.yaml), or the file name, e.g. my_game.yaml')
    p.add_argument('--output', '-o', help='path (default NAME.yaml)')
    p.add_argument('--force', action='store_true')

    for modname in EXTENSIONS:
        try:
            mod = importlib.import_module(modname)
        except ImportError as err:
            if err.name and modname.startswith(err.name):
                continue  # extension not installed/written yet
            raise
        mod.add_commands(sub, command, game_arg)
    return parser


def _take_ctrl_c():
    """
    Take SIGINT back when the shell made this process ignore it.

    A non-interactive shell starts ``cmd &`` with SIGINT ignored, so Ctrl-C
    on a script that backgrounds ``lqgame run`` stopped only the rest, and
    the run reported the players it lost as faults. With the default handler
    back, the run ends as interrupted (exit 130, its recording finalised).
    """
    import signal
    import threading
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv=None):
    _take_ctrl_c()
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:
        _unknown_options(parser, args, extras)
    logging.basicConfig(level=args.log_level.upper(), format='%(levelname)s %(name)s: %(message)s')
    try:
        return args.func(args)
    except InputError as err:
        print(f'lqgame {args.command}: error: {err.cli_message()}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except CliError as err:
        print(f'lqgame {args.command}: {err}', file=sys.stderr)
        return err.code
    except KeyboardInterrupt:
        print(f'lqgame {args.command}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_FAILURE
    except Exception as err:
        from ..core.errors import SolverError  # numpy is loaded once a solver has failed
        if not isinstance(err, SolverError):
            raise
        print(f'lqgame {args.command}: numerical failure: '
              f'{with_hint(str(err), solver_hint(str(err)))}',
              file=sys.stderr)
        return EXIT_FAILURE

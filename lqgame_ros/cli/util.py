"""Small helpers shared by every CLI command: JSON output, error exits, option parsing."""

import json
import math
import sys

from .errors import UsageError
from ..jsonutil import jsonable
from ..protocol.wire import EXIT_ABORTED as EXIT_FAILURE, EXIT_BAD_INPUT

__all__ = ['emit', 'CliError', 'parse_horizon_options', 'parse_range', 'progress_bar',
           'parse_x0_option',
           'load_game_args', 'load_game_with_horizons', 'fmt_cost', 'warn', 'EXIT_BAD_INPUT',
           'EXIT_FAILURE']
__all__ += ['parse_belief_options', 'load_beliefs']


class CliError(Exception):
    """Raised by a command to exit with ``code`` and a one-line message on stderr."""

    def __init__(self, message, code=EXIT_FAILURE):
        super().__init__(message)
        self.code = code


def emit(args, payload, text):
    """Print ``payload`` as JSON under ``--json``, else the human ``text`` (str or callable)."""
    if getattr(args, 'json', False):
        json.dump(jsonable(payload), sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        sys.stdout.write((text() if callable(text) else text).rstrip('\n') + '\n')


def parse_horizon_options(values):
    """
    ``['p1=5', 'p2=inf']`` -> ``{'p1': '5', 'p2': 'inf'}``.

    Validated later against the game.
    """
    from ..core.errors import InputError
    from ..core.text import parse_horizon_pairs
    try:
        return parse_horizon_pairs(values)
    except InputError as err:
        raise UsageError('--horizon', err.fact,
                         'give one --horizon NAME=T per player, e.g. --horizon p1=5 --horizon '
                         'p2=inf') from None


def parse_x0_option(text):
    """``--x0 '1,2,3'`` -> ``[1.0, 2.0, 3.0]``; ``None`` if not given."""
    from ..core.errors import InputError
    from ..core.text import parse_vector
    try:
        return parse_vector(text, '--x0')
    except InputError as err:
        raise UsageError('--x0', err.fact,
                         'e.g. --x0 1,0,0.5 (write --x0=-1,0,0.5 when it starts with -)') from None


def load_game_args(args):
    """Return the game of a command's ``GAME`` argument, with ``--x0`` applied when given."""
    from ..core.errors import GameError
    from ..gamefile import load_game
    game = load_game(args.game)
    x0 = parse_x0_option(getattr(args, 'x0', None))
    if x0 is None:
        return game
    try:
        return game.with_x0(x0)
    except GameError as err:
        raise UsageError('--x0', err.reason) from None


def load_game_with_horizons(args):
    """:func:`load_game_args`, with the ``--horizon`` options over the game file's horizons."""
    game = load_game_args(args)
    horizons = dict(enumerate(game.horizons))
    horizons.update(parse_horizon_options(args.horizon))
    return game.with_horizons(horizons)


def parse_belief_options(values):
    """
    Return ``{name: FILE}`` of the ``--belief NAME=FILE`` options.

    The names are checked against the game by :func:`load_beliefs`.

    Parameters
    ----------
    values : list of str or None
        The ``--belief`` values as typed (``None``: none given).

    Returns
    -------
    dict

    """
    out = {}
    for item in values or ():
        name, sep, path = item.partition('=')
        if not sep or not name or not path:
            raise UsageError('--belief', f'expected NAME=FILE, got {item!r}',
                             'e.g. --belief p2=my_model.yaml (the game file p2 plans with)')
        if name in out:
            raise UsageError('--belief', f'player {name!r} given twice',
                             'give one --belief per player')
        out[name] = path
    return out


def load_beliefs(game, values):
    """
    Load the ``--belief NAME=FILE`` models and check each against ``game``.

    Parameters
    ----------
    game : Game
        The true game.
    values : list of str or None
        The ``--belief`` options.

    Returns
    -------
    dict
        Player name -> its model (a ``Game``).

    """
    from ..core.belief import check_belief
    from ..core.errors import GameError
    from ..gamefile import load_game
    beliefs = {}
    for name, path in parse_belief_options(values).items():
        if name not in game.names:
            raise UsageError('--belief', f'unknown player {name!r}', game.players_hint(name))
        try:
            beliefs[name] = load_game(path)
        except GameError as err:
            raise UsageError('--belief', f'{name}={path}: {err}') from None
        check_belief(game, beliefs[name], name)
    return beliefs


def parse_range(text, what='--horizons'):
    """``'1:50'`` -> 1..50 inclusive, ``'1:50:5'`` with a step, or a comma list ``'1,2,10'``."""
    forms = f'e.g. {what} 1:20, 1:50:5 or 1,2,10'
    hint = forms
    try:
        if ':' in text:
            parts = [int(p) for p in text.split(':')]
            if len(parts) not in (2, 3):
                raise ValueError
            lo, hi = parts[0], parts[1]
            stepv = parts[2] if len(parts) == 3 else 1
            if hi < lo:
                hint = f'LAST must not be below FIRST, e.g. {what} {hi}:{lo}'
                raise ValueError
            if stepv < 1:
                hint = f'STEP must be at least 1, e.g. {what} {lo}:{hi}:1'
                raise ValueError
            values = list(range(lo, hi + 1, stepv))
        else:
            values = [int(p) for p in text.split(',')]
    except ValueError:
        raise UsageError(what,
                         f'expected FIRST:LAST[:STEP] or a comma list of integers, got {text!r}',
                         hint) from None
    if not values or min(values) < 1:
        raise UsageError(what, f'horizons must be positive integers, got {text!r}',
                         f'horizons start at 1, {forms}')
    return values


def fmt_cost(x):
    """
    Format a cost: six decimals, ``%g`` style from 1e7 on (never 18 digits of a diverging cost).

    Parameters
    ----------
    x : float
        The cost.

    Returns
    -------
    str
        ``38.781476``, ``2.886326e+17``, ``inf``.

    """
    if not math.isfinite(x):
        return 'inf' if x > 0 else str(x)
    return f'{x:.7g}' if abs(x) >= 1e7 else f'{x:.6f}'


def warn(command, warnings):
    """
    Print a command's warnings (an ill-posed game) as one line on stderr.

    Parameters
    ----------
    command : str
        The subcommand (``run``).
    warnings : list of str
        What :func:`lqgame_ros.core.analytic.profile_warnings` found; nothing
        is printed when it is empty.

    """
    if warnings:
        print(f'lqgame {command}: warning: ' + '; '.join(warnings), file=sys.stderr, flush=True)


class progress_bar:
    """
    A tqdm bar on stderr for long work, only for a person at a terminal (not under ``--json``).

    Use as a context manager; ``update(done)`` takes the absolute count.
    Without a terminal (or without tqdm) it does nothing.
    """

    def __init__(self, args, total, unit, desc):
        self._bar = None
        self._done = 0
        if total >= 200 and not getattr(args, 'json',
                                        False) and sys.stdout.isatty() and sys.stderr.isatty():
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self._bar = tqdm(total=total, unit=unit, desc=desc, leave=False)

    def update(self, done):
        if self._bar is not None and done > self._done:
            self._bar.update(done - self._done)
            self._done = done

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.close()

"""Small helpers shared by every CLI command: JSON output, error exits, horizon options."""

import json
import math
import sys

from .core.errors import GameError

__all__ = ['jsonable', 'emit', 'CliError', 'parse_horizon_options', 'parse_range', 'fmt_matrix', 'progress_bar',
           'parse_x0_option', 'load_game_args', 'solver_hint', 'with_hint']

EXIT_BAD_INPUT = 2
EXIT_FAILURE = 1


class CliError(Exception):
    """Raised by a command to exit with ``code`` and a one-line message on stderr."""

    def __init__(self, message, code=EXIT_FAILURE):
        super().__init__(message)
        self.code = code


def jsonable(obj):
    """Convert numpy arrays/scalars to lists/floats; non-finite floats become "inf"/"-inf"/"nan"."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    np = sys.modules.get('numpy')  # no numpy objects can exist before numpy is imported
    if np is not None:
        if isinstance(obj, np.ndarray):
            return jsonable(obj.tolist())
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            obj = float(obj)
    if isinstance(obj, bool):
        return obj
    if isinstance(obj, float):
        x = float(obj)
        if math.isfinite(x):
            return x
        return 'nan' if math.isnan(x) else ('inf' if x > 0 else '-inf')
    return obj


def emit(args, payload, text):
    """Print ``payload`` as JSON under ``--json``, else the human ``text`` (str or callable)."""
    if getattr(args, 'json', False):
        json.dump(jsonable(payload), sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        sys.stdout.write((text() if callable(text) else text).rstrip('\n') + '\n')


def parse_horizon_options(values):
    """``['p1=5', 'p2=inf']`` -> ``{'p1': 5, 'p2': inf}`` (validated later against the game)."""
    out = {}
    for item in values or ():
        name, sep, value = item.partition('=')
        if not sep or not name:
            raise GameError('--horizon', f'expected NAME=T (e.g. p1=5 or p2=inf), got {item!r}',
                            'give one --horizon NAME=T per player, e.g. --horizon p1=5 --horizon p2=inf')
        out[name] = value
    return out


def parse_x0_option(text):
    """``--x0 '1,2,3'`` -> ``[1.0, 2.0, 3.0]``; ``None`` if not given."""
    if not text:
        return None
    try:
        return [float(v) for v in text.split(',')]
    except ValueError:
        raise GameError('--x0', f'expected comma-separated numbers, got {text!r}',
                        'e.g. --x0 1,0,0.5 (write --x0=-1,0,0.5 when it starts with -)') from None


def load_game_args(args):
    """The game of a command's ``GAME`` argument, with ``--x0`` applied when given."""
    from .gamefile import load_game
    game = load_game(args.game)
    x0 = parse_x0_option(getattr(args, 'x0', None))
    if x0 is None:
        return game
    try:
        return game.with_x0(x0)
    except GameError as err:
        raise GameError('--x0', err.reason) from None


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
        raise GameError(what, f'expected FIRST:LAST[:STEP] or a comma list of integers, got {text!r}',
                        hint) from None
    if not values or min(values) < 1:
        raise GameError(what, f'horizons must be positive integers, got {text!r}',
                        f'horizons start at 1, {forms}')
    return values


def solver_hint(message):
    """What the user can try after a numerical failure, from the core's message; ``None`` if nothing specific.

    The core's texts (core/limit.py, core/riccati.py) say what failed; this
    adds what generally helps, without promising that it will.
    """
    from .core.errors import SINGULAR_HINT
    if SINGULAR_HINT in message:
        return None  # the singular-H message carries its own hint
    if 'no convergence within' in message:
        return ('the iteration may be slow (try `lqgame limit GAME --max-iter 100000`) or have no limit; '
                'smaller discounts often converge faster')
    if 'diverge' in message or 'overflow' in message:
        return ("the costs grow without bound, often an unstable mode of A that no player's B can steer; "
                'check A and B, or lower the discounts (that bounds the costs but may not stabilise the loop)')
    if 'not stable' in message:
        return 'discounts closer to 1, or larger Q relative to R, often give a stabilising equilibrium'
    return None


def with_hint(message, hint):
    return f'{message}; {hint}' if hint else message


def fmt_matrix(a, digits=4):
    import numpy as np
    a = np.atleast_2d(np.asarray(a, dtype=float))
    return '[' + '; '.join(' '.join(f'{v:+.{digits}f}' for v in row) for row in a) + ']'


def fmt_cost(x):
    return f'{x:.6f}' if math.isfinite(x) else ('inf' if x > 0 else str(x))


class progress_bar:
    """A tqdm bar on stderr for long work, only for a person at a terminal (not under ``--json``).

    Use as a context manager; ``update(done)`` takes the absolute count.
    Without a terminal (or without tqdm) it does nothing.
    """

    def __init__(self, args, total, unit, desc):
        self._bar = None
        self._done = 0
        if total >= 200 and not getattr(args, 'json', False) and sys.stdout.isatty() and sys.stderr.isatty():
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

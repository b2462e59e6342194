"""
The two error kinds: bad input (:class:`InputError` and its kinds) and numerical failure.

Every message is one line: the field and the fact first, then, after ``; ``,
what the user can do about it (``players[0].R[p9]: names no player; did you
mean 'p1'? (the game has p1, p2)``).
"""

import difflib

from .hints import SINGULAR_HINT

# the solver errors are loaded on first use by __getattr__ (below)
__all__ = ['InputError', 'GameError', 'SolverError',  # noqa: F822
           'SingularCoupledSystemError', 'ConvergenceError',
           'did_you_mean', 'choice_hint', 'solver_hint', 'with_hint']


def did_you_mean(word, choices):
    """Return the closest of ``choices`` to ``word`` (a :mod:`difflib` near miss), or ``None``."""
    word = str(word)
    options = [str(c) for c in choices]
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    if not close:  # case slips: 'P1' for 'p1', 'q' for 'Q'
        close = [c for c in options if c.lower() == word.lower()]
    return close[0] if close and close[0] != word else None


def choice_hint(word, choices, listing):
    """``did you mean 'x'? (<listing>)`` for a near miss of ``word``, else ``<listing>``."""
    near = did_you_mean(word, choices)
    return f'did you mean {near!r}? ({listing})' if near else listing


class InputError(ValueError):
    """
    Bad input: what the user gave cannot be used as it is.

    Every message is one line, ``<field>: <fact>; <fix>``.

    Parameters
    ----------
    field : str
        The user-facing name of what was wrong (``players[1].R[p2]``,
        ``stages``, ``--horizon``).
    reason : str
        The fact.
    hint : str, optional
        A fix that works; appended to ``reason`` after ``; ``.
    flag : str, optional
        The command-line option that sets ``field``, if any (``--stages``):
        the command line names the option the user typed.

    Attributes
    ----------
    field, hint, flag
        As given.
    fact : str
        ``reason`` as given (without the hint).
    reason : str
        The fact and, after ``; ``, the hint.

    """

    def __init__(self, field, reason, hint=None, flag=None):
        self.field = field
        self.hint = hint
        self.flag = flag
        self.fact = reason
        self.reason = f'{reason}; {hint}' if hint else reason
        super().__init__(f'{field}: {self.reason}' if field else self.reason)

    def cli_message(self):
        """Return the message as the command line prints it: named by its option if it has one."""
        name = self.flag or self.field
        return f'{name}: {self.reason}' if name else self.reason


class GameError(InputError):
    """
    Invalid game content (a game file, a :class:`~lqgame_ros.core.game.Game` argument).

    ``str(err)`` is ``"<field>: <reason>"``; see :class:`InputError`.
    """


# The numerical errors subclass numpy's LinAlgError and live in solver_errors;
# they load (with numpy) on first use, so bad-input paths stay numpy-free.
_SOLVER_ERRORS = ('SolverError', 'SingularCoupledSystemError', 'ConvergenceError')


def solver_hint(message):
    """
    Say what the user can try after a numerical failure (``None`` if nothing specific).

    The failure is given by the core's message.

    The core's texts (:mod:`.limit`, :mod:`.riccati`) say what failed; this
    adds what generally helps, without promising that it will.

    Parameters
    ----------
    message : str
        The failure's text (``str(err)`` of a :class:`SolverError`, or
        ``LimitFNE.failure``).

    Returns
    -------
    str or None

    """
    if SINGULAR_HINT in message:
        return None  # the singular-H message carries its own hint
    if 'no convergence within' in message:
        return ('the iteration may be slow (try `lqgame limit GAME --max-iter 100000`) or have no '
                'limit; '
                'smaller discounts often converge faster')
    if 'diverge' in message or 'overflow' in message:
        return ("the costs grow without bound, often an unstable mode of A that no player's B can "
                "steer; "
                'check A and B, or lower the discounts (that bounds the costs but may not '
                'stabilise the loop)')
    if 'not stable' in message:
        return ('discounts closer to 1, or larger Q relative to R, often give a stabilising '
                'equilibrium')
    return None


def with_hint(message, hint):
    """``message; hint``, or ``message`` when there is no hint or the message says it already."""
    return f'{message}; {hint}' if hint and hint not in message else message


def __getattr__(name):
    if name in _SOLVER_ERRORS:
        from . import solver_errors
        return getattr(solver_errors, name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')

"""The two error kinds of the core: bad input and numerical failure.

Every message is one line: the field and the fact first, then, after ``; ``,
what the user can do about it (``players[0].R[p9]: names no player; did you
mean 'p1'? (the game has p1, p2)``).
"""

import difflib

__all__ = ['GameError', 'SolverError', 'SingularCoupledSystemError', 'ConvergenceError', 'did_you_mean',
           'choice_hint']


def did_you_mean(word, choices):
    """The closest of ``choices`` to ``word`` (a near miss by :mod:`difflib`), or ``None``."""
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


class GameError(ValueError):
    """Invalid game description or argument.

    ``field`` is the user-facing name of what was wrong
    (``players[1].R[p2]``); ``str(err)`` is ``"<field>: <reason>"``. The
    ``reason`` states the fact and, after ``; ``, the suggested fix, which is
    also in ``hint`` (``None`` if there is none).
    """

    def __init__(self, field, reason, hint=None):
        self.field = field
        self.hint = hint
        self.reason = f'{reason}; {hint}' if hint else reason
        super().__init__(f'{field}: {self.reason}' if field else self.reason)


SINGULAR_HINT = 'larger own control costs R^ii often make the gain equations solvable'

# The numerical errors subclass numpy's LinAlgError and live in solver_errors;
# they load (with numpy) on first use, so bad-input paths stay numpy-free.
_SOLVER_ERRORS = ('SolverError', 'SingularCoupledSystemError', 'ConvergenceError')


def __getattr__(name):
    if name in _SOLVER_ERRORS:
        from . import solver_errors
        return getattr(solver_errors, name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


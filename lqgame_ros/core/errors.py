"""The two error kinds of the core: bad input and numerical failure.

Every message is one line: the field and the fact first, then, after ``; ``,
what the user can do about it (``players[0].R[p9]: names no player; did you
mean 'p1'? (the game has p1, p2)``).
"""

import difflib

import numpy as np

__all__ = ['InputError', 'GameError', 'SolverError', 'SingularCoupledSystemError', 'ConvergenceError', 'did_you_mean',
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


class InputError(ValueError):
    """Bad input of any kind: one line naming the field, the fact and the fix.

    ``field`` is the user-facing name of what was wrong
    (``players[1].R[p2]``, ``--stages``, ``key_file``); ``str(err)`` is
    ``"<field>: <reason>"``. The ``reason`` states the fact and, after
    ``; ``, the suggested fix, which is also in ``hint`` (``None`` if there is
    none).
    """

    def __init__(self, field, reason, hint=None):
        self.field = field
        self.hint = hint
        self.reason = f'{reason}; {hint}' if hint else reason
        super().__init__(f'{field}: {self.reason}' if field else self.reason)


class GameError(InputError):
    """Invalid game description or argument."""


class SolverError(np.linalg.LinAlgError):
    """A numerical failure of the coupled Riccati recursion, naming where."""


SINGULAR_HINT = 'larger own control costs R^ii often make the gain equations solvable'


class SingularCoupledSystemError(SolverError):
    """The coupled system ``H(P_{t+1}) [K_t L_t] = [g g~]`` is singular.

    Attributes ``stage`` (stage t of the T-stage game, or ``None``),
    ``step`` (backward step, 1 = last stage), ``cond`` (condition number
    estimate, ``inf`` if exactly singular).
    """

    def __init__(self, where, stage, step, cond):
        self.stage = stage
        self.step = step
        self.cond = cond
        super().__init__(
            f'H(P_{{t+1}}) is singular at {where} (condition number {cond:.3g}); '
            'the coupled gain equations have no unique solution there, so the '
            f'game has no unique feedback Nash equilibrium (paper Lemma 2); {SINGULAR_HINT}')


class ConvergenceError(SolverError):
    """The backward iteration did not converge to a limiting FNE."""

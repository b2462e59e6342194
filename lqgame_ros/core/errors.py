"""The two error kinds of the core: bad input and numerical failure."""

import numpy as np

__all__ = ['GameError', 'SolverError', 'SingularCoupledSystemError', 'ConvergenceError']


class GameError(ValueError):
    """Invalid game description or argument.

    ``field`` is the user-facing name of what was wrong
    (``players[1].R[p2]``); ``str(err)`` is ``"<field>: <reason>"``.
    """

    def __init__(self, field, reason):
        self.field = field
        self.reason = reason
        super().__init__(f'{field}: {reason}' if field else reason)


class SolverError(np.linalg.LinAlgError):
    """A numerical failure of the coupled Riccati recursion, naming where."""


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
            'game has no unique feedback Nash equilibrium (paper Lemma 2)')


class ConvergenceError(SolverError):
    """The backward iteration did not converge to a limiting FNE."""

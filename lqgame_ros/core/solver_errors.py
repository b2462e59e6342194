"""
Numerical failures of the core (subclasses of numpy's ``LinAlgError``).

Import them from :mod:`lqgame_ros.core.errors`, which loads this module on
first use.
"""

import numpy as np

from .hints import SINGULAR_HINT

__all__ = ['SolverError', 'SingularCoupledSystemError', 'ConvergenceError']


class SolverError(np.linalg.LinAlgError):
    """A numerical failure of the coupled Riccati recursion, naming where."""


class SingularCoupledSystemError(SolverError):
    """
    The coupled system ``H(P_{t+1}) [K_t L_t] = [g g~]`` is singular.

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

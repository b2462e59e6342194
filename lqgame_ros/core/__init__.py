"""ROS-free numerical core of lqgame_ros (imports numpy and scipy only).

Paper: Huang, Yang, Mu, Mei, "On finite-horizon approximation of an
infinite-horizon feedback Nash equilibrium in discrete-time LQ games".
"""

from .bound import TheoremBound, theorem1_bound
from .errors import (ConvergenceError, GameError, InputError, RunConfigError, SingularCoupledSystemError, SolverError,
                     UsageError)
from .game import INF, Game, Player, Reference, make_game, parse_horizon
from .limit import LimitFNE, best_response_gain, limit_fne
from .riccati import FNE, PlayerFNE, backward_steps, solve_fne
from .strategy import (FiniteHorizonStrategy, PlayerStrategy, Sweep, Trajectory, closed_loop_costs,
                       simulate, stage_costs, stationary_costs, sweep)

__all__ = [
    'INF', 'Game', 'Player', 'Reference', 'make_game', 'parse_horizon',
    'InputError', 'GameError', 'RunConfigError', 'UsageError', 'SolverError', 'SingularCoupledSystemError', 'ConvergenceError',
    'FNE', 'PlayerFNE', 'solve_fne', 'backward_steps',
    'LimitFNE', 'limit_fne', 'best_response_gain',
    'FiniteHorizonStrategy', 'PlayerStrategy', 'closed_loop_costs', 'stationary_costs', 'simulate',
    'stage_costs', 'Trajectory', 'Sweep', 'sweep',
    'TheoremBound', 'theorem1_bound',
]

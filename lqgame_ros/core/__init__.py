"""ROS-free numerical core of lqgame_ros (imports numpy and scipy only).

Paper: Huang, Yang, Mu, Mei, "On finite-horizon approximation of an
infinite-horizon feedback Nash equilibrium in discrete-time LQ games".
"""

from .bound import TheoremBound, theorem1_bound
from .errors import (ConvergenceError, GameError, InputError, RunConfigError, SingularCoupledSystemError, SolverError,
                     UsageError)
from .gap import BestResponse, GapSweep, NashGap, PlayerGap, best_response, gap_sweep, nash_gap
from .game import INF, Game, Player, Reference, make_game, parse_horizon
from .limit import LimitFNE, best_response_gain, limit_fne
from .noise import (Disturbance, ExpectedCost, Noise, NoisyRun, expected_costs, parse_noise, parse_seed,
                    simulate_noisy)
from .riccati import FNE, PlayerFNE, backward_steps, solve_fne
from .strategy import (FiniteHorizonStrategy, PlayerStrategy, Sweep, Trajectory, closed_loop_costs,
                       simulate, stage_costs, output_stage_costs, stationary_costs, sweep)

__all__ = [
    'INF', 'Game', 'Player', 'Reference', 'make_game', 'parse_horizon',
    'InputError', 'GameError', 'RunConfigError', 'UsageError', 'SolverError', 'SingularCoupledSystemError', 'ConvergenceError',
    'FNE', 'PlayerFNE', 'solve_fne', 'backward_steps',
    'LimitFNE', 'limit_fne', 'best_response_gain',
    'FiniteHorizonStrategy', 'PlayerStrategy', 'closed_loop_costs', 'stationary_costs', 'simulate',
    'stage_costs', 'output_stage_costs', 'Trajectory', 'Sweep', 'sweep',
    'TheoremBound', 'theorem1_bound',
    'Noise', 'parse_noise', 'parse_seed', 'Disturbance', 'ExpectedCost', 'expected_costs', 'NoisyRun',
    'simulate_noisy',
    'NashGap', 'PlayerGap', 'BestResponse', 'GapSweep', 'nash_gap', 'best_response', 'gap_sweep',
]

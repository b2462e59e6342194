"""
ROS-free numerical core of lqgame_ros (imports numpy and scipy only).

Paper: Huang, Yang, Mu, Mei, "On finite-horizon approximation of an
infinite-horizon feedback Nash equilibrium in discrete-time LQ games".

Every name below loads its module on first use (``from lqgame_ros.core
import make_game`` imports numpy, ``solve_fne`` scipy as well), so importing
the package alone costs nothing and the command line starts fast.
"""

import importlib

# module -> the names it exports here
_EXPORTS = {
    'bound': ('TheoremBound', 'theorem1_bound'),
    'errors': ('InputError', 'GameError', 'SolverError',
               'SingularCoupledSystemError', 'ConvergenceError'),
    'game': ('INF', 'Game', 'Player', 'Reference', 'make_game', 'parse_horizon'),
    'limit': ('LimitFNE', 'best_response_gain', 'limit_fne'),
    'riccati': ('FNE', 'PlayerFNE', 'backward_steps', 'solve_fne'),
    'strategy': ('FiniteHorizonStrategy', 'PlayerStrategy', 'Sweep', 'sweep'),
    'closedloop': ('Trajectory', 'closed_loop_costs', 'simulate', 'stage_costs',
                   'output_stage_costs',
                   'stationary_costs'),
    'noise': ('Noise', 'parse_noise', 'parse_seed', 'Disturbance', 'ExpectedCost',
              'expected_costs', 'NoisyRun',
              'simulate_noisy'),
    'gap': ('NashGap', 'PlayerGap', 'BestResponse', 'GapSweep', 'nash_gap', 'best_response',
            'gap_sweep'),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = [name for names in _EXPORTS.values() for name in names]


def __getattr__(name):
    module = _MODULE_OF.get(name)
    # submodules (``from lqgame_ros.core import riccati``) are found by the import system
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'.{module}', __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

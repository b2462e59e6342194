"""
The exact costs a run is compared with: the strategy's closed loop, the limiting FNE.

One implementation for every report of a run (``lqgame run``, ``lqgame
evaluate``, the demo), and the checks a launcher makes before it starts a
player: the limit exists for a player at ``inf``; ``H`` is invertible at
every finite horizon.
"""

import math
from dataclasses import dataclass

from .errors import ConvergenceError, GameError, SolverError, solver_hint, with_hint
from .limit import limit_fne
from .strategy import FiniteHorizonStrategy, closed_loop_costs

__all__ = ['AnalyticCosts', 'analytic_costs', 'limit_failure_text', 'check_horizons']


def limit_failure_text(lim):
    """
    Which part of Assumption 1 fails for ``lim`` (a :class:`~.limit.LimitFNE`), with what may help.

    The text of ``lqgame limit`` (and ``lqgame run`` for a player at
    ``inf``); ``None`` if the limit exists.
    """
    if lim.failure:
        return with_hint(lim.failure, solver_hint(lim.failure))
    if lim.closed_loop_norm < 1:
        return None
    fact = ('the limiting FNE is not stable: ||A + sum_j B^j K^j*||_2 = '
            f'{lim.closed_loop_norm:.6g} >= 1 '
            f'(spectral radius {lim.spectral_radius:.6g})')
    if lim.spectral_radius < 1:
        return with_hint(fact,
                         'the loop still converges (spectral radius < 1); only the norm test of '
                         'Assumption 1(iii) fails, which the paper\'s results need')
    return with_hint(fact, solver_hint('not stable'))


def check_horizons(game, horizons=None):
    """
    Return the strategy players at these horizons will compute, or the reason they cannot.

    Parameters
    ----------
    game : Game
        The validated game.
    horizons : mapping or sequence, optional
        ``T^i`` per player (default: the game's).

    Returns
    -------
    FiniteHorizonStrategy
        Reusable for :func:`analytic_costs`.

    Raises
    ------
    ConvergenceError
        A player plays at ``inf`` and the game has no limiting FNE (the text
        of ``lqgame limit``, naming the players).
    SolverError
        ``H`` is singular at a step some player's horizon reaches (naming them).

    """
    game = game if horizons is None else game.with_horizons(
        horizons if isinstance(horizons, dict) else dict(enumerate(horizons)))
    at_inf = [n for n, T in zip(game.names, game.horizons) if T == math.inf]
    limit = None
    if at_inf:
        limit = limit_fne(game)
        if not limit.ok:
            who = ', '.join(at_inf)
            raise ConvergenceError(f'{"player" if len(at_inf) == 1 else "players"} {who} at '
                                   'horizon inf: the game '
                                   f'has no limiting FNE: {limit_failure_text(limit)}')
    try:
        return FiniteHorizonStrategy(game, game.horizons, limit=limit)
    except SolverError as err:
        step = getattr(err, 'step', None)
        who = [f'{n} (horizon {T})' for n, T in zip(game.names, game.horizons)
               if T != math.inf and (step is None or T >= step)]
        new = SolverError(f'{", ".join(who) or "a player"}: {err}')
        new.step, new.stage, new.cond = step, getattr(err, 'stage', None), getattr(err, 'cond',
                                                                                   None)
        raise new from None


@dataclass(frozen=True)
class AnalyticCosts:
    """
    Exact infinite-horizon costs from ``x``, by player name.

    Attributes
    ----------
    closed_loop : dict
        Of the finite-horizon strategy at the run's horizons.
    limit : dict
        Of the limiting FNE (empty if it does not exist).
    notes : list of str
        Why a figure is missing.

    """

    closed_loop: dict
    limit: dict
    notes: list


def analytic_costs(game, horizons=None, x=None, strategy=None, limit=None):
    """
    Return the closed-loop costs of the strategy at ``horizons`` and of the limiting FNE.

    Both are infinite-horizon costs from ``x``.

    Parameters
    ----------
    game : Game
        The validated game.
    horizons : mapping, optional
        Player name -> T^i (default: the game's).
    x : array_like, optional
        The initial state (default: the game's x0).
    strategy : FiniteHorizonStrategy, optional
        Reuse (from :func:`check_horizons`) instead of solving again.
    limit : LimitFNE, optional
        Reuse an already computed limit.

    Returns
    -------
    AnalyticCosts
        A figure that cannot be computed is left out and its reason noted.

    """
    notes = []
    closed, lim_costs = {}, {}
    try:
        if strategy is None:
            strategy = FiniteHorizonStrategy(game, horizons)
        closed = dict(zip(game.names, map(float, closed_loop_costs(game, strategy, x))))
    except (SolverError, GameError) as err:
        notes.append(f'analytic closed-loop cost unavailable: {err}')
    try:
        lim = limit if limit is not None else (
            strategy.limit if strategy is not None and strategy.limit is not None
            else limit_fne(game))
        if lim.ok:
            lim_costs = dict(zip(game.names, map(float, lim.costs(x))))
        else:
            notes.append(f'limiting FNE cost unavailable: {limit_failure_text(lim)}')
    except (SolverError, GameError) as err:
        notes.append(f'limiting FNE cost unavailable: {err}')
    return AnalyticCosts(closed, lim_costs, notes)

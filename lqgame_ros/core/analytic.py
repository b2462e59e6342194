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

__all__ = ['AnalyticCosts', 'analytic_costs', 'limit_failure_text', 'check_horizons',
           'profile_warnings', 'closed_loop_warning', 'closed_loop_radius', 'limit_warning']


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


def closed_loop_radius(game, K):
    """
    Return the spectral radius of ``A + sum_j B^j K^j``.

    Parameters
    ----------
    game : Game
        The game.
    K : array_like, shape (M, n)
        The stacked gains of every player.

    Returns
    -------
    float
        ``inf`` for non-finite gains.

    """
    import numpy as np
    F = game.A + game.B @ np.asarray(K, dtype=float)
    if not np.all(np.isfinite(F)):
        return math.inf
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def closed_loop_warning(game, K, what):
    """
    Say whether the closed loop ``A + sum_j B^j K^j`` of some gains is unstable.

    Parameters
    ----------
    game : Game
        The game.
    K : array_like, shape (M, n)
        The stacked gains of every player.
    what : str
        What the gains are, for the text (``the profile p1=3, p2=8``).

    Returns
    -------
    str or None
        ``None`` if the spectral radius is below 1, else one sentence with it.

    """
    rho = closed_loop_radius(game, K)
    if rho < 1:
        return None
    return (f'the closed loop of {what} is unstable: spectral radius {rho:.6g} >= 1 (the state '
            'grows without bound)')


def limit_warning(lim):
    """
    Say which item of Assumption 1 fails for a limit (``None`` if all hold).

    Parameters
    ----------
    lim : LimitFNE
        The result of :func:`~lqgame_ros.core.limit.limit_fne`.

    Returns
    -------
    str or None
        One sentence naming the item: (i) ``H`` singular, (ii) no
        convergence, (iii) an unstable limit.

    """
    if lim.ok:
        return None
    if not lim.invertible:
        return f'Assumption 1(i) fails, the limiting FNE does not exist: {lim.failure}'
    if not lim.converged:
        return f'Assumption 1(ii) fails, the limiting FNE does not exist: {lim.failure}'
    return (f'Assumption 1(iii) fails: ||A + sum_j B^j K^j*||_2 = {lim.closed_loop_norm:.6g} >= 1 '
            f'(spectral radius {lim.spectral_radius:.6g})')


def profile_warnings(game, horizons=None, strategy=None, limit=None):
    """
    Return the warnings of an ill-posed horizon profile (the one check of every command).

    ``lqgame run``, ``solve``, ``sweep``, ``gap`` and ``experiment`` print
    them and list them under ``warnings`` in ``--json``: the closed loop of
    the profile is unstable, or the limiting FNE does not exist.

    Parameters
    ----------
    game : Game
        The game.
    horizons : mapping, optional
        Player name -> T^i (default: the game's).
    strategy : FiniteHorizonStrategy, optional
        The profile's strategy, if already computed.
    limit : LimitFNE, optional
        The game's limit, if already computed.

    Returns
    -------
    list of str
        Empty for a well-posed profile; a strategy that cannot be computed
        is not a warning (the caller reports that error).

    """
    from .text import horizon_text
    out = []
    if limit is None:
        known = strategy.limit if strategy is not None else None
        limit = known if known is not None else limit_fne(game)
    try:
        if strategy is None:
            strategy = FiniteHorizonStrategy(game, horizons, limit=limit if limit.ok else None)
    except (SolverError, GameError):
        strategy = None
    if strategy is not None:
        what = 'the profile ' + ', '.join(f'{n}={horizon_text(T)}'
                                          for n, T in zip(game.names, strategy.horizons))
        text = closed_loop_warning(game, strategy.K, what)
        if text:
            out.append(text)
    text = limit_warning(limit)
    if text:
        out.append(text)
    return out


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
    warnings : list of str
        The profile is ill-posed (:func:`profile_warnings`).

    """

    closed_loop: dict
    limit: dict
    notes: list
    warnings: list = ()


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
    lim = None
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
    warnings = [] if lim is None else profile_warnings(game, horizons, strategy, lim)
    return AnalyticCosts(closed, lim_costs, notes, warnings)

"""
How far a horizon profile is from Nash: each player's exact best response and its gain.

Every player plays its finite-horizon strategy; holding the others fixed,
player i's least cost ``BR^i`` is that of its exact best response
(:mod:`.response`, where the problem and the method are written out), and
the profile's gap is ``max_i (J~^i - BR^i)``. A sweep with constant
references solves every ``T`` at once (:mod:`.gap_batched`).
"""

import math
from dataclasses import dataclass

import numpy as np

from .closedloop import StackedProfile
from .errors import GameError, SolverError
# the batched DARE and the tolerances, also importable from here as before
from .gap_batched import DARE_RESIDUAL_RTOL, batched_dare, player_gap_many  # noqa: F401
from .response import (  # noqa: F401
    CONSISTENCY_RTOL, PBH_RTOL, BestResponse, advantage, best_response, response_label,
    solve_best_response)
from .riccati import affine_maps, backward_steps
from .strategy import (FiniteHorizonStrategy, own_offset_maps, closed_loop_costs,
                       sweep as horizon_sweep)

__all__ = ['BestResponse', 'PlayerGap', 'NashGap', 'GapSweep', 'nash_gap', 'best_response',
           'gap_sweep',
           'Deviation']


@dataclass(frozen=True, eq=False)
class PlayerGap:
    """
    One player's part of :class:`NashGap`.

    Attributes
    ----------
    name : str
    horizon : int or float
        Its ``T^i`` (``inf`` for the limiting FNE gain).
    cost : float
        ``J~^i``: its closed-loop cost under the profile (infinite horizon, discounted).
    best_response_cost : float
        ``BR^i``: the least cost it can reach against the others' strategies.
    gap : float
        ``J~^i - BR^i >= 0`` (``inf`` if ``J~^i`` is infinite).
    best_response : BestResponse

    """

    name: str
    horizon: float
    cost: float
    best_response_cost: float
    gap: float
    best_response: BestResponse


@dataclass(frozen=True, eq=False)
class NashGap:
    """
    The epsilon-Nash gap of a horizon profile: the profile is an ``epsilon``-Nash equilibrium.

    Attributes
    ----------
    horizons : tuple
        ``T^i`` per player, game order.
    x0 : ndarray, shape (n,)
    players : tuple of PlayerGap
    epsilon : float
        ``max_i (J~^i - BR^i)``.

    """

    horizons: tuple
    x0: np.ndarray
    players: tuple
    epsilon: float

    @property
    def cost(self):
        return np.array([p.cost for p in self.players])

    @property
    def best_response_cost(self):
        return np.array([p.best_response_cost for p in self.players])

    @property
    def gap(self):
        return np.array([p.gap for p in self.players])

    @property
    def worst(self):
        """Name of the player with the largest gap."""
        return self.players[int(np.argmax(self.gap))].name

    def player(self, name):
        for p in self.players:
            if p.name == name:
                return p
        raise GameError('player', f'unknown player {name!r}',
                        'the profile has ' + ', '.join(p.name for p in self.players))


class _Stationary:
    """
    A stationary stacked profile ``u = K x + L``.

    a sweep's gains; with the strategy interface.
    """

    settles_at = 1

    def __init__(self, K, L, horizons):
        self.K, self._L, self.horizons = K, L, tuple(horizons)

    def offsets(self, t):
        return self._L

    def controls(self, x, t):
        return self.K @ x + self._L


class Deviation:
    """
    The profile ``strategy`` with player ``i`` replaced by its :class:`BestResponse`.

    Same interface.

    ``closed_loop_costs(game, Deviation(...))`` or ``simulate`` evaluate the
    deviation; from ``response.from_stage`` on it is stationary.
    """

    def __init__(self, game, strategy, i, response):
        self.game, self.strategy, self.response = game, strategy, response
        self.sl = game.slices[i]
        self.settles_at = max(strategy.settles_at, response.from_stage)
        K = np.array(strategy.K, dtype=float)
        K[self.sl] = response.K
        self.K = K

    def gains(self, t):
        K = np.array(self.strategy.K, dtype=float)
        L = np.array(self.strategy.offsets(t), dtype=float)
        K[self.sl], L[self.sl] = self.response.gains(t)
        return K, L

    def offsets(self, t):
        return self.gains(t)[1]

    def controls(self, x, t):
        K, L = self.gains(t)
        return K @ x + L


def nash_gap(game, horizons=None, x0=None, limit=None, strategy=None, cost=None):
    """
    Return the epsilon-Nash gap of the finite-horizon profile with ``horizons``.

    For every player i: its closed-loop cost ``J~^i`` under the profile, the
    cost ``BR^i`` of its exact best response to the others' finite-horizon
    strategies held fixed, and the gap ``J~^i - BR^i >= 0``; ``epsilon`` is the
    largest gap.

    Parameters
    ----------
    game : Game
        The validated game.
    horizons : sequence or mapping, optional
        ``T^i`` per player (as :class:`FiniteHorizonStrategy`); default the game's.
    x0 : array_like, optional
        Initial state (default the game's).
    limit : LimitFNE, optional
        Reused for infinite horizons.
    strategy : FiniteHorizonStrategy, optional
        An already built profile (then ``horizons`` is ignored).
    cost : array_like, shape (N,), optional
        Its closed-loop costs ``J~^i`` if already known (from a sweep).

    Returns
    -------
    NashGap

    Raises
    ------
    GameError
        A player with discount 1 whose settled profile keeps a constant offset
        (infinite cost under every strategy).
    SolverError
        A best response the DARE cannot deliver (see :func:`best_response`),
        or two exact routes to the gap that disagree beyond rounding.

    Notes
    -----
    Exact for constant and for time-varying references: from the stage the
    references settle on (``game.reference_settles_at``) the others'
    strategies are stationary and the best response comes from the DARE; the
    stages before are an exact backward pass. A deviation is any feedback
    (or open-loop) control of the deviating player alone; the others keep
    their strategies as functions of the state.

    """
    x = game.require_x0(x0)
    if strategy is None:
        strategy = FiniteHorizonStrategy(game, horizons, limit=limit)
    cost = closed_loop_costs(game, strategy, x) if cost is None else np.asarray(cost, dtype=float)
    players = []
    for i in range(game.N):
        br, Hs, H_tail = solve_best_response(game, strategy, i)
        br_cost = br.cost(x)
        gap = advantage(game, strategy, i, br, Hs, H_tail, x)
        if not math.isfinite(cost[i]):
            gap = math.inf
        else:
            diff = cost[i] - br_cost
            scale = max(abs(cost[i]), abs(br_cost), np.finfo(float).tiny)
            if not abs(diff - gap) <= CONSISTENCY_RTOL * scale:
                raise SolverError(f'{response_label(game, i)}: J~ - BR = {diff:.6g} but the '
                                  f'advantage sum gives {gap:.6g}; the problem is too '
                                  'ill-conditioned for an exact gap')
        players.append(PlayerGap(name=game.names[i], horizon=strategy.horizons[i],
                                 cost=float(cost[i]),
                                 best_response_cost=br_cost, gap=float(gap), best_response=br))
    eps = max(p.gap for p in players)
    return NashGap(horizons=tuple(strategy.horizons), x0=x, players=tuple(players),
                   epsilon=float(eps))


@dataclass(frozen=True, eq=False)
class GapSweep:
    """
    The gap with every player at the same ``T``, for each ``T`` of a sweep.

    ``cost``, ``best_response_cost``, ``gap`` have shape (k, N); ``epsilon``
    (k,). A ``T`` whose gap cannot be computed holds NaN there, and
    ``failures`` maps it to the reason (the message of the error raised).
    """

    horizons: np.ndarray
    cost: np.ndarray
    best_response_cost: np.ndarray
    gap: np.ndarray
    epsilon: np.ndarray
    failures: dict
    residual: np.ndarray = None


def _gap_sweep_batched(game, hs, sweep, x):
    """:func:`gap_sweep` for constant references: every T and player at once, else scipy."""
    k, N = hs.size, game.N
    keys = ('cost', 'best_response_cost', 'gap', 'residual')
    out = {key: np.full((k, N), np.nan) for key in keys}
    ok = np.ones(k, dtype=bool)
    for i in range(N):
        try:
            with np.errstate(all='ignore'):      # what overflows is refused by the checks
                br, gp, res, good = player_gap_many(game, sweep.K, sweep.L, sweep.cost[:, i],
                                                    x, i)
        except np.linalg.LinAlgError:           # a singular batch: every T goes through nash_gap
            br = gp = res = np.full(k, np.nan)
            good = np.zeros(k, dtype=bool)
        out['best_response_cost'][:, i], out['gap'][:, i], out['residual'][:, i] = br, gp, res
        ok &= good
    out['cost'][:] = sweep.cost
    failures = {}
    for j in np.flatnonzero(~ok):          # the profiles the batch cannot vouch for: scipy's DARE
        T = int(hs[j])
        prof = _Stationary(sweep.K[j], sweep.L[j], [T] * N)
        try:
            g = nash_gap(game, x0=x, strategy=prof, cost=sweep.cost[j])
        except (GameError, SolverError) as err:
            failures[T] = str(err)
            for key in out:
                out[key][j] = np.nan
            continue
        out['best_response_cost'][j], out['gap'][j] = g.best_response_cost, g.gap
        out['residual'][j] = [p.best_response.residual for p in g.players]
    eps = out['gap'].max(axis=1)
    return GapSweep(horizons=hs, epsilon=eps, failures=failures, **out)


def gap_sweep(game, horizons, x0=None, limit=None, sweep=None, batched=True):
    """
    :func:`nash_gap` with all players at ``T`` for every ``T`` in ``horizons``.

    Parameters
    ----------
    game : Game
        The validated game.
    horizons : iterable of int
        The horizons T (every player at T).
    x0 : array_like, optional
        The initial state (default: the game's x0).
    limit : LimitFNE, optional
        An already computed limit, reused.
    sweep : Sweep, optional
        A :func:`~lqgame_ros.core.strategy.sweep` over the same horizons; for
        constant references its gains are reused (no further recursion).
    batched : bool
        For constant references, solve every T's best-response DARE at once
        (doubling, batched with numpy's stacked solves) and keep a T only when
        its relative DARE residual is below ``DARE_RESIDUAL_RTOL``, its closed
        loop is stable, no unstable mode escapes the cost and the two routes to
        the gap agree; every other T goes through :func:`nash_gap` (scipy's
        DARE). ``False``: :func:`nash_gap` for every T.

    Returns
    -------
    GapSweep
        With ``residual`` (k, N): the relative residual of each best-response DARE.

    """
    x = game.require_x0(x0)
    hs = np.array(sorted({int(T) for T in horizons}))
    if hs.size == 0 or hs[0] < 1:
        raise GameError('horizons', 'must be positive integers', 'e.g. range(1, 31)')
    if game.constant_reference:
        if sweep is None or not np.array_equal(sweep.horizons, hs):
            sweep = horizon_sweep(game, hs, x0=x, limit=limit)
        if batched:
            return _gap_sweep_batched(game, hs, sweep, x)
        profiles = (_Stationary(sweep.K[j], sweep.L[j], [int(T)] * game.N) for j,
                    T in enumerate(hs))
        costs = sweep.cost
    else:
        profiles = _time_varying_profiles(game, hs)
        costs = [None] * hs.size
    k, N = hs.size, game.N
    keys = ('cost', 'best_response_cost', 'gap', 'residual')
    out = {key: np.full((k, N), np.nan) for key in keys}
    eps = np.full(k, np.nan)
    failures = {}
    for j, prof in enumerate(profiles):
        try:
            g = nash_gap(game, x0=x, strategy=prof, cost=costs[j])
        except (GameError, SolverError) as err:
            failures[int(hs[j])] = str(err)
            continue
        out['cost'][j], out['best_response_cost'][j], out['gap'][
            j] = g.cost, g.best_response_cost, g.gap
        out['residual'][j] = [p.best_response.residual for p in g.players]
        eps[j] = g.epsilon
    return GapSweep(horizons=hs, epsilon=eps, failures=failures, **out)


def _time_varying_profiles(game, hs):
    """
    Return the profile with every player at ``T``, for each ``T`` in ``hs``.

    sorted; from ONE recursion.
    """
    maps, j = [], 0
    rows = slice(0, game.M)
    for k, st in enumerate(backward_steps(game, int(hs[-1]), references=False), start=1):
        maps.append(affine_maps(game, st))
        if k == hs[j]:
            prof = StackedProfile(game, st.K, own_offset_maps(maps, k, rows))
            prof.horizons = (k,) * game.N
            yield prof
            j += 1

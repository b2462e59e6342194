"""
The finite-horizon strategy, closed-loop costs and horizon sweeps.

Player i privately picks a horizon ``T^i``; at every stage t it solves its
auxiliary ``T^i``-stage game from the current state (references
``l_t .. l_{t+T^i-1}``) and applies only its own first-stage control
``u^i_t = K^i_1(T^i) x_t + L^i_1(T^i; t)``. The gains do not depend on the
state, the stage or the references, so they are computed once; the offset is
a fixed linear map of the reference window (see :class:`AffineMaps`), so a
time-varying reference costs one matrix-vector product per stage.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import _jit
from .closedloop import (StackedProfile, Trajectory, OffsetMap, stationary_costs_many,
                         closed_loop_costs,
                         output_stage_costs, simulate, stage_costs, stationary_costs)
from .errors import GameError
from .limit import limit_offset_map, limit_fne
from .riccati import affine_maps, backward_steps, compiled_recursion

__all__ = ['FiniteHorizonStrategy', 'PlayerStrategy', 'closed_loop_costs', 'stationary_costs',
           'simulate', 'Trajectory', 'Sweep', 'sweep', 'stage_costs', 'output_stage_costs']


@dataclass(frozen=True, eq=False)
class PlayerStrategy:
    """
    What one player applies: ``u^i_t = K x_t + offset(t)``.

    ``W`` (m_i, k, N*p) maps the reference window ``l_t..l_{t+k-1}`` (stacked
    over players, held at the last value) to the offset; ``L`` is the constant
    offset when every reference is constant (then ``W`` is ``None``).
    """

    name: str
    index: int
    horizon: float
    K: np.ndarray
    L: np.ndarray
    W: np.ndarray
    game: object

    def __post_init__(self):
        object.__setattr__(self, '_map', None if self.W is None else OffsetMap(self.game, self.W))

    def offset(self, t):
        """``L^i_1(T^i)`` of the auxiliary game solved at stage ``t``."""
        return self.L if self._map is None else self._map(t)

    def control(self, x, t):
        return self.K @ x + self.offset(t)


def own_offset_maps(maps, T, rows):
    """
    Rows ``rows`` of the linear map from ``l_1..l_T`` to ``L_1`` of the T-stage game.

    ``maps[k-1]`` are the :class:`AffineMaps` of backward step k (k steps to go).
    """
    first = maps[T - 1]
    W = np.empty((first.a[rows].shape[0], T, first.c.shape[1]))
    W[:, 0] = first.c[rows]
    lam = first.a[rows]
    for k in range(2, T + 1):
        mp = maps[T - k]
        W[:, k - 1] = lam @ mp.Psi
        lam = lam @ mp.Phi
    return W


class FiniteHorizonStrategy:
    """
    The profile of finite-horizon strategies for given player horizons.

    Parameters
    ----------
    game : Game
    horizons : sequence or mapping, optional
        ``T^i`` per player (index order, or name -> T); ``math.inf``/``'inf'``
        means the limiting FNE gain. Defaults to the game file's horizons.
    limit : LimitFNE, optional
        Reuse an already computed limit (needed only for infinite horizons).

    Notes
    -----
    One backward recursion of length ``max_i T^i`` serves every player
    (player i reads step ``T^i``). Memory is O(1) in the horizons for constant
    references; a time-varying reference keeps the per-step affine maps
    (O(max T^i)).

    """

    def __init__(self, game, horizons=None, limit=None):
        if horizons is None:
            horizons = game.horizons
        elif isinstance(horizons, dict):
            horizons = game.with_horizons(horizons).horizons
        else:
            horizons = list(horizons)
            if len(horizons) != game.N:
                raise GameError('horizons',
                                f'need one horizon per player ({game.N}), got {len(horizons)}',
                                f'give them in game order ({", ".join(game.names)}) or as a name '
                                '-> horizon mapping')
            horizons = game.with_horizons(dict(enumerate(horizons))).horizons
        self.game = game
        self.horizons = tuple(horizons)
        finite = sorted({T for T in horizons if T != math.inf})
        need_limit = any(T == math.inf for T in horizons)
        if need_limit and limit is None:
            limit = limit_fne(game).require()
        self.limit = limit
        constant = game.constant_reference
        K = np.empty((game.M, game.n))
        L = np.empty(game.M)
        W = [None] * game.N
        if finite:
            wanted = set(finite)
            maps = []
            for k, st in enumerate(backward_steps(game, finite[-1], references=constant), start=1):
                if not constant:
                    maps.append(affine_maps(game, st))
                if k in wanted:
                    for i, T in enumerate(horizons):
                        if T == k:
                            sl = game.slices[i]
                            K[sl], L[sl] = st.K[sl], st.L[sl]
                            if not constant:
                                W[i] = own_offset_maps(maps, k, sl)
        for i, T in enumerate(horizons):
            if T == math.inf:
                sl = game.slices[i]
                K[sl] = limit.K[sl]
                if constant:
                    if limit.L is None:
                        raise GameError('horizon',
                                        'the limiting affine part does not exist for this game')
                    L[sl] = limit.L[sl]
                else:
                    W[i] = limit_offset_map(game, limit, sl)
        self.K = K
        self._L = L if constant else None
        self.players = tuple(
            PlayerStrategy(name=pl.name, index=i, horizon=horizons[i], K=K[game.slices[i]],
                           L=L[game.slices[i]] if constant else None, W=W[i], game=game)
            for i, pl in enumerate(game.players))

    def player(self, player):
        return self.players[self.game.index(player)]

    def offsets(self, t):
        """Stacked applied offsets at stage ``t``, shape (M,)."""
        if self._L is not None:
            return self._L
        return np.concatenate([ps.offset(t) for ps in self.players])

    def controls(self, x, t):
        """Stacked controls ``u_t`` (M,) of every player at state ``x``, stage ``t``."""
        return self.K @ x + self.offsets(t)

    @property
    def settles_at(self):
        """From this stage on the applied offsets no longer change."""
        return 1 if self._L is not None else self.game.reference_settles_at


@dataclass(frozen=True, eq=False)
class Sweep:
    """
    Horizon sweep with every player at the same ``T``.

    ``K`` (k, M, n) and ``L`` (k, M) are the first-stage gains ``K_1(T)``,
    ``L_1(T)`` (``L`` at stage 1 for time-varying references); ``cost`` (k, N)
    is the closed-loop cost of the finite-horizon strategy in the
    infinite-horizon game; ``limit_cost`` (N,) that of the limiting FNE.
    """

    horizons: np.ndarray
    K: np.ndarray
    L: np.ndarray
    cost: np.ndarray
    limit_cost: np.ndarray
    limit: object


def sweep(game, horizons, x0=None, limit=None, progress=None):
    """
    Sweep ``T`` over ``horizons`` with ONE backward recursion (paper, proof of Lemma 3).

    Parameters
    ----------
    game : Game
        The validated game.
    horizons : iterable of int
        The horizons ``T`` to evaluate (every player at the same T).
    x0 : array_like, optional
        The initial state of the costs (default: the game's x0).
    limit : LimitFNE, optional
        An already computed limit, reused for its costs.
    progress : callable, optional
        Called with the number of backward steps done, for progress display.

    Returns
    -------
    Sweep

    """
    hs = np.array(sorted({int(T) for T in horizons}))
    if hs.size == 0 or hs[0] < 1:
        raise GameError('horizons', 'must be positive integers')
    x = game.require_x0(x0)
    if limit is None:
        limit = limit_fne(game)
    if game.constant_reference:
        K, L = sweep_gains(game, hs, progress)
        cost = stationary_costs_many(game, K, L, x)
        limit_cost = limit.costs(x) if limit.ok else np.full(game.N, np.nan)
        return Sweep(hs, K, L, cost, limit_cost, limit)
    K = np.empty((hs.size, game.M, game.n))
    L = np.empty((hs.size, game.M))
    cost = np.empty((hs.size, game.N))
    maps = []
    j = 0
    all_rows = slice(0, game.M)
    for k, st in enumerate(backward_steps(game, int(hs[-1]), references=False), start=1):
        maps.append(affine_maps(game, st))
        if progress is not None:
            progress(k)
        if k != hs[j]:
            continue
        K[j] = st.K
        strat = StackedProfile(game, st.K, own_offset_maps(maps, k, all_rows))
        L[j] = strat.offsets(1)
        cost[j] = closed_loop_costs(game, strat, x)
        j += 1
    limit_cost = limit.costs(x) if limit.ok else np.full(game.N, np.nan)
    return Sweep(hs, K, L, cost, limit_cost, limit)


def sweep_gains(game, hs, progress):
    """First-stage ``K_1(T)``, ``L_1(T)`` for every T in ``hs`` (sorted), constant references."""
    Tmax = int(hs[-1])
    n = game.n
    if _jit.use_for(game, Tmax):
        KL = compiled_recursion(game, Tmax, 3, stacklevel=4, keep_steps=hs)['KL_all']
        if progress is not None:
            progress(Tmax)
        return KL[:, :, :n], KL[:, :, n]
    K = np.empty((hs.size, game.M, n))
    L = np.empty((hs.size, game.M))
    j = 0
    for k, st in enumerate(backward_steps(game, Tmax), start=1):
        if progress is not None:
            progress(k)
        if k == hs[j]:
            K[j], L[j] = st.K, st.L
            j += 1
    return K, L

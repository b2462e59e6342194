"""
How far a horizon profile is from Nash: each player's exact best response and its gain.

Every player j plays its finite-horizon strategy ``u^j_t = K^j x_t + o^j_t``
(:class:`~lqgame_ros.core.strategy.FiniteHorizonStrategy`, offsets ``o^j_t``
from the reference windows). Holding the others fixed, player i faces a
single-player discounted LQ tracking problem on the augmented state
``z = [x; 1]``::

    z[t+1] = Ab_t z + Bb u,        Ab_t = [[A + B_o K_o, B_o o_t], [0, 1]],  Bb = [B^i; 0]
    cost   = 1/2 sum_t (delta^i)^(t-1) [z' Qb_t z + 2 z' Sb_t u + u' Rb u]
    e      = Cb_t z + D^i u,       Cb_t = [C + D_o K_o, D_o o_t - l^i_t]
    Qb_t   = Cb_t' Q^i Cb_t + sum_{j != i} [K^j, o^j_t]' R^{ij} [K^j, o^j_t]
    Sb_t   = Cb_t' Q^i D^i,        Rb = D^i' Q^i D^i + R^{ii}

(``_o`` stacks the other players.) From the stage ``t_s`` on which the
references settle, every matrix is constant and the optimum is the
stabilising solution of a discounted DARE (scipy, with the cross term
``s = Sb`` and ``A``, ``B`` scaled by ``sqrt(delta^i)``); the stages before
``t_s`` are one exact backward Riccati pass from that value. So the best
response is exact for constant and for time-varying references (a reference
sequence is held at its last value, so it always settles).

The gain ``J~^i - BR^i`` is computed directly, not as a difference of two
nearby costs: along the profile's own trajectory, player i's loss against its
optimum is the discounted sum of ``1/2 (u^i_t - u*_t)' H_t (u^i_t - u*_t)``
with ``H_t = Rb + delta^i Bb' V_{t+1} Bb`` (the performance-difference identity
of LQ control). It is therefore ``>= 0`` by construction and accurate to
relative rounding even when tiny; it is checked against ``J~^i - BR^i``.
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from .errors import GameError, SolverError
from .riccati import affine_maps, backward_steps
from .closedloop import StackedProfile
from .strategy import (FiniteHorizonStrategy, own_offset_maps, closed_loop_costs,
                       sweep as horizon_sweep)

__all__ = ['BestResponse', 'PlayerGap', 'NashGap', 'GapSweep', 'nash_gap', 'best_response',
           'gap_sweep',
           'Deviation']

# J~ - BR and the advantage sum are two exact routes to the same number; they must agree to this
# relative accuracy (of the larger cost) or the computation is refused as numerically unreliable.
CONSISTENCY_RTOL = 1e-7
# PBH test: an eigenvalue |lambda| >= 1 of the cost-free part is unobservable in the cost when the
# smallest singular value of [lambda I - a; q^(1/2)] is below this, relative to its norm.
PBH_RTOL = 1e-10


@dataclass(frozen=True, eq=False)
class BestResponse:
    """
    Player i's exact best response ``u^i_t = K_t x_t + L_t`` to the others' fixed strategies.

    Attributes
    ----------
    player : str
    K : ndarray, shape (m_i, n)
    L : ndarray, shape (m_i,)
        The stationary response, applied from stage ``from_stage`` on.
    from_stage : int
        First stage of the stationary part (1 for constant references: then
        ``K``, ``L`` are the whole response).
    K_transient : ndarray, shape (from_stage - 1, m_i, n)
    L_transient : ndarray, shape (from_stage - 1, m_i)
        Row ``t-1`` is the response at stage ``t < from_stage``.
    V : ndarray, shape (n+1, n+1)
        Optimal cost-to-go at stage 1: ``BR^i = 1/2 [x1; 1]' V [x1; 1]``.
    residual : float
        Relative residual of the stationary part's DARE (its solution checked).

    """

    player: str
    K: np.ndarray
    L: np.ndarray
    from_stage: int
    K_transient: np.ndarray
    L_transient: np.ndarray
    V: np.ndarray
    residual: float = math.nan

    def gains(self, t):
        """``(K_t, L_t)`` at stage ``t >= 1``."""
        if t < self.from_stage:
            return self.K_transient[t - 1], self.L_transient[t - 1]
        return self.K, self.L

    def control(self, x, t):
        """``u^i_t = K_t x + L_t``."""
        K, L = self.gains(t)
        return K @ x + L

    def cost(self, x):
        """Optimal cost from stage 1 at ``x``: ``1/2 [x; 1]' V [x; 1]``."""
        z = np.append(np.asarray(x, dtype=float), 1.0)
        return float(0.5 * z @ self.V @ z)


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


def _problem(game, strategy, i, t):
    """
    Return the augmented matrices ``Ab, Bb, Qb, Sb, Rb`` of player i's problem at stage t.

    And ``Phi``, ``Kz``.

    ``Phi`` is the profile's own augmented closed loop, ``Kz = [K^i, o^i_t]`` its applied gain.
    """
    n = game.n
    sl = game.slices[i]
    own = np.zeros(game.M, dtype=bool)
    own[sl] = True
    K = np.asarray(strategy.K, dtype=float)
    o = np.asarray(strategy.offsets(t), dtype=float)
    # the others' rows, player i's zeroed
    Ko, oo = K * ~own[:, None], o * ~own
    ref = game.references(t, 1)[0][i]
    Ab = np.zeros((n + 1, n + 1))
    Ab[:n, :n] = game.A + game.B @ Ko
    Ab[:n, n] = game.B @ oo
    Ab[n, n] = 1.0
    Bb = np.zeros((n + 1, int(own.sum())))
    Bb[:n] = game.B[:, sl]
    Cb = np.hstack([game.C + game.D @ Ko, (game.D @ oo - ref)[:, None]])
    Uo = np.hstack([Ko, oo[:, None]])
    Qi, Di = game.Q[i], game.D[:, sl]
    Qb = Cb.T @ Qi @ Cb + Uo.T @ game.Rblk[i] @ Uo
    Sb = Cb.T @ Qi @ Di
    Rb = Di.T @ Qi @ Di + game.players[i].R[i]
    Kz = np.hstack([K[sl], o[sl][:, None]])
    Phi = Ab + Bb @ Kz
    return Ab, Bb, 0.5 * (Qb + Qb.T), Sb, 0.5 * (Rb + Rb.T), Phi, Kz


def _who(game, i):
    return f'best response of player {game.names[i]}'


def _tail_value(game, i, Ab, Bb, Qb, Sb, Rb, affine):
    """
    Stationary optimum ``(V, Kz, H)`` of the settled problem by scipy's discounted DARE.

    With a zero affine part the x-block alone is solved (the constant state's
    block of V is zero); otherwise the augmented problem, whose constant mode
    is stable after the discount scaling only for ``delta < 1``.
    """
    n = game.n
    dlt = game.delta[i]
    if affine and dlt >= 1.0:
        raise GameError(f'players[{i}].discount',
                        'is 1 and the profile leaves a constant offset from stage '
                        f'{game.reference_settles_at} '
                        f'on, so {game.names[i]}\'s undiscounted cost is infinite under every '
                        'strategy and the '
                        'gap is undefined', 'give it a discount below 1 (or zero references)')
    k = n + 1 if affine else n
    a, b = math.sqrt(dlt) * Ab[:k, :k], math.sqrt(dlt) * Bb[:k]
    q, s, r = Qb[:k, :k], Sb[:k], Rb
    _check_detectable(game, i, a, b, q, s, r)
    try:
        X = solve_discrete_are(a, b, q, r, s=s)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise SolverError(f'{_who(game, i)}: scipy\'s discounted DARE has no stabilising solution '
                          f'({err}); '
                          'the player cannot stabilise the loop the others leave it (sqrt(delta) '
                          '(A + B_o K_o)'
                          ' has a mode its B cannot reach)') from None
    X = 0.5 * (X + X.T)
    H = r + b.T @ X @ b
    Kz = -np.linalg.solve(H, b.T @ X @ a + s.T)
    if not np.all(np.isfinite(X)) or np.max(np.abs(np.linalg.eigvals(a + b @ Kz))) >= 1.0:
        raise SolverError(f'{_who(game, i)}: scipy\'s DARE returned no stabilising solution; the '
                          'game is too '
                          'ill-conditioned for the gap')
    V = np.zeros((n + 1, n + 1))
    V[:k, :k] = X
    KL = np.zeros((Bb.shape[1], n + 1))
    KL[:, :k] = Kz
    res = float(_dare_residual(a[None], b, q[None], s[None], r, X[None])[0])
    return V, KL, res


def _check_detectable(game, i, a, b, q, s, r):
    """
    Refuse when a mode with ``|lambda| >= 1`` is invisible in the cost.

    The DARE's answer is then no optimum.
    """
    RinvS = np.linalg.solve(r, s.T)
    a_s = a - b @ RinvS
    q_s = q - s @ RinvS
    w, V = np.linalg.eigh(0.5 * (q_s + q_s.T))
    root = (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T
    for lam in np.linalg.eigvals(a_s):
        if abs(lam) < 1.0:
            continue
        M = np.vstack([lam * np.eye(a_s.shape[0]) - a_s, root])
        sv = np.linalg.svd(M, compute_uv=False)
        if sv[-1] <= PBH_RTOL * max(sv[0], 1.0):
            raise SolverError(f'{_who(game, i)}: a mode of the loop the others leave it '
                              '(eigenvalue '
                              f'{complex(lam) / math.sqrt(game.delta[i]):.4g} before discounting) '
                              'does not reach '
                              f'{game.names[i]}\'s cost, so the stabilising DARE solution is not '
                              'its optimum; '
                              f'give Q^i or R^ij weight on what that mode moves')


def best_response(game, strategy, i):
    """
    Player ``i``'s exact best response to the others' strategies in ``strategy``.

    Parameters
    ----------
    game : Game
        The validated game.
    strategy : FiniteHorizonStrategy
        (or any profile with ``K``, ``offsets(t)`` and ``settles_at``).
    i : int or str
        The deviating player.

    Returns
    -------
    BestResponse
        Its gains per stage and the optimal cost-to-go ``V`` at stage 1.

    Raises
    ------
    GameError
        ``players[i].discount`` is 1 while the settled profile has a constant
        offset (every strategy then has infinite cost).
    SolverError
        The DARE has no stabilising solution, or a mode with ``|lambda| >= 1``
        does not reach the player's cost (the DARE would not give the optimum).

    """
    return _best_response(game, strategy, game.index(i))[0]


def _best_response(game, strategy, i):
    n = game.n
    ts = int(strategy.settles_at)
    Ab, Bb, Qb, Sb, Rb, _, _ = _problem(game, strategy, i, ts)
    affine = bool(np.any(Ab[:n, n]) or np.any(Qb[:n, n]) or Qb[n, n] != 0.0 or np.any(Sb[n]))
    V, KL, res = _tail_value(game, i, Ab, Bb, Qb, Sb, Rb, affine)
    dlt = game.delta[i]
    H_tail = Rb + dlt * Bb.T @ V @ Bb
    m = Bb.shape[1]
    Kt = np.empty((ts - 1, m, n))
    Lt = np.empty((ts - 1, m))
    Hs = [None] * (ts - 1)
    Vt = V
    # exact backward pass over the transient stages
    for t in range(ts - 1, 0, -1):
        Ab, Bb, Qb, Sb, Rb, _, _ = _problem(game, strategy, i, t)
        H = Rb + dlt * Bb.T @ Vt @ Bb
        G = Sb.T + dlt * Bb.T @ Vt @ Ab
        try:
            Kz = -np.linalg.solve(H, G)
        except np.linalg.LinAlgError:
            raise SolverError(f'{_who(game, i)}: singular Hessian at stage {t}') from None
        Vt = Qb + dlt * Ab.T @ Vt @ Ab + G.T @ Kz
        Vt = 0.5 * (Vt + Vt.T)
        Kt[t - 1], Lt[t - 1], Hs[t - 1] = Kz[:, :n], Kz[:, n], H
    br = BestResponse(player=game.names[i], K=KL[:, :n], L=KL[:, n], from_stage=ts, K_transient=Kt,
                      L_transient=Lt, V=Vt, residual=res)
    return br, Hs, H_tail


def _advantage(game, strategy, i, br, Hs, H_tail, x):
    """
    Return ``J~^i - BR^i`` as a discounted sum along the profile's trajectory.

    The sum is of ``1/2 (u - u*)' H (u - u*)``.
    """
    n = game.n
    dlt = game.delta[i]
    ts = br.from_stage
    z = np.append(x, 1.0)
    head, disc = 0.0, 1.0
    for t in range(1, ts):
        _, _, _, _, _, Phi, Kz = _problem(game, strategy, i, t)
        d = (Kz - np.hstack([br.K_transient[t - 1], br.L_transient[t - 1][:, None]])) @ z
        head += disc * 0.5 * d @ Hs[t - 1] @ d
        disc *= dlt
        z = Phi @ z
    _, _, _, _, _, Phi, Kz = _problem(game, strategy, i, ts)
    dK = Kz - np.hstack([br.K, br.L[:, None]])
    W = dK.T @ H_tail @ dK
    rho = np.max(np.abs(np.linalg.eigvals(Phi[:n, :n])))
    affine = bool(np.any(Phi[:n, n]) or np.any(dK[:, n]))
    if math.sqrt(dlt) * rho >= 1.0 or (dlt >= 1.0 and affine):
        return math.inf
    if dlt >= 1.0:
        G = solve_discrete_lyapunov(Phi[:n, :n].T, W[:n, :n])
        tail = 0.5 * z[:n] @ G @ z[:n]
    else:
        G = solve_discrete_lyapunov(math.sqrt(dlt) * Phi.T, W)
        tail = 0.5 * z @ G @ z
    return head + disc * max(float(tail), 0.0)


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
        br, Hs, H_tail = _best_response(game, strategy, i)
        br_cost = br.cost(x)
        gap = _advantage(game, strategy, i, br, Hs, H_tail, x)
        if not math.isfinite(cost[i]):
            gap = math.inf
        else:
            diff = cost[i] - br_cost
            scale = max(abs(cost[i]), abs(br_cost), np.finfo(float).tiny)
            if not abs(diff - gap) <= CONSISTENCY_RTOL * scale:
                raise SolverError(f'{_who(game, i)}: J~ - BR = {diff:.6g} but the advantage sum '
                                  'gives '
                                  f'{gap:.6g}; the problem is too ill-conditioned for an '
                                  'exact gap')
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
                br, gp, res, good = _player_gap_many(game, sweep.K, sweep.L, sweep.cost[:, i],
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


# ---------------------------------------------------------------------------
# the gap of many stationary profiles at once (a sweep with constant references)
# ---------------------------------------------------------------------------

# SDA iterations: stop when the relative change of every iterate is below this
_SDA_RTOL = 1e-15
_SDA_MAX_ITER = 80
# a batched DARE solution is accepted when its relative residual is below this; else scipy's
DARE_RESIDUAL_RTOL = 1e-10


def _batched_problem(game, K, L, i):
    """
    Player i's augmented problem for every stationary profile: ``Ab, Bb, Qb, Sb, Rb, Kz``.

    ``K`` (k, M, n), ``L`` (k, M); shapes (k, n1, n1), (n1, m), (k, n1, n1),
    (k, n1, m), (m, m), (k, m, n1) (the batched :func:`_problem` at stage 1).
    """
    n, k = game.n, K.shape[0]
    sl = game.slices[i]
    own = np.zeros(game.M, dtype=bool)
    own[sl] = True
    Ko, oo = K * ~own[None, :, None], L * ~own[None, :]
    lref = game.references(1, 1)[0][i]
    Ab = np.zeros((k, n + 1, n + 1))
    Ab[:, :n, :n] = game.A + game.B @ Ko
    Ab[:, :n, n] = oo @ game.B.T
    Ab[:, n, n] = 1.0
    Bb = np.zeros((n + 1, sl.stop - sl.start))
    Bb[:n] = game.B[:, sl]
    Cb = np.concatenate([game.C + game.D @ Ko, (oo @ game.D.T - lref)[:, :, None]], axis=2)
    Uo = np.concatenate([Ko, oo[:, :, None]], axis=2)
    Qi, Di = game.Q[i], game.D[:, sl]
    Qb = np.swapaxes(Cb, 1, 2) @ Qi @ Cb + np.swapaxes(Uo, 1, 2) @ game.Rblk[i] @ Uo
    Sb = np.swapaxes(Cb, 1, 2) @ (Qi @ Di)
    Rb = Di.T @ Qi @ Di + game.players[i].R[i]
    Kz = np.concatenate([K[:, sl], L[:, sl, None]], axis=2)
    return Ab, Bb, 0.5 * (Qb + np.swapaxes(Qb, 1, 2)), Sb, 0.5 * (Rb + Rb.T), Kz


def _sda(a, g, h):
    """
    Stabilising solutions of ``X = a'Xa - a'Xg(I + gX)^{-1}... + h`` by doubling, batched.

    The structure-preserving doubling algorithm on ``(a, g, h)`` (``g = b r^-1 b'``,
    ``h = q - s r^-1 s'``, ``a`` the cross-term-free closed loop); returns
    ``X`` (k, d, d) and a flag per problem that the iteration settled.
    """
    d = a.shape[-1]
    eye = np.eye(d)
    done = np.zeros(a.shape[0], dtype=bool)
    for _ in range(_SDA_MAX_ITER):
        W = eye + g @ h
        Wa = np.linalg.solve(W, a)                       # (I + G H)^{-1} A
        Wg = np.linalg.solve(W, g)                       # (I + G H)^{-1} G
        aT = np.swapaxes(a, 1, 2)
        h_new = h + aT @ h @ Wa
        g = g + a @ Wg @ aT
        a = a @ Wa
        h_new = 0.5 * (h_new + np.swapaxes(h_new, 1, 2))
        g = 0.5 * (g + np.swapaxes(g, 1, 2))
        change = np.abs(h_new - h).max(axis=(1, 2))
        scale = np.maximum(np.abs(h_new).max(axis=(1, 2)), np.finfo(float).tiny)
        h = h_new
        done = change <= _SDA_RTOL * scale
        if done.all():
            break
    return h, done & np.all(np.isfinite(h), axis=(1, 2))


def _dare_residual(a, b, q, s, r, X):
    """Relative residual ``|a'Xa - (a'Xb + s)(r + b'Xb)^-1 (b'Xa + s') + q - X| / |X|``."""
    aT = np.swapaxes(a, 1, 2)
    bT = b.T
    G = aT @ X @ b + s
    H = r + bT @ X @ b
    rhs = aT @ X @ a - G @ np.linalg.solve(H, np.swapaxes(G, 1, 2)) + q
    num = np.sqrt(np.sum((rhs - X) ** 2, axis=(1, 2)))
    den = np.maximum(np.sqrt(np.sum(X ** 2, axis=(1, 2))), np.finfo(float).tiny)
    return num / den


def _smith(F, W):
    """Solutions of ``G = W + F' G F`` by squared Smith doubling, batched (spectral radius < 1)."""
    G = W.copy()
    FT = np.swapaxes(F, 1, 2)
    for _ in range(64):
        step = FT @ G @ F
        G_new = G + step
        small = np.abs(step).max(axis=(1, 2)) <= 1e-17 * np.maximum(
            np.abs(G_new).max(axis=(1, 2)), np.finfo(float).tiny)
        G = G_new
        F = F @ F
        FT = np.swapaxes(F, 1, 2)
        if small.all():
            break
    return G


def _detectable_batched(a_s, q_s):
    """Return per problem False when a mode with |lambda| >= 1 is invisible in the cost (PBH)."""
    k, d = a_s.shape[0], a_s.shape[1]
    ok = np.ones(k, dtype=bool)
    lam = np.linalg.eigvals(a_s)                        # (k, d)
    bad = np.abs(lam) >= 1.0
    if not bad.any():
        return ok
    w, V = np.linalg.eigh(q_s)
    root = (V * np.sqrt(np.clip(w, 0.0, None))[:, None, :]) @ np.swapaxes(V, 1, 2)
    pk, pe = np.nonzero(bad)
    Mx = np.concatenate([lam[pk, pe][:, None, None] * np.eye(d) - a_s[pk],
                         root[pk].astype(complex)], axis=1)
    sv = np.linalg.svd(Mx, compute_uv=False)
    fails = sv[:, -1] <= PBH_RTOL * np.maximum(sv[:, 0], 1.0)
    ok[pk[fails]] = False
    return ok


def batched_dare(game, K, L, i, problem=None):
    """
    Solve player i's discounted best-response DARE for many stationary profiles at once.

    Parameters
    ----------
    game : Game
        With constant references.
    K : ndarray, shape (k, M, n)
        The stacked gains of the k profiles.
    L : ndarray, shape (k, M)
        The profiles (a sweep's first-stage gains).
    i : int
        The player whose best response is solved (index).
    problem : tuple, optional
        ``_batched_problem(game, K, L, i)`` if already built.

    Returns
    -------
    a, b, q, s, r, X, ok
        The scaled problem ``X = a'Xa - (a'Xb + s)(r + b'Xb)^{-1}(b'Xa + s') + q``
        of each profile, its solution by batched doubling and a flag per
        profile: the iteration settled and no mode with ``|lambda| >= 1``
        escapes the cost (the solution is then the optimum).

    """
    n = game.n
    dlt = game.delta[i]
    Ab, Bb, Qb, Sb, Rb = (problem or _batched_problem(game, K, L, i))[:5]
    d = n + 1 if dlt < 1.0 else n
    sq = math.sqrt(dlt)
    a, b = sq * Ab[:, :d, :d], sq * Bb[:d]
    q, s, r = Qb[:, :d, :d], Sb[:, :d], Rb
    RinvS = np.linalg.solve(r, np.swapaxes(s, 1, 2))           # (k, m, d)
    a_s, q_s = a - b @ RinvS, q - s @ RinvS
    q_s = 0.5 * (q_s + np.swapaxes(q_s, 1, 2))
    g = b @ np.linalg.solve(r, b.T)
    ok = _detectable_batched(a_s, q_s)
    X, settled = _sda(a_s, np.broadcast_to(g, a_s.shape).copy(), q_s)
    return a, b, q, s, r, X, ok & settled


def _player_gap_many(game, K, L, cost, x, i):
    """
    Player i's ``BR`` and gap for every stationary profile; NaN where the batch cannot vouch.

    Returns ``br`` (k,), ``gap`` (k,), ``residual`` (k,) and ``ok`` (k,): the
    profiles not ``ok`` go through :func:`nash_gap` (scipy's DARE) instead.
    """
    n, k = game.n, K.shape[0]
    dlt = game.delta[i]
    sq = math.sqrt(dlt)
    Ab, Bb, Qb, Sb, Rb, Kz = _batched_problem(game, K, L, i)
    a, b, q, s, r, X, ok = batched_dare(game, K, L, i, (Ab, Bb, Qb, Sb, Rb))
    d = a.shape[-1]
    H = r + b.T @ X @ b
    Kopt = -np.linalg.solve(H, b.T @ X @ a + np.swapaxes(s, 1, 2))   # (k, m, d)
    F = a + b @ Kopt
    # a diverging X (A = 3I, B = 0): nash_gap says why
    finite = np.all(np.isfinite(F), axis=(1, 2))
    rho = np.full(k, math.inf)
    if finite.any():
        rho[finite] = np.abs(np.linalg.eigvals(F[finite])).max(axis=1)
    residual = _dare_residual(a, b, q, s, r, X)
    ok &= (rho < 1.0) & (residual <= DARE_RESIDUAL_RTOL)
    if dlt >= 1.0:      # an affine part makes every undiscounted cost infinite: nash_gap says so
        ok &= ~(np.any(Ab[:, :n, n] != 0, axis=1) | np.any(Qb[:, :n, n] != 0, axis=1)
                | (Qb[:, n, n] != 0) | np.any(Sb[:, n] != 0, axis=1))
    z = np.append(x, 1.0)[:d]
    br = 0.5 * np.einsum('i,kij,j->k', z, X, z)
    dK = Kz[:, :, :d] - Kopt
    W = np.swapaxes(dK, 1, 2) @ H @ dK
    Phi = Ab[:, :d, :d] + Bb[:d] @ Kz[:, :, :d]
    prho = np.abs(np.linalg.eigvals(Phi[:, :n, :n])).max(axis=1)
    stable = sq * prho < 1.0
    gap = np.full(k, math.inf)
    if stable.any():
        G = _smith(sq * Phi[stable], W[stable])
        gap[stable] = np.maximum(0.5 * np.einsum('i,kij,j->k', z, G, z), 0.0)
    with np.errstate(invalid='ignore'):
        finite = np.isfinite(cost)
        diff = cost - br
        scale = np.maximum(np.maximum(np.abs(cost), np.abs(br)), np.finfo(float).tiny)
        agree = np.abs(diff - gap) <= CONSISTENCY_RTOL * scale
    ok &= np.where(finite, agree, ~stable)
    gap = np.where(finite, gap, math.inf)
    return br, gap, residual, ok

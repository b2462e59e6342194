"""The finite-horizon strategy, closed-loop costs and horizon sweeps.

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
from scipy.linalg import solve_discrete_lyapunov

from .errors import GameError
from .limit import limit_fne
from . import _jit
from .riccati import _Consts, affine_maps, backward_steps, compiled_recursion, step

__all__ = ['FiniteHorizonStrategy', 'PlayerStrategy', 'closed_loop_costs', 'stationary_costs',
           'simulate', 'Trajectory', 'Sweep', 'sweep', 'stage_costs', 'output_stage_costs']


@dataclass(frozen=True, eq=False)
class PlayerStrategy:
    """What one player applies: ``u^i_t = K x_t + offset(t)``.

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
        object.__setattr__(self, '_map', None if self.W is None else _OffsetMap(self.game, self.W))

    def offset(self, t):
        """``L^i_1(T^i)`` of the auxiliary game solved at stage ``t``."""
        return self.L if self._map is None else self._map(t)

    def control(self, x, t):
        return self.K @ x + self.offset(t)


class _OffsetMap:
    """``t -> W @ [l_t; ...; l_{t+k-1}]`` for a stacked map ``W`` (m, k, N*p), O(k N p) per stage.

    The references are laid out once, padded with their settled value
    (memory O((settle + k) N p)), so a window is a view, not a new array; from
    the stage the references settle on, the offset is one cached vector.
    """

    def __init__(self, game, W):
        m, k, _ = W.shape
        self.settle = game.reference_settles_at
        self.k = k
        self.W = W.reshape(m, -1)
        self.padded = game.references(1, self.settle + k - 1).reshape(self.settle + k - 1, -1)
        self.settled = self._apply(self.settle)

    def _apply(self, t):
        return self.W @ self.padded[t - 1:t - 1 + self.k].reshape(-1)

    def __call__(self, t):
        return self.settled if t >= self.settle else self._apply(t)


def _own_offset_maps(maps, T, rows):
    """Rows ``rows`` of the linear map from ``l_1..l_T`` to ``L_1`` of the T-stage game.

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


def _limit_offset_map(game, limit, rows):
    """Offset map of the limiting FNE for a time-varying reference (window up to the settle stage)."""
    consts = _Consts(game)
    z = np.zeros((game.N, game.p))
    st = step(consts, limit.P, np.zeros((game.N, game.n)), np.zeros(game.N), z,
              lambda: ('the limit (K*, P*)', None, None))
    mp = affine_maps(game, st)
    k = max(game.reference_settles_at, 2)
    W = np.empty((rows.stop - rows.start, k, mp.c.shape[1]))
    W[:, 0] = mp.c[rows]
    lam = mp.a[rows]
    for j in range(2, k):
        W[:, j - 1] = lam @ mp.Psi
        lam = lam @ mp.Phi
    # every stage from the window's last entry on holds the settled value
    W[:, k - 1] = lam @ np.linalg.solve(np.eye(mp.Phi.shape[0]) - mp.Phi, mp.Psi)
    return W


class FiniteHorizonStrategy:
    """The profile of finite-horizon strategies for given player horizons.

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
                raise GameError('horizons', f'need one horizon per player ({game.N}), got {len(horizons)}',
                                f'give them in game order ({", ".join(game.names)}) or as a name -> horizon mapping')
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
                                W[i] = _own_offset_maps(maps, k, sl)
        for i, T in enumerate(horizons):
            if T == math.inf:
                sl = game.slices[i]
                K[sl] = limit.K[sl]
                if constant:
                    if limit.L is None:
                        raise GameError('horizon', 'the limiting affine part does not exist for this game')
                    L[sl] = limit.L[sl]
                else:
                    W[i] = _limit_offset_map(game, limit, sl)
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


def output_stage_costs(game, y, u, t=1):
    """Undiscounted stage costs ``1/2[(y_t-l^i_t)'Q^i(y_t-l^i_t) + sum_j u^j_t'R^{ij}u^j_t]`` of outputs.

    The one stage-cost formula: the plant, ``lqgame evaluate``, the plots
    and :func:`simulate` all use it.

    Parameters
    ----------
    game : Game
    y : array_like, shape (p,) or (S, p)
        Outputs of stages ``t, t+1, ...``.
    u : array_like, shape (M,) or (S, M)
        Stacked controls of the same stages.
    t : int, optional
        The stage of the first row.

    Returns
    -------
    ndarray, shape (N,) or (S, N)
        Row k: every player's cost of stage ``t + k``.
    """
    y, u = np.asarray(y, dtype=float), np.asarray(u, dtype=float)
    if y.ndim == 1:
        return output_stage_costs(game, y[None, :], u[None, :], t)[0]
    e = y[:, None, :] - game.references(t, len(y))
    return 0.5 * (np.einsum('sip,ipq,siq->si', e, game.Q, e) + np.einsum('sj,ijk,sk->si', u, game.Rblk, u))


def stage_costs(game, x, u, t):
    """Undiscounted stage costs of every player at state ``x`` and stacked control ``u`` (see
    :func:`output_stage_costs`)."""
    return output_stage_costs(game, game.C @ x + game.D @ u, u, t)


def stationary_costs(game, K, L, x, t=1):
    """Infinite-horizon discounted costs of the stationary profile ``u = K x + L``.

    Evaluated with the reference held at ``l_t`` for every later stage,
    by a discounted Lyapunov equation on the augmented state ``z = [x; 1]``::

        V^i = W^i + delta^i Phi' V^i Phi,   cost^i = 1/2 z' V^i z

    Returns ``inf`` for a player whose discounted cost diverges (closed loop
    not stable enough for its discount, or an undiscounted player with a
    non-zero affine part).
    """
    n = game.n
    F = game.A + game.B @ K
    G = game.C + game.D @ K
    l = game.references(t, 1)[0]
    Phi = np.zeros((n + 1, n + 1))
    Phi[:n, :n] = F
    Phi[:n, n] = game.B @ L
    Phi[n, n] = 1.0
    U = np.hstack([K, L[:, None]])
    z = np.append(x, 1.0)
    rho_F = np.max(np.abs(np.linalg.eigvals(F)))
    out = np.empty(game.N)
    for i in range(game.N):
        dlt = game.delta[i]
        E = np.hstack([G, (game.D @ L - l[i])[:, None]])
        Wi = E.T @ game.Q[i] @ E + U.T @ game.Rblk[i] @ U
        affine = bool(np.any(L) or np.any(l[i]))
        if math.sqrt(dlt) * rho_F >= 1.0 or (dlt == 1.0 and affine):
            out[i] = np.inf
            continue
        if dlt == 1.0:  # zero affine part: the x-block alone
            V = solve_discrete_lyapunov(F.T, Wi[:n, :n])
            out[i] = 0.5 * x @ V @ x
        else:
            V = solve_discrete_lyapunov(math.sqrt(dlt) * Phi.T, Wi)
            out[i] = 0.5 * z @ V @ z
    return out


# Largest augmented state size n+1 whose Lyapunov equations are solved as one
# batched Kronecker system ((n+1)^2 unknowns each); larger ones use scipy.
_KRON_MAX = 8


def _stationary_costs_many(game, K, L, x, t=1):
    """:func:`stationary_costs` for many profiles at once: ``K`` (k, M, n), ``L`` (k, M) -> (k, N).

    For small games every discounted Lyapunov equation ``V = W + delta Phi'V Phi``
    of every profile and player is one batched linear solve
    ``(I - delta Phi' (x) Phi') vec V = vec W`` (row-major vec); this is what
    makes a horizon sweep cost about one recursion. Players that are
    undiscounted, or profiles not stable enough for the discount, go through
    :func:`stationary_costs`.
    """
    k, n, N = K.shape[0], game.n, game.N
    n1 = n + 1
    if k == 0:
        return np.empty((0, N))
    if n1 > _KRON_MAX or np.any(game.delta >= 1.0):
        return np.array([stationary_costs(game, K[j], L[j], x, t) for j in range(k)])
    F = game.A + game.B @ K                                     # (k, n, n)
    G = game.C + game.D @ K                                     # (k, p, n)
    l = game.references(t, 1)[0]                                # (N, p)
    Phi = np.zeros((k, n1, n1))
    Phi[:, :n, :n] = F
    Phi[:, :n, n] = L @ game.B.T
    Phi[:, n, n] = 1.0
    U = np.concatenate([K, L[:, :, None]], axis=2)              # (k, M, n1)
    E = np.empty((k, N, game.p, n1))
    E[:, :, :, :n] = G[:, None]
    E[:, :, :, n] = (L @ game.D.T)[:, None, :] - l[None]
    W = (np.swapaxes(E, 2, 3) @ game.Q[None] @ E
         + np.swapaxes(U, 1, 2)[:, None] @ game.Rblk[None] @ U[:, None])   # (k, N, n1, n1)
    PhiT = np.swapaxes(Phi, 1, 2)
    kron = (PhiT[:, :, None, :, None] * PhiT[:, None, :, None, :]).reshape(k, n1 * n1, n1 * n1)
    lhs = np.eye(n1 * n1) - game.delta[None, :, None, None] * kron[:, None]      # (k, N, n1^2, n1^2)
    rho = np.max(np.abs(np.linalg.eigvals(F)), axis=1)         # (k,)
    stable = np.sqrt(game.delta)[None, :] * rho[:, None] < 1.0  # (k, N)
    out = np.full((k, N), np.inf)
    z = np.append(x, 1.0)
    zz = np.outer(z, z).reshape(-1)
    if np.any(stable):
        vecV = np.linalg.solve(lhs[stable], W[stable].reshape(-1, n1 * n1, 1))[..., 0]
        out[stable] = 0.5 * vecV @ zz
    return out


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated run: ``x`` (S+1, n), ``u`` (S, M), ``y`` (S, p), ``cost`` (N,) over the S stages."""

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    cost: np.ndarray


def simulate(game, strategy, stages, x0=None):
    """Play ``strategy`` for ``stages`` stages; ``cost`` is the discounted cost over those stages."""
    x = game.require_x0(x0)
    X = np.empty((stages + 1, game.n))
    U = np.empty((stages, game.M))
    Y = np.empty((stages, game.p))
    cost = np.zeros(game.N)
    X[0] = x
    disc = np.ones(game.N)
    for t in range(1, stages + 1):
        u = strategy.controls(x, t)
        U[t - 1] = u
        Y[t - 1] = game.C @ x + game.D @ u
        cost += disc * stage_costs(game, x, u, t)
        disc = disc * game.delta
        x = game.A @ x + game.B @ u
        X[t] = x
    return Trajectory(X, U, Y, cost)


def closed_loop_costs(game, strategy, x0=None):
    """Infinite-horizon discounted cost of every player under ``strategy``.

    Exact: the stages before the references settle are summed explicitly,
    the rest by the discounted Lyapunov equation (:func:`stationary_costs`).
    """
    x = game.require_x0(x0)
    ts = strategy.settles_at
    head = np.zeros(game.N)
    if ts > 1:
        tr = simulate(game, strategy, ts - 1, x)
        head, x = tr.cost, tr.x[-1]
    tail = stationary_costs(game, strategy.K, strategy.offsets(ts), x, ts)
    return head + game.delta ** (ts - 1) * tail


@dataclass(frozen=True, eq=False)
class Sweep:
    """Horizon sweep with every player at the same ``T``.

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
    """Sweep ``T`` over ``horizons`` with ONE backward recursion (paper, proof of Lemma 3).

    Parameters
    ----------
    game : Game
    horizons : iterable of int
    x0 : array_like, optional
    limit : LimitFNE, optional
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
        K, L = _sweep_gains(game, hs, progress)
        cost = _stationary_costs_many(game, K, L, x)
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
        strat = _FixedMapStrategy(game, st.K, _own_offset_maps(maps, k, all_rows))
        L[j] = strat.offsets(1)
        cost[j] = closed_loop_costs(game, strat, x)
        j += 1
    limit_cost = limit.costs(x) if limit.ok else np.full(game.N, np.nan)
    return Sweep(hs, K, L, cost, limit_cost, limit)


def _sweep_gains(game, hs, progress):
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


class _FixedMapStrategy:
    """Every player at the same horizon: stacked gains and one stacked offset map."""

    def __init__(self, game, K, W):
        self.game, self.K, self.W = game, K, W
        self.settles_at = game.reference_settles_at
        self.offsets = _OffsetMap(game, W)

    def controls(self, x, t):
        return self.K @ x + self.offsets(t)

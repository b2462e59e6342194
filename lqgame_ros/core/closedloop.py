"""
Closed-loop evaluation of a strategy profile: simulation, stage costs, infinite-horizon costs.

A profile is anything with stacked gains ``K`` (M, n), offsets ``offsets(t)``
(M,), ``controls(x, t)`` and ``settles_at`` (the stage from which the offsets
no longer change): a :class:`~lqgame_ros.core.strategy.FiniteHorizonStrategy`,
or a :class:`StackedProfile`. Nothing here solves a game, so both the
finite-horizon strategies (:mod:`.strategy`) and the limiting FNE
(:mod:`.limit`) use it.
"""

import math
from dataclasses import dataclass

import numpy as np

__all__ = ['output_stage_costs', 'stage_costs', 'stationary_costs', 'simulate',
           'closed_loop_costs', 'Trajectory', 'StackedProfile']


def output_stage_costs(game, y, u, t=1):
    """
    Return the undiscounted stage costs of outputs ``y`` and controls ``u``.

    Player i's cost of a stage is
    ``1/2[(y_t-l^i_t)'Q^i(y_t-l^i_t) + sum_j u^j_t'R^{ij}u^j_t]``.

    The one stage-cost formula: the plant, ``lqgame evaluate``, the plots
    and :func:`simulate` all use it.

    Parameters
    ----------
    game : Game
        The validated game.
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
    return 0.5 * (np.einsum('sip,ipq,siq->si', e, game.Q, e)
                  + np.einsum('sj,ijk,sk->si', u, game.Rblk, u))


def stage_costs(game, x, u, t):
    """
    Return the undiscounted stage costs at state ``x`` and stacked control ``u``.

    Every player's, by :func:`output_stage_costs`.
    """
    return output_stage_costs(game, game.C @ x + game.D @ u, u, t)


def stationary_costs(game, K, L, x, t=1):
    """
    Infinite-horizon discounted costs of the stationary profile ``u = K x + L``.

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
    ref = game.references(t, 1)[0]
    Phi = np.zeros((n + 1, n + 1))
    Phi[:n, :n] = F
    Phi[:n, n] = game.B @ L
    Phi[n, n] = 1.0
    U = np.hstack([K, L[:, None]])
    # here: a plant computing stage costs needs no scipy
    from scipy.linalg import solve_discrete_lyapunov
    z = np.append(x, 1.0)
    rho_F = np.max(np.abs(np.linalg.eigvals(F)))
    out = np.empty(game.N)
    for i in range(game.N):
        dlt = game.delta[i]
        E = np.hstack([G, (game.D @ L - ref[i])[:, None]])
        Wi = E.T @ game.Q[i] @ E + U.T @ game.Rblk[i] @ U
        affine = bool(np.any(L) or np.any(ref[i]))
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


def stationary_costs_many(game, K, L, x, t=1):
    """
    :func:`stationary_costs` for many profiles at once: ``K`` (k, M, n), ``L`` (k, M) -> (k, N).

    ``x`` is one state (n,) or one per profile (k, n).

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
    xs = np.broadcast_to(np.asarray(x, dtype=float), (k, n))    # one x, or one per profile
    if n1 > _KRON_MAX or np.any(game.delta >= 1.0):
        return np.array([stationary_costs(game, K[j], L[j], xs[j], t) for j in range(k)])
    F = game.A + game.B @ K                                     # (k, n, n)
    G = game.C + game.D @ K                                     # (k, p, n)
    ref = game.references(t, 1)[0]                                # (N, p)
    Phi = np.zeros((k, n1, n1))
    Phi[:, :n, :n] = F
    Phi[:, :n, n] = L @ game.B.T
    Phi[:, n, n] = 1.0
    U = np.concatenate([K, L[:, :, None]], axis=2)              # (k, M, n1)
    E = np.empty((k, N, game.p, n1))
    E[:, :, :, :n] = G[:, None]
    E[:, :, :, n] = (L @ game.D.T)[:, None, :] - ref[None]
    W = (np.swapaxes(E, 2, 3) @ game.Q[None] @ E
         + np.swapaxes(U, 1, 2)[:, None] @ game.Rblk[None] @ U[:, None])   # (k, N, n1, n1)
    PhiT = np.swapaxes(Phi, 1, 2)
    kron = (PhiT[:, :, None, :, None] * PhiT[:, None, :, None, :]).reshape(k, n1 * n1, n1 * n1)
    # (k, N, n1^2, n1^2)
    lhs = np.eye(n1 * n1) - game.delta[None, :, None, None] * kron[:, None]
    rho = np.max(np.abs(np.linalg.eigvals(F)), axis=1)         # (k,)
    stable = np.sqrt(game.delta)[None, :] * rho[:, None] < 1.0  # (k, N)
    out = np.full((k, N), np.inf)
    z = np.concatenate([xs, np.ones((k, 1))], axis=1)
    zz = np.broadcast_to((z[:, :, None] * z[:, None, :]).reshape(k, 1, -1), (k, N, n1 * n1))
    if np.any(stable):
        vecV = np.linalg.solve(lhs[stable], W[stable].reshape(-1, n1 * n1, 1))[..., 0]
        out[stable] = 0.5 * np.einsum('sj,sj->s', vecV, zz[stable])
    return out


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated run: ``x`` (S+1, n), ``u`` (S, M), ``y`` (S, p), ``cost`` (N,) of S stages."""

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    cost: np.ndarray


def simulate(game, strategy, stages, x0=None, disturbances=None):
    """
    Play ``strategy`` for ``stages`` stages; ``cost`` is the discounted cost of those stages.

    ``strategy`` is anything with ``controls(x, t)``. ``disturbances`` (shape
    ``(stages, n)``, optional) is the process noise: ``x_{t+1} = A x_t + B u_t + w_t``
    (:func:`~lqgame_ros.core.noise.simulate_noisy` plays a batch of runs of a linear
    profile at once).
    """
    x = game.require_x0(x0)
    w = None
    if disturbances is not None:
        w = np.asarray(disturbances, dtype=float)
        if w.shape != (stages, game.n):
            from .errors import GameError
            raise GameError('disturbances', f'must have shape ({stages}, {game.n}), got '
                            f'{w.shape}', 'one row of n numbers per stage')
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
        if w is not None:
            x = x + w[t - 1]
        X[t] = x
    return Trajectory(X, U, Y, cost)


def closed_loop_costs(game, strategy, x0=None):
    """
    Infinite-horizon discounted cost of every player under ``strategy``.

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


class OffsetMap:
    """
    ``t -> W @ [l_t; ...; l_{t+k-1}]`` for a stacked map ``W`` (m, k, N*p), O(k N p) per stage.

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


class StackedProfile:
    """
    A profile ``u_t = K x_t + W [l_t; ...]``: stacked gains and one stacked offset map.

    What :func:`closed_loop_costs` needs of a strategy (``K``, ``offsets(t)``,
    ``controls(x, t)``, ``settles_at``), for every player at one horizon (a
    sweep) or at the limit.
    """

    def __init__(self, game, K, W):
        self.game, self.K, self.W = game, K, W
        self.settles_at = game.reference_settles_at
        self.offsets = OffsetMap(game, W)

    def controls(self, x, t):
        return self.K @ x + self.offsets(t)

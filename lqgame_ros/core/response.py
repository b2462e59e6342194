"""
Each player's exact best response to a fixed profile, and what deviating to it gains.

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

The gap of a whole profile is :func:`~lqgame_ros.core.gap.nash_gap`; many
stationary profiles at once are :mod:`.gap_batched`.
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from .errors import GameError, SolverError

__all__ = ['BestResponse', 'best_response', 'solve_best_response', 'advantage',
           'dare_residual', 'response_label', 'CONSISTENCY_RTOL', 'PBH_RTOL']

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


def response_label(game, i):
    """
    Return ``best response of player p1``: how a failure of the best response is named.

    Parameters
    ----------
    game : Game
        The game.
    i : int
        The deviating player's index.

    Returns
    -------
    str

    """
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
        raise SolverError(f'{response_label(game, i)}: scipy\'s discounted DARE has no '
                          f'stabilising solution ({err}); '
                          'the player cannot stabilise the loop the others leave it (sqrt(delta) '
                          '(A + B_o K_o)'
                          ' has a mode its B cannot reach)') from None
    X = 0.5 * (X + X.T)
    H = r + b.T @ X @ b
    Kz = -np.linalg.solve(H, b.T @ X @ a + s.T)
    if not np.all(np.isfinite(X)) or np.max(np.abs(np.linalg.eigvals(a + b @ Kz))) >= 1.0:
        raise SolverError(f'{response_label(game, i)}: scipy\'s DARE returned no stabilising '
                          'solution; the game is too ill-conditioned for the gap')
    V = np.zeros((n + 1, n + 1))
    V[:k, :k] = X
    KL = np.zeros((Bb.shape[1], n + 1))
    KL[:, :k] = Kz
    res = float(dare_residual(a[None], b, q[None], s[None], r, X[None])[0])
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
            raise SolverError(f'{response_label(game, i)}: a mode of the loop the others leave it '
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
    return solve_best_response(game, strategy, game.index(i))[0]


def solve_best_response(game, strategy, i):
    """
    Return player ``i``'s best response and what :func:`advantage` needs of it.

    :func:`best_response` with the player as an index, keeping the Hessians.

    Parameters
    ----------
    game : Game
        The validated game.
    strategy : FiniteHorizonStrategy
        The profile (any with ``K``, ``offsets(t)`` and ``settles_at``).
    i : int
        The deviating player's index.

    Returns
    -------
    response : BestResponse
    Hs : list of ndarray
        ``H_t = Rb + delta^i Bb' V_{t+1} Bb`` of each transient stage ``t < from_stage``.
    H_tail : ndarray
        The stationary part's ``H``.

    Raises
    ------
    GameError, SolverError
        As :func:`best_response`.

    """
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
            raise SolverError(
                f'{response_label(game, i)}: singular Hessian at stage {t}') from None
        Vt = Qb + dlt * Ab.T @ Vt @ Ab + G.T @ Kz
        Vt = 0.5 * (Vt + Vt.T)
        Kt[t - 1], Lt[t - 1], Hs[t - 1] = Kz[:, :n], Kz[:, n], H
    br = BestResponse(player=game.names[i], K=KL[:, :n], L=KL[:, n], from_stage=ts, K_transient=Kt,
                      L_transient=Lt, V=Vt, residual=res)
    return br, Hs, H_tail


def advantage(game, strategy, i, br, Hs, H_tail, x):
    """
    Return ``J~^i - BR^i`` as a discounted sum along the profile's trajectory.

    The sum is of ``1/2 (u - u*)' H (u - u*)``.

    Parameters
    ----------
    game : Game
        The validated game.
    strategy : FiniteHorizonStrategy
        The profile.
    i : int
        The deviating player's index.
    br, Hs, H_tail
        What :func:`solve_best_response` returned for them.
    x : ndarray, shape (n,)
        The initial state.

    Returns
    -------
    float
        ``>= 0``; ``inf`` when the profile's loop does not settle under the discount.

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


def dare_residual(a, b, q, s, r, X):
    """
    Return the relative residual ``|a'Xa - (a'Xb + s)(r + b'Xb)^-1 (b'Xa + s') + q - X| / |X|``.

    Parameters
    ----------
    a : ndarray, shape (k, d, d)
        The state matrices of ``k`` problems.
    b : ndarray, shape (d, m)
        Their (shared) input matrix.
    q : ndarray, shape (k, d, d)
        Their state costs.
    s : ndarray, shape (k, d, m)
        Their cross terms.
    r : ndarray, shape (m, m)
        Their (shared) control cost.
    X : ndarray, shape (k, d, d)
        Their solutions.

    Returns
    -------
    ndarray, shape (k,)
        Frobenius norms.

    """
    aT = np.swapaxes(a, 1, 2)
    bT = b.T
    G = aT @ X @ b + s
    H = r + bT @ X @ b
    rhs = aT @ X @ a - G @ np.linalg.solve(H, np.swapaxes(G, 1, 2)) + q
    num = np.sqrt(np.sum((rhs - X) ** 2, axis=(1, 2)))
    den = np.maximum(np.sqrt(np.sum(X ** 2, axis=(1, 2))), np.finfo(float).tiny)
    return num / den

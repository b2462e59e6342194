"""
The gap of many stationary profiles at once: every best-response DARE by batched doubling.

A sweep with constant references has one stationary profile per ``T``;
each player's best-response DARE of every profile is solved at once by the
structure-preserving doubling algorithm on numpy's stacked solves, and
each solution is vouched for (relative residual, stable closed loop, no
unstable mode outside the cost, the two routes to the gap agreeing) or
handed back to :func:`~lqgame_ros.core.gap.nash_gap` (scipy's DARE).
"""

import math

import numpy as np

from .response import CONSISTENCY_RTOL, PBH_RTOL, dare_residual

__all__ = ['DARE_RESIDUAL_RTOL', 'batched_dare', 'player_gap_many']

# SDA iterations: stop when the relative change of every iterate is below this
_SDA_RTOL = 1e-15
_SDA_MAX_ITER = 80
# a batched DARE solution is accepted when its relative residual is below this; else scipy's
DARE_RESIDUAL_RTOL = 1e-10


def _batched_problem(game, K, L, i):
    """
    Player i's augmented problem for every stationary profile: ``Ab, Bb, Qb, Sb, Rb, Kz``.

    ``K`` (k, M, n), ``L`` (k, M); shapes (k, n1, n1), (n1, m), (k, n1, n1),
    (k, n1, m), (m, m), (k, m, n1): the problem of :mod:`.response` at stage 1, batched.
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


def player_gap_many(game, K, L, cost, x, i):
    """
    Return player i's ``BR`` and gap for every stationary profile, NaN where the batch can't vouch.

    Parameters
    ----------
    game : Game
        With constant references.
    K : ndarray, shape (k, M, n)
        The stacked gains of the k stationary profiles.
    L : ndarray, shape (k, M)
        Their offsets.
    cost : ndarray, shape (k,)
        Player i's closed-loop cost ``J~^i`` under each.
    x : ndarray, shape (n,)
        The initial state.
    i : int
        The deviating player's index.

    Returns
    -------
    br, gap, residual, ok : ndarray, shape (k,)
        The profiles not ``ok`` go through :func:`~lqgame_ros.core.gap.nash_gap`
        (scipy's DARE) instead.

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
    residual = dare_residual(a, b, q, s, r, X)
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

"""Limiting infinite-horizon FNE (paper Assumption 1, Lemma 3) with diagnostics."""

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from .closedloop import StackedProfile, closed_loop_costs
from .errors import ConvergenceError, SingularCoupledSystemError
from .riccati import PlayerFNE, Consts, affine_maps, step, step_value

__all__ = ['LimitFNE', 'limit_fne', 'best_response_gain']


@dataclass(frozen=True, eq=False)
class LimitFNE:
    """
    The limit of the backward recursion started from ``P = 0``, and how it went.

    Attributes
    ----------
    converged : bool
        Assumption 1(ii): the relative change of K and P fell below ``rtol``.
    invertible : bool
        Assumption 1(i): ``H(P)`` was invertible at every iteration performed.
    stable : bool
        Assumption 1(iii): ``closed_loop_norm = ||A + sum_j B^j K^j*||_2 < 1``.
    iterations : int
    change : float
        Final relative change ``max(|dK|/|K|, |dP|/|P|)`` (Frobenius).
    failure : str or None
        Why it stopped without converging.
    K, P : ndarray, shapes (M, n), (N, n, n)
    L, S, w : ndarray or None
        Affine limit for constant references (``None`` for time-varying
        references, whose limiting offset is stage dependent; ``w`` entries
        are ``inf`` for an undiscounted player with a non-zero steady cost).
    spectral_radius : float
        ``rho(A + sum_j B^j K^j*)``.
    nash_residual : float
        Relative residual of the coupled algebraic Riccati equations at (K*, P*).
    best_response_gap : ndarray, shape (N,)
        ``||K^i_br - K^i*||_2 / max(1, ||K^i*||_2)`` where ``K^i_br`` is player
        i's optimal stationary response to the others' ``K^j*`` (a discounted
        single-player DARE solved by scipy). ``nan`` where the DARE failed.

    """

    game: object
    converged: bool
    invertible: bool
    iterations: int
    change: float
    failure: str
    K: np.ndarray
    P: np.ndarray
    L: np.ndarray
    S: np.ndarray
    w: np.ndarray
    closed_loop_norm: float
    spectral_radius: float
    nash_residual: float
    best_response_gap: np.ndarray

    @property
    def stable(self):
        return bool(self.closed_loop_norm < 1.0)

    @property
    def ok(self):
        """All of Assumption 1 holds (invertible, converged, stable)."""
        return self.converged and self.invertible and self.stable

    def require(self):
        """Return self if Assumption 1 holds, else raise a :class:`ConvergenceError` saying why."""
        if not self.invertible or not self.converged:
            raise ConvergenceError(f'the backward iteration has no limiting FNE: {self.failure}')
        if not self.stable:
            raise ConvergenceError(
                f'the limiting FNE is not stable in the sense of Assumption 1(iii): '
                f'||A + sum_j B^j K^j*||_2 = {self.closed_loop_norm:.6g} >= 1 '
                f'(spectral radius {self.spectral_radius:.6g})')
        return self

    def player(self, player):
        g = self.game
        i = g.index(player)
        sl = g.slices[i]
        if self.L is None:
            return PlayerFNE(self.K[sl], None, self.P[i], None, None)
        return PlayerFNE(self.K[sl], self.L[sl], self.P[i], self.S[i], float(self.w[i]))

    def costs(self, x=None):
        """
        Infinite-horizon cost ``J^i(x)`` of the limiting FNE for every player, shape (N,).

        ``1/2 x'P^i* x + S^i*' x + w^i*`` for constant references; for a
        time-varying reference (stage-dependent offsets) the exact closed-loop
        cost of every player at horizon ``inf``.
        """
        x = self.game.require_x0(x)
        if self.L is None:
            g = self.game
            profile = StackedProfile(g, self.K, limit_offset_map(g, self, slice(0, g.M)))
            return closed_loop_costs(g, profile, x)
        return 0.5 * np.einsum('j,ijk,k->i', x, self.P, x) + self.S @ x + self.w


def _rel(new, old):
    """Relative Frobenius change ``|new - old| / |new|``."""
    d = (new - old).ravel()
    v = new.ravel()
    return math.sqrt(d @ d) / max(math.sqrt(v @ v), np.finfo(float).tiny)


def best_response_gain(game, K, i):
    """
    Player ``i``'s optimal stationary gain against the others' stacked gains ``K``.

    Solves the discounted single-player DARE with cross term (scipy) for
    dynamics ``x+ = (A + sum_{j!=i} B^j K^j) x + B^i u`` and stage cost
    ``y'Q^i y + sum_{j!=i} (K^j x)'R^{ij}(K^j x) + u'R^{ii}u``.

    Returns
    -------
    Kbr : ndarray, shape (m_i, n)
    X : ndarray, shape (n, n)
        The DARE solution (equals ``P^i*`` at a Nash equilibrium).

    """
    sl = game.slices[i]
    others = np.ones(game.M, dtype=bool)
    others[sl] = False
    Ko = K * others[:, None]
    Acl = game.A + game.B @ Ko
    Ccl = game.C + game.D @ Ko
    Bi, Di, Qi = game.B[:, sl], game.D[:, sl], game.Q[i]
    dlt = game.delta[i]
    q = Ccl.T @ Qi @ Ccl + Ko.T @ game.Rblk[i] @ Ko
    r = Di.T @ Qi @ Di + game.players[i].R[i]
    s = Ccl.T @ Qi @ Di
    a, b = np.sqrt(dlt) * Acl, np.sqrt(dlt) * Bi
    X = solve_discrete_are(a, b, 0.5 * (q + q.T), r, s=s)
    Kbr = -np.linalg.solve(r + b.T @ X @ b, b.T @ X @ a + s.T)
    return Kbr, X


def limit_fne(game, rtol=1e-12, max_iter=10000, diagnostics=True):
    """
    Iterate the coupled Riccati recursion from ``P = 0`` to its limit (Assumption 1).

    Parameters
    ----------
    game : Game
        The validated game.
    rtol : float
        Convergence when the relative change of K and of P is below ``rtol``;
        the iteration then goes on while the change still shrinks (polishing
        to the rounding floor, at most 200 more steps).
    max_iter : int
        Iteration cap; reaching it is reported (``converged=False``), never a hang.
    diagnostics : bool
        Also solve each player's best response by scipy's DARE
        (``best_response_gap``; about half the time of a small game's
        limit). ``False`` leaves ``best_response_gap`` NaN.

    Returns
    -------
    LimitFNE
        Diagnostics are always filled in; call ``.require()`` to turn a failed
        part of Assumption 1 into a :class:`ConvergenceError`.

    """
    consts = Consts(game)
    n = game.n
    K, V, converged, invertible, failure, change, it = _iterate(game, consts, rtol, max_iter)
    P = np.ascontiguousarray(V[:, :n, :n])
    F = game.A + game.B @ K
    cl_norm = float(np.linalg.norm(F, 2))
    rho = float(np.max(np.abs(np.linalg.eigvals(F))))
    residual, affine, br_gap = np.nan, (None, None, None), np.full(game.N, np.nan)
    if invertible and np.all(np.isfinite(P)):
        singular, residual, affine, br_gap = _check_limit(game, consts, K, V, P, diagnostics)
        if singular is not None:
            invertible, failure = False, singular
    L, S, w = affine
    return LimitFNE(game=game, converged=converged and invertible, invertible=invertible,
                    iterations=it, change=float(change), failure=failure, K=K, P=P, L=L, S=S, w=w,
                    closed_loop_norm=cl_norm, spectral_radius=rho, nash_residual=float(residual),
                    best_response_gap=br_gap)


def _iterate(game, consts, rtol, max_iter):
    """
    Run the recursion from ``P = 0`` until it converges (then polish), fails or hits the cap.

    Parameters
    ----------
    game : Game
        The validated game.
    consts : Consts
        Its constants for :func:`~lqgame_ros.core.riccati.step_value`.
    rtol : float
        The relative change of K and of P that counts as converged.
    max_iter : int
        The iteration cap.

    Returns
    -------
    K, V, converged, invertible, failure, change, it
        The last gains and augmented values, whether the change fell to
        ``rtol``, whether every coupled system was invertible, what went wrong
        (``None``), the last relative change and the number of iterations.

    """
    n = game.n
    zero_l = np.zeros((game.N, game.p))
    V = np.zeros((game.N, n + 1, n + 1))        # augmented value; S, w stay 0 (zero references)
    K = np.zeros((game.M, n))
    converged, invertible, failure, change, it = False, True, None, np.inf, 0
    for it in range(1, max_iter + 1):
        try:
            st = step_value(consts, V, zero_l,
                            lambda: (f'iteration {it} of the limit recursion', None, it))
        except SingularCoupledSystemError as err:
            invertible, failure = False, str(err)
            it -= 1
            break
        if not (np.isfinite(st.V).all() and np.isfinite(st.KL).all()):
            failure = f'the iterates became non-finite at iteration {it} (the recursion diverges)'
            break
        change = max(_rel(st.K, K), _rel(st.V, V))
        K, V = st.K, st.V
        if change <= rtol:
            converged = True
            K, V, change, it = _polish(consts, K, V, change, it, zero_l)
            break
        if np.abs(V).max() > 1e150:
            failure = f'the cost matrices diverge (max |P| > 1e150 at iteration {it})'
            break
    else:
        failure = (f'no convergence within {max_iter} iterations '
                   f'(last relative change {change:.3g} > rtol {rtol:g})')
    return K, V, converged, invertible, failure, change, it


def _check_limit(game, consts, K, V, P, diagnostics):
    """
    Check a finite limit: one more step's residual, its affine part, the best-response gaps.

    Parameters
    ----------
    game : Game
        The validated game.
    consts : Consts
        Its constants.
    K, V, P
        The limit's gains, augmented values and cost matrices.
    diagnostics : bool
        Also the best-response gaps (else NaN).

    Returns
    -------
    singular : str or None
        The message of a singular coupled system at the limit (then nothing else is filled in).
    residual : float
        The relative change of one more step (NaN if singular).
    affine : tuple
        ``(L, S, w)`` for constant references, else ``(None, None, None)``.
    br_gap : ndarray, shape (N,)
        Each player's relative distance to its best response (NaN if not computed).

    """
    residual, affine = np.nan, (None, None, None)
    br_gap = np.full(game.N, np.nan)
    zero_l = np.zeros((game.N, game.p))
    try:
        st = step_value(consts, V, zero_l, lambda: ('the limit (K*, P*)', None, None))
    except SingularCoupledSystemError as err:
        return str(err), residual, affine, br_gap
    residual = max(_rel(st.P, P), _rel(st.K, K))
    if game.constant_reference:
        affine = _affine_limit(game, st)
    for i in range(game.N if diagnostics else 0):
        try:
            Kbr, _ = best_response_gain(game, K, i)
        except (np.linalg.LinAlgError, ValueError):
            continue
        Ki = K[game.slices[i]]
        br_gap[i] = np.linalg.norm(Kbr - Ki, 2) / max(1.0, np.linalg.norm(Ki, 2))
    return None, residual, affine, br_gap


def _polish(consts, K, V, change, it, zero_l, extra=200):
    """
    Keep iterating while the change still shrinks (at most ``extra`` more steps).

    Stopping at ``change <= rtol`` leaves an error of about ``change q/(1-q)``
    for a contraction rate ``q``, which is far above rounding when the
    iteration is slow; polishing brings K*, P* to the rounding floor.
    """
    for _ in range(extra):
        if change == 0.0:
            break
        try:
            st = step_value(consts, V, zero_l, lambda: ('polishing the limit', None, it + 1))
        except SingularCoupledSystemError:
            break
        new_change = max(_rel(st.K, K), _rel(st.V, V))
        if not new_change < change:
            break
        K, V, change, it = st.K, st.V, new_change, it + 1
    return K, V, change, it


def _affine_limit(game, st):
    """Stationary affine part for constant references: ``S = Phi S + Psi l``, ``L = a S + c l``."""
    N, n = game.N, game.n
    mp = affine_maps(game, st)
    lvec = game.references(1, 1)[0].reshape(-1)
    lhs = np.eye(N * n) - mp.Phi
    try:
        svec = np.linalg.solve(lhs, mp.Psi @ lvec)
    except np.linalg.LinAlgError:
        return None, None, None
    L = mp.a @ svec + mp.c @ lvec
    S = svec.reshape(N, n)
    ref = lvec.reshape(N, game.p)
    Ivec = game.B @ L
    res = (game.D @ L)[None, :] - ref
    Qres = np.einsum('ipq,iq->ip', game.Q, res)
    RL = game.Rblk @ L
    dlt = game.delta
    stage = (0.5 * np.einsum('ip,ip->i', res, Qres) + 0.5 * RL @ L
             + dlt * (0.5 * np.einsum('j,ijk,k->i', Ivec, st.P_next, Ivec) + S @ Ivec))
    w = np.empty(N)
    for i in range(N):
        if dlt[i] < 1.0:
            w[i] = stage[i] / (1.0 - dlt[i])
        else:
            scale = max(np.abs(stage).max(), 1.0)
            w[i] = 0.0 if abs(stage[i]) <= 1e-14 * scale else np.inf
    return L, S, w


def limit_offset_map(game, limit, rows):
    """Return the limiting FNE's offset map for a time-varying reference (up to its settling)."""
    consts = Consts(game)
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

"""Backward coupled Riccati recursion for the T-stage FNE (paper Lemma 1/2, Algorithm 1).

One backward step maps the stage-(t+1) value ``(P, S, w)`` of every player to
the stage-t gains and value. Everything is stacked over players:

* ``K`` (M, n) and ``L`` (M,) stack ``K^i_t``, ``L^i_t`` in player order;
* ``P`` (N, n, n), ``S`` (N, n), ``w`` (N,).

The gains solve the coupled linear system (paper eq. K-Merge / L-Merge)::

    H(P_{t+1}) [K_t  L_t] = [g(P_{t+1})  g~(S_{t+1})]
    row block i of H = delta_i B_i' P^i_{t+1} B + D_i' Q_i D + [0 .. R^{ii} .. 0]
    row block i of g = -(delta_i B_i' P^i_{t+1} A + D_i' Q_i C)
    row block i of g~ = D_i' Q_i l^i_t - delta_i B_i' S^i_{t+1}

The sign of the reference term in ``g~`` follows from the stationarity
condition (paper eq. L); the paper's displayed block formula has it flipped
(the known erratum in DESIGN.md).
"""

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgWarning, lapack

from .errors import GameError, SingularCoupledSystemError, SolverError

__all__ = ['Step', 'FNE', 'PlayerFNE', 'solve_fne', 'backward_steps', 'step', 'AffineMaps',
           'affine_maps', 'RCOND_SINGULAR']

# H is declared singular when LAPACK's reciprocal condition estimate is below
# RCOND_SINGULAR; below RCOND_WARN a LinAlgWarning says accuracy is being lost.
RCOND_SINGULAR = 1e3 * np.finfo(float).eps
RCOND_WARN = 1e-8


class _Consts:
    """Stage-independent pieces of H, g and g~ for one game (computed once)."""

    def __init__(self, game):
        self.game = game
        sl, own = game.slices, game.owner
        B, D, Q = game.B, game.D, game.Q
        DQ = np.zeros((game.M, game.p))               # rows of player i: D_i' Q_i
        for i, s in enumerate(sl):
            DQ[s] = D[:, s].T @ Q[i]
        self.DQ = DQ
        Hc = DQ @ D
        gc = -(DQ @ game.C)
        for i, s in enumerate(sl):
            Hc[s, s] += game.players[i].R[i]
        self.Hc, self.gc = Hc, gc
        self.BdT = game.delta[own][:, None] * B.T       # row r: delta_owner(r) B[:, r]'
        self.BA = np.hstack([B, game.A])                # (n, M + n)
        self.own = own
        self._l, self._Dl = None, None

    def reference_term(self, l):
        """Rows of player i: ``D_i' Q_i l^i_t`` (cached while the same reference array is passed)."""
        if l is not self._l:
            self._l, self._Dl = l, np.einsum('rp,rp->r', self.DQ, l[self.own])
        return self._Dl


@dataclass(frozen=True, eq=False)
class Step:
    """Result of one backward step (stage t): gains and the stage-t value.

    ``lu, piv, rcond`` are the LU factors of ``H(P_{t+1})`` and its reciprocal
    condition estimate; ``F = A + B K``, ``G = C + D K``; ``P_next`` is
    ``P_{t+1}`` (the step's input), kept for affine re-solves.
    """

    K: np.ndarray
    L: np.ndarray
    P: np.ndarray
    S: np.ndarray
    w: np.ndarray
    F: np.ndarray
    G: np.ndarray
    P_next: np.ndarray
    lu: np.ndarray
    piv: np.ndarray
    rcond: float


def step(consts, P, S, w, l, where):
    """One backward step of the coupled recursion.

    Parameters
    ----------
    consts : _Consts
    P, S, w : ndarray, shapes (N, n, n), (N, n), (N,)
        Value at stage t+1 (``P_{T+1} = 0`` etc.).
    l : ndarray, shape (N, p)
        References ``l^i_t`` at stage t.
    where : callable
        ``where()`` -> (text, stage, step) used to name the stage on failure.

    Returns
    -------
    Step

    Raises
    ------
    SingularCoupledSystemError
        If ``H(P_{t+1})`` is singular to working precision.
    """
    g = consts.game
    M, n = g.M, g.n
    BtP = np.empty((M, n))                                 # rows of player i: delta_i B_i' P^i
    for i, s in enumerate(g.slices):
        np.matmul(consts.BdT[s], P[i], out=BtP[s])
    Y = BtP @ consts.BA                                    # delta_i B_i' P^i [B A]
    H = consts.Hc + Y[:, :M]
    rhs = np.empty((M, n + 1))
    rhs[:, :n] = consts.gc - Y[:, M:]
    PS = np.einsum('rn,rn->r', consts.BdT, S[consts.own])  # delta_i B_i' S^i per row
    rhs[:, n] = consts.reference_term(l) - PS
    lu, piv, info = lapack.dgetrf(H)
    if info > 0:
        rcond = 0.0
    else:
        rcond, _ = lapack.dgecon(lu, np.abs(H).sum(axis=0).max(), norm='1')
    if info != 0 or not rcond >= RCOND_SINGULAR:  # `not >=` also catches NaN from overflowed P
        text, stage, stp = where()
        if not np.all(np.isfinite(H)):
            raise SolverError(f'non-finite values in H(P_{{t+1}}) at {text}: the cost matrices overflow '
                              '(the backward recursion diverges)')
        raise SingularCoupledSystemError(text, stage, stp, np.inf if rcond == 0 else 1.0 / rcond)
    if rcond < RCOND_WARN:
        text, _, _ = where()
        warnings.warn(f'H(P_{{t+1}}) is ill-conditioned at {text} (condition number {1.0 / rcond:.3g}); '
                      'the gains lose about log10 of that many digits', LinAlgWarning, stacklevel=3)
    KL, _ = lapack.dgetrs(lu, piv, rhs)
    K, L = KL[:, :n], KL[:, n]

    F = g.A + g.B @ K
    G = g.C + g.D @ K
    QG = g.Q @ G                                           # (N, p, n)
    RK = g.Rblk @ K                                        # (N, M, n)
    dlt = g.delta
    Pn = np.swapaxes(QG, 1, 2) @ G + dlt[:, None, None] * (F.T @ (P @ F)) + K.T @ RK
    Pn = 0.5 * (Pn + np.swapaxes(Pn, 1, 2))

    Ivec = g.B @ L                                         # (n,)
    res = (g.D @ L)[None, :] - l                           # M^i_t = D L - l^i, (N, p)
    Qres = np.einsum('ipq,iq->ip', g.Q, res)
    PI = P @ Ivec                                          # (N, n)
    RL = g.Rblk @ L                                        # (N, M)
    Sn = Qres @ G + dlt[:, None] * ((PI + S) @ F) + RL @ K
    wn = (0.5 * np.einsum('ip,ip->i', res, Qres)
          + dlt * (0.5 * PI @ Ivec + S @ Ivec + w)
          + 0.5 * RL @ L)
    return Step(K=K, L=L, P=Pn, S=Sn, w=wn, F=F, G=G, P_next=P, lu=lu, piv=piv, rcond=rcond)


def zero_value(game):
    return np.zeros((game.N, game.n, game.n)), np.zeros((game.N, game.n)), np.zeros(game.N)


def backward_steps(game, T, t0=1, references=True):
    """Iterate the backward recursion of the ``T``-stage game starting at stage ``t0``.

    Yields one :class:`Step` per stage, from stage ``t0+T-1`` down to ``t0``;
    the k-th yielded step is stage ``t0+T-k`` (k steps to go). Only the current
    step is held, so memory does not grow with ``T``.

    ``references=False`` uses zero references (gains only: ``L, S, w`` are 0).
    For a time-invariant game with constant references the k-th step is also
    stage 1 of the k-stage game (paper, proof of Lemma 3), which is what a
    horizon sweep uses.
    """
    T = _positive_int(T, 'horizon')
    consts = _Consts(game)
    P, S, w = zero_value(game)
    if not references:
        fixed = np.zeros((game.N, game.p))
    elif game.constant_reference:
        fixed = game.references(1, 1)[0]
    else:
        fixed = None  # looked up per stage: no O(T) reference array
    for k in range(1, T + 1):
        t = t0 + T - k
        l = fixed if fixed is not None else game.references(t, 1)[0]
        st = step(consts, P, S, w, l,
                  lambda: (f'stage t={t} of the {T}-stage game (step {k} of the backward recursion)', t, k))
        P, S, w = st.P, st.S, st.w
        yield st


def _positive_int(T, what):
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
        raise GameError(what, f'must be a positive integer, got {T!r}')
    return int(T)


@dataclass(frozen=True, eq=False)
class PlayerFNE:
    """One player's part of an FNE stage: ``u^i = K x + L``, cost ``1/2 x'Px + S'x + w``."""

    K: np.ndarray
    L: np.ndarray
    P: np.ndarray
    S: np.ndarray
    w: float

    def cost(self, x):
        x = np.asarray(x, dtype=float)
        return float(0.5 * x @ self.P @ x + self.S @ x + self.w)


@dataclass(frozen=True, eq=False)
class FNE:
    """Feedback Nash equilibrium of a T-stage game.

    With ``all_stages=False`` (default) the arrays are stage 1: ``K`` (M, n),
    ``L`` (M,), ``P`` (N, n, n), ``S`` (N, n), ``w`` (N,). With
    ``all_stages=True`` each has a leading stage axis of length T, index
    ``t-1`` for stage t.
    """

    game: object
    horizon: int
    K: np.ndarray
    L: np.ndarray
    P: np.ndarray
    S: np.ndarray
    w: np.ndarray
    all_stages: bool = False

    def player(self, player, stage=1):
        """:class:`PlayerFNE` of ``player`` (name or index) at ``stage``."""
        i = self.game.index(player)
        sl = self.game.slices[i]
        if self.all_stages:
            if not 1 <= stage <= self.horizon:
                raise GameError('stage', f'must be in 1..{self.horizon}, got {stage}')
            k = stage - 1
            return PlayerFNE(self.K[k, sl], self.L[k, sl], self.P[k, i], self.S[k, i], float(self.w[k, i]))
        if stage != 1:
            raise GameError('stage', 'only stage 1 was kept; solve with all_stages=True')
        return PlayerFNE(self.K[sl], self.L[sl], self.P[i], self.S[i], float(self.w[i]))

    def costs(self, x=None):
        """``J^i(x_1) = 1/2 x'P^i_1 x + S^i_1' x + w^i_1`` for every player, shape (N,)."""
        x = self.game.require_x0(x)
        P, S, w = (self.P[0], self.S[0], self.w[0]) if self.all_stages else (self.P, self.S, self.w)
        return 0.5 * np.einsum('j,ijk,k->i', x, P, x) + S @ x + w


def solve_fne(game, T, all_stages=False, t0=1):
    """The unique FNE of the ``T``-stage game (paper Algorithm 1).

    Parameters
    ----------
    game : Game
    T : int
        Number of stages.
    all_stages : bool
        Keep every stage (memory O(T)); by default only stage 1 (memory O(1) in T).
    t0 : int
        First stage of the game on the reference clock: the game uses
        references ``l_{t0}, ..., l_{t0+T-1}`` (the auxiliary game a player
        solves at stage ``t0``).

    Returns
    -------
    FNE

    Raises
    ------
    SingularCoupledSystemError
        If ``H(P_{t+1})`` is singular at some stage (named, with its condition number).
    """
    if all_stages:
        keep = {k: [] for k in 'KLPSw'}
        for st in backward_steps(game, T, t0):
            for k in keep:
                keep[k].append(getattr(st, k))
        arrays = {k: np.stack(v[::-1]) for k, v in keep.items()}
        return FNE(game, int(T), all_stages=True, **arrays)
    st = None
    for st in backward_steps(game, T, t0):
        pass
    return FNE(game, int(T), st.K, st.L, st.P, st.S, st.w)


# ----------------------------------------------------------------------------
# the affine part as a linear map of the references
# ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class AffineMaps:
    """The affine recursion of one step as linear maps, given the step's gains.

    With ``s = S_{t+1}`` stacked (N*n,) and ``l = l_t`` stacked (N*p,)::

        L_t = a s + c l            a: (M, N*n),   c: (M, N*p)
        S_t = Phi s + Psi l        Phi: (N*n, N*n), Psi: (N*n, N*p)

    L, S and w are linear (L, S) or quadratic (w) in the references and vanish
    with them, so the first-stage offset of any game is a fixed linear map of
    its reference window: a player with a time-varying reference re-evaluates
    that map each stage instead of redoing the recursion.
    """

    a: np.ndarray
    c: np.ndarray
    Phi: np.ndarray
    Psi: np.ndarray


def affine_maps(game, st):
    """:class:`AffineMaps` of one :class:`Step` (uses its K, F, G, P_{t+1} and LU of H)."""
    N, n, p, M = game.N, game.n, game.p, game.M
    sl = game.slices
    consts_DQ = np.zeros((M, N * p))
    Delta = np.zeros((M, N * n))
    for i, s in enumerate(sl):
        consts_DQ[s, i * p:(i + 1) * p] = game.D[:, s].T @ game.Q[i]
        Delta[s, i * n:(i + 1) * n] = game.delta[i] * game.B[:, s].T
    sol, _ = lapack.dgetrs(st.lu, st.piv, np.hstack([-Delta, consts_DQ]))
    a, c = sol[:, :N * n], sol[:, N * n:]
    QG = game.Q @ st.G                                              # (N, p, n)
    # Z_i = G'Q_i D + delta_i F' P^i_{t+1} B + K' R^i   (n, M)
    Z = (np.swapaxes(QG, 1, 2) @ game.D
         + game.delta[:, None, None] * (st.F.T @ (st.P_next @ game.B))
         + st.K.T @ game.Rblk)
    Zs = Z.reshape(N * n, M)
    Phi = Zs @ a
    Psi = Zs @ c
    for i in range(N):
        r = slice(i * n, (i + 1) * n)
        Phi[r, r] += game.delta[i] * st.F.T
        Psi[r, i * p:(i + 1) * p] -= QG[i].T
    return AffineMaps(a, c, Phi, Psi)

"""
Backward coupled Riccati recursion for the T-stage FNE (paper Lemma 1/2, Algorithm 1).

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
(an erratum of the paper: docs/numerics.md).
"""

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgWarning, lapack

from . import _jit
from .errors import GameError, SingularCoupledSystemError, SolverError

__all__ = ['Step', 'FNE', 'PlayerFNE', 'solve_fne', 'backward_steps', 'step', 'step_value',
           'AffineMaps',
           'affine_maps', 'RCOND_SINGULAR']

# H is declared singular when LAPACK's reciprocal condition estimate is below
# RCOND_SINGULAR; below RCOND_WARN a LinAlgWarning says accuracy is being lost.
RCOND_SINGULAR = 1e3 * np.finfo(float).eps
RCOND_WARN = 1e-8


class Consts:
    """
    Stage-independent pieces of the backward step for one game (computed once).

    The step works on the augmented value ``V^i = [[P^i, S^i], [S^i', 2 w^i]]``
    of ``z = [x; 1]`` (cost ``1/2 z' V^i z``), so the quadratic, linear and
    constant parts of the value are one matrix each and the gains ``[K L]``
    come out of one solve. With ``C~_i = [C, -l^i]`` and ``W_i = D'Q_i D + R^i``::

        V^i_t = C~_i'Q_i C~_i + E_i + E_i' + [K L]' W_i [K L] + delta_i F~' V^i_{t+1} F~
        E_i = C~_i' Q_i D [K L],   F~ = [[A + B K, B L], [0, 1]]

    which needs no products of size n x n other than the ``F~' V F~`` floor.
    """

    def __init__(self, game):
        self.game = game
        n, M, p = game.n, game.M, game.p
        sl, own = game.slices, game.owner
        B, D, Q, C = game.B, game.D, game.Q, game.C
        DQ = np.zeros((M, p))                          # rows of player i: D_i' Q_i
        for i, s in enumerate(sl):
            DQ[s] = D[:, s].T @ Q[i]
        self.DQ = DQ
        Hc = DQ @ D
        for i, s in enumerate(sl):
            Hc[s, s] += game.players[i].R[i]
        self.Hc = Hc
        self.rhs_c = np.zeros((M, n + 1))              # [-D_i'Q_i C, D_i'Q_i l^i] by rows
        self.rhs_c[:, :n] = -(DQ @ C)
        self.BdT = game.delta[:, None, None] * B.T[None]   # (N, M, n): delta_i B'
        self.B = B
        self.Aaug = np.zeros((n + 1, n + 1))
        self.Aaug[:n, :n] = game.A
        self.Aaug[n, n] = 1.0
        self.Baug = np.zeros((n + 1, M))
        self.Baug[:n] = B
        self.own, self.rows = own, np.arange(M)
        self.W_half = 0.5 * (np.einsum('pr,ipq->irq', D, Q) @ D + game.Rblk)
        self.dhalf = 0.5 * game.delta[:, None, None]
        self._l = None

    def with_reference(self, ref):
        """Reference-dependent constants (cached while the same array ``l`` (N, p) is passed)."""
        if ref is not self._l:
            g = self.game
            n = g.n
            Caug = np.empty((g.N, g.p, n + 1))
            Caug[:, :, :n] = g.C
            Caug[:, :, n] = -ref
            CQ = np.swapaxes(Caug, 1, 2) @ g.Q             # (N, n1, p)
            self.CQC_half = 0.5 * (CQ @ Caug)
            self.CQD = CQ @ g.D                            # (N, n1, M)
            self.rhs_c[:, n] = np.einsum('rp,rp->r', self.DQ, ref[self.own])
            self._l = ref
        return self


@dataclass(frozen=True, eq=False)
class Step:
    """
    Result of one backward step (stage t): gains and the stage-t value.

    ``V`` (N, n+1, n+1) is the augmented value (``P``, ``S``, ``w`` are views
    of it); ``V_next`` its input ``V_{t+1}``. ``lu, piv, rcond`` are the LU
    factors of ``H(P_{t+1})`` and its reciprocal condition estimate;
    ``KL`` (M, n+1) is ``[K L]`` and ``Faug`` the augmented closed loop
    ``[[F, B L], [0, 1]]`` with ``F = A + B K``.
    """

    KL: np.ndarray
    V: np.ndarray
    V_next: np.ndarray
    Faug: np.ndarray
    lu: np.ndarray
    piv: np.ndarray
    rcond: float
    C: np.ndarray
    D: np.ndarray

    @property
    def K(self):
        return self.KL[:, :-1]

    @property
    def L(self):
        return self.KL[:, -1]

    @property
    def P(self):
        return self.V[:, :-1, :-1]

    @property
    def S(self):
        return self.V[:, :-1, -1]

    @property
    def w(self):
        return 0.5 * self.V[:, -1, -1]

    @property
    def P_next(self):
        return self.V_next[:, :-1, :-1]

    @property
    def F(self):
        return self.Faug[:-1, :-1]

    @property
    def G(self):
        return self.C + self.D @ self.K


def augmented_value(P, S, w):
    """``V = [[P, S], [S', 2 w]]`` stacked over players, shape (N, n+1, n+1)."""
    N, n = S.shape
    V = np.empty((N, n + 1, n + 1))
    V[:, :n, :n] = P
    V[:, :n, n] = S
    V[:, n, :n] = S
    V[:, n, n] = 2.0 * np.asarray(w)
    return V


def step(consts, P, S, w, ref, where):
    """One backward step from the value ``(P, S, w)`` at stage t+1 (see :func:`step_value`)."""
    return step_value(consts, augmented_value(P, S, w), ref, where, _stacklevel=4)


def step_value(consts, V, ref, where, _stacklevel=3):
    """
    One backward step of the coupled recursion.

    Parameters
    ----------
    consts : Consts
        The game's stage-independent pieces (:class:`Consts`).
    V : ndarray, shape (N, n+1, n+1)
        Augmented value at stage t+1 (zero at ``T+1``), see :class:`Consts`.
    ref : ndarray, shape (N, p)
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
    SolverError
        If ``H`` holds non-finite values (the recursion overflowed).

    """
    c = consts.with_reference(ref)
    n = V.shape[1] - 1
    # row r of Y: delta_i B_r' V^i[:n, :] for the owner i of control r
    if n < _SPLIT_N:
        Y = (c.BdT @ V[:, :n, :])[c.own, c.rows]             # (M, n+1)
    else:
        Y = np.empty((c.game.M, n + 1))
        for i, s in enumerate(c.game.slices):
            np.matmul(c.BdT[i, s], V[i, :n, :], out=Y[s])
    H = c.Hc + Y[:, :n] @ c.B
    rhs = c.rhs_c - Y @ c.Aaug                               # [g  g~]
    lu, piv, info = lapack.dgetrf(H)
    if info > 0:
        rcond = 0.0
    else:
        rcond, _ = lapack.dgecon(lu, lapack.dlange('1', H), norm='1')
    if info != 0 or not rcond >= RCOND_SINGULAR:  # `not >=` also catches NaN from overflowed P
        _raise_singular(bool(np.all(np.isfinite(H))), rcond, where)
    if rcond < RCOND_WARN:
        _warn_ill_conditioned(rcond, where, stacklevel=_stacklevel)
    KL, _ = lapack.dgetrs(lu, piv, rhs)
    Faug = c.Baug @ KL
    Faug += c.Aaug
    Tm = c.CQD + KL.T @ c.W_half                               # (N, n+1, M)
    Vn = _value_update(c, V, Faug, Tm, KL)
    return Step(KL=KL, V=Vn, V_next=V, Faug=Faug, lu=lu, piv=piv, rcond=rcond, C=c.game.C,
                D=c.game.D)


# From this state size on the value update runs player by player on n x n
# blocks: each player's matrices then stay in cache, numpy's matmul
# broadcasting F' over a stack is 1.6x slower than a loop, and BLAS is up to
# 1.5x slower at size n+1 than at a blocking-friendly n (measured 46 us at 101
# vs 30 us at 100). Below it, fewer numpy calls matter more.
_SPLIT_N = 48


def _value_update(c, V, Faug, Tm, KL):
    """
    Return ``V^i_t = Z_i + Z_i'``.

    ``Z_i = delta_i/2 F~'V^i F~ + (E_i + 1/2 [K L]'W_i[K L]) + 1/2 C~_i'Q_i C~_i``.
    """
    n = V.shape[1] - 1
    if n < _SPLIT_N:
        Z = c.dhalf * (Faug.T @ (V @ Faug))
        Z += Tm @ KL
        Z += c.CQC_half
        return Z + np.swapaxes(Z, 1, 2)
    F, b = Faug[:n, :n], Faug[:n, n]
    out = np.empty_like(V)
    # work buffers, reused across players
    Z = np.empty_like(V[0])
    PF = np.empty((n, n))
    X = np.empty((n, n))
    for i in range(V.shape[0]):
        P, s = V[i, :n, :n], V[i, :n, n]
        d = c.dhalf[i, 0, 0]
        np.matmul(P, F, out=PF)
        PF *= d
        np.matmul(F.T, PF, out=X)                              # delta_i/2 F'PF
        np.matmul(Tm[i], KL, out=Z)
        Z += c.CQC_half[i]
        Z[:n, :n] += X
        # F~'V F~ = [[F'PF, F'q], [q'F, q'b + s'b + v]]
        q = P @ b + s
        Fq = q @ F
        Fq *= d
        Z[:n, n] += Fq
        Z[n, :n] += Fq
        Z[n, n] += d * (q @ b + s @ b + V[i, n, n])
        np.add(Z, Z.T, out=out[i])
    return out


def _warn_ill_conditioned(rcond, where, stacklevel):
    text, _, _ = where()
    warnings.warn(f'H(P_{{t+1}}) is ill-conditioned at {text} (condition number '
                  f'{1.0 / rcond:.3g}); '
                  'the gains lose about log10 of that many digits', LinAlgWarning,
                  stacklevel=stacklevel)


def _raise_singular(finite, rcond, where):
    text, stage, stp = where()
    if not finite:
        raise SolverError(f'non-finite values in H(P_{{t+1}}) at {text}: the cost matrices '
                          'overflow '
                          '(the backward recursion diverges)')
    raise SingularCoupledSystemError(text, stage, stp, np.inf if rcond == 0 else 1.0 / rcond)


def zero_value(game):
    return np.zeros((game.N, game.n, game.n)), np.zeros((game.N, game.n)), np.zeros(game.N)


def backward_steps(game, T, t0=1, references=True, *, _warn_depth=0):
    """
    Iterate the backward recursion of the ``T``-stage game starting at stage ``t0``.

    Yields one :class:`Step` per stage, from stage ``t0+T-1`` down to ``t0``;
    the k-th yielded step is stage ``t0+T-k`` (k steps to go). Only the current
    step is held, so memory does not grow with ``T``.

    ``references=False`` uses zero references (gains only: ``L, S, w`` are 0).
    For a time-invariant game with constant references the k-th step is also
    stage 1 of the k-stage game (paper, proof of Lemma 3), which is what a
    horizon sweep uses.
    """
    T = _positive_int(T, 'horizon')
    consts = Consts(game)
    V = np.zeros((game.N, game.n + 1, game.n + 1))
    if not references:
        fixed = np.zeros((game.N, game.p))
    elif game.constant_reference:
        fixed = game.references(1, 1)[0]
    else:
        fixed = None  # looked up per stage: no O(T) reference array
    for k in range(1, T + 1):
        t = t0 + T - k
        ref = fixed if fixed is not None else game.references(t, 1)[0]
        st = step_value(consts, V, ref, lambda: _stage_where(T, t0, k),
                        _stacklevel=4 + _warn_depth)
        V = st.V
        yield st


def _stage_where(T, t0, k):
    t = t0 + T - k
    return f'stage t={t} of the {T}-stage game (step {k} of the backward recursion)', t, k


def _positive_int(T, what):
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
        raise GameError(what, f'must be a positive integer, got {T!r}',
                        'it counts stages, e.g. 10')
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

    def __str__(self):
        """Return one line, ``K = [-0.5266 +0.2172 +0.0752]  L = [+1.2355]`` (not the repr)."""
        from .text import format_strategy
        return format_strategy(self)


@dataclass(frozen=True, eq=False)
class FNE:
    """
    Feedback Nash equilibrium of a T-stage game.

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
            return PlayerFNE(self.K[k, sl], self.L[k, sl], self.P[k, i], self.S[k, i],
                             float(self.w[k, i]))
        if stage != 1:
            raise GameError('stage', 'only stage 1 was kept; solve with all_stages=True')
        return PlayerFNE(self.K[sl], self.L[sl], self.P[i], self.S[i], float(self.w[i]))

    def costs(self, x=None):
        """``J^i(x_1) = 1/2 x'P^i_1 x + S^i_1' x + w^i_1`` for every player, shape (N,)."""
        x = self.game.require_x0(x)
        P, S, w = (self.P[0], self.S[0], self.w[0]) if self.all_stages else (self.P, self.S,
                                                                             self.w)
        return 0.5 * np.einsum('j,ijk,k->i', x, P, x) + S @ x + w


def solve_fne(game, T, all_stages=False, t0=1):
    """
    Return the unique FNE of the ``T``-stage game (paper Algorithm 1).

    Parameters
    ----------
    game : Game
        The validated game.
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
    T = _positive_int(T, 'horizon')
    if game.constant_reference and _jit.use_for(game, T):
        return _solve_fne_compiled(game, T, all_stages, t0)
    if all_stages:
        keep = {k: [] for k in 'KLPSw'}
        for st in backward_steps(game, T, t0, _warn_depth=1):
            for k in keep:
                keep[k].append(getattr(st, k))
        arrays = {k: np.stack(v[::-1]) for k, v in keep.items()}
        return FNE(game, int(T), all_stages=True, **arrays)
    st = None
    for st in backward_steps(game, T, t0, _warn_depth=1):
        pass
    return FNE(game, int(T), st.K, st.L, st.P, st.S, st.w)


def compiled_recursion(game, T, keep, t0=1, stacklevel=3, keep_steps=None):
    """
    Run the T-stage recursion of a constant-reference game on the compiled path.

    ``keep`` as in :func:`lqgame_ros.core._jit.run`; raises and warns like
    :func:`backward_steps`, naming the stage. Call only when
    ``_jit.use_for(game, T)`` holds.
    """
    consts = Consts(game).with_reference(game.references(1, 1)[0])
    res = _jit.run(consts, np.zeros((game.N, game.n + 1, game.n + 1)), T, keep, RCOND_SINGULAR,
                   RCOND_WARN,
                   keep_steps)
    if res['warn_step']:
        _warn_ill_conditioned(res['warn_rcond'], lambda: _stage_where(T, t0, res['warn_step']),
                              stacklevel=stacklevel + 1)
    if res['code'] != _jit.OK:
        _raise_singular(res['code'] != _jit.NONFINITE, res['rcond'],
                        lambda: _stage_where(T, t0, res['done'] + 1))
    return res


def _solve_fne_compiled(game, T, all_stages, t0):
    res = compiled_recursion(game, T, 2 if all_stages else 0, t0, stacklevel=4)
    n = game.n
    if all_stages:
        KL, V = res['KL_all'][::-1], res['V_all'][::-1]   # index t-1 for stage t
        return FNE(game, T, KL[:, :, :n], KL[:, :, n], V[:, :, :n, :n], V[:, :, :n, n], 0.5
                   * V[:, :, n, n],
                   all_stages=True)
    KL, V = res['KL'], res['V']
    return FNE(game, T, KL[:, :n], KL[:, n], V[:, :n, :n], V[:, :n, n], 0.5 * V[:, n, n])


# ----------------------------------------------------------------------------
# the affine part as a linear map of the references
# ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class AffineMaps:
    """
    The affine recursion of one step as linear maps, given the step's gains.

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

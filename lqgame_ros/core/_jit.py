"""Compiled backward recursion for small games (optional: needs numba).

The numpy step (:func:`lqgame_ros.core.riccati.step_value`) spends most of
its time in Python overhead for small state sizes: about 25 numpy calls per
stage for arrays of a few entries. This module runs many stages of the same
recursion (the same augmented-value formulas, see
:class:`~lqgame_ros.core.riccati._Consts`) in one compiled loop.

Differences from the numpy step, both deliberate:

* ``H`` is factored by an unblocked LU with partial pivoting written here
  (LAPACK's ``dgetrf`` on the numpy path; the same algorithm for these sizes);
* the reciprocal condition number is exact (``1 / (||H||_1 ||H^-1||_1)`` from
  the factors) instead of LAPACK's ``dgecon`` estimate, which is at least as
  large; so this path flags a singular ``H`` no later than the numpy path.

numba is imported on first use only: its import and the load of the cached
machine code cost about 0.5 s per process, which pays off only from about a
thousand stages (see :func:`use_for`).
"""

import os

import numpy as np

__all__ = ['available', 'use_for', 'run']

# Fewer stages than this are faster on the numpy path in a fresh process.
MIN_STAGES = 1000
# Above this state or control size the numpy step is near its BLAS floor.
MAX_SIZE = 16

OK, SINGULAR, NONFINITE = 0, 1, 2

_kernel = None
_failed = False


def available():
    """Whether numba can be imported (and ``LQGAME_ROS_JIT`` is not ``0``)."""
    global _failed
    if _kernel is not None:
        return True
    if _failed or os.environ.get('LQGAME_ROS_JIT', '1') == '0':
        return False
    try:
        _compile()
    except ImportError:
        _failed = True
        return False
    return True


def use_for(game, stages):
    """Whether the compiled path should run ``stages`` stages of ``game``.

    Small games only (n+1 and M at most :data:`MAX_SIZE`), and either enough
    stages to pay for loading numba or numba already loaded in this process.
    ``LQGAME_ROS_JIT=0`` turns the compiled path off, ``LQGAME_ROS_JIT=always``
    uses it whenever the game is small enough (tests use both).
    """
    mode = os.environ.get('LQGAME_ROS_JIT', '1')
    if mode == '0' or game.n + 1 > MAX_SIZE or game.M > MAX_SIZE:
        return False
    if mode != 'always' and _kernel is None and stages < MIN_STAGES:
        return False
    return available()


def run(c, V, stages, keep_all, rcond_singular, rcond_warn, keep_steps=None):
    """Run ``stages`` backward steps from the augmented value ``V`` with constant references.

    Parameters
    ----------
    c : riccati._Consts
        With the reference already applied (``c.with_reference(l)``).
    V : ndarray, shape (N, n+1, n+1)
        Value at the last stage + 1; not modified.
    stages : int
    keep_all : int
        0: only the last step; 1: also every step's ``[K L]``; 2: every
        step's ``[K L]`` and ``V`` (memory O(stages)); 3: ``[K L]`` at the
        steps in ``keep_steps`` only (memory O(len(keep_steps))).
    keep_steps : array_like of int, optional
        Sorted step numbers (1-based) for ``keep_all=3``.
    rcond_singular, rcond_warn : float
        Thresholds of the numpy path.

    Returns
    -------
    dict
        ``V`` (N, n+1, n+1) and ``KL`` (M, n+1) of the last step done;
        ``KL_all``, ``V_all`` (steps done first) when ``keep_all``; ``done``
        steps done; ``code`` OK / SINGULAR / NONFINITE for step ``done + 1``
        with ``rcond`` there; ``warn_step`` (0 if none) and ``warn_rcond``
        for the first step with ``rcond < rcond_warn``.
    """
    kernel = _compile()
    g = c.game
    n1, M = g.n + 1, g.M
    steps = np.asarray(keep_steps if keep_all == 3 else [0], dtype=np.int64)
    KL_all = np.empty((steps.size if keep_all == 3 else stages if keep_all else 1, M, n1))
    V_all = np.empty((stages if keep_all == 2 else 1, g.N, n1, n1))
    Vw = np.array(V, dtype=float, order='C')
    stats = np.zeros(4)
    done, code = kernel(c.Aaug, c.Baug, c.BdT, c.own.astype(np.int64), c.Hc, c.rhs_c, c.W_half, c.CQD,
                        c.CQC_half, np.ascontiguousarray(c.dhalf[:, 0, 0]), Vw, int(stages), int(keep_all),
                        float(rcond_singular), float(rcond_warn), steps, KL_all, V_all, stats)
    out = dict(done=int(done), code=int(code), rcond=float(stats[0]), warn_step=int(stats[1]),
               warn_rcond=float(stats[2]), V=Vw)
    if keep_all == 3:
        out['KL_all'] = KL_all[:np.searchsorted(steps, done, side='right')]
        out['KL'] = None
    elif keep_all:
        out['KL_all'] = KL_all[:done]
        out['KL'] = KL_all[done - 1] if done else None
    else:
        out['KL'] = KL_all[0] if done else None
    if keep_all == 2:
        out['V_all'] = V_all[:done]
    return out


def _compile():
    global _kernel
    if _kernel is None:
        import numba
        _kernel = numba.njit(cache=True, nogil=True)(_recursion)
    return _kernel


def _recursion(Aaug, Baug, BdT, own, Hc, rhs_c, W_half, CQD, CQC_half, dhalf, V, stages, keep_all,
               rcond_singular, rcond_warn, keep_steps, KL_all, V_all, stats):  # pragma: no cover - compiled
    N, n1, _ = V.shape
    n = n1 - 1
    M = Hc.shape[0]
    Y = np.empty((M, n1))
    H = np.empty((M, M))
    X = np.empty((M, M + n1))       # [I rhs] solved in place: [H^-1  K L]
    piv = np.empty(M, np.int64)
    Fa = np.empty((n1, n1))
    Tm = np.empty((n1, M))
    VF = np.empty((n1, n1))
    Z = np.empty((n1, n1))
    Vn = np.empty((N, n1, n1))
    KL = np.empty((M, n1))
    stats[0] = np.inf
    stats[1] = 0.0
    stats[2] = np.inf
    rcond = np.inf
    kept = 0                        # next entry of keep_steps (keep_all == 3)
    for k in range(stages):
        # Y[r] = delta_i B_r' V^i[:n, :] for the owner i of control r
        for r in range(M):
            i = own[r]
            for col in range(n1):
                acc = 0.0
                for q in range(n):
                    acc += BdT[i, r, q] * V[i, q, col]
                Y[r, col] = acc
        # H = Hc + Y[:, :n] B ;  rhs = rhs_c - Y Aaug
        for r in range(M):
            for col in range(M):
                acc = Hc[r, col]
                for q in range(n):
                    acc += Y[r, q] * Baug[q, col]
                H[r, col] = acc
            for col in range(n1):
                acc = rhs_c[r, col]
                for q in range(n1):
                    acc -= Y[r, q] * Aaug[q, col]
                X[r, M + col] = acc
            for col in range(M):
                X[r, col] = 1.0 if r == col else 0.0
        finite = True
        anorm = 0.0
        for col in range(M):
            s = 0.0
            for r in range(M):
                s += abs(H[r, col])
            if not np.isfinite(s):
                finite = False
            anorm = max(anorm, s)
        if not finite:
            stats[0] = np.nan
            return k, 2
        # LU with partial pivoting, in place on H
        singular = False
        for j in range(M):
            p = j
            big = abs(H[j, j])
            for r in range(j + 1, M):
                if abs(H[r, j]) > big:
                    big = abs(H[r, j])
                    p = r
            piv[j] = p
            if big == 0.0:
                singular = True
                break
            if p != j:
                for col in range(M):
                    tmp = H[j, col]
                    H[j, col] = H[p, col]
                    H[p, col] = tmp
                for col in range(M + n1):
                    tmp = X[j, col]
                    X[j, col] = X[p, col]
                    X[p, col] = tmp
            for r in range(j + 1, M):
                f = H[r, j] / H[j, j]
                H[r, j] = f
                for col in range(j + 1, M):
                    H[r, col] -= f * H[j, col]
                for col in range(M + n1):
                    X[r, col] -= f * X[j, col]
        if singular:
            stats[0] = 0.0
            return k, 1
        for j in range(M - 1, -1, -1):          # back substitution on [I rhs]
            d = H[j, j]
            for col in range(M + n1):
                acc = X[j, col]
                for q in range(j + 1, M):
                    acc -= H[j, q] * X[q, col]
                X[j, col] = acc / d
        inorm = 0.0
        for col in range(M):
            s = 0.0
            for r in range(M):
                s += abs(X[r, col])
            inorm = max(inorm, s)
        rcond = 1.0 / (anorm * inorm) if anorm > 0.0 and inorm > 0.0 else 0.0
        if not rcond >= rcond_singular:
            stats[0] = rcond
            return k, 1
        if rcond < rcond_warn and stats[1] == 0.0:
            stats[1] = k + 1
            stats[2] = rcond
        for r in range(M):
            for col in range(n1):
                KL[r, col] = X[r, M + col]
        # F~ = Aaug + Baug [K L]
        for r in range(n1):
            for col in range(n1):
                acc = Aaug[r, col]
                for q in range(M):
                    acc += Baug[r, q] * KL[q, col]
                Fa[r, col] = acc
        for i in range(N):
            # Tm = CQD_i + [K L]' W_i / 2
            for r in range(n1):
                for col in range(M):
                    acc = CQD[i, r, col]
                    for q in range(M):
                        acc += KL[q, r] * W_half[i, q, col]
                    Tm[r, col] = acc
            for r in range(n1):
                for col in range(n1):
                    acc = 0.0
                    for q in range(n1):
                        acc += V[i, r, q] * Fa[q, col]
                    VF[r, col] = acc
            for r in range(n1):
                for col in range(n1):
                    acc = 0.0
                    for q in range(n1):
                        acc += Fa[q, r] * VF[q, col]
                    acc *= dhalf[i]
                    for q in range(M):
                        acc += Tm[r, q] * KL[q, col]
                    Z[r, col] = acc + CQC_half[i, r, col]
            for r in range(n1):
                for col in range(n1):
                    Vn[i, r, col] = Z[r, col] + Z[col, r]
        for i in range(N):
            for r in range(n1):
                for col in range(n1):
                    V[i, r, col] = Vn[i, r, col]
        slot = k if keep_all == 1 or keep_all == 2 else 0
        if keep_all == 3:
            slot = -1
            if kept < keep_steps.size and keep_steps[kept] == k + 1:
                slot = kept
                kept += 1
        if slot >= 0:
            for r in range(M):
                for col in range(n1):
                    KL_all[slot, r, col] = KL[r, col]
        if keep_all == 2:
            for i in range(N):
                for r in range(n1):
                    for col in range(n1):
                        V_all[k, i, r, col] = Vn[i, r, col]
    stats[0] = rcond
    return stages, 0

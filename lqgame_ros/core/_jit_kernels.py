"""
Numba kernels of the compiled recursion (imported by :mod:`lqgame_ros.core._jit` when first used).

Two loops share one LU: ``recursion_small`` forms every product with
explicit loops (a few entries each: no call overhead at all), and
``recursion_blas`` calls BLAS ``dgemm`` (numba's binding of scipy's) on
blocks of the value in place, accumulating with ``beta = 1``, and fuses the
element-wise passes that numpy would make separately into one symmetrising
pass (states from :data:`lqgame_ros.core._jit.MAX_SIZE` on). Both implement
:func:`lqgame_ros.core.riccati.step_value`; see :func:`lqgame_ros.core._jit.run`.
"""

import numba
import numpy as np
from numba.np.linalg import _BLAS  # numba's own BLAS binding (scipy's cython_blas), cache-safe

OK, SINGULAR, NONFINITE = 0, 1, 2

_xxgemm = _BLAS().numba_xxgemm(numba.float64)
_DOUBLE, _TRANS, _NOTRANS = np.int8(ord('d')), np.int8(ord('t')), np.int8(ord('n'))


@numba.njit(cache=True, nogil=True)
def lu_solve(H, X, piv):  # pragma: no cover - compiled
    """
    Solve ``H [A | R] = [I | rhs]`` in place on ``X`` = [I rhs] -> [H^-1 | K L].

    Returns ``(code, rcond)`` with the exact 1-norm ``rcond``; ``H`` is overwritten by its LU.
    """
    M = H.shape[0]
    W = X.shape[1]
    anorm = 0.0
    for col in range(M):
        s = 0.0
        for r in range(M):
            s += abs(H[r, col])
        if not np.isfinite(s):
            return NONFINITE, np.nan
        anorm = max(anorm, s)
    xj = np.empty(W)
    for j in range(M):
        p = j
        big = abs(H[j, j])
        for r in range(j + 1, M):
            if abs(H[r, j]) > big:
                big = abs(H[r, j])
                p = r
        piv[j] = p
        if big == 0.0:
            return SINGULAR, 0.0
        if p != j:
            for col in range(M):
                tmp = H[j, col]
                H[j, col] = H[p, col]
                H[p, col] = tmp
            for col in range(W):
                tmp = X[j, col]
                X[j, col] = X[p, col]
                X[p, col] = tmp
        # row operations on 1-D rows, the pivot row copied: the compiler then knows the rows do not
        # overlap and vectorises them (2-2.3x faster than X[r, col] -= f * X[j, col]; same
        # arithmetic)
        xj[:] = X[j]
        for r in range(j + 1, M):
            f = H[r, j] / H[j, j]
            H[r, j] = f
            for col in range(j + 1, M):
                H[r, col] -= f * H[j, col]
            xr = X[r]
            for col in range(W):
                xr[col] -= f * xj[col]
    for j in range(M - 1, -1, -1):          # back substitution, row by row
        d = H[j, j]
        xr = X[j]
        for q in range(j + 1, M):
            h = H[j, q]
            xq = X[q]
            for col in range(W):
                xr[col] -= h * xq[col]
        for col in range(W):
            xr[col] /= d
    inorm = 0.0
    for col in range(M):
        s = 0.0
        for r in range(M):
            s += abs(X[r, col])
        inorm = max(inorm, s)
    rcond = 1.0 / (anorm * inorm) if anorm > 0.0 and inorm > 0.0 else 0.0
    return OK, rcond


@numba.njit(cache=True, nogil=True)
def keep(k, keep_all, keep_steps, kept, KL, Vn, KL_all, V_all):  # pragma: no cover - compiled
    """Store step k's outputs as ``keep_all`` asks; returns the new ``kept`` count."""
    slot = k if keep_all == 1 or keep_all == 2 else 0
    if keep_all == 3:
        slot = -1
        if kept < keep_steps.size and keep_steps[kept] == k + 1:
            slot = kept
            kept += 1
    if slot >= 0:
        KL_all[slot, :, :] = KL
    if keep_all == 2:
        V_all[k, :, :, :] = Vn
    return kept


@numba.njit(cache=True, nogil=True)
def recursion_small(Aaug, Baug, BdT, starts, own, Hc, rhs_c, W_half, CQD, CQC_half, dhalf, V,
                    stages, keep_all,
                    # pragma: no cover - compiled
                    rcond_singular, rcond_warn, keep_steps, KL_all, V_all, stats):
    """Every product by explicit loops (small games)."""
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
        code, rcond = lu_solve(H, X, piv)
        if code != OK or not rcond >= rcond_singular:
            stats[0] = rcond
            return k, NONFINITE if code == NONFINITE else SINGULAR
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
        kept = keep(k, keep_all, keep_steps, kept, KL, Vn, KL_all, V_all)
    stats[0] = rcond
    return stages, 0


@numba.njit(cache=True, nogil=True)
def gemm(ta, tb, alpha, A, B, beta, C, sc):  # pragma: no cover - compiled
    """
    ``C = alpha op(A) op(B) + beta C`` in place, on 2-D row-major views with unit column stride.

    Any row stride (a block of a larger array) is passed to BLAS as the leading
    dimension, so blocks are neither copied nor allocated; the row-major
    product is the column-major product of the transposes. ``sc`` is a
    2-element scratch array for ``alpha``, ``beta``.
    """
    m, n = C.shape
    k = A.shape[0] if ta else A.shape[1]
    if A.strides[1] != 8 or B.strides[1] != 8 or C.strides[1] != 8:
        raise ValueError('gemm: every operand needs unit column stride')
    sc[0] = alpha
    sc[1] = beta
    if _xxgemm(_DOUBLE, _TRANS if tb else _NOTRANS, _TRANS if ta else _NOTRANS, n, m, k,
               sc[0:].ctypes,
               B.ctypes, B.strides[0] // 8, A.ctypes, A.strides[0] // 8, sc[1:].ctypes, C.ctypes,
               C.strides[0] // 8) != 0:
        raise RuntimeError('BLAS dgemm is not available to numba (scipy.linalg.cython_blas)')


@numba.njit(cache=True, nogil=True)
def recursion_blas(Aaug, Baug, BdT, starts, own, Hc, rhs_c, W_half, CQD, CQC_half, dhalf, V,
                   stages, keep_all,
                   # pragma: no cover - compiled
                   rcond_singular, rcond_warn, keep_steps, KL_all, V_all, stats):
    """
    Return the products by BLAS ``dgemm`` on blocks in place (larger games).

    Per player: ``Z = (E_i + 1/2 [K L]'W_i[K L])``, then ``delta_i/2 F'PF``
    accumulated into its n x n block by a second product (``beta = 1``) and
    the ``[x; 1]`` border by matrix-vector loops, then one symmetrising pass
    ``V^i = Z + Z' + C~_i'Q_i C~_i``. Two value buffers alternate.
    """
    N, n1, _ = V.shape
    n = n1 - 1
    M = Hc.shape[0]
    A = Aaug[:n, :n]
    B = Baug[:n, :]
    sc = np.empty(2)
    Y = np.empty((M, n1))
    H = np.empty((M, M))
    X = np.empty((M, M + n1))
    piv = np.empty(M, np.int64)
    KL = np.empty((M, n1))
    Fc = np.empty((n, n))
    PF = np.empty((n, n))
    b = np.empty(n)
    q = np.empty(n)
    fq = np.empty(n)
    Tm = np.empty((n1, M))
    Z = np.empty((n1, n1))
    Csym = np.empty((N, n1, n1))
    for i in range(N):
        for r in range(n1):
            for c in range(n1):
                Csym[i, r, c] = CQC_half[i, r, c] + CQC_half[i, c, r]
    Vc = V.copy()
    Vn = np.empty((N, n1, n1))
    stats[0] = np.inf
    stats[1] = 0.0
    stats[2] = np.inf
    rcond = np.inf
    kept = 0
    for k in range(stages):
        for i in range(N):          # rows of player i: delta_i B_i' V^i[:n, :]
            s0, s1 = starts[i], starts[i + 1]
            gemm(False, False, 1.0, BdT[i, s0:s1, :], Vc[i, :n, :], 0.0, Y[s0:s1, :], sc)
        H[:, :] = Hc
        gemm(False, False, 1.0, Y[:, :n], B, 1.0, H, sc)           # H = Hc + Y[:, :n] B
        X[:, M:] = rhs_c
        gemm(False, False, -1.0, Y[:, :n], A, 1.0, X[:, M:M + n], sc)  # rhs = rhs_c - Y Aaug
        for r in range(M):
            X[r, M + n] -= Y[r, n]
            for c in range(M):
                X[r, c] = 0.0
            X[r, r] = 1.0
        code, rcond = lu_solve(H, X, piv)
        if code != OK or not rcond >= rcond_singular:
            stats[0] = rcond
            V[:, :, :] = Vc
            return k, NONFINITE if code == NONFINITE else SINGULAR
        if rcond < rcond_warn and stats[1] == 0.0:
            stats[1] = k + 1
            stats[2] = rcond
        KL[:, :] = X[:, M:]
        Fc[:, :] = A
        gemm(False, False, 1.0, B, KL[:, :n], 1.0, Fc, sc)          # F = A + B K
        for r in range(n):                                          # b = B L
            acc = 0.0
            for c in range(M):
                acc += B[r, c] * KL[c, n]
            b[r] = acc
        for i in range(N):
            d = dhalf[i]
            Tm[:, :] = CQD[i]
            gemm(True, False, 1.0, KL, W_half[i], 1.0, Tm, sc)      # CQD_i + [K L]' W_i / 2
            gemm(False, False, 1.0, Tm, KL, 0.0, Z, sc)             # E_i + 1/2 [K L]'W_i[K L]
            gemm(False, False, 1.0, Vc[i, :n, :n], Fc, 0.0, PF, sc)
            gemm(True, False, d, Fc, PF, 1.0, Z[:n, :n], sc)        # + delta_i/2 F'PF
            corner = Vc[i, n, n]
            for r in range(n):                                      # q = P b + s
                acc = Vc[i, r, n]
                for c in range(n):
                    acc += Vc[i, r, c] * b[c]
                q[r] = acc
                corner += (acc + Vc[i, r, n]) * b[r]
            fq[:] = 0.0
            for c in range(n):                                      # F'q, row by row of F
                qc = q[c]
                for r in range(n):
                    fq[r] += Fc[c, r] * qc
            for r in range(n):
                Z[r, n] += d * fq[r]
                Z[n, r] += d * fq[r]
            Z[n, n] += d * corner
            for r in range(n1):
                for c in range(r, n1):
                    v = Z[r, c] + Z[c, r] + Csym[i, r, c]
                    Vn[i, r, c] = v
                    Vn[i, c, r] = v
        Vc, Vn = Vn, Vc
        kept = keep(k, keep_all, keep_steps, kept, KL, Vc, KL_all, V_all)
    stats[0] = rcond
    V[:, :, :] = Vc
    return stages, 0

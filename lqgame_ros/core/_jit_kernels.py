"""numba kernels of the compiled recursion (imported by :mod:`lqgame_ros.core._jit` on first use only).

Two loops share one LU: ``recursion_small`` forms every product with
explicit loops (a few entries each: no call overhead at all), and
``recursion_blas`` hands the n x n products to BLAS and fuses the
element-wise passes that numpy would make separately (states from
:data:`lqgame_ros.core._jit.MAX_SIZE` on). Both implement
:func:`lqgame_ros.core.riccati.step_value`; see :func:`lqgame_ros.core._jit.run`.
"""

import numba
import numpy as np

OK, SINGULAR, NONFINITE = 0, 1, 2


@numba.njit(cache=True, nogil=True)
def lu_solve(H, X, piv):  # pragma: no cover - compiled
    """Solve ``H [A | R] = [I | rhs]`` in place on ``X`` = [I rhs] -> [H^-1 | K L].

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
        for r in range(j + 1, M):
            f = H[r, j] / H[j, j]
            H[r, j] = f
            for col in range(j + 1, M):
                H[r, col] -= f * H[j, col]
            for col in range(W):
                X[r, col] -= f * X[j, col]
    for j in range(M - 1, -1, -1):          # back substitution
        d = H[j, j]
        for col in range(W):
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
def recursion_small(Aaug, Baug, BdT, starts, own, Hc, rhs_c, W_half, CQD, CQC_half, dhalf, V, stages, keep_all,
                    rcond_singular, rcond_warn, keep_steps, KL_all, V_all, stats):  # pragma: no cover - compiled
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
def recursion_blas(Aaug, Baug, BdT, starts, own, Hc, rhs_c, W_half, CQD, CQC_half, dhalf, V, stages, keep_all,
                   rcond_singular, rcond_warn, keep_steps, KL_all, V_all, stats):  # pragma: no cover - compiled
    """The n x n products by BLAS (``np.dot``), each player's update fused into one pass (larger games)."""
    N, n1, _ = V.shape
    n = n1 - 1
    M = Hc.shape[0]
    Y = np.empty((M, n1))
    X = np.empty((M, M + n1))
    piv = np.empty(M, np.int64)
    Fc = np.empty((n, n))
    Pc = np.empty((n, n))
    b = np.empty(n)
    q = np.empty(n)
    Vn = np.empty((N, n1, n1))
    KL = np.empty((M, n1))
    stats[0] = np.inf
    stats[1] = 0.0
    stats[2] = np.inf
    rcond = np.inf
    kept = 0
    for k in range(stages):
        for i in range(N):          # rows of player i: delta_i B_i' V^i[:n, :]
            s0, s1 = starts[i], starts[i + 1]
            Y[s0:s1, :] = np.dot(np.ascontiguousarray(BdT[i, s0:s1, :]), np.ascontiguousarray(V[i, :n, :]))
        H = Hc + np.dot(Y, Baug)     # Baug's last row is 0: Y[:, :n] B
        X[:, M:] = rhs_c - np.dot(Y, Aaug)
        X[:, :M] = 0.0
        for r in range(M):
            X[r, r] = 1.0
        code, rcond = lu_solve(H, X, piv)
        if code != OK or not rcond >= rcond_singular:
            stats[0] = rcond
            return k, NONFINITE if code == NONFINITE else SINGULAR
        if rcond < rcond_warn and stats[1] == 0.0:
            stats[1] = k + 1
            stats[2] = rcond
        KL[:, :] = X[:, M:]
        Fa = Aaug + np.dot(Baug, KL)
        Fc[:, :] = Fa[:n, :n]
        b[:] = Fa[:n, n]
        FcT = Fc.T
        KLT = KL.T
        for i in range(N):
            Tm = CQD[i] + np.dot(KLT, W_half[i])
            T = np.dot(Tm, KL)                           # E_i + 1/2 [K L]'W_i[K L]
            Pc[:, :] = V[i, :n, :n]
            Xp = np.dot(FcT, np.dot(Pc, Fc))             # F'PF
            d = dhalf[i]
            for r in range(n):                           # q = P b + s
                acc = V[i, r, n]
                for c in range(n):
                    acc += Pc[r, c] * b[c]
                q[r] = acc
            corner = V[i, n, n]
            for r in range(n):
                corner += (q[r] + V[i, r, n]) * b[r]
            C = CQC_half[i]
            for r in range(n):
                for c in range(r, n):
                    v = d * (Xp[r, c] + Xp[c, r]) + T[r, c] + T[c, r] + C[r, c] + C[c, r]
                    Vn[i, r, c] = v
                    Vn[i, c, r] = v
                fq = 0.0                                 # (F'q)_r
                for c in range(n):
                    fq += Fc[c, r] * q[c]
                v = 2.0 * d * fq + T[r, n] + T[n, r] + C[r, n] + C[n, r]
                Vn[i, r, n] = v
                Vn[i, n, r] = v
            Vn[i, n, n] = 2.0 * d * corner + 2.0 * T[n, n] + 2.0 * C[n, n]
        V[:, :, :] = Vn
        kept = keep(k, keep_all, keep_steps, kept, KL, Vn, KL_all, V_all)
    stats[0] = rcond
    return stages, 0

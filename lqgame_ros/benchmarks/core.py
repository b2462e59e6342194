"""
The core's benchmarks (sections 1-4).

The backward recursion, scaling, sweeps, the limit vs QuantEcon.

Figures, never assertions; CPU time of this process (one BLAS thread).
"""

import os
import time

import numpy as np

from ..core import limit_fne, make_game, solve_fne, sweep
from ..gamefile import load_game
from .games import random_game, shipped

__all__ = ['textbook_fne', 'bench_recursion', 'bench_scaling', 'bench_sweep', 'bench_nnash',
           'random_game']


def best_time(fn, repeat=5, number=1, clock=time.perf_counter):
    """
    Return the best ``clock`` time of ``number`` calls over ``repeat`` tries, per call (s).

    ``clock`` is the wall clock by default.
    """
    best = np.inf
    for _ in range(repeat):
        t = clock()
        for _ in range(number):
            fn()
        best = min(best, (clock() - t) / number)
    return best


def textbook_fne(game, T):
    """
    Return a plain textbook T-stage FNE.

    per-player Python loops, one ``np.linalg.solve`` per stage.

    Written the way a reference implementation (e.g. the ilqgames Python code)
    builds the coupled system block by block. Returns stage-1 K (M, n), L (M,).
    """
    N, n = game.N, game.n
    sl = game.slices
    Bs = [game.B[:, s] for s in sl]
    Ds = [game.D[:, s] for s in sl]
    P = [np.zeros((n, n)) for _ in range(N)]
    S = [np.zeros(n) for _ in range(N)]
    K = L = None
    for t in range(T, 0, -1):
        rows_H, rows_g, rows_gt = [], [], []
        for i in range(N):
            pl = game.players[i]
            d = pl.discount
            ref = pl.reference.at(t)
            row = []
            for j in range(N):
                blk = d * Bs[i].T @ P[i] @ Bs[j] + Ds[i].T @ pl.Q @ Ds[j]
                if i == j:
                    blk = blk + pl.R[i]
                row.append(blk)
            rows_H.append(np.hstack(row))
            rows_g.append(-(d * Bs[i].T @ P[i] @ game.A + Ds[i].T @ pl.Q @ game.C))
            rows_gt.append(Ds[i].T @ pl.Q @ ref - d * Bs[i].T @ S[i])
        H = np.vstack(rows_H)
        sol = np.linalg.solve(H, np.hstack([np.vstack(rows_g), np.concatenate(rows_gt)[:, None]]))
        K, L = sol[:, :n], sol[:, n]
        Ks = [K[s] for s in sl]
        Ls = [L[s] for s in sl]
        F = game.A + sum(Bs[j] @ Ks[j] for j in range(N))
        G = game.C + sum(Ds[j] @ Ks[j] for j in range(N))
        Ivec = sum(Bs[j] @ Ls[j] for j in range(N))
        newP, newS = [], []
        for i in range(N):
            pl = game.players[i]
            d = pl.discount
            Mi = sum(Ds[j] @ Ls[j] for j in range(N)) - pl.reference.at(t)
            Pi = G.T @ pl.Q @ G + d * F.T @ P[i] @ F
            Si = G.T @ pl.Q @ Mi + d * F.T @ P[i] @ Ivec + d * F.T @ S[i]
            for j in range(N):
                Pi = Pi + Ks[j].T @ pl.R[j] @ Ks[j]
                Si = Si + Ks[j].T @ pl.R[j] @ Ls[j]
            newP.append(Pi)
            newS.append(Si)
        P, S = newP, newS
    return K, L


def _cpu_best(fn, repeat=5, number=1):
    """
    Best process CPU time of ``number`` calls (seconds per call).

    The core sections run one BLAS thread in this process, so CPU time is its
    work; unlike wall time it does not count the time other processes on a
    shared machine take from it.
    """
    return best_time(fn, repeat, number, clock=time.process_time)


def _jit_mode(mode):
    """Set ``LQGAME_ROS_JIT`` (``'0'`` numpy, ``'always'`` compiled); returns the old value."""
    old = os.environ.get('LQGAME_ROS_JIT')
    os.environ['LQGAME_ROS_JIT'] = mode
    return old


def _restore_jit(old):
    if old is None:
        os.environ.pop('LQGAME_ROS_JIT', None)
    else:
        os.environ['LQGAME_ROS_JIT'] = old


def bench_recursion(rows):
    game = load_game(shipped('paper_example.yaml'))
    T = 2000
    text = _cpu_best(lambda: textbook_fne(game, T), repeat=3) / T
    K1, L1 = textbook_fne(game, 50)
    from ..core import _jit
    paths = [('numpy', '0')] + ([('compiled (numba)', 'always')] if _jit.available() else [])
    for label, mode in paths:
        old = _jit_mode(mode)
        try:
            f = solve_fne(game, 50)
            solve_fne(game, T)   # compile / warm up
            ours = _cpu_best(lambda: solve_fne(game, T)) / T
        finally:
            _restore_jit(old)
        agree = max(np.abs(K1 - f.K).max(), np.abs(L1 - f.L).max())
        rows.append(dict(section='1 recursion per stage (paper example)',
                         case=f'N=2 n=3 T=2000, {label}',
                         ours_us=ours * 1e6, reference_us=text * 1e6, ratio=text / ours,
                         note='ratio = textbook / ours; textbook per-player loops; max |diff| '
                              f'{agree:.1e}'))


def bench_scaling(rows, ns=(3, 10, 30, 100, 300), Ns=(2, 4, 8), ms=(1, 4)):
    """
    Per-stage cost without the per-solve set-up, ``(t(2T) - t(T)) / T``, against the BLAS floor.

    One row per case and path: the numpy step, and the compiled loop where
    numba is installed (explicit loops up to n+1 = 16, BLAS products and
    fused passes above).
    """
    from ..core import _jit
    paths = [('numpy', '0')] + ([('compiled', 'always')] if _jit.available() else [])
    for n in ns:
        for N in Ns:
            for m in ms:
                game = random_game(n, N, m)
                T = max(10, min(200, int(3e5 / (n * n))))
                rng = np.random.default_rng(1)
                F = rng.standard_normal((n, n))
                P = rng.standard_normal((N, n, n))

                def floor():
                    for Pi in P:
                        F.T @ (Pi @ F)
                fl = _cpu_best(floor, repeat=5, number=max(1, T // 4))
                for label, mode in paths:
                    old = _jit_mode(mode)
                    try:
                        solve_fne(game, 2)   # compile / warm up
                        t1 = _cpu_best(lambda: solve_fne(game, T), repeat=3)
                        t2 = _cpu_best(lambda: solve_fne(game, 2 * T), repeat=3)
                    finally:
                        _restore_jit(old)
                    ours = max(t2 - t1, 0.0) / T
                    rows.append(dict(section=f'2 scaling ({label})', case=f'n={n} N={N} m={m}',
                                     ours_us=ours * 1e6, reference_us=fl * 1e6, ratio=ours / fl,
                                     note=f'ours = (t(2T) - t(T)) / T at T={T}; reference = N '
                                          'pairs of '
                                          'n x n products (floor); ratio = ours / floor'))


def bench_sweep(rows):
    game = load_game(shipped('paper_example.yaml'))
    T = 2000
    lim = limit_fne(game)
    from ..core import _jit
    paths = [('numpy', '0')] + ([('compiled (numba)', 'always')] if _jit.available() else [])
    for label, mode in paths:
        old = _jit_mode(mode)
        try:
            sweep(game, range(1, 11), limit=lim)   # compile / warm up
            one = _cpu_best(lambda: solve_fne(game, T), repeat=3)
            sw = _cpu_best(lambda: sweep(game, range(1, T + 1), limit=lim), repeat=3)
        finally:
            _restore_jit(old)
        rows.append(dict(section='3 sweep T=1..2000 (with cost at every T)',
                         case=f'paper example, {label}',
                         ours_us=sw * 1e6, reference_us=one * 1e6, ratio=sw / one,
                         note='reference = one T=2000 solve; ratio = sweep / one solve; the 2000 '
                              'closed-loop '
                              f'costs (batched Lyapunov) take {max(sw - one, 0.0) * 1e3:.1f} ms'))


def _nnash_game(seed=3, n=4):
    """Return a 2-player game nnash can express: D = 0 (no x-u^j cross terms), common discount."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    C = np.eye(n)
    pl = []
    for i in range(2):
        Q = np.diag(rng.uniform(0.5, 2.0, n))
        pl.append(dict(name=f'p{i + 1}', B=rng.standard_normal((n, 1)), D=np.zeros((n, 1)), Q=Q,
                       R={'p1': [[rng.uniform(0.5, 1.5)]], 'p2': [[rng.uniform(0.5, 1.5)]]},
                       discount=0.95))
    return make_game(A, C, pl, name='nnash_compatible')


def bench_nnash(rows):
    try:
        import quantecon as qe
    except ImportError:
        rows.append(dict(section='4 limit vs QuantEcon nnash', case='skipped', ours_us=np.nan,
                         reference_us=np.nan, ratio=np.nan, note='pip install quantecon to run'))
        return
    g = _nnash_game()
    p1, p2 = g.players
    B1, B2 = p1.B, p2.B
    # nnash (quantecon/_lqnash.py) minimises sum_t beta^t [x'R_i x + 2x'W_i u_i + u_i'Q_i u_i
    # + u_j'S_i u_j + 2u_j'M_i u_i] with x' = A x + B1 u1 + B2 u2 and u_i = -F_i x (it scales A, B
    # by sqrt(beta)). Ours, with D = 0: 1/2 [x'C'Q^i C x + sum_j u_j'R^{ij} u_j] delta^(t-1), so
    # R_i = C'Q^i C, Q_i = R^{ii}, S_i = R^{ij} (j != i), W_i = M_i = 0; the factor 1/2 and the
    # time origin scale every cost alike and leave the equilibrium F_i = -K^i unchanged.
    args = (g.A, B1, B2, g.C.T @ p1.Q @ g.C, g.C.T @ p2.Q @ g.C, p1.R[0], p2.R[1], p1.R[1],
            p2.R[0],
            np.zeros((g.n, 1)), np.zeros((g.n, 1)), np.zeros((1, 1)), np.zeros((1, 1)))
    ref = best_time(lambda: qe.nnash(*args, beta=p1.discount, tol=1e-12, max_iter=100000),
                    repeat=5)
    F1, F2, P1, P2 = qe.nnash(*args, beta=p1.discount, tol=1e-12, max_iter=100000)
    version = getattr(qe, '__version__', '?')
    for label, kw in (('with diagnostics', {}), ('diagnostics=False', {'diagnostics': False})):
        try:
            limit_fne(g, rtol=1e-12, **kw)
        except TypeError:  # a core without the option
            continue
        ours = best_time(lambda: limit_fne(g, rtol=1e-12, **kw), repeat=5)
        lim = limit_fne(g, rtol=1e-12, **kw)
        diff = max(np.abs(-F1 - lim.K[0:1]).max(), np.abs(-F2 - lim.K[1:2]).max())
        rows.append(dict(section='4 limit vs QuantEcon nnash', case=f'N=2 n=4 beta=0.95, {label}',
                         ours_us=ours * 1e6, reference_us=ref * 1e6, ratio=ref / ours,
                         agreement=diff,
                         note=f'max |K - (-F)| = {diff:.1e}; ratio = nnash / ours; quantecon '
                              f'{version}'))

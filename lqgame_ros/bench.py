"""Benchmarks (``make bench`` / ``python -m lqgame_ros.bench``): figures, never assertions.

Writes a markdown table and a JSON file (default ``bench/results.md`` and
``bench/results.json``). Each ratio is measured in the same run. Sections:

1. backward recursion per stage vs a textbook implementation kept here;
2. scaling in n, N, m_i against the floor of N pairs of n x n products;
3. a horizon sweep T = 1..2000 vs a single T = 2000 solve;
4. the infinite-horizon limit vs QuantEcon's ``nnash`` (optional dependency).
"""

import argparse
import datetime
import json
import os
import platform
import time

import numpy as np

from .core import limit_fne, make_game, solve_fne, sweep
from .gamefile import load_game

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config')


def _best(fn, repeat=5, number=1):
    """Best wall time of ``number`` calls, over ``repeat`` tries (seconds per call)."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t) / number)
    return best


def textbook_fne(game, T):
    """A plain textbook T-stage FNE: per-player Python loops, one ``np.linalg.solve`` per stage.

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
            l = pl.reference.at(t)
            row = []
            for j in range(N):
                blk = d * Bs[i].T @ P[i] @ Bs[j] + Ds[i].T @ pl.Q @ Ds[j]
                if i == j:
                    blk = blk + pl.R[i]
                row.append(blk)
            rows_H.append(np.hstack(row))
            rows_g.append(-(d * Bs[i].T @ P[i] @ game.A + Ds[i].T @ pl.Q @ game.C))
            rows_gt.append(Ds[i].T @ pl.Q @ l - d * Bs[i].T @ S[i])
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


def random_game(n, N, m, seed=0):
    """A random stable-ish game with p = max(1, n // 2) outputs (used for scaling runs)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    p = max(1, n // 2)
    C = rng.standard_normal((p, n)) / np.sqrt(n)
    players = []
    for i in range(N):
        players.append(dict(name=f'p{i + 1}', B=0.3 * rng.standard_normal((n, m)),
                            D=0.1 * rng.standard_normal((p, m)), Q=np.eye(p),
                            R={f'p{i + 1}': np.eye(m)}, discount=0.95, reference=np.ones(p)))
    return make_game(A, C, players, name=f'random_n{n}_N{N}_m{m}')


def bench_recursion(rows):
    game = load_game(os.path.join(CONFIG, 'paper_example.yaml'))
    T = 2000
    ours = _best(lambda: solve_fne(game, T)) / T
    text = _best(lambda: textbook_fne(game, T), repeat=3) / T
    K1, L1 = textbook_fne(game, 50)
    f = solve_fne(game, 50)
    agree = max(np.abs(K1 - f.K).max(), np.abs(L1 - f.L).max())
    rows.append(dict(section='1 recursion per stage (paper example)', case='N=2 n=3 T=2000',
                     ours_us=ours * 1e6, reference_us=text * 1e6, ratio=text / ours,
                     note=f'textbook per-player loops; max |diff| {agree:.1e}'))


def bench_scaling(rows, ns=(3, 10, 30, 100, 300), Ns=(2, 4, 8), ms=(1, 4)):
    for n in ns:
        for N in Ns:
            for m in ms:
                game = random_game(n, N, m)
                T = max(3, min(200, int(3e4 / (n * n))))
                ours = _best(lambda: solve_fne(game, T), repeat=3) / T
                rng = np.random.default_rng(1)
                F = rng.standard_normal((n, n))
                P = rng.standard_normal((N, n, n))

                def floor():
                    for Pi in P:
                        F.T @ (Pi @ F)
                fl = _best(floor, repeat=5, number=max(1, T // 4))
                rows.append(dict(section='2 scaling', case=f'n={n} N={N} m={m}', ours_us=ours * 1e6,
                                 reference_us=fl * 1e6, ratio=ours / fl,
                                 note='reference = N pairs of n x n products (floor)'))


def bench_sweep(rows):
    game = load_game(os.path.join(CONFIG, 'paper_example.yaml'))
    T = 2000
    lim = limit_fne(game)
    one = _best(lambda: solve_fne(game, T), repeat=3)
    sw = _best(lambda: sweep(game, range(1, T + 1), limit=lim), repeat=3)
    rows.append(dict(section='3 sweep T=1..2000 (with cost at every T)', case='paper example',
                     ours_us=sw * 1e6, reference_us=one * 1e6, ratio=sw / one,
                     note='reference = one T=2000 solve; ratio = sweep / one solve'))


def _nnash_game(seed=3, n=4):
    """A 2-player game nnash can express: D = 0 (no x-u^j cross terms), common discount."""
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
    # nnash minimises sum beta^t [x'R_i x + u_i'Q_i u_i + u_-i'S_i u_-i + ...], u_i = -F_i x
    args = (g.A, B1, B2, g.C.T @ p1.Q @ g.C, g.C.T @ p2.Q @ g.C, p1.R[0], p2.R[1], p1.R[1], p2.R[0],
            np.zeros((g.n, 1)), np.zeros((g.n, 1)), np.zeros((1, 1)), np.zeros((1, 1)))
    ours = _best(lambda: limit_fne(g, rtol=1e-12), repeat=5)
    ref = _best(lambda: qe.nnash(*args, beta=p1.discount, tol=1e-12, max_iter=100000), repeat=5)
    F1, F2, _, _ = qe.nnash(*args, beta=p1.discount, tol=1e-12, max_iter=100000)
    lim = limit_fne(g, rtol=1e-12)
    diff = max(np.abs(-F1 - lim.K[0:1]).max(), np.abs(-F2 - lim.K[1:2]).max())
    rows.append(dict(section='4 limit vs QuantEcon nnash', case='N=2 n=4 beta=0.95',
                     ours_us=ours * 1e6, reference_us=ref * 1e6, ratio=ref / ours,
                     note=f'max |K - (-F)| = {diff:.1e}; ratio = nnash / ours'))


def _markdown(rows, meta):
    out = [f'Benchmarks, {meta["date"]}, {meta["cpu"]}, numpy {meta["numpy"]}', '',
           '| section | case | ours (us) | reference (us) | ratio | note |', '|---|---|---:|---:|---:|---|']
    for r in rows:
        out.append(f'| {r["section"]} | {r["case"]} | {r["ours_us"]:.1f} | {r["reference_us"]:.1f} | '
                   f'{r["ratio"]:.2f} | {r["note"]} |')
    return '\n'.join(out) + '\n'


def _cpu():
    try:
        with open('/proc/cpuinfo') as fh:
            for line in fh:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip() + f' ({os.cpu_count()} cores)'
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv=None):
    parser = argparse.ArgumentParser(prog='python -m lqgame_ros.bench', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', default='bench', help='output directory (default bench/)')
    parser.add_argument('--quick', action='store_true', help='small scaling grid')
    parser.add_argument('--only', nargs='*', help='sections: recursion scaling sweep nnash')
    args = parser.parse_args(argv)
    sections = {'recursion': bench_recursion, 'scaling': bench_scaling, 'sweep': bench_sweep,
                'nnash': bench_nnash}
    rows = []
    for name, fn in sections.items():
        if args.only and name not in args.only:
            continue
        if name == 'scaling' and args.quick:
            fn(rows, ns=(3, 30, 100), Ns=(2, 8), ms=(1,))
        else:
            fn(rows)
        for r in rows[-1:]:
            print(f'{r["section"]:<45} {r["case"]:<22} ours {r["ours_us"]:10.1f} us  ratio {r["ratio"]:6.2f}',
                  flush=True)
    meta = {'date': datetime.date.today().isoformat(), 'cpu': _cpu(), 'numpy': np.__version__}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, 'results.json'), 'w') as fh:
        json.dump({'meta': meta, 'rows': rows}, fh, indent=2, default=float)
    md = _markdown(rows, meta)
    with open(os.path.join(args.out, 'results.md'), 'w') as fh:
        fh.write(md)
    print(md)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

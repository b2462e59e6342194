"""Benchmarks (``make bench`` / ``python -m lqgame_ros.bench``): figures, never assertions.

Writes a markdown table and a JSON file (default ``bench/results.md`` and
``bench/results.json``). Each ratio is measured in the same run. Sections:

1. backward recursion per stage vs a textbook implementation kept here;
2. scaling in n, N, m_i against the floor of N pairs of n x n products;
3. a horizon sweep T = 1..2000 vs a single T = 2000 solve;
4. the infinite-horizon limit vs QuantEcon's ``nnash`` (optional dependency,
   ``requirements-bench.txt``; ``make bench`` installs it);
5. the player's step (state -> control) at T^i = 10, 100, 1000, constant and
   time-varying references: the core's compute path and the player node's
   state callback (``latency``);
6. lockstep throughput over ROS 2 (2 and 4 players, with and without a
   recording) against the raw rclpy round trip measured in the same run
   (``lockstep``);
7. the recorder: messages per second and peak RSS over 100,000 stages'
   worth of messages (``recorder``).

Sections 5 (node part), 6 and 7 start ROS 2 processes (on a leased domain,
LOCALHOST discovery): see :mod:`lqgame_ros.runtime.bench_ros`.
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


def _best(fn, repeat=5, number=1, clock=time.perf_counter):
    """Best ``clock`` time (default: wall) of ``number`` calls, over ``repeat`` tries (seconds per call)."""
    best = np.inf
    for _ in range(repeat):
        t = clock()
        for _ in range(number):
            fn()
        best = min(best, (clock() - t) / number)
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


def _cpu_best(fn, repeat=5, number=1):
    """Best process CPU time of ``number`` calls (seconds per call).

    The core sections run one BLAS thread in this process, so CPU time is its
    work; unlike wall time it does not count the time other processes on a
    shared machine take from it.
    """
    return _best(fn, repeat, number, clock=time.process_time)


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
    game = load_game(os.path.join(CONFIG, 'paper_example.yaml'))
    T = 2000
    text = _cpu_best(lambda: textbook_fne(game, T), repeat=3) / T
    K1, L1 = textbook_fne(game, 50)
    from .core import _jit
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
        rows.append(dict(section='1 recursion per stage (paper example)', case=f'N=2 n=3 T=2000, {label}',
                         ours_us=ours * 1e6, reference_us=text * 1e6, ratio=text / ours,
                         note=f'ratio = textbook / ours; textbook per-player loops; max |diff| {agree:.1e}'))


def bench_scaling(rows, ns=(3, 10, 30, 100, 300), Ns=(2, 4, 8), ms=(1, 4)):
    """Per-stage cost without the per-solve set-up, ``(t(2T) - t(T)) / T``, against the BLAS floor.

    One row per case and path: the numpy step, and the compiled loop where
    numba is installed (explicit loops up to n+1 = 16, BLAS products and
    fused passes above).
    """
    from .core import _jit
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
                                     note=f'ours = (t(2T) - t(T)) / T at T={T}; reference = N pairs of '
                                          'n x n products (floor); ratio = ours / floor'))


def bench_sweep(rows):
    game = load_game(os.path.join(CONFIG, 'paper_example.yaml'))
    T = 2000
    lim = limit_fne(game)
    from .core import _jit
    paths = [('numpy', '0')] + ([('compiled (numba)', 'always')] if _jit.available() else [])
    for label, mode in paths:
        old = _jit_mode(mode)
        try:
            sweep(game, range(1, 11), limit=lim)   # compile / warm up
            one = _cpu_best(lambda: solve_fne(game, T), repeat=3)
            sw = _cpu_best(lambda: sweep(game, range(1, T + 1), limit=lim), repeat=3)
        finally:
            _restore_jit(old)
        rows.append(dict(section='3 sweep T=1..2000 (with cost at every T)', case=f'paper example, {label}',
                         ours_us=sw * 1e6, reference_us=one * 1e6, ratio=sw / one,
                         note=f'reference = one T=2000 solve; ratio = sweep / one solve; the 2000 closed-loop '
                              f'costs (batched Lyapunov) take {max(sw - one, 0.0) * 1e3:.1f} ms'))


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
    # nnash (quantecon/_lqnash.py) minimises sum_t beta^t [x'R_i x + 2x'W_i u_i + u_i'Q_i u_i
    # + u_j'S_i u_j + 2u_j'M_i u_i] with x' = A x + B1 u1 + B2 u2 and u_i = -F_i x (it scales A, B by
    # sqrt(beta)). Ours, with D = 0: 1/2 [x'C'Q^i C x + sum_j u_j'R^{ij} u_j] delta^(t-1), so
    # R_i = C'Q^i C, Q_i = R^{ii}, S_i = R^{ij} (j != i), W_i = M_i = 0; the factor 1/2 and the
    # time origin scale every cost alike and leave the equilibrium F_i = -K^i unchanged.
    args = (g.A, B1, B2, g.C.T @ p1.Q @ g.C, g.C.T @ p2.Q @ g.C, p1.R[0], p2.R[1], p1.R[1], p2.R[0],
            np.zeros((g.n, 1)), np.zeros((g.n, 1)), np.zeros((1, 1)), np.zeros((1, 1)))
    ref = _best(lambda: qe.nnash(*args, beta=p1.discount, tol=1e-12, max_iter=100000), repeat=5)
    F1, F2, P1, P2 = qe.nnash(*args, beta=p1.discount, tol=1e-12, max_iter=100000)
    version = getattr(qe, '__version__', '?')
    for label, kw in (('with diagnostics', {}), ('diagnostics=False', {'diagnostics': False})):
        try:
            limit_fne(g, rtol=1e-12, **kw)
        except TypeError:  # a core without the option
            continue
        ours = _best(lambda: limit_fne(g, rtol=1e-12, **kw), repeat=5)
        lim = limit_fne(g, rtol=1e-12, **kw)
        diff = max(np.abs(-F1 - lim.K[0:1]).max(), np.abs(-F2 - lim.K[1:2]).max())
        rows.append(dict(section='4 limit vs QuantEcon nnash', case=f'N=2 n=4 beta=0.95, {label}',
                         ours_us=ours * 1e6, reference_us=ref * 1e6, ratio=ref / ours, agreement=diff,
                         note=f'max |K - (-F)| = {diff:.1e}; ratio = nnash / ours; quantecon {version}'))


def _ros():
    from .runtime import bench_ros
    return bench_ros


def bench_latency(rows, horizons=(10, 100, 1000), count=2000, node=True):
    """Section 5: the player's step through the core's API and through the node's callback."""
    import tempfile
    br = _ros()
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-lat-')
    try:
        varying = br.varying_paper_game(os.path.join(tmp, 'varying.yaml'), length=max(horizons) + 2 * count)
        for label, game_file in (('constant', os.path.join(CONFIG, 'paper_example.yaml')), ('time-varying', varying)):
            core = br.compute_latency(game_file, horizons, count)
            try:
                nodes = br.node_latency(game_file, horizons, count) if node else None
                why = None
            except Exception as err:  # noqa: BLE001 - no ROS here: the core figures still stand
                nodes, why = None, f'{type(err).__name__}: {err}'
            for k, c in enumerate(core):
                n = nodes[k]['step_s'] if nodes else np.nan
                rows.append(dict(section='5 player step (state -> control)',
                                 case=f'T={c["horizon"]} {label} reference', ours_us=n * 1e6,
                                 reference_us=c['step_s'] * 1e6, ratio=n / c['step_s'],
                                 core_step_us=c['step_s'] * 1e6, node_step_us=n * 1e6, setup_ms=c['setup_s'] * 1e3,
                                 note=f'ours = player node callback (CDR bytes -> array, control, CDR bytes, publish); '
                                      f'reference = core control(x, t); one-off solve {c["setup_s"] * 1e3:.1f} ms'
                                      + (f'; node not measured ({why})' if why else '')))
    finally:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)


def bench_lockstep(rows, stages=4000, roundtrips=5000, repeat=2, players=(2, 4), executors=None):
    """Section 6: lockstep stages/s (best of ``repeat``) against the raw rclpy round trip, same run.

    The raw round trip (the floor) is measured ``repeat`` times before and
    ``repeat`` times after the lockstep runs, and its best is the reference:
    on a shared machine one measurement can land in a busy moment.
    """
    import tempfile
    br = _ros()
    from .runtime.common import default_executor
    executors = executors or (default_executor(),) + tuple(e for e in ('single', 'events') if e != default_executor())
    raw_kinds = tuple(dict.fromkeys(('single',) + tuple(executors)))
    raw = {ex: [] for ex in raw_kinds}

    def measure_raw():
        for ex in raw_kinds:
            raw[ex] += [br.raw_round_trip(roundtrips, executor=ex)['per_second'] for _ in range(repeat)]
    measure_raw()
    results = []
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-ls-')
    try:
        games = {2: os.path.join(CONFIG, 'paper_example.yaml'), 4: br.four_player_game(os.path.join(tmp, 'four.yaml'))}
        for N in players:
            for record in (False, True):
                for ex in executors:
                    runs = [br.lockstep(games[N], stages, record=record, executor=ex) for _ in range(repeat)]
                    results.append((N, record, ex, runs))
    finally:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)
    measure_raw()
    best = {ex: max(v) for ex, v in raw.items()}
    base = best['single']  # plain rclpy: its default SingleThreadedExecutor
    rows.append(dict(section='6 lockstep vs raw round trip', case='raw rclpy round trip (2 processes)',
                     ours_us=1e6 / base, reference_us=1e6 / base, ratio=1.0, per_second=base,
                     raw_all=raw,
                     note=f'{base:.0f} round trips/s (best of {len(raw["single"])}, before and after the lockstep '
                          f'runs; worst {min(raw["single"]):.0f}), SingleThreadedExecutor (rclpy default), JointState '
                          'message objects, stream QoS, Fast DDS defaults'
                          + ''.join(f'; with {ex}: {best[ex]:.0f}/s' for ex in raw if ex != 'single')
                          + '; the lockstep rows are lqgame run: raw CDR on the lockstep path, the launcher\'s '
                            'Fast DDS profile (NACK suppression 10 ms)'))
    for N, record, ex, runs in results:
        good = [r['stages_per_second'] for r in runs if r['ok']]
        sps = max(good) if good else np.nan
        errs = [e for r in runs for e in r['errors']]
        fastest = max((r for r in runs if r['ok']), key=lambda r: r['stages_per_second'], default=None)
        cpu = fastest['cpu_us_per_stage'] if fastest else {}
        rows.append(dict(section='6 lockstep vs raw round trip',
                         case=f'N={N} {"recorded" if record else "no recording"} {ex}',
                         ours_us=1e6 / sps, reference_us=1e6 / base, ratio=sps / base,
                         per_second=sps, raw_per_second=base, raw_same_executor=best[ex], executor=ex, players=N,
                         record=record, cpu_us_per_stage=cpu,
                         note=f'{sps:.0f} stages/s (best of {repeat}, {stages} stages); ratio = stages/s / raw '
                              f'round trips/s (target >= 0.5 for N=2 recorded); vs the raw round trip with the '
                              f'same executor: {sps / best[ex]:.2f}; CPU us a stage: '
                              + (', '.join(f'{name} {us:.0f}' for name, us in sorted(cpu.items())) or 'n/a')
                              + (f'; errors: {errs[:2]}' if errs else '')))


def bench_recorder(rows, stages=100000, burst_stages=20000, executors=None):
    """Section 7: the recorder flat out (its ceiling) with each executor, then paced through
    ``stages`` stages with the default one (memory, completeness)."""
    br = _ros()
    from .runtime.common import default_executor
    default = default_executor()
    executors = executors or (default,) + tuple(e for e in ('single', 'events') if e != default)
    ceiling = None
    for ex in executors:
        flat = br.recorder_throughput(burst_stages, executor=ex)
        ceiling = ceiling or flat['recorded_per_second']
        rows.append(dict(section='7 recorder', case=f'flat out, {burst_stages} stages x 4 msgs, {ex}',
                         ours_us=1e6 / flat['recorded_per_second'], reference_us=1e6 / flat['offered_per_second'],
                         ratio=flat['recorded'] / flat['sent'], **{f'r_{k}': v for k, v in flat.items()},
                         note=f'{flat["recorded_per_second"]:.0f} msgs/s recorded while the publisher offered '
                              f'{flat["offered_per_second"]:.0f}/s (keep_last 1000 dropped {flat["lost"]} of '
                              f'{flat["sent"]}); peak RSS {flat["peak_rss_mib"]:.1f} MiB; ratio = recorded / sent'))
    rate = 0.5 * ceiling
    paced = br.recorder_throughput(stages, rate=rate, executor=executors[0])
    rows.append(dict(section='7 recorder', case=f'paced, {stages} stages x 4 msgs, {executors[0]}',
                     ours_us=1e6 / paced['recorded_per_second'], reference_us=1e6 / paced['offered_per_second'],
                     ratio=paced['recorded'] / paced['sent'], **{f'r_{k}': v for k, v in paced.items()},
                     note=f'{paced["recorded_per_second"]:.0f} msgs/s recorded (offered {rate:.0f}/s = half the '
                          f'ceiling), {paced["recorded"]} of {paced["sent"]} recorded; peak RSS '
                          f'{paced["peak_rss_mib"]:.1f} MiB; bag {paced["bag_bytes"] / 2**20:.1f} MiB'))


def _markdown(rows, meta):
    load = meta.get('load_average')
    out = [f'Benchmarks, {meta["date"]}, {meta["cpu"]}, numpy {meta["numpy"]}'
           + (f', load average at the end {load[0]:.1f}' if load else '') + (' (--quick)' if meta.get('quick') else ''),
           '',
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


def _loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


SECTIONS = ('recursion', 'scaling', 'sweep', 'nnash', 'latency', 'lockstep', 'recorder')


def main(argv=None):
    parser = argparse.ArgumentParser(prog='python -m lqgame_ros.bench', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', default='bench', help='output directory (default bench/)')
    parser.add_argument('--quick', action='store_true',
                        help='small sizes: scaling grid, fewer stages and round trips, 10,000-stage recorder run')
    parser.add_argument('--only', nargs='*', choices=SECTIONS,
                        help='sections: ' + ' '.join(SECTIONS) + ' (default: all)')
    args = parser.parse_args(argv)
    sections = {'recursion': bench_recursion, 'scaling': bench_scaling, 'sweep': bench_sweep,
                'nnash': bench_nnash, 'latency': bench_latency, 'lockstep': bench_lockstep,
                'recorder': bench_recorder}
    quick = {'scaling': dict(ns=(3, 30, 100), Ns=(2, 8), ms=(1,)),
             'latency': dict(count=500),
             'lockstep': dict(stages=1500, roundtrips=2000, repeat=1),
             'recorder': dict(stages=10000, burst_stages=5000)}
    rows = []
    for name, fn in sections.items():
        if args.only and name not in args.only:
            continue
        start = len(rows)
        try:
            fn(rows, **(quick.get(name, {}) if args.quick else {}))
        except Exception as err:  # noqa: BLE001 - one failed section must not lose the others' figures
            rows.append(dict(section=name, case='failed', ours_us=np.nan, reference_us=np.nan, ratio=np.nan,
                             note=f'{type(err).__name__}: {err}'[:300]))
        for r in rows[start:]:
            print(f'{r["section"]:<45} {r["case"]:<36} ours {r["ours_us"]:10.1f} us  ratio {r["ratio"]:6.2f}',
                  flush=True)
    meta = {'date': datetime.date.today().isoformat(), 'cpu': _cpu(), 'numpy': np.__version__,
            'quick': bool(args.quick), 'load_average': _loadavg(),
            'note': 'ROS figures: every node its own process on this machine, shared with other work'}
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

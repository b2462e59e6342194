"""
Section 8 of the benchmarks: the lockstep in N players (``--only players``).

:func:`bench_players` plays the generated game of
:func:`~.runs.scaling_game` at N = 2, 4, 8, 16 players, recorded and not,
one process per node and composed (``lqgame run --compose``: one container),
authenticated beside unauthenticated: stages per second, CPU per stage of
each node kind, peak RSS, the ratio to the raw round trip of the same run,
and how a stage's cost grows with N.
"""

import os
import tempfile

import numpy as np

from .runs import lockstep, per_kind, raw_round_trip, scaling_game

__all__ = ['bench_players']

SECTION = '8 lockstep in N players'


def _best_raw(roundtrips, repeat):
    return [raw_round_trip(roundtrips, executor='single')['per_second'] for _ in range(repeat)]


def _fit(Ns, values):
    """Return ``(a, b)`` of the least-squares line ``a + b N`` (NaN without two finite points)."""
    pts = [(N, v) for N, v in zip(Ns, values) if np.isfinite(v)]
    if len(pts) < 2:
        return np.nan, np.nan
    b, a = np.polyfit([p[0] for p in pts], [p[1] for p in pts], 1)
    return float(a), float(b)


def _cases(players, composed, authenticated):
    """Return the runs of the section: ``(N, record, compose, authenticate)``, in order."""
    cases = []
    for N in players:
        for record in (False, True):
            cases.append((N, record, False, False))
            if N in composed:
                cases.append((N, record, True, False))
        if N in authenticated:
            cases += [(N, True, False, True), (N, True, True, True)]
    return cases


def _raw_row(base, raw, executor, stages, composed_factor):
    """Return the row of the raw rclpy round trip (the reference of every other row)."""
    return dict(section=SECTION, case='raw rclpy round trip (2 processes)', ours_us=1e6
                / base,
                reference_us=1e6 / base, ratio=1.0, per_second=base, raw_all=raw,
                note=f'{base:.0f} round trips/s (best of {len(raw)}, before and after; worst '
                     f'{min(raw):.0f}), '
                     'SingleThreadedExecutor, JointState objects, stream QoS, Fast DDS '
                     'defaults; the rows '
                     f'below: lqgame run, {executor} executor, a generated game (n = N + 1, '
                     'one input each, '
                     f'T = 10), {stages} stages ({stages * composed_factor} composed)')


def _case_row(case_key, runs, table, base, executor):
    """
    Return the row of one case (its best run); note its figures in ``table``.

    ``table``: case -> (stages per second, CPU us per stage of all processes),
    read for the ratios to the separate and the unauthenticated runs.
    """
    N, record, compose, auth = case_key
    good = [r for r in runs if r['ok']]
    best = max(good, key=lambda r: r['stages_per_second'], default=None)
    sps = best['stages_per_second'] if best else np.nan
    cpu = best['cpu_us_per_stage'] if best else {}
    kinds = per_kind(cpu, compose)
    rss = best['peak_rss_mib'] if best else {}
    total = float(sum(cpu.values())) if cpu else np.nan
    table[case_key] = (sps, total)
    errs = [e for r in runs for e in r['errors']]
    mode = 'composed' if compose else 'separate'
    case = f'N={N} {"recorded" if record else "no recording"} {mode}' + (' authenticated'
                                                                         if auth else '')
    extra = ''
    if compose and (N, record, False, auth) in table:
        extra = f'; {sps / table[(N, record, False, auth)][0]:.2f}x the separate processes'
    if auth and (N, record, compose, False) in table:
        plain = table[(N, record, compose, False)][0]
        extra += f'; {sps / plain:.2f}x the unauthenticated run'
    return dict(section=SECTION, case=case, ours_us=1e6 / sps, reference_us=1e6 / base,
                ratio=sps / base,
                per_second=sps, players=N, record=record, compose=compose,
                authenticate=auth,
                executor=executor, cpu_us_per_stage=cpu, cpu_us_per_stage_by_kind=kinds,
                cpu_us_per_stage_total=total, peak_rss_mib=rss,
                note=f'{sps:.0f} stages/s; CPU us a stage: '
                     + (', '.join(f'{k} {v:.0f}' for k, v in sorted(kinds.items()))
                        or 'n/a')
                     + (f', all {total:.0f}' if np.isfinite(total) else '')
                     + (f' ({N} player processes)' if not compose and cpu else '')
                     + '; peak RSS MiB: ' + (', '.join(f'{k} {v:.0f}' for k, v in
                                                       sorted(per_kind(rss,
                                                                       compose).items()))
                                             or 'n/a')
                     + (' each' if not compose else '') + extra
                     + (f'; errors: {errs[:2]}' if errs else ''))


def _growth_rows(players, table, base):
    """Return, per series, how a stage's wall time and CPU grow with N (least squares)."""
    rows = []
    for record in (False, True):
        for compose in (False, True):
            Ns = [N for N in players if (N, record, compose, False) in table]
            if len(Ns) < 2:
                continue
            wall = [1e6 / table[(N, record, compose, False)][0] for N in Ns]
            cpu = [table[(N, record, compose, False)][1] for N in Ns]
            (wa, wb), (ca, cb) = _fit(Ns, wall), _fit(Ns, cpu)
            rows.append(dict(section=SECTION,
                             case=f'growth {"recorded" if record else "no recording"} '
                                  f'{"composed" if compose else "separate"}',
                             ours_us=wb, reference_us=1e6 / base, ratio=wb * 1e-6 * base,
                             wall_fit=(wa, wb), cpu_fit=(ca, cb), players=Ns,
                             note=f'a stage takes {wa:.0f} + {wb:.0f} N us of wall time and '
                                  f'{ca:.0f} + {cb:.0f} N '
                                  f'us of CPU (least squares over N = {", ".join(map(str, Ns))}); '
                                  'ours = us per '
                                  'added player; ratio = that over one raw round trip'))
    return rows


def bench_players(rows, players=(2, 4, 8, 16), stages=2000, roundtrips=5000, repeat=1,
                  composed=(2, 4, 8, 16),
                  authenticated=(2, 4), executor=None, timeout=300.0, composed_factor=10):
    """
    Run section 8: lockstep at N = 2..16 players.

    The game is generated (:func:`~.runs.scaling_game`); recorded and not, one
    process per node and composed (one container), authenticated beside
    unauthenticated.

    Each row: stages per second (best of ``repeat``), CPU per stage of each node kind (/proc,
    stages S/5 to 4S/5), peak RSS per process, the ratio to the raw rclpy round trip measured in
    the same run (best of ``repeat`` before and after); then, per series, how a stage's wall time
    and CPU grow with N (a least-squares line a + b N). Composed runs play ``composed_factor``
    times the stages (they are that much faster: the CPU window needs several of the plant's
    progress reports).
    """
    import shutil
    from ..runtime.common import default_executor
    executor = executor or default_executor()
    raw = _best_raw(roundtrips, repeat)
    results = []
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-np-')
    try:
        games = {N: scaling_game(os.path.join(tmp, f'players{N}.yaml'), N) for N in players}
        for N, record, compose, auth in _cases(players, composed, authenticated):
            S = stages * composed_factor if compose else stages
            runs = [lockstep(games[N], S, record=record, executor=executor, compose=compose,
                             authenticate=auth,
                             timeout=timeout) for _ in range(repeat)]
            results.append(((N, record, compose, auth), runs))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    raw += _best_raw(roundtrips, repeat)
    base = max(raw)
    rows.append(_raw_row(base, raw, executor, stages, composed_factor))
    table = {}
    for case_key, runs in results:
        rows.append(_case_row(case_key, runs, table, base, executor))
    rows.extend(_growth_rows(players, table, base))

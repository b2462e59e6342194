"""
The analysis benchmarks: the horizon-selection game and the gap sweep, whole commands.

Each row prints the measured wall time beside its goal or its reference,
measured in the same run; never an assertion.
"""

import time

from .startup import wall_time, lqgame_command
from .games import shipped

__all__ = ['bench_horizons', 'bench_gap_sweep']

HORIZONS_SECTION = '12 horizon-selection game (whole command)'
GAP_SWEEP_SECTION = '13 gap sweep T=1..2000 (whole command)'


def _best_wall(cmd, repeat):
    return min(wall_time(cmd, timeout=600.0) for _ in range(repeat))


def _core_seconds(game, hs, repeat):
    from ..core.horizon_game import horizon_game

    horizon_game(game, hs)  # warm up (imports, compiled kernels)
    best = float('inf')
    for _ in range(repeat):
        t = time.perf_counter()
        horizon_game(game, hs)
        best = min(best, time.perf_counter() - t)
    return best


def bench_horizons(
    rows, cases=(('paper_example.yaml', 30, 2.0), ('three_players.yaml', 20, 20.0)), repeat=2
):
    """Append one row per game: `lqgame horizons GAME --range 1:R --json` against its goal."""
    from ..gamefile import load_game

    lq = lqgame_command()
    for name, R, goal in cases:
        path = str(shipped(name))
        game = load_game(path)
        wall = _best_wall(lq + ['horizons', path, '--range', f'1:{R}', '--json'], repeat)
        core = _core_seconds(game, range(1, R + 1), repeat)
        grid = ' x '.join([str(R)] * game.N)
        rows.append(
            dict(
                section=HORIZONS_SECTION,
                case=f'{name[:-5]}, {grid} profiles',
                ours_us=wall * 1e6,
                reference_us=goal * 1e6,
                ratio=wall / goal,
                note=f'reference = the goal ({goal:g} s); ratio = command / goal; the '
                f'computation alone {core * 1e3:.1f} ms',
            )
        )


def bench_gap_sweep(rows, T=2000, repeat=2):
    """Append `lqgame sweep GAME --horizons 1:T` against one `lqgame solve --horizon T`."""
    lq = lqgame_command()
    path = str(shipped('paper_example.yaml'))
    solve = _best_wall(lq + ['solve', path, '--horizon', str(T), '--json'], repeat)
    sweep = _best_wall(lq + ['sweep', path, '--horizons', f'1:{T}', '--json'], repeat)
    rows.append(
        dict(
            section=GAP_SWEEP_SECTION,
            case='paper example, cost and gap at every T',
            ours_us=sweep * 1e6,
            reference_us=solve * 1e6,
            ratio=sweep / solve,
            note=f'reference = one {T}-stage `lqgame solve`; ratio = sweep / solve ' '(goal 3)',
        )
    )

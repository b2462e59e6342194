"""
Smoke test of benchmark section 8 (``--only players``).

The lockstep in N players, separate processes and composed, authenticated and not, at tiny sizes.
Rows of the documented shape; never a timing assertion.
"""

import math

import numpy as np
import pytest

from lqgame_ros.benchmarks import ros
from lqgame_ros.gamefile import load_game

pytestmark = pytest.mark.ros

KEYS = {'section', 'case', 'ours_us', 'reference_us', 'ratio', 'note'}


@pytest.mark.parametrize('N', [2, 5])
def test_scaling_game_is_the_documented_one(tmp_path, N):
    game = load_game(ros.scaling_game(tmp_path / 'g.yaml', N))
    assert game.N == N and game.n == N + 1 and list(game.m) == [1] * N
    assert max(abs(np.linalg.eigvals(game.A))) < 1


@pytest.mark.timeout(300)
def test_players_section_runs_small():
    pytest.importorskip('rclpy')
    rows = []
    ros.bench_players(rows, players=(2, 3), stages=400, roundtrips=100, composed=(2,),
                      authenticated=(2,))
    for r in rows:
        assert KEYS <= set(r) and r['section'].startswith('8 lockstep in N players'), r
    cases = [r['case'] for r in rows]
    assert cases == ['raw rclpy round trip (2 processes)',
                     'N=2 no recording separate', 'N=2 no recording composed',
                     'N=2 recorded separate',
                     'N=2 recorded composed', 'N=2 recorded separate authenticated',
                     'N=2 recorded composed authenticated',
                     'N=3 no recording separate', 'N=3 recorded separate',
                     'growth no recording separate', 'growth recorded separate'], cases
    runs = rows[1:-2]
    assert all(r['per_second'] > 0 and math.isfinite(r['ratio']) for r in runs), [r['note']
                                                                                  for r in runs]
    for r in runs:
        kinds = set(r['cpu_us_per_stage_by_kind'])
        if r['compose']:
            assert kinds <= {'container'} and len(r['peak_rss_mib']) <= 1, r
        else:
            assert kinds <= {'plant', 'player', 'recorder'}, r
            # those alive at 4S/5
            assert len(r['peak_rss_mib']) <= r['players'] + 1 + r['record'], r

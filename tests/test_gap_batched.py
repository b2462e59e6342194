"""
The batched gap sweep: every T's best-response DARE against scipy's, and the gaps against nash_gap.

Truths: scipy's ``solve_discrete_are`` on each T's problem, and the
per-T path (``gap_sweep(..., batched=False)``: scipy's DARE, the exact
advantage sum and its consistency check).
"""

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from runtime_helpers import PAPER
from test_core_gap import random_game

from lqgame_ros.core import gap_sweep, sweep
from lqgame_ros.core.gap import DARE_RESIDUAL_RTOL, batched_dare
from lqgame_ros.gamefile import load_game


def dare_against_scipy(game, hs):
    sw = sweep(game, hs)
    for i in range(game.N):
        a, b, q, s, r, X, ok = batched_dare(game, sw.K, sw.L, i)
        assert ok.all()
        for j in range(len(hs)):
            ref = solve_discrete_are(a[j], b, q[j], r, s=s[j])
            scale = np.abs(ref).max()
            assert np.abs(X[j] - ref).max() <= 1e-10 * scale, (hs[j], i)
    return sw


def test_paper_example_every_T_to_600_matches_scipys_dare():
    # from T ~ 60 on the gains change by less than 1e-16 per T: 600 is well past that
    dare_against_scipy(load_game(PAPER), np.arange(1, 601))


@pytest.mark.parametrize('seed', [1, 2, 4, 5, 7])
def test_random_games_every_T_matches_scipys_dare(seed):
    game = random_game(seed)
    dare_against_scipy(game, np.arange(1, 81))


@pytest.mark.parametrize('game', ['paper', 1, 2, 4, 5, 7])
def test_batched_gap_sweep_equals_the_per_T_path(game):
    game = load_game(PAPER) if game == 'paper' else random_game(game)
    hs = np.arange(1, 61)
    sw = sweep(game, hs)
    fast = gap_sweep(game, hs, limit=sw.limit, sweep=sw)
    slow = gap_sweep(game, hs, limit=sw.limit, sweep=sw, batched=False)
    assert fast.failures.keys() == slow.failures.keys()
    ok = ~np.isnan(slow.gap)
    assert np.allclose(fast.best_response_cost[ok], slow.best_response_cost[ok], rtol=1e-10)
    scale = np.abs(slow.cost[ok])
    both_inf = np.isinf(fast.gap[ok]) & np.isinf(slow.gap[ok])
    with np.errstate(invalid='ignore'):
        close = np.abs(fast.gap[ok] - slow.gap[ok]) <= 1e-9 * scale + 1e-7 * np.abs(slow.gap[ok])
    assert np.all(close | both_inf)
    assert np.all(fast.gap[ok] >= 0)
    assert np.nanmax(fast.residual) <= DARE_RESIDUAL_RTOL
    assert np.nanmax(slow.residual) <= DARE_RESIDUAL_RTOL


def test_sweep_json_has_a_residual_per_T(capsys):
    import json
    from lqgame_ros.cli import main
    assert main(['sweep', str(PAPER), '--horizons', '1:30', '--json']) == 0
    data = json.loads(capsys.readouterr().out)
    for block in data['players'].values():
        assert len(block['dare_residual']) == 30
        assert max(block['dare_residual']) <= DARE_RESIDUAL_RTOL


def test_a_singular_batch_falls_back_to_scipy_for_every_T(monkeypatch):
    from lqgame_ros.core import gap_batched

    def singular(*args):
        raise np.linalg.LinAlgError('Singular matrix')
    game = load_game(PAPER)
    hs = np.arange(1, 11)
    sw = sweep(game, hs)
    slow = gap_sweep(game, hs, limit=sw.limit, sweep=sw, batched=False)
    monkeypatch.setattr(gap_batched, '_sda', singular)
    fast = gap_sweep(game, hs, limit=sw.limit, sweep=sw)
    assert np.array_equal(fast.gap, slow.gap) and fast.failures == slow.failures
    assert np.nanmax(fast.residual) <= DARE_RESIDUAL_RTOL

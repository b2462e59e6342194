"""The paper's Section 4 example (config/paper_example.yaml) and its printed numbers."""

import math

import numpy as np
import pytest

from runtime_helpers import CONFIG

import lqgame_ros.core.riccati as riccati
from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, limit_fne, solve_fne, sweep
from lqgame_ros.gamefile import load_game


# Section 4 of finite_horizon_fne.tex, printed to 3 decimals
PAPER_K = {'p1': [-0.527, 0.217, 0.075], 'p2': [-0.160, -0.210, 0.306]}
PAPER_L = {'p1': 1.235, 'p2': -0.401}
PAPER_J = {'p1': 38.784, 'p2': 17.050}
# x1 is itself printed rounded to 3 decimals, so J reproduces to a few 1e-3
J_TOL = 5e-3


@pytest.fixture(scope='module')
def game():
    return load_game(CONFIG / 'paper_example.yaml')


@pytest.fixture(scope='module')
def limit(game):
    return limit_fne(game).require()


@pytest.fixture(scope='module')
def swept(game, limit):
    return sweep(game, range(1, 61), limit=limit)


def test_game_file_is_the_paper_game(game):
    """The file's data are those printed in eqs. (isosystem_simulation), (costfun_simulation)."""
    np.testing.assert_array_equal(game.A, [[0.3, 0, -0.2], [0.2, 0.4, 0.1], [-0.2, 0.3, 0.5]])
    np.testing.assert_array_equal(game.B, [[0.2, 0.5], [0.9, 0.4], [-0.3, 0.6]])
    np.testing.assert_array_equal(game.C, [[0.3, -0.2, 0.5], [0.4, 0.1, -0.7]])
    np.testing.assert_array_equal(game.D, [[0.6, -0.1], [0.2, 0.3]])
    np.testing.assert_array_equal(game.Q, [4 * np.eye(2), 2 * np.eye(2)])
    assert [[float(R[0, 0]) for R in pl.R] for pl in game.players] == [[0.7, 0.1], [0.2, 0.5]]
    assert list(game.delta) == [0.9, 0.6]
    np.testing.assert_array_equal(game.references(1, 1)[0], [[1, 1], [-1, -1]])
    np.testing.assert_array_equal(game.x0, [-0.353, -1.926, -2.595])


@pytest.mark.parametrize('name', ['p1', 'p2'])
def test_limiting_gain_matches_paper(game, limit, name):
    pl = limit.player(name)
    assert pl.K.shape == (1, 3)
    np.testing.assert_array_equal(np.round(pl.K[0], 3), PAPER_K[name])
    assert np.all(np.abs(pl.K[0] - PAPER_K[name]) <= 5e-4)


@pytest.mark.parametrize('name', ['p1', 'p2'])
def test_limiting_offset_matches_paper(game, limit, name):
    L = limit.player(name).L
    assert L.shape == (1,)
    assert round(float(L[0]), 3) == PAPER_L[name]
    assert abs(L[0] - PAPER_L[name]) <= 5e-4


def test_limit_satisfies_assumption_1(limit):
    assert limit.converged and limit.invertible and limit.stable
    assert limit.closed_loop_norm < 1 and limit.spectral_radius <= limit.closed_loop_norm
    assert limit.nash_residual < 1e-10
    assert np.all(limit.best_response_gap < 1e-10)


@pytest.mark.parametrize('i,name', [(0, 'p1'), (1, 'p2')])
def test_limiting_cost_matches_paper(game, limit, i, name):
    J = limit.costs()
    assert abs(J[i] - PAPER_J[name]) <= J_TOL
    assert limit.player(name).cost(game.x0) == pytest.approx(J[i], rel=1e-14)


def test_limiting_cost_by_explicit_simulation(game, limit):
    """Play u = K* x + L* for 2000 stages and add up the discounted stage costs by hand."""
    x = game.x0.copy()
    cost = np.zeros(2)
    disc = np.ones(2)
    refs = np.array([[1.0, 1.0], [-1.0, -1.0]])
    Rs = np.array([[0.7, 0.1], [0.2, 0.5]])
    Qs = [4.0, 2.0]
    for _ in range(2000):
        u = limit.K @ x + limit.L
        y = game.C @ x + game.D @ u
        for i in range(2):
            e = y - refs[i]
            cost[i] += disc[i] * 0.5 * (Qs[i] * e @ e + Rs[i] @ (u * u))
        disc *= game.delta
        x = game.A @ x + game.B @ u
    np.testing.assert_allclose(cost, limit.costs(), rtol=1e-11)
    assert np.all(np.abs(cost - [PAPER_J['p1'], PAPER_J['p2']]) <= J_TOL)


def test_finite_horizon_cost_converges_to_limit(swept, limit):
    J = limit.costs()
    np.testing.assert_allclose(swept.limit_cost, J, rtol=1e-14)
    gap = np.abs(swept.cost - J) / np.abs(J)               # (60, 2), row T-1
    at = {T: gap[T - 1] for T in (5, 20, 50, 60)}
    assert np.all(at[50] < 1e-6)
    assert np.all(at[50] < 1e-3 * at[5])
    # monotone envelope: the worst gap from T on shrinks at least geometrically over every 10
    # horizons
    envelope = np.maximum.accumulate(gap[::-1], axis=0)[::-1]
    for T in range(5, 51):
        assert np.all(envelope[T + 9] < 0.8 * envelope[T - 1]), T
    # and it approaches the paper's limiting costs
    assert np.all(np.abs(swept.cost[-1] - [PAPER_J['p1'], PAPER_J['p2']]) <= J_TOL)


def test_finite_horizon_gains_converge_to_limit(swept, limit):
    dK = np.linalg.norm(swept.K - limit.K, axis=(1, 2))
    dL = np.abs(swept.L - limit.L).max(axis=1)
    assert dK[-1] < 1e-12 * np.linalg.norm(limit.K) + 1e-14
    # the affine part contracts only at about delta^1 rho(F*) = 0.73 per stage, K much faster
    assert dL[-1] < 1e-8 and dL[-1] < 1e-4 * dL[19]
    assert dK[19] < 1e-5 < dK[4]


def test_sweep_equals_separate_solves(game, swept):
    """One backward recursion gives, at step T, the stage-1 FNE of the T-stage game."""
    assert list(swept.horizons) == list(range(1, 61))
    for j, T in enumerate(swept.horizons):
        fne = solve_fne(game, int(T))
        np.testing.assert_allclose(swept.K[j], fne.K, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(swept.L[j], fne.L, rtol=1e-12, atol=1e-15)
        cost = closed_loop_costs(game, FiniteHorizonStrategy(game, [int(T), int(T)]))
        np.testing.assert_allclose(swept.cost[j], cost, rtol=1e-12)


def test_sweep_runs_one_backward_recursion(game, limit, monkeypatch):
    calls = []
    monkeypatch.setenv('LQGAME_ROS_JIT', '0')   # count the numpy steps
    real = riccati.step_value

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)
    monkeypatch.setattr(riccati, 'step_value', counting)
    sw = sweep(game, range(1, 61), limit=limit)
    assert len(calls) == 60
    assert sw.cost.shape == (60, 2)


def test_sweep_time_varying_reference_equals_separate_solves():
    game = load_game(CONFIG / 'three_players.yaml')
    sw = sweep(game, range(1, 16))
    for j, T in enumerate(sw.horizons):
        fne = solve_fne(game, int(T))
        np.testing.assert_allclose(sw.K[j], fne.K, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(sw.L[j], fne.L, rtol=1e-10, atol=1e-14)
        cost = closed_loop_costs(game, FiniteHorizonStrategy(game, [int(T)] * 3))
        np.testing.assert_allclose(sw.cost[j], cost, rtol=1e-10)
    limit_cost = closed_loop_costs(game, FiniteHorizonStrategy(game, [math.inf] * 3))
    np.testing.assert_allclose(sw.limit_cost, limit_cost, rtol=1e-12)
    np.testing.assert_allclose(sw.cost[-1], limit_cost, rtol=1e-3)

"""Process noise: the spec, the seeded disturbance, the expected cost against Monte Carlo."""

import math
from pathlib import Path

import numpy as np
import pytest

from lqgame_ros.core import FiniteHorizonStrategy, GameError, make_game, simulate
from lqgame_ros.core.noise import (BLOCK, Disturbance, expected_costs, parse_noise, parse_seed,
                                   simulate_noisy)
from lqgame_ros.gamefile import load_game

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def two_input_game():
    """Two players, p1 with two inputs, D and R^{ij} cross costs, a time-varying reference."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(3, 3))
    A *= 0.9 / np.linalg.norm(A, 2)
    players = [dict(name='p1', B=rng.normal(size=(3, 2)).tolist(),
                    D=(0.3 * rng.normal(size=(2, 2))).tolist(),
                    Q=[[2.0, 0.3], [0.3, 1.0]], R={'p1': [[1.0, 0.2], [0.2, 0.7]], 'p2': 0.3},
                    discount=0.93,
                    reference={'sequence': [[0.0, 0.0], [0.5, 0.2], [1.0, -0.4]]}),
               dict(name='p2', B=rng.normal(size=(3, 1)).tolist(), D=[[0.1], [0.0]],
                    Q=[[1.0, 0.0], [0.0, 0.0]],
                    R={'p2': 0.8, 'p1': [[0.1, 0.0], [0.0, 0.2]]}, discount=0.8,
                    reference=[0.3, 0.0])]
    return make_game(A.tolist(), rng.normal(size=(2, 3)).tolist(), players, x0=[1.0, -0.5, 0.3],
                     name='two_input')


# ---------------------------------------------------------------------------
# the spec
# ---------------------------------------------------------------------------

@pytest.mark.parametrize('spec,cov', [
    (0.2, 0.04 * np.eye(3)),
    ('0.2', 0.04 * np.eye(3)),
    (0, np.zeros((3, 3))),
    (None, np.zeros((3, 3))),
    ([0.1, 0.0, 0.3], np.diag([0.01, 0.0, 0.09])),
    ('0.1,0,0.3', np.diag([0.01, 0.0, 0.09])),
    ([[0.02, 0.01, 0], [0.01, 0.03, 0], [0, 0, 0.01]],
     [[0.02, 0.01, 0], [0.01, 0.03, 0], [0, 0, 0.01]]),
    ([0.02, 0.01, 0, 0.01, 0.03, 0, 0, 0, 0.01], [[0.02, 0.01, 0], [0.01, 0.03, 0], [0, 0, 0.01]]),
    ([[1, 1, 0], [1, 1, 0], [0, 0, 0]], [[1, 1, 0], [1, 1, 0], [0, 0, 0]]),   # singular is fine
])
def test_parse_noise_forms(spec, cov):
    noise = parse_noise(spec, 3)
    np.testing.assert_allclose(noise.cov, cov, atol=1e-15)
    np.testing.assert_allclose(noise.factor @ noise.factor.T, cov, atol=1e-14)
    assert noise.is_zero == (not np.any(cov))


@pytest.mark.parametrize('spec,pattern', [
    (-0.1, r'^noise: a standard deviation must be >= 0, got -0\.1; '),
    ([0.1, -0.2, 0.0], r'^noise: a standard deviation must be >= 0, got -0\.2 at \[1\]; '),
    ([0.1, 0.2],
     r'^noise: 2 numbers fit none of its forms for n = 3 states; give a standard deviation'),
    ([[1, 2, 0], [0, 1, 0], [0, 0, 1]], r'^noise: must be symmetric'),
    ([[1, 0, 0], [0, -1, 0], [0, 0, 1]],
     r'^noise: must be symmetric positive semidefinite.*; a covariance needs'),
    ([[1, 0], [0, 1]], r'^noise: must be 3x3, got 2x2; a covariance is n x n with n = 3 states'),
    ('abc', r"^noise: expected comma-separated numbers, got 'abc'; give "),
    (float('nan'), r'^noise: must be finite'),
    (True, r'^noise: expected numbers, got bool'),
    ({'std': 1}, r'^noise: expected numbers, got dict'),
])
def test_parse_noise_errors_name_the_field(spec, pattern):
    with pytest.raises(GameError, match=pattern) as err:
        parse_noise(spec, 3)
    assert '\n' not in str(err.value)


def test_parse_noise_field_name():
    with pytest.raises(GameError, match=r'^plant\.noise: '):
        parse_noise(-1, 2, where='plant.noise')


@pytest.mark.parametrize('value,out', [(0, 0), (42, 42), ('7', 7), (3.0, 3)])
def test_parse_seed(value, out):
    assert parse_seed(value) == out


@pytest.mark.parametrize('value', [-1, 1.5, 'x', True, None, float('inf')])
def test_parse_seed_errors(value):
    with pytest.raises(GameError, match=r'^seed: must be an integer >= 0, got .*; e\.g\. 0 or 42'):
        parse_seed(value)


# ---------------------------------------------------------------------------
# the disturbance
# ---------------------------------------------------------------------------

def test_disturbance_is_a_function_of_seed_and_stage():
    game = load_game(CONFIG / 'paper_example.yaml')
    a = Disturbance(game, 0.3, seed=11)
    S = 2 * BLOCK + 10
    seq = a.samples(S)
    # per stage, in any order, across block boundaries
    for t in (1, BLOCK, BLOCK + 1, 2 * BLOCK + 3, 17, BLOCK):
        np.testing.assert_array_equal(Disturbance(game, 0.3, seed=11).sample(t), seq[t - 1])
        np.testing.assert_array_equal(a.sample(t), seq[t - 1])
    np.testing.assert_array_equal(a.samples(20, first=BLOCK - 5), seq[BLOCK - 6:BLOCK + 14])
    np.testing.assert_array_equal(Disturbance(game, 0.3, seed=11).samples(S), seq)
    assert not np.array_equal(Disturbance(game, 0.3, seed=12).samples(S), seq)
    with pytest.raises(GameError, match=r'^stage: must be >= 1'):
        a.sample(0)


def test_disturbance_has_the_covariance():
    game = load_game(CONFIG / 'three_players.yaml')
    cov = np.array([[0.04, 0.01, 0, 0], [0.01, 0.02, 0, 0], [0, 0, 0.09, -0.02],
                    [0, 0, -0.02, 0.01]])
    w = Disturbance(game, cov, seed=3).samples(40000)
    assert np.abs(w.mean(axis=0)).max() < 4 * math.sqrt(cov.diagonal().max() / 40000)
    est = np.cov(w.T)
    # entrywise standard error of a sample covariance: sqrt((S_ii S_jj + S_ij^2) / R)
    se = np.sqrt((np.outer(cov.diagonal(), cov.diagonal()) + cov ** 2) / 40000)
    assert np.all(np.abs(est - cov) < 5 * se + 1e-15)


def test_disturbance_size_mismatch():
    game = load_game(CONFIG / 'paper_example.yaml')
    with pytest.raises(GameError, match=r'^noise: is for 2 states, the game has 3'):
        Disturbance(game, parse_noise(0.1, 2), seed=0)


# ---------------------------------------------------------------------------
# simulation and the expected cost
# ---------------------------------------------------------------------------

def test_noisy_run_satisfies_the_dynamics_and_reduces_to_simulate():
    game = two_input_game()
    strategy = FiniteHorizonStrategy(game, [3, 5])
    w = Disturbance(game, 0.2, seed=1).samples(30)
    run = simulate_noisy(game, strategy, w)
    res = run.x[1:] - run.x[:-1] @ game.A.T - run.u @ game.B.T - run.w
    assert np.abs(res).max() <= 1e-14 * max(1.0, np.abs(run.x).max())
    np.testing.assert_allclose(run.y, run.x[:-1] @ game.C.T + run.u @ game.D.T, rtol=0, atol=1e-14)
    quiet = simulate_noisy(game, strategy, np.zeros((30, game.n)))
    ref = simulate(game, strategy, 30)
    np.testing.assert_allclose(quiet.cost, ref.cost, rtol=1e-13)
    np.testing.assert_allclose(quiet.x, ref.x, rtol=1e-13, atol=1e-15)
    # the same seed gives the same run
    again = simulate_noisy(game, strategy, Disturbance(game, 0.2, seed=1).samples(30))
    np.testing.assert_array_equal(again.x, run.x)
    np.testing.assert_array_equal(again.cost, run.cost)


def test_simulate_with_disturbances_is_the_noisy_run():
    """One noisy run, stage by stage (any strategy), as the batched noisy simulation plays it."""
    game = two_input_game()
    strategy = FiniteHorizonStrategy(game, [3, 5])
    w = Disturbance(game, 0.2, seed=4).samples(30)
    run = simulate(game, strategy, 30, disturbances=w)
    noisy = simulate_noisy(game, strategy, w)
    np.testing.assert_allclose(run.x, noisy.x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(run.cost, noisy.cost, rtol=1e-12)
    res = run.x[1:] - run.x[:-1] @ game.A.T - run.u @ game.B.T - w
    assert np.abs(res).max() <= 1e-14 * max(1.0, np.abs(run.x).max())


@pytest.mark.parametrize('shape', [(29, 3), (30, 2), (30,)])
def test_simulate_refuses_disturbances_of_another_shape(shape):
    game = two_input_game()
    with pytest.raises(GameError, match=r'^disturbances: must have shape \(30, 3\), got'):
        simulate(game, FiniteHorizonStrategy(game, [3, 5]), 30, disturbances=np.zeros(shape))


def test_expected_cost_without_noise_is_the_deterministic_cost():
    game = load_game(CONFIG / 'paper_example.yaml')
    strategy = FiniteHorizonStrategy(game, [3, 8])
    ec = expected_costs(game, strategy, 25, 0.0)
    np.testing.assert_array_equal(ec.noise, 0.0)
    np.testing.assert_allclose(ec.expected, simulate(game, strategy, 25).cost, rtol=1e-14)
    # w_1 reaches x_2 only: nothing to pay over one stage
    one = expected_costs(game, strategy, 1, 0.5)
    np.testing.assert_array_equal(one.noise, 0.0)


def test_expected_cost_two_stages_by_hand():
    game = load_game(CONFIG / 'paper_example.yaml')
    strategy = FiniteHorizonStrategy(game, [2, 2])
    cov = np.diag([0.01, 0.04, 0.09])
    ec = expected_costs(game, strategy, 2, cov)
    K = strategy.K
    G = game.C + game.D @ K
    for i in range(game.N):
        W = G.T @ game.Q[i] @ G + K.T @ game.Rblk[i] @ K
        assert ec.noise[i] == pytest.approx(0.5 * game.delta[i] * np.trace(W @ cov), rel=1e-13)


@pytest.mark.parametrize('name,horizons,noise,stages', [
    ('paper_example', [3, 8], 0.3, 30),
    ('three_players', [6, 10, 4], [[0.04, 0.01, 0, 0], [0.01, 0.02, 0, 0], [0, 0, 0.09, -0.02],
                                   [0, 0, -0.02, 0.01]], 25),
    ('two_input', [2, math.inf], [0.1, 0.3, 0.2], 40),
])
def test_monte_carlo_mean_matches_the_closed_form(name, horizons, noise, stages):
    game = two_input_game() if name == 'two_input' else load_game(CONFIG / f'{name}.yaml')
    strategy = FiniteHorizonStrategy(game, horizons)
    ec = expected_costs(game, strategy, stages, noise)
    runs = 4000
    w = np.stack([Disturbance(game, noise, seed=s).samples(stages) for s in range(runs)])
    cost = simulate_noisy(game, strategy, w).cost                  # (runs, N)
    mean = cost.mean(axis=0)
    se = cost.std(axis=0, ddof=1) / math.sqrt(runs)
    # the noise term is resolved at this size
    assert np.max(ec.noise / se) > 6
    assert np.all(np.abs(mean - ec.expected) <= 3 * se), (mean, ec.expected, se)


def test_expected_cost_rejects_bad_stages():
    game = load_game(CONFIG / 'paper_example.yaml')
    with pytest.raises(GameError, match=r'^stages: must be a positive integer, got 0'):
        expected_costs(game, FiniteHorizonStrategy(game, [2, 2]), 0, 0.1)

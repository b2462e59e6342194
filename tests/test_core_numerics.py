"""Numerical hygiene: polished limits, overflow, ill-conditioning, YAML floats, proof constant."""

import json
import math

import numpy as np
import pytest
from scipy.linalg import LinAlgWarning, solve_discrete_are

from runtime_helpers import CONFIG

from lqgame_ros.cli import main as cli_main
from lqgame_ros.core import SolverError, limit_fne, make_game, solve_fne, theorem1_bound
from lqgame_ros.gamefile import load_game, loads_game


@pytest.mark.parametrize('a', [0.9, 0.97])
def test_slow_limit_is_polished_to_rounding(a):
    """A slowly contracting single-player limit matches the DARE to ~1e-13, not to rtol/(1-q)."""
    game = make_game([[a, 0.1], [0.0, a]], np.eye(2), [
        dict(name='p', B=[[0.05], [0.1]], D=[[0.0], [0.0]], Q=np.eye(2), R={'p': 1.0},
             discount=0.99)])
    lim = limit_fne(game)
    assert lim.ok
    d = 0.99
    X = solve_discrete_are(math.sqrt(d) * game.A, math.sqrt(d) * game.B, np.eye(2), np.eye(1))
    assert np.linalg.norm(lim.P[0] - X) <= 1e-12 * np.linalg.norm(X)


@pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning')
def test_overflow_is_named_not_called_singular(recursion_path):
    game = make_game([[1e200]], [[1.0]], [dict(name='p', B=[[1e-300]], D=[[0.0]], Q=[[1.0]],
                                               R={'p': 1.0},
                                               discount=1.0)])
    with pytest.raises(SolverError, match=r'at stage t=\d+ of the 6-stage game.*overflow') as info:
        solve_fne(game, 6)
    assert 'singular' not in str(info.value)


def test_ill_conditioned_coupled_system_warns(recursion_path):
    c = 3.0 - 1e-9  # det H(0) = 9 - c^2 ~ 6e-9: solvable, but digits are lost
    game = make_game([[0.5]], [[1.0], [1.0]], [
        dict(name='a', B=[[0.0]], D=[[1.0], [0.0]], Q=[[1, c], [c, c * c]], R={'a': 2.0},
             discount=0.9),
        dict(name='b', B=[[0.0]], D=[[0.0], [1.0]], Q=[[c * c, c], [c, 1]], R={'b': 2.0},
             discount=0.9)])
    with pytest.warns(LinAlgWarning,
                      match=r'ill-conditioned at stage t=2 of the 2-stage game') as rec:
        solve_fne(game, 2)
    assert rec[0].filename == __file__   # points at the caller, not into the package


def test_exponent_floats_without_a_dot_are_numbers():
    text = (CONFIG / 'paper_example.yaml').read_text().replace('discount: 0.9', 'discount: 9e-1')
    assert loads_game(text).players[0].discount == 0.9


def test_limit_json_gives_no_cost_for_a_limit_that_does_not_exist(tmp_path, capsys):
    path = tmp_path / 'unstable.yaml'
    path.write_text('A: [[2.0]]\nC: [[1.0]]\nx0: [1.0]\nplayers:\n'
                    '  - {name: p, B: [[0.0]], D: [[0.0]], Q: [[1.0]], R: {p: 1.0}, discount: '
                    '0.2}\n')
    assert cli_main(['limit', str(path), '--json']) == 1
    out = json.loads(capsys.readouterr().out)
    assert out['stable'] is False and out['players']['p']['cost'] is None


def test_proof_constant_bound_dominates_and_holds():
    game = load_game(CONFIG / 'paper_example_zero_reference.yaml')
    lim = limit_fne(game)
    for T in (6, 12, 25):
        tb = theorem1_bound(game, [T, T], limit=lim)
        assert tb.applicable
        assert np.all(tb.theta_proof >= tb.theta) and np.all(tb.theta_proof[:, 0] > tb.theta[:, 0])
        assert np.all(tb.gap <= tb.bound) and np.all(tb.bound <= tb.bound_proof)


def test_limit_costs_with_a_time_varying_reference_equal_a_long_simulation():
    from lqgame_ros.core import FiniteHorizonStrategy, simulate
    game = load_game(CONFIG / 'three_players.yaml')
    lim = limit_fne(game)
    assert lim.L is None  # stage-dependent offsets: no single affine limit
    sim = simulate(game, FiniteHorizonStrategy(game, [math.inf] * game.N, limit=lim), 3000).cost
    np.testing.assert_allclose(lim.costs(), sim, rtol=1e-10)

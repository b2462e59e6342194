"""
The horizon-selection game: every reported equilibrium checked by brute force, and the converse.

The brute force builds each profile's strategy on its own
(`FiniteHorizonStrategy` + `closed_loop_costs`, one recursion per profile), so
it shares nothing with the batched evaluation but the game.
"""

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lqgame_ros.cli import main
from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs
from lqgame_ros.core.horizon_game import RTOL, horizon_game
from lqgame_ros.gamefile import load_game
from test_core_gap import random_game

CONFIG = Path(__file__).resolve().parents[1] / 'config'
PAPER = CONFIG / 'paper_example.yaml'
THREE = CONFIG / 'three_players.yaml'


def brute_force(game, actions, prices):
    """Return every profile's payoff (independent strategies) and the brute-force equilibria."""
    N, a = game.N, len(actions)
    pay = np.empty((a,) * N + (N,))
    for prof in itertools.product(range(a), repeat=N):
        hz = [actions[k] for k in prof]
        cost = closed_loop_costs(game, FiniteHorizonStrategy(game, hz))
        pay[prof] = cost + np.array([c * T if c else 0.0 for c, T in zip(prices, hz)])
    eq = []
    for prof in itertools.product(range(a), repeat=N):
        ok = True
        for i in range(N):
            for k in range(a):
                dev = list(prof)
                dev[i] = k
                d, c = pay[tuple(dev)][i], pay[prof][i]
                if d < c and (math.isinf(c) or c - d > RTOL * abs(c)):
                    ok = False  # player i lowers its cost by another horizon
        if ok:
            eq.append(prof)
    return pay, eq


def check(game, hs, with_inf=False, prices=None):
    hg = horizon_game(game, hs, with_inf=with_inf, compute_cost=prices)
    c = hg.compute_cost
    pay, eq = brute_force(game, hg.actions, c)
    assert np.allclose(hg.payoff, pay, rtol=1e-9, atol=0)
    assert hg.equilibria == eq
    for prof in hg.dynamics[-1:]:
        if hg.dynamics_end == 'equilibrium':
            assert prof in eq
    total = pay.sum(axis=-1)
    assert total[hg.social_optimum] <= total.min() * (1 + 1e-12)
    return hg


@pytest.mark.parametrize('prices', [None, {'p1': 0.01, 'p2': 0.01}, {'p2': 0.05}])
def test_paper_example_equilibria_are_brute_force_equilibria(prices):
    game = load_game(PAPER)
    hg = check(game, range(1, 13), prices=prices)
    assert hg.equilibria


def test_paper_example_with_inf_and_the_published_start():
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 8})
    hg = check(game, range(1, 9), with_inf=True)
    assert hg.dynamics[0] == (2, 7)  # (3, 8) as action indices
    assert math.inf in hg.actions


@pytest.mark.parametrize('seed', [1, 2, 3, 4, 5, 6])
def test_random_two_and_three_player_games(seed):
    game = random_game(seed, time_varying=seed % 3 == 0, N=2 + seed % 2)
    hs = range(1, 7) if game.N == 2 else range(1, 5)
    try:
        check(game, hs)
    except Exception as err:  # a random game whose closed loop diverges stays a real failure
        raise AssertionError(f'seed {seed}: {err}') from err


def test_three_player_time_varying_reference_game():
    check(load_game(THREE), range(1, 5))


def test_best_responses_are_the_least_cost_horizons():
    game = load_game(PAPER)
    hg = horizon_game(game, range(1, 16))
    for i in range(2):
        p = hg.payoff[..., i]
        for other in range(15):
            row = p[:, other] if i == 0 else p[other, :]
            br = int(hg.best_response[i][other])
            assert row[br] <= row.min() * (1 + RTOL)
            assert all(row[k] > row.min() * (1 + RTOL) for k in range(br))


def test_dynamics_follow_best_responses():
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 8})
    hg = horizon_game(game, range(1, 31))
    for a, b in zip(hg.dynamics, hg.dynamics[1:]):
        moved = [i for i in range(2) if a[i] != b[i]]
        assert len(moved) == 1
        i = moved[0]
        assert b[i] == hg.best_response[i][a[1 - i]]


def test_cli_json_keys(capsys):
    code = main(
        [
            'horizons',
            str(PAPER),
            '--range',
            '1:10',
            '--horizon',
            'p1=3',
            '--horizon',
            'p2=8',
            '--compute-cost',
            'p1=0.01',
            '--json',
        ]
    )
    out, err = capsys.readouterr()
    assert code == 0, err
    data = json.loads(out)
    assert {'equilibria', 'best_responses', 'dynamics', 'social_optimum'} <= set(data)
    hg = horizon_game(
        load_game(PAPER), range(1, 11), compute_cost={'p1': 0.01}, start={'p1': 3, 'p2': 8}
    )
    assert [e['horizons'] for e in data['equilibria']] == [
        dict(zip(('p1', 'p2'), hg.horizons(e))) for e in hg.equilibria
    ]
    assert data['dynamics'][0] == {'p1': 3, 'p2': 8}
    assert len(data['best_responses']['p1']) == 10
    assert set(data['best_responses']['p1'][0]) == {'others', 'horizon'}
    for e in data['equilibria']:
        assert set(e) >= {'horizons', 'costs'}


@pytest.mark.parametrize(
    'argv',
    [
        ['--compute-cost', 'p1=-1'],
        ['--compute-cost', 'p9=1'],
        ['--compute-cost', 'p1'],
        ['--range', '0:3'],
    ],
)
def test_cli_bad_input_is_one_line_exit_2(capsys, argv):
    code = main(['horizons', str(PAPER), *argv])
    out, err = capsys.readouterr()
    assert code == 2 and out == '' and err.count('\n') == 1 and 'Traceback' not in err

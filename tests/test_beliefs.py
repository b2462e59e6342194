"""
Private models (beliefs): the mixed profile's exact costs on the true game, `lqgame gap --belief`.

Truths: FILE equal to GAME gives mismatch 0; the closed form equals a simulation
whose controls come from `solve_fne` on each player's own model; the gap equals
`nash_gap` on the same profile built by hand.
"""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from runtime_helpers import cli_main, PAPER, THREE

from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, solve_fne
from lqgame_ros.core.belief import MixedProfile, mismatch, models_of
from lqgame_ros.core.errors import GameError
from lqgame_ros.gamefile import load_game

run = cli_main


def scaled_file(tmp_path, path, name='belief.yaml', A=1.0, player=None, Q=1.0):
    raw = yaml.safe_load(Path(path).read_text())
    raw['A'] = (A * np.array(raw['A'], dtype=float)).tolist()
    if player is not None:
        pl = raw['players'][player]
        pl['Q'] = (Q * np.array(pl['Q'], dtype=float)).tolist()
    out = tmp_path / name
    out.write_text(yaml.safe_dump(raw))
    return out


def by_hand(game, models, horizons, stages):
    """Each player's stage-1 FNE rows of its own model's T^i-stage game, played on ``game``."""
    K = np.empty((game.M, game.n))
    L = np.empty(game.M)
    for i, (model, T) in enumerate(zip(models, horizons)):
        fne = solve_fne(model, T)
        K[game.slices[i]], L[game.slices[i]] = fne.K[game.slices[i]], fne.L[game.slices[i]]
    x, cost, disc = game.x0.copy(), np.zeros(game.N), np.ones(game.N)
    for t in range(1, stages + 1):
        u = K @ x + L
        e = game.C @ x + game.D @ u - game.references(t, 1)[0]
        cost += (
            disc
            * 0.5
            * (np.einsum('ip,ipq,iq->i', e, game.Q, e) + np.einsum('j,ijk,k->i', u, game.Rblk, u))
        )
        disc *= game.delta
        x = game.A @ x + game.B @ u
    return cost, K, L


def test_a_belief_equal_to_the_game_costs_nothing():
    game = load_game(PAPER)
    mm = mismatch(game, {'p2': load_game(PAPER)}, horizons=(3, 8))
    assert mm.believers == ('p2',)
    assert np.array_equal(mm.mismatch_cost, np.zeros(2))
    plain = closed_loop_costs(game, FiniteHorizonStrategy(game, (3, 8)))
    assert np.allclose(mm.cost, plain, rtol=1e-13)


@pytest.mark.parametrize('horizons', [(3, 8), (1, 20), (12, 2)])
def test_closed_form_equals_simulation_of_each_players_own_model(horizons):
    game = load_game(PAPER)
    belief = replace(game, A=1.1 * game.A)
    models = (game, belief)
    long_sim, K, L = by_hand(game, models, horizons, 800)  # 0.9^800: the tail is below rounding
    mm = mismatch(game, {'p2': belief}, horizons=horizons)
    assert np.allclose(mm.profile.K, K, rtol=1e-12, atol=1e-14)
    assert np.allclose(mm.profile.offsets(1), L, rtol=1e-12, atol=1e-14)
    assert np.allclose(mm.cost, long_sim, rtol=1e-10)
    short = mismatch(game, {'p2': belief}, horizons=horizons, stages=60, gap=False)
    assert np.allclose(short.cost, by_hand(game, models, horizons, 60)[0], rtol=1e-12)
    assert np.allclose(
        short.matched_cost, by_hand(game, (game, game), horizons, 60)[0], rtol=1e-12
    )
    assert not np.allclose(mm.mismatch_cost, 0.0, atol=1e-6)


def test_gap_is_nash_gap_on_the_mixed_profile_and_a_real_best_response():
    from lqgame_ros.core import nash_gap

    game = load_game(PAPER)
    belief = replace(game, A=0.9 * game.A)
    mm = mismatch(game, {'p2': belief}, horizons=(3, 8))
    ref = nash_gap(game, strategy=MixedProfile(game, models_of(game, {'p2': belief}), (3, 8)))
    assert np.allclose(mm.gap, ref.gap, rtol=1e-12)
    assert np.all(mm.gap >= 0)
    # the best response is no worse than the strategy it replaces (Lyapunov cost of the deviation)
    from lqgame_ros.core.gap import Deviation

    for i in range(game.N):
        dev = Deviation(game, mm.profile, i, mm.nash_gap.players[i].best_response)
        assert closed_loop_costs(game, dev)[i] == pytest.approx(mm.cost[i] - mm.gap[i], rel=1e-9)


def test_time_varying_reference_game_with_a_belief_of_its_costs():
    game = load_game(THREE)
    model = replace(
        game,
        players=tuple(
            replace(p, Q=1.5 * p.Q) if k == 0 else p for k, p in enumerate(game.players)
        ),
    )
    mm = mismatch(game, {game.names[0]: model}, horizons=(6, 10, 4))
    strat = mm.profile
    long = 0.0
    from lqgame_ros.core import simulate

    long = simulate(game, strat, 1500).cost
    assert np.allclose(mm.cost, long, rtol=1e-9)
    assert mm.mismatch_cost[0] != 0.0


def test_a_belief_of_another_shape_is_refused():
    game = load_game(PAPER)
    other = load_game(THREE)
    with pytest.raises(GameError) as err:
        mismatch(game, {'p2': other})
    assert err.value.field.startswith('belief[p2]')


def test_cli_gap_belief_json_keys_and_values(capsys, tmp_path):
    belief = scaled_file(tmp_path, PAPER, A=1.1)
    code, out, err = run(
        capsys,
        'gap',
        PAPER,
        '--horizon',
        'p1=3',
        '--horizon',
        'p2=8',
        '--belief',
        f'p2={belief}',
        '--json',
    )
    assert code == 0, err
    data = json.loads(out)
    game = load_game(PAPER)
    mm = mismatch(game, {'p2': load_game(belief)}, horizons=(3, 8))
    for i, name in enumerate(game.names):
        block = data['players'][name]
        assert block['cost'] == pytest.approx(mm.cost[i], rel=1e-14)
        assert block['matched_cost'] == pytest.approx(mm.matched_cost[i], rel=1e-14)
        assert block['mismatch_cost'] == pytest.approx(
            block['cost'] - block['matched_cost'], rel=1e-12
        )
        assert block['gap'] == pytest.approx(mm.gap[i], rel=1e-12)
    code, out, err = run(capsys, 'gap', PAPER, '--belief', f'p2={PAPER}', '--json')
    assert code == 0
    assert all(b['mismatch_cost'] == 0.0 for b in json.loads(out)['players'].values())


def test_cli_refuses_a_belief_of_another_shape_in_one_line(capsys, tmp_path):
    raw = yaml.safe_load(PAPER.read_text())
    raw['players'][1]['B'] = [[0.5, 0.0], [0.4, 0.0], [0.6, 0.0]]
    raw['players'][1]['D'] = [[-0.1, 0.0], [0.3, 0.0]]
    raw['players'][1]['R'] = {'p1': [[0.2]], 'p2': [[0.5, 0.0], [0.0, 0.5]]}
    raw['players'][0]['R'] = {'p1': [[0.7]], 'p2': [[0.1, 0.0], [0.0, 0.1]]}
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(raw))
    code, out, err = run(capsys, 'gap', PAPER, '--belief', f'p2={bad}')
    assert code == 2 and out == ''
    assert err.count('\n') == 1 and 'belief[p2].players[1].B' in err and 'Traceback' not in err
    code, out, err = run(capsys, 'gap', PAPER, '--belief', 'p9=x.yaml')
    assert code == 2 and "did you mean" in err or "the game has" in err
    code, out, err = run(capsys, 'gap', PAPER, '--belief', 'p2')
    assert code == 2 and '--belief' in err and err.count('\n') == 1

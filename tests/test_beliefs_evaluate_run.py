"""A recorded run with `--belief p2=FILE`, evaluated: the costs of the mixed profile, exactly."""

import numpy as np
import pytest

from runtime_helpers import PAPER

from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, simulate
from lqgame_ros.core.belief import MixedProfile
from lqgame_ros.gamefile import load_game
from lqgame_ros.launcher import run
from lqgame_ros.protocol.evaluate import evaluate

BELIEF = str(PAPER).replace('paper_example.yaml', 'paper_example_p2_belief.yaml')


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_recorded_belief_run_evaluates_to_the_mixed_profile(tmp_path):
    bag = tmp_path / 'bag'
    res = run(PAPER, 12, record=bag, horizons={'p1': 3, 'p2': 8}, beliefs={'p2': BELIEF},
              log_dir=tmp_path / 'logs', timeout=180)
    assert res.ok, res
    game, belief = load_game(PAPER), load_game(BELIEF)
    mixed = MixedProfile(game, (game, belief), (3, 8))
    ev = evaluate(bag, infer=True, max_horizon=30)
    assert ev.stages == 12 and ev.beliefs == ['p2']
    sim = simulate(game, mixed, 12)
    assert np.allclose([ev.costs[n] for n in game.names], sim.cost, rtol=1e-9)
    assert np.allclose([ev.analytic_costs[n] for n in game.names], closed_loop_costs(game, mixed),
                       rtol=1e-12)
    matched = closed_loop_costs(game, FiniteHorizonStrategy(game, (3, 8)))
    players = ev.payload()['players']
    assert np.allclose([players[n]['matched_cost'] for n in game.names], matched, rtol=1e-12)
    assert players['p2']['mismatch_cost'] == pytest.approx(
        ev.analytic_costs['p2'] - matched[1], rel=1e-9)
    assert all(not ev.deviates(n) for n in game.names)     # p2 against its declared belief
    assert [ev.inference[n].inferred for n in game.names] == [3, 8]

"""
Statistics over seeds (ROS-free).

The rows of a noisy grid computed through the core, and the 95% intervals of every cell against the
closed-form expected cost.
"""

import numpy as np
import pytest

from runtime_helpers import PAPER

from lqgame_ros.core import Disturbance, FiniteHorizonStrategy, expected_costs, simulate_noisy
from lqgame_ros.experiment import cell_statistics, cells, parse_spec
from lqgame_ros.gamefile import load_game

STAGES = 30


def _rows(spec):
    """Compute by the core what the runtime records for each cell (recorded = simulate_noisy)."""
    game0 = load_game(spec.game)
    rows, profiles, expectations = [], {}, {}
    for c in cells(spec):
        h = c.horizon_map
        key = tuple(sorted(h.items()))
        if key not in profiles:   # the seed changes the disturbances only
            game = game0.with_horizons(h)
            profiles[key] = game, FiniteHorizonStrategy(game, h)
        game, strategy = profiles[key]
        cost = simulate_noisy(game, strategy,
                              Disturbance(game, c.noise, seed=c.seed).samples(STAGES)).cost
        if (key, c.noise) not in expectations:
            expectations[key, c.noise] = expected_costs(game, strategy, STAGES, c.noise).expected
        expected = expectations[key, c.noise]
        rows.append({**c.describe(), 'ok': True, 'stages': STAGES,
                     'costs': dict(zip(game.names, map(float, cost))),
                     'expected_costs': dict(zip(game.names, map(float, expected)))})
    return rows


@pytest.fixture(scope='module')
def grid(tmp_path_factory):
    spec = parse_spec({'game': str(PAPER), 'stages': STAGES, 'output': 'out',
                       'horizons': {'p1': [1, 3, 8], 'p2': [2, 5, 20]}, 'noise': [0.05, 0.2],
                       'seeds': list(range(50))}, base=str(tmp_path_factory.mktemp('ci')))
    rows = _rows(spec)
    return spec, rows, cell_statistics(spec, rows)


def test_about_95_percent_of_the_intervals_hold_the_closed_form(grid):
    spec, rows, stats = grid
    assert len(stats) == 18 and all(c['runs'] == 50 for c in stats)
    inside = [c['expected_in_ci'][n] for c in stats for n in spec.players]
    assert 0.85 <= np.mean(inside) <= 1.0, inside


def test_the_statistics_are_those_of_the_rows(grid):
    from scipy import stats as st
    spec, rows, stats = grid
    cell = stats[4]
    mine = [r['costs']['p2'] for r in rows
            if r['horizons'] == cell['horizons'] and r['noise'] == cell['noise']]
    assert len(mine) == 50
    assert cell['mean_cost']['p2'] == pytest.approx(np.mean(mine), rel=1e-12)
    assert cell['std_cost']['p2'] == pytest.approx(np.std(mine, ddof=1), rel=1e-12)
    low, high = st.t.interval(0.95, 49, loc=np.mean(mine), scale=st.sem(mine))
    assert cell['ci95']['p2'] == pytest.approx([low, high], rel=1e-12)
    assert cell['expected_cost']['p2'] == rows[0 + 50 * 4]['expected_costs']['p2']


def test_a_noise_free_cell_has_no_spread_and_holds_its_cost(tmp_path):
    spec = parse_spec({'game': str(PAPER), 'stages': STAGES, 'output': 'out',
                       'horizons': {'p1': [3], 'p2': [5]}, 'seeds': [1, 2]}, base=str(tmp_path))
    from lqgame_ros.core import simulate
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 5})
    cost = simulate(game, FiniteHorizonStrategy(game, {'p1': 3, 'p2': 5}), STAGES).cost
    rows = [{**c.describe(), 'ok': True, 'costs': {'p1': float(cost[0]), 'p2': float(cost[1])}}
            for c in cells(spec)]
    cell, = cell_statistics(spec, rows)
    assert cell['std_cost'] == {'p1': 0.0, 'p2': 0.0}
    assert cell['expected_in_ci'] == {'p1': True, 'p2': True}
    rows[0] = dict(rows[0], ok=False)   # a failed run does not count
    assert cell_statistics(spec, rows)[0]['runs'] == 1

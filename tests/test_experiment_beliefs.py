"""
Private models as a grid axis of ``lqgame experiment`` (spec key ``beliefs``).

ROS-free: the spec's validation and the grid. With ROS: a two-cell grid, p2
on the true game and on its belief, whose recorded costs are the exact costs
of the mixed profile (``core.belief.mismatch`` over the stages).
"""

import json
from pathlib import Path

import pytest
import yaml

from lqgame_ros import cli
from lqgame_ros.core.belief import mismatch
from lqgame_ros.experiment import cells, load_spec
from lqgame_ros.experiment.spec import run_options
from lqgame_ros.gamefile import load_game

CONFIG = Path(__file__).resolve().parents[1] / 'config'
PAPER = CONFIG / 'paper_example.yaml'
BELIEF = CONFIG / 'paper_example_p2_belief.yaml'
THREE = CONFIG / 'three_players.yaml'


def _spec(tmp_path, beliefs, stages=40):
    path = tmp_path / 'spec.yaml'
    path.write_text(yaml.safe_dump({'game': str(PAPER), 'stages': stages,
                                    'horizons': {'p1': [3], 'p2': [8]}, 'output': 'out',
                                    'beliefs': beliefs}))
    return path


def test_beliefs_are_an_axis_of_the_grid(tmp_path):
    spec = load_spec(_spec(tmp_path, {'p2': [None, str(BELIEF)]}))
    grid = cells(spec)
    assert [c.beliefs for c in grid] == [(), (('p2', str(BELIEF)),)]
    assert 'beliefs' not in grid[0].describe()
    assert grid[1].describe()['beliefs'] == {'p2': str(BELIEF)}
    assert grid[1].slug() == 'p1-3_p2-8_belief-p2-paper_example_p2_belief'
    assert grid[0].key() != grid[1].key()
    assert 'beliefs' not in run_options(spec, grid[0], None)
    assert run_options(spec, grid[1], None)['beliefs'] == {'p2': str(BELIEF)}


@pytest.mark.parametrize('beliefs, message', [
    ({'p3': [None]}, 'beliefs: unknown player'),
    ({'p2': ['missing.yaml']}, 'beliefs.p2[0]: missing.yaml: no such file'),
    ({'p2': [str(THREE)]}, 'beliefs.p2[0]:'),
    ({'p2': [3]}, 'beliefs.p2[0]: must be a belief file or null, got 3'),
    (['p2'], 'beliefs: must map players to lists of belief files'),
])
def test_bad_beliefs_exit_2_with_one_line(tmp_path, capsys, beliefs, message):
    code = cli.main(['experiment', str(_spec(tmp_path, beliefs))])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_a_belief_cell_records_the_mixed_profiles_cost(tmp_path, capsys):
    stages = 40
    spec = _spec(tmp_path, {'p2': [None, str(BELIEF)]}, stages)
    code = cli.main(['experiment', str(spec), '--json'])
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    game = load_game(PAPER)
    truth = mismatch(game, {'p2': load_game(BELIEF)}, {'p1': 3, 'p2': 8}, stages=stages,
                     gap=False)
    by_belief = {bool(r.get('beliefs')): r for r in out['runs']}
    assert set(by_belief) == {False, True}
    for believed, expected in ((False, truth.matched_cost), (True, truth.cost)):
        row = by_belief[believed]
        assert row['ok'] and row['stages'] == stages, row
        for i, name in enumerate(game.names):
            assert row['costs'][name] == pytest.approx(float(expected[i]), rel=1e-9), (
                believed, name)
    assert by_belief[True]['costs']['p2'] != pytest.approx(by_belief[False]['costs']['p2'],
                                                           rel=1e-9)
    with open(tmp_path / 'out' / 'results.csv', encoding='utf-8') as fh:
        assert f'p2={BELIEF}' in fh.read()

"""Beliefs at run time: a player plans with its own model, the plant plays the game."""

import numpy as np
import pytest
import yaml

from runtime_helpers import by_stage, ExpectedControls, PAPER, read_rosbags

from lqgame_ros.gamefile import load_game, loads_game
from lqgame_ros.launcher import run
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.models import game_difference
from lqgame_ros.protocol.recording import read_recording, recorded_beliefs


def _belief(tmp_path):
    with open(PAPER, encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    data['A'][0][0] = 0.33  # p2 believes A is 10% off in one entry
    path = tmp_path / 'belief.yaml'
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return str(path)


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_a_player_plans_with_its_belief_and_the_recording_keeps_it(tmp_path):
    belief_file = _belief(tmp_path)
    bag = tmp_path / 'bag'
    res = run(
        PAPER,
        5,
        record=bag,
        horizons={'p1': 3, 'p2': 8},
        beliefs={'p2': belief_file},
        log_dir=tmp_path / 'logs',
        timeout=180,
    )
    assert res.ok, res
    game, belief = load_game(PAPER), load_game(belief_file)
    _conns, messages = read_rosbags(str(bag))
    states = by_stage(messages, wire.STATE_TOPIC)
    controls = {p: by_stage(messages, wire.control_topic(p)) for p in ('p1', 'p2')}
    true_model = ExpectedControls(game, {'p1': 3, 'p2': 3})
    believed = ExpectedControls(belief, {'p1': 8, 'p2': 8})
    for t in range(1, 6):
        x = states[t][0][1]
        assert np.allclose(controls['p2'][t][0][1], believed('p2', x, t), rtol=1e-9, atol=1e-12)
        assert np.allclose(controls['p1'][t][0][1], true_model('p1', x, t), rtol=1e-9, atol=1e-12)
    wrong = ExpectedControls(game, {'p1': 8, 'p2': 8})('p2', states[1][0][1], 1)
    assert not np.allclose(
        controls['p2'][1][0][1], wrong, rtol=1e-6
    )  # the belief made a difference
    rec = read_recording(str(bag))
    assert rec.reader.metadata['lqgame_rejected'] == {}  # written although nothing was refused
    kept = recorded_beliefs(rec)
    assert set(kept) == {'p2'} and game_difference(loads_game(kept['p2']), belief) is None

"""
`lqgame evaluate --infer-horizons`: the horizon each player played, read from a recording.

The recordings are written here through the ROS-free BagWriter from a
simulation of the played profile (with process noise for some), and read
back once by an independent MCAP reader; the announced horizons in the
metadata may differ from the played ones (a player that announces 8 and
plays 5).
"""

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from runtime_helpers import PAPER
from test_bag import cdr, joint_state

from lqgame_ros.bag import BagWriter
from lqgame_ros.cli import main
from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, simulate
from lqgame_ros.core.belief import MixedProfile, models_of
from lqgame_ros.gamefile import dumps_game, load_game
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.evaluate import evaluate

THREE = PAPER.parent / 'three_players.yaml'
RUN = 'rinfer'


def record(path, game_path, played, announced, stages=40, noise=0.0, seed=0, beliefs=None):
    """
    Write a run of ``played`` (announcing ``announced``); return the game.

    ``beliefs`` (player -> Game): those players plan with their model, which
    the recording keeps as the recorder does (metadata ``lqgame_beliefs``).
    """
    game = load_game(game_path)
    if beliefs:
        strat = MixedProfile(game, models_of(game, beliefs), played)
    else:
        strat = FiniteHorizonStrategy(game, played)
    rng = np.random.default_rng(seed)
    xs = [game.require_x0()]
    with BagWriter(path) as w:
        topics = (wire.STATE_TOPIC, wire.OUTPUT_TOPIC) + tuple(wire.control_topic(n)
                                                               for n in game.names)
        for topic in topics:
            w.add_topic(topic, 'sensor_msgs/msg/JointState')
        hz = {n: wire.horizon_value(T) for n, T in zip(game.names, announced)}
        w.add_metadata('lqgame', {'game': dumps_game(game.with_horizons(hz)),
                                  'horizons': json.dumps(hz), 'run_id': RUN})
        if beliefs:
            w.add_metadata('lqgame_beliefs', {n: dumps_game(m) for n, m in beliefs.items()})
        ns = 0

        def put(topic, t, frame, names, values):
            nonlocal ns
            ns += 1000
            w.write(topic, cdr(joint_state(t, frame, names, [float(v) for v in values])), ns, ns)
        for t in range(1, stages + 1):
            x = xs[-1]
            u = strat.controls(x, t)
            put(wire.STATE_TOPIC, t, f'plant@{RUN}', [f'x{k + 1}' for k in range(game.n)], x)
            for i, name in enumerate(game.names):
                sl = game.slices[i]
                put(wire.control_topic(name), t, f'{name}@{RUN}',
                    [f'{name}.u{k + 1}' for k in range(sl.stop - sl.start)], u[sl])
            put(wire.OUTPUT_TOPIC, t, f'plant@{RUN}', [f'y{k + 1}' for k in range(game.p)],
                game.C @ x + game.D @ u)
            xs.append(game.A @ x + game.B @ u + noise * rng.normal(size=game.n))
    return game


def independent_counts(path):
    """Message counts per topic, read by the mcap package (not lqgame_ros.bag)."""
    files = list(path.glob('*.mcap')) if path.is_dir() else [path]
    counts = {}
    with open(files[0], 'rb') as fh:
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.mark.parametrize('game_path,played,announced,noise', [
    (PAPER, (3, 8), (3, 8), 0.0),
    (PAPER, (1, 20), (1, 20), 0.0),
    (PAPER, (5, math.inf), (5, math.inf), 0.0),
    (PAPER, (3, 5), (3, 8), 0.0),                  # p2 announces 8 and plays 5
    (PAPER, (3, 8), (3, 8), 0.3),                  # process noise: the controls are still K x + L
    (THREE, (6, 10, 4), (6, 10, 4), 0.1),          # time-varying reference, a two-input player
    (THREE, (2, 7, 1), (6, 10, 4), 0.0),
], ids=['3-8', '1-20', '5-inf', 'announce-8-play-5', 'noisy', 'three-players', 'three-lying'])
def test_inferred_horizons_are_the_played_ones(tmp_path, game_path, played, announced, noise):
    game = record(tmp_path / 'bag', game_path, played, announced, noise=noise)
    counts = independent_counts(tmp_path / 'bag')
    assert all(counts[wire.control_topic(n)] == 40 for n in game.names)
    ev = evaluate(tmp_path / 'bag', analytic=False, infer=True, max_horizon=60)
    for name, T, said in zip(game.names, played, announced):
        fit = ev.inference[name]
        assert fit.inferred == T, (name, fit.inferred, fit.inferred_deviation, fit.next_horizon)
        assert fit.inferred_deviation <= 1e-9 * (1 + fit.scale)
        assert fit.next_deviation > fit.inferred_deviation
        block = ev.payload()['players'][name]
        assert block['inferred_horizon'] == wire.horizon_value(T)
        assert block['announced_horizon'] == wire.horizon_value(said)
    liar = [n for n, T, said in zip(game.names, played, announced) if T != said]
    assert all(ev.deviates(n) for n in liar)


def test_cli_infer_horizons_json_and_text(tmp_path, capsys):
    record(tmp_path / 'bag', PAPER, (3, 5), (3, 8))
    code = main(['evaluate', str(tmp_path / 'bag'), '--infer-horizons', '--max-horizon', '30',
                 '--json'])
    out, err = capsys.readouterr()
    assert code == 0, err
    p2 = json.loads(out)['players']['p2']
    assert (p2['inferred_horizon'], p2['announced_horizon']) == (5, 8)
    assert p2['inferred_deviation'] < 1e-9 < p2['next_deviation']
    code = main(['evaluate', str(tmp_path / 'bag'), '--infer-horizons'])
    out, err = capsys.readouterr()
    assert code == 0 and 'p2 plays T = 5' in out and 'announced 8' in out
    code = main(['evaluate', str(tmp_path / 'bag'), '--infer-horizons', '--max-horizon', '0'])
    out, err = capsys.readouterr()
    assert code == 2 and '--max-horizon' in err and err.count('\n') == 1


@pytest.mark.parametrize('played', [(3, 8), (5, math.inf)])
def test_a_recorded_belief_is_evaluated_and_inferred_on_its_model(tmp_path, played):
    from dataclasses import replace
    game = load_game(PAPER)
    belief = replace(game, A=1.1 * game.A)
    record(tmp_path / 'bag', PAPER, played, played, stages=40, beliefs={'p2': belief})
    ev = evaluate(tmp_path / 'bag', infer=True, max_horizon=40)
    mixed = MixedProfile(game, (game, belief), played)
    assert ev.beliefs == ['p2']
    assert np.allclose([ev.costs[n] for n in game.names], simulate(game, mixed, 40).cost,
                       rtol=1e-12)
    exact = closed_loop_costs(game, mixed)
    assert np.allclose([ev.analytic_costs[n] for n in game.names], exact, rtol=1e-12)
    assert np.allclose(exact, simulate(game, mixed, 1500).cost, rtol=1e-10)
    matched = closed_loop_costs(game, FiniteHorizonStrategy(game, played))
    block = ev.payload()['players']
    for i, n in enumerate(game.names):
        assert block[n]['matched_cost'] == pytest.approx(matched[i], rel=1e-12)
        assert block[n]['mismatch_cost'] == pytest.approx(exact[i] - matched[i], rel=1e-9)
        assert not ev.deviates(n)                     # measured against the declared belief
        assert ev.inference[n].inferred == played[i]
    assert block['p2']['belief'] and not block['p1']['belief']


def test_a_belief_equal_to_the_game_costs_nothing_in_evaluate(tmp_path):
    game = load_game(PAPER)
    record(tmp_path / 'bag', PAPER, (3, 8), (3, 8), beliefs={'p2': load_game(PAPER)})
    ev = evaluate(tmp_path / 'bag')
    assert all(ev.payload()['players'][n]['mismatch_cost'] == 0.0 for n in game.names)

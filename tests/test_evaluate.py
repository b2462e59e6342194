"""
``evaluate`` on recordings written here (no ROS run): exact costs, also with spoofed copies.

The recordings are the paper example simulated by the core and written with
the ROS-free BagWriter, so every expected number is known; copies that a
rogue on the domain could publish (a stale state, a control for a stage
already played, recorded before the genuine message) are inserted at chosen
stages.
"""

import json

import numpy as np
import pytest

from runtime_helpers import PAPER
from test_bag import cdr, joint_state

from lqgame_ros.bag import BagWriter
from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.gamefile import dumps_game, load_game
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.evaluate import evaluate

H = {'p1': 3, 'p2': 8}
S = 30
RUN = 'rtest'


def _record(path, spoof=()):
    """
    Write the simulated run, with the spoofed copies of ``spoof``.

    ``spoof`` holds (stage, kind) pairs; their copies are written before
    the genuine message.
    """
    game = load_game(PAPER).with_horizons(H)
    traj = simulate(game, FiniteHorizonStrategy(game, H), S)
    with BagWriter(path) as w:
        for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC) + tuple(wire.control_topic(n)
                                                                   for n in game.names):
            w.add_topic(topic, 'sensor_msgs/msg/JointState')
        w.add_metadata('lqgame',
                       {'game': dumps_game(game), 'horizons': json.dumps(H), 'run_id': RUN})
        ns = 0

        def put(topic, t, frame, names, values):
            nonlocal ns
            ns += 1000
            w.write(topic, cdr(joint_state(t, frame, names, [float(v) for v in values])), ns, ns)

        for t in range(1, S + 1):
            x, u, y = traj.x[t - 1], traj.u[t - 1], traj.y[t - 1]
            if (t, 'state') in spoof:     # a stale copy: the previous stage's state tagged t
                put(wire.STATE_TOPIC, t, f'plant@{RUN}', ['x1', 'x2', 'x3'], traj.x[t - 2])
            put(wire.STATE_TOPIC, t, f'plant@{RUN}', ['x1', 'x2', 'x3'], x)
            for i, name in enumerate(game.names):
                sl = game.slices[i]
                if (t, name) in spoof:    # a well-formed control for stage t, recorded first
                    put(wire.control_topic(name), t, f'{name}@{RUN}', [f'{name}.u1'], u[sl] + 0.5)
                put(wire.control_topic(name), t, f'{name}@{RUN}', [f'{name}.u1'], u[sl])
            if (t, 'output') in spoof:
                put(wire.OUTPUT_TOPIC, t, f'plant@{RUN}', ['y1', 'y2'], y + 1.0)
            put(wire.OUTPUT_TOPIC, t, f'plant@{RUN}', ['y1', 'y2'], y)
    return game, traj


def test_evaluate_reproduces_the_simulated_costs(tmp_path):
    game, traj = _record(tmp_path / 'bag')
    ev = evaluate(tmp_path / 'bag', analytic=False)
    assert ev.stages == S
    np.testing.assert_allclose([ev.costs[n] for n in game.names], traj.cost, rtol=1e-13)
    assert ev.max_state_residual < 1e-12 * np.abs(traj.x).max() and ev.notes == []


@pytest.mark.parametrize('spoof', [
    {(5, 'p1')}, {(5, 'p1'), (12, 'p2'), (20, 'p1'), (20, 'p2')}, {(7, 'state')}, {(9, 'output')},
    {(4, 'state'), (4, 'p1'), (4, 'output'), (18, 'p2')},
], ids=['one-control', 'controls', 'stale-state', 'output', 'all-at-once'])
def test_spoofed_copies_recorded_first_do_not_change_the_costs(tmp_path, spoof):
    game, traj = _record(tmp_path / 'bag', spoof)
    ev = evaluate(tmp_path / 'bag', analytic=False)
    assert ev.stages == S
    np.testing.assert_allclose([ev.costs[n] for n in game.names], traj.cost, rtol=1e-13)
    assert ev.max_output_residual < 1e-12 and ev.max_state_residual < 1e-12
    # a second state for stage t also leaves stage t-1 two candidates for x_{t}
    stages = sorted({t for t, _ in spoof} | {t - 1 for t, kind in spoof if kind == 'state'})
    note = next(n for n in ev.notes if 'confirm' in n)
    assert note.startswith(f'{len(stages)} stage(s) (t = {", ".join(map(str, stages))})'), note
    if any(kind == 'state' for _, kind in spoof):
        assert any(n.startswith(wire.STATE_TOPIC) for n in ev.notes), ev.notes


def test_first_copy_would_have_been_wrong(tmp_path):
    """The spoofed control changes the cost if taken: the test above can fail."""
    game, traj = _record(tmp_path / 'bag')
    u = traj.u.copy()
    u[4, game.slices[0]] += 0.5            # p1's spoofed value at stage 5
    e = traj.y[4][None, :] - game.references(5, 1)[0]
    genuine = 0.5 * (np.einsum('ip,ipq,iq->i', e, game.Q, e)
                     + np.einsum('j,ijk,k->i', traj.u[4], game.Rblk, traj.u[4]))
    spoofed = 0.5 * (np.einsum('ip,ipq,iq->i', e, game.Q, e)
                     + np.einsum('j,ijk,k->i', u[4], game.Rblk, u[4]))
    assert np.all(np.abs(spoofed - genuine) > 1e-6 * np.abs(traj.cost))

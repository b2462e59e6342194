"""
Malformed states sent to the players (bad input on the wire).

A rogue rclpy node follows a lockstep run and answers every output y_t
(every player has answered x_t) with bad states on /lqgame/state: wrong
length, NaN, inf, another run's id, no run id, wrong labels, a wrong sender,
a stage beyond the run, a negative stage, a non-integer stage (t + 0.5 s)
and a stale stage (t, answered already). The players must answer none of them (the recorded
controls are exactly K x_t + L for the genuine states), count and name each reason in
their log without a line per stage, and the run must complete with the exact
costs; the recorder keeps every genuine state and writes none of the bad ones
but the well-formed stale copies, which nothing tells from the plant's (they
are repeats of a stage, for ``lqgame evaluate`` to report).
"""

import json
import math
import re
import signal
import subprocess
import time

import numpy as np
import pytest

from runtime_helpers import (
    assert_gone, ExpectedControls, load, PAPER, PY, read_rosbags, rel_close, TestNode)

from lqgame_ros.bag import open_bag
from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import Launch, child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

H = {'p1': 3, 'p2': 8}
X = ['x1', 'x2', 'x3']
V = [0.5, -0.5, 0.25]          # plausible values: only the other fields are wrong
STALE = [111.0, 222.0, 333.0]  # a well-formed state for a stage already answered
# The rogue attacks every EVERY-th stage, at most RATE times a second (load control, not a
# timing assertion). At every stage (14 bad states per stage, ~150 stages/s) on the 2-core machine
# the readers fell behind: the recorder's keep_last-1000 history overflowed (genuine states lost)
# and a player missed a state (the run aborted on its timeout).
EVERY = 10
RATE = 20.0
PLAYER_REASONS = {'size', 'non-finite', 'run', 'untagged', 'names', 'sender', 'stage', 'stale',
                  'malformed'}
# published raw: CDR that is no JointState (a truncated header, then garbage)
GARBAGE = [b'\x00\x01\x00\x00' + b'\xff' * 16, b'\x00\x01\x00\x00\x05\x00\x00\x00\x00\x00\x00\x00']


def bad_states(t, run):
    """``(reason, stage, nanosec, frame_id, names, position)`` sent once the players answer x_t."""
    plant = f'plant@{run}'
    cases = [('size', t + 1, 0, plant, X, [0.5, -0.5]),
             ('non-finite', t + 1, 0, plant, X, [math.nan, 0.0, 0.0]),
             ('non-finite', t + 1, 0, plant, X, [0.0, math.inf, 0.0]),
             ('run', t + 1, 0, 'plant@rother', X, V),
             ('untagged', t + 1, 0, 'plant', X, V),
             ('untagged', t + 1, 0, 'plant#' + '0' * 64, X, V),
             ('names', t + 1, 0, plant, ['q1', 'q2', 'q3'], V),
             ('names', t + 1, 0, plant, ['\u1e8b1' + 'x' * 5000, 'x2', 'x3'], V),
             ('names', t + 1, 0, plant, [], V),
             ('sender', t + 1, 0, f'mallory@{run}', X, V),
             ('stage', 2 ** 31 - 1, 0, plant, X, V),
             ('stage', -7, 0, plant, X, V),
             ('stage', t + 1, 500_000_000, plant, X, V)]
    return cases + [('stale', t, 0, plant, X, STALE)]


def _rejection_summary(text):
    """
    ``{reason: count}`` from a player's last 'rejected states in all: a 1, b 2'.

    On 'done', and when it closes.
    """
    lines = re.findall(r'rejected states in all: (.*)', text)
    assert lines, 'the player did not summarise its rejected states'
    return {reason: int(n) for reason,
            n in (item.rsplit(' ', 1) for item in lines[-1].strip().split(', '))}


@pytest.mark.timeout(300)
def test_malformed_states_are_rejected_named_and_never_answered(tmp_path, monkeypatch):
    """
    The rogue follows the run on /lqgame/output.

    y_t means every player answered x_t, so stage t is stale for them and t + 1 the next one. p2 is
    started by the test once the rogue's state publisher has matched p1 and the recorder (the plant
    waits for p2's hello): the rogue is there from the first stage on.
    """
    from sensor_msgs.msg import JointState

    from lqgame_ros.runtime.common import STREAM_QOS

    S = 8000  # several seconds at lockstep: p2, started last, has time to discover the rogue too
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    launch = Launch(PAPER, S, horizons=H, record=bag, log_dir=logs, external_players=['p2'])
    sent = {}
    attacked, reached_p2, before = [], [], []
    next_attack = [0.0]
    started = time.monotonic()
    with launch:
        run = launch.run_id
        with TestNode('rogue_plant', launch.domain_id, monkeypatch) as rogue:
            pub = rogue.node.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS)

            def attack(y):
                t = y.header.stamp.sec
                if t >= S:  # stage S + 1 lies beyond the run: every case would be a 'stage' one
                    return
                if t % EVERY or time.monotonic() < next_attack[0]:
                    return
                next_attack[0] = time.monotonic() + 1.0 / RATE
                attacked.append(t)
                if before and pub.get_subscription_count() > before[0]:
                    reached_p2.append(t)
                for reason, stage, nanosec, frame, names, values in bad_states(t, run):
                    bad = JointState()
                    bad.header.stamp.sec = stage
                    bad.header.stamp.nanosec = nanosec
                    bad.header.frame_id = frame
                    bad.name = names
                    bad.position = values
                    pub.publish(bad)
                    sent[reason] = sent.get(reason, 0) + 1
                for data in GARBAGE:
                    pub.publish(data)
                    sent['malformed'] = sent.get('malformed', 0) + 1
            sub = rogue.node.create_subscription(JointState, wire.OUTPUT_TOPIC, attack, STREAM_QOS)
            plant = launch.procs['lqgame_plant']
            rogue.spin_until(lambda: pub.get_subscription_count() >= 2
                             and sub.get_publisher_count() >= 1,
                             # p1 + recorder; plant
                             60, 'the rogue never matched the run', alive=plant)
            # discovery is pairwise: p2 can start its run with the plant before it has matched the
            # rogue
            before.append(pub.get_subscription_count())
            with open(logs / f'{wire.player_node("p2")}.log', 'ab') as log:
                remote = rogue.popen([PY, '-m', 'lqgame_ros.runtime.player', '--ros-args', '-r',
                                      f'__node:={wire.player_node("p2")}', '-p', 'player:=p2',
                                      '-p', f'horizon:={H["p2"]}', '-p', f'game_file:={PAPER}',
                                      '-p', f'run_id:={launch.run_id}'],
                                     env=child_env(launch.domain_id, log_dir=logs), stdout=log,
                                     # stopped if it hangs in the DDS teardown
                                     stderr=subprocess.STDOUT)
            rogue.spin_while_running(plant)
        res = launch.wait(timeout=90)
    elapsed = time.monotonic() - started
    assert_gone(list(res.nodes.values()) + [remote.pid])
    assert remote.returncode in (0, -signal.SIGTERM, wire.EXIT_INTERRUPTED), remote.returncode
    assert len(attacked) >= 10, f'the rogue followed {len(attacked)} stages only'
    assert (
        len(reached_p2) >= 3
    ), f'the rogue reached p2 at {len(reached_p2)} of its {len(attacked)} attacks only'

    # nothing crashed, the run is exact
    assert res.ok and res.stages == S, (res.errors, res.faults, res.logs)
    assert all(code == 0 for code in res.exit_codes.values()), res.exit_codes
    game = load(PAPER).with_horizons(H)
    traj = simulate(game, FiniteHorizonStrategy(game, H), S)
    for i, name in enumerate(game.names):
        assert rel_close(res.costs[name], traj.cost[i]) and rel_close(res.plant_costs[name],
                                                                      traj.cost[i])
    np.testing.assert_allclose(res.final_state, traj.x[-1], rtol=1e-9, atol=1e-12)

    # each player rejected every kind of bad state, named it, and logged no line per stage
    for name in H:
        text = (logs / f'{wire.player_node(name)}.log').read_text()
        assert 'Traceback' not in text
        counts = _rejection_summary(text)
        assert set(counts) == PLAYER_REASONS, counts
        for reason in PLAYER_REASONS:
            assert 1 <= counts[reason] <= sent[reason], (name, reason, counts, sent)
        for reason, words in (('size', '2 values, expected 3'), ('non-finite', 'NaN or inf'),
                              ('run', "run id 'rother'"), ('untagged', 'has no @<run id>'),
                              ('names', 'expected x1, x2, x3'), ('sender', "sender 'mallory'"),
                              ('stage', 'is not a stage of this run'),
                              ('stale', 'was answered already'),
                              ('malformed', 'not a sensor_msgs/JointState')):
            assert re.search(rf'rejected a state message \({reason}\): [^\n]*{re.escape(words)}',
                             text), \
                (name, reason)
        lines = text.count('rejected a state message')
        assert (
            lines <= len(PLAYER_REASONS) + elapsed / 5 + 2
        ), f'{name}: {lines} rejection lines in {elapsed:.0f} s'
        assert sum(counts.values()) > lines

    # the recording: the plant's states (each stage once, first) and the stale copies only; each
    # control answers the genuine state of its stage, once
    conns, msgs = read_rosbags(bag)
    states = {}
    for topic, _ts, m in msgs:
        if topic == wire.STATE_TOPIC:
            assert m.header.frame_id == f'plant@{run}' and list(
                m.name) == X and m.header.stamp.nanosec == 0
            assert 1 <= m.header.stamp.sec <= S and np.isfinite(m.position).all() and len(
                m.position) == 3
            states.setdefault(m.header.stamp.sec, []).append(np.array(m.position))
    assert sorted(states) == list(range(1, S + 1))
    # a well-formed stale copy may even be recorded before the plant's state (a sample the
    # transport repaired later): both are kept, nothing tells them apart but the values
    genuine = {t: [c for c in v if not np.array_equal(c, STALE)] for t, v in states.items()}
    assert all(len(v) == 1 for v in genuine.values()), 'a genuine state missing or twice'
    expected = ExpectedControls(game, H)
    for name in H:
        controls = {}
        for topic, _ts, m in msgs:
            if topic == wire.control_topic(name):
                controls.setdefault(m.header.stamp.sec, []).append(np.array(m.position))
        assert sorted(controls) == list(range(1, S + 1)) and all(len(v) == 1
                                                                 for v in controls.values()), name
        for t in range(1, S + 1):
            assert rel_close(controls[t][0], expected(name, genuine[t][0], t)), (name, t)
    rejected = open_bag(bag).metadata['lqgame_rejected']
    on_state = json.loads(rejected[wire.STATE_TOPIC])
    assert set(on_state) == PLAYER_REASONS - {'stale'}, on_state
    assert all(1 <= on_state[r] <= sent[r] for r in on_state), (on_state, sent)
    ev = evaluate(bag)
    assert ev.stages == S and not ev.truncated
    for i, name in enumerate(game.names):
        assert rel_close(ev.costs[name], traj.cost[i])
    repeated = sorted(t for t, v in states.items() if len(v) > 1)
    notes = [n for n in ev.notes if n.startswith(wire.STATE_TOPIC)]
    if repeated:   # the stale copies that reached the bag are named, stage by stage
        assert len(notes) == 1 and f'for {len(repeated)} stage(s) (t = {repeated[0]}' in notes[
            0], ev.notes
    else:
        assert notes == [], ev.notes

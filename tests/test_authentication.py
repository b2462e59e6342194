"""
Authenticated runs and process noise through the real ROS runtime.

* ``lqgame run --authenticate`` plays the same costs as an unauthenticated run, bit for bit;
* a rogue on the same domain, without the key, publishes unsigned, wrongly signed and forged
  (another key) controls, states, a hello and a ``done`` event: every one is refused with
  reason ``auth``, counted, never applied, and the run's costs are exact;
* a noisy run's recording satisfies ``x+ = A x + B u + w`` from the recording alone, equal
  seeds give equal runs and another seed another run.
"""

import json
import os
import re
import shlex
import subprocess

import numpy as np
import pytest

from runtime_helpers import (
    assert_gone, load, PAPER, played_costs, PY, read_rosbags, rel_close, TestNode,
    undocumented_keys)

from lqgame_ros.bag import open_bag
from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.launcher import Launch, child_env, run
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.auth import read_key_file, vector_mac, write_key_file
from lqgame_ros.protocol.codec import frame_id
from lqgame_ros.protocol.events import event_text, json_text
from lqgame_ros.protocol.evaluate import evaluate

pytestmark = pytest.mark.ros

H = {'p1': 3, 'p2': 8}


def _exact(stages, horizons=H):
    game = load(PAPER).with_horizons(horizons)
    return simulate(game, FiniteHorizonStrategy(game, horizons), stages)


@pytest.mark.timeout(120)
def test_authenticated_run_gives_the_costs_of_an_unauthenticated_one(tmp_path):
    plain = run(PAPER, 60, horizons=H, record=tmp_path / 'plain', timeout=90)
    signed = run(PAPER, 60, horizons=H, record=tmp_path / 'signed', authenticate=True,
                 log_dir=tmp_path / 'logs',
                 timeout=90)
    assert_gone(list(plain.nodes.values()) + list(signed.nodes.values()))
    assert plain.ok and signed.ok, (plain.errors, signed.errors)
    assert signed.costs == plain.costs and signed.plant_costs == plain.plant_costs
    key_file = tmp_path / 'logs' / 'key.hex'
    assert oct(os.stat(key_file).st_mode & 0o777) == '0o600'
    key = read_key_file(key_file)
    ev = evaluate(tmp_path / 'signed', key=key)
    assert ev.verified and ev.authenticated and ev.refused == {} and ev.stages == 60
    assert ev.costs == evaluate(tmp_path / 'plain').costs
    assert open_bag(tmp_path / 'signed').metadata['lqgame']['authenticated'] == 'true'
    # every message of the recording carries a MAC that the key confirms; the key is in none of
    # them
    _conns, msgs = read_rosbags(tmp_path / 'signed')
    for topic, _ts, m in msgs:
        if wire.is_vector_topic(topic):
            sender, rest = m.header.frame_id.split('@')
            run_id, mac = rest.split('#')
            assert mac == vector_mac(key, topic, run_id, sender, m.header.stamp.sec,
                                     list(m.position)), topic
        else:
            assert key.hex() not in m.data
            if topic != wire.GAME_TOPIC:
                assert json.loads(m.data)['mac'], topic
    assert evaluate(tmp_path / 'signed', key=bytes(32)).stages == 0  # another key confirms nothing
    assert undocumented_keys(tmp_path / 'signed') == set() and undocumented_keys(
        tmp_path / 'plain') == set()


@pytest.mark.timeout(150)
def test_messages_without_the_key_are_refused_as_auth_and_never_applied(tmp_path, monkeypatch):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from lqgame_ros.runtime.common import HELLO_QOS, STATUS_QOS, STREAM_QOS

    stages = 250  # 10 s at 25 Hz: over three participant announcement periods (3 s), time for
    # a rogue starved of CPU to reach p2; a control late by half a period (20 ms) on a loaded
    # machine is held, and the costs are those of the run as played
    key_file = tmp_path / 'run.key'
    write_key_file(key_file)
    other = bytes(range(32))   # a forger's key
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    # p2 is started once the rogue has matched the run, so the rogue is there from the first stage
    # on
    launch = Launch(PAPER, stages, horizons=H, record=bag, log_dir=logs, key_file=key_file,
                    rate_hz=25,
                    on_timeout='hold', external_players=['p2'])
    sent = {'control': 0, 'state': 0, 'state_to_p2': 0, 'json': 0}
    with launch:
        with TestNode('rogue', launch.domain_id, monkeypatch) as rogue:
            run_id = launch.run_id
            control = rogue.node.create_publisher(JointState, wire.control_topic('p1'), STREAM_QOS)
            state = rogue.node.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS)
            status = rogue.node.create_publisher(String, wire.STATUS_TOPIC, STATUS_QOS)
            hello = rogue.node.create_publisher(String, wire.HELLO_TOPIC, HELLO_QOS)
            before = []

            def p2_matched():
                return bool(before) and state.get_subscription_count() > before[0] \
                    and status.get_subscription_count() > before[1]

            def vec(t, sender, labels, values, mac):
                msg = JointState()
                msg.header.stamp.sec = t
                msg.header.frame_id = frame_id(sender, run_id, mac)
                msg.name, msg.position = labels, values
                return msg

            def attack(y):
                t = y.header.stamp.sec
                if t >= stages:
                    return
                reaches_p2 = p2_matched()
                u = [7.5]
                for mac in (None, 'ab' * 32,
                            vector_mac(other, wire.control_topic('p1'), run_id, 'p1', t + 1, u)):
                    control.publish(vec(t + 1, 'p1', ['p1.u1'], u, mac))
                    sent['control'] += 1
                x = [9.0, 9.0, 9.0]
                for mac in (None, vector_mac(other, wire.STATE_TOPIC, run_id, 'plant', t + 1, x)):
                    state.publish(vec(t + 1, 'plant', ['x1', 'x2', 'x3'], x, mac))
                    sent['state'] += 1
                    sent['state_to_p2'] += reaches_p2
                if reaches_p2 and not sent['json']:
                    # a forged end of the run, and a forged hello: unsigned and signed with another
                    # key
                    status.publish(String(data=event_text('done', run_id, wire.STATUS_TOPIC,
                                                          outcome='completed')))
                    status.publish(String(data=event_text('done', run_id, wire.STATUS_TOPIC, other,
                                                          outcome='completed')))
                    hello.publish(String(data=json_text({'player': 'p1', 'run_id': run_id,
                                                         'horizon': 1},
                                                        wire.HELLO_TOPIC, other)))
                    sent['json'] += 3

            sub = rogue.node.create_subscription(JointState, wire.OUTPUT_TOPIC, attack, STREAM_QOS)
            plant = launch.procs[wire.PLANT_NODE]
            rogue.spin_until(lambda: control.get_subscription_count() >= 2
                             and state.get_subscription_count() >= 2
                             # plant and recorder; p1 and recorder; the plant
                             and sub.get_publisher_count() >= 1,
                             60, 'the rogue never matched the run', alive=plant)
            # p2's state and status subscriptions: one more than before it started (discovery is
            # pairwise, so p2 can start its run with the plant before it has matched the rogue:
            # counted, not assumed)
            before.extend([state.get_subscription_count(), status.get_subscription_count()])
            command = shlex.split(launch.external_player_command('p2'))
            # the printed command carries the run's key file
            assert f'key_file:={key_file}' in command
            args = [PY, '-m', 'lqgame_ros.cli'] + command[command.index('lqgame') + 1:]
            with open(logs / f'{wire.player_node("p2")}.log', 'ab') as log:
                remote = rogue.popen(args, env=child_env(launch.domain_id, log_dir=logs),
                                     stdout=log,
                                     # it leaves by itself on done; stopped if it does not
                                     stderr=subprocess.STDOUT)
            rogue.spin_while_running(plant)
        res = launch.wait(timeout=60)
    assert_gone(list(res.nodes.values()) + [remote.pid])
    assert remote.returncode == 0, remote.returncode
    assert sent['control'] >= 300 and sent['state_to_p2'] >= 20 and sent['json'] == 3, \
        f'the rogue reached p2 too late in the run to test it: {sent}'
    assert res.stages == stages and not res.errors, (res.errors, res.faults, res.logs)
    assert all(f['reason'] == 'late' for f in res.faults), res.faults
    # no forged control or state was applied: the costs are those of the profile as played
    played = played_costs(load(PAPER), H, stages, res.faults)
    for name in H:
        assert rel_close(res.plant_costs[name], played[name]) and rel_close(res.costs[name],
                                                                            played[name])
    assert res.rejected['p1'].get('auth', 0) >= 1 and set(res.rejected['p1']) <= {
        'auth', 'stage', 'stale', 'early'}, \
        res.rejected
    # the players refused the unsigned and forged states, and did not leave on the forged 'done'
    for name in H:
        text = (logs / f'{wire.player_node(name)}.log').read_text()
        assert re.search(r'rejected a state message \(auth\)', text), name
        assert re.search(r'rejected a /lqgame/status message \(auth\)', text), name
        assert 'Traceback' not in text
    not_written = open_bag(bag).metadata['lqgame_rejected']
    assert json.loads(not_written[wire.control_topic('p1')]).get('auth', 0) >= 1
    assert json.loads(not_written[wire.STATE_TOPIC]).get('auth', 0) >= 1
    assert json.loads(not_written[wire.STATUS_TOPIC]).get('auth', 0) == 2
    ev = evaluate(bag, key=read_key_file(key_file))
    assert ev.stages == stages and ev.refused == {}
    assert undocumented_keys(bag) == set()  # rejected events included
    for name in H:
        assert rel_close(ev.costs[name], played[name])


@pytest.mark.timeout(150)
def test_noisy_runs_are_self_checking_and_seeded(tmp_path):
    runs = {}
    for key, seed in (('a', 7), ('b', 7), ('c', 8)):
        res = run(PAPER, 40, horizons=H, record=tmp_path / key, noise='0.05', seed=seed,
                  timeout=90)
        assert_gone(res.nodes.values())
        assert res.ok, res.errors
        runs[key] = res
    states = {}
    for key in runs:
        ev = evaluate(tmp_path / key)
        assert ev.noise and ev.stages == 40
        # x+ = Ax + Bu + w, y = Cx + Du
        assert ev.max_state_residual < 1e-12 and ev.max_output_residual < 1e-12
        assert not any(ev.deviates(n) for n in H)
        # with the noise the cost is one draw; the expected cost is the closed form, not the
        # realised one
        assert set(ev.expected_costs) == set(H) and ev.expected_costs != ev.costs
        _conns, msgs = read_rosbags(tmp_path / key)
        x = {m.header.stamp.sec: np.array(m.position) for t, _ts, m in msgs if t
             == wire.STATE_TOPIC}
        w = {m.header.stamp.sec: np.array(m.position) for t, _ts, m in msgs if t
             == wire.DISTURBANCE_TOPIC}
        assert sorted(w) == list(range(1, 41)) and all(
            m.name == ['w1', 'w2', 'w3'] for t, _ts, m in msgs if t == wire.DISTURBANCE_TOPIC
        )
        states[key] = x
        assert undocumented_keys(tmp_path / key) == set()
        noise_free = _exact(40)
        assert not np.allclose(x[40], noise_free.x[39])  # the noise moved the state
    # equal seeds, equal runs
    assert all(np.array_equal(states['a'][t], states['b'][t]) for t in states['a'])
    assert runs['a'].costs == runs['b'].costs != runs['c'].costs
    assert not np.array_equal(states['a'][20], states['c'][20])

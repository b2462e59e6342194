"""
Composed runs (``lqgame run --compose``): every node of a run in one container process.

* a composed run and a separate-process run of the same game record the same costs (evaluated from
both
  recordings), with either executor, and those costs are the core's simulation of the strategies;
* the composed recording passes every check a recorded run must (independent ``rosbags`` reader,
  controls = each player's own strategy at the recorded state), evaluates with no rejection and
  strategy deviations at rounding;
* ``--compose --authenticate``: every message signed, the recording verified by the run's key;
* the container leaves no process behind (also when the run is interrupted: the bag is finalised);
* a node refusing its parameters ends the composed run with exit 2 and one line naming the node;
  a bad container spec is one line and exit 2.
"""

import json
import time
import subprocess

import pytest

from runtime_helpers import (PAPER, PY, THREE, assert_gone, check_recorded_run, load,
                             override_node_parameter,
                             rel_close, run_cli)

from lqgame_ros.core import FiniteHorizonStrategy, simulate
from lqgame_ros.launcher import Launch, run
from lqgame_ros.protocol.auth import read_key_file
from lqgame_ros.protocol.evaluate import evaluate

pytestmark = pytest.mark.ros

H = {'p1': 3, 'p2': 8}


def _simulated(game_file, horizons, stages):
    game = load(game_file).with_horizons(horizons)
    return simulate(game, FiniteHorizonStrategy(game, horizons), stages)


def _check_evaluation(ev, stages, names):
    assert ev.stages == stages and ev.outcome == 'completed' and not ev.truncated
    assert not any(ev.rejected.values()) and ev.refused == {} and ev.faults == [], (ev.rejected,
                                                                                    ev.refused)
    for name in names:
        assert ev.strategy_deviation[name] is not None and not ev.deviates(name), (
            name, ev.strategy_deviation)


@pytest.mark.timeout(180)
@pytest.mark.parametrize('game_file,horizons,executor', [
    (PAPER, H, 'events'),
    (PAPER, H, 'single'),
    (THREE, None, 'events'),
])
def test_composed_run_records_the_costs_of_separate_processes(tmp_path, game_file, horizons,
                                                              executor):
    stages = 80
    opts = dict(horizons=horizons, executor=executor, timeout=120)
    separate = run(game_file, stages, record=tmp_path / 'separate', **opts)
    composed = run(game_file, stages, record=tmp_path / 'composed', compose=True, log_dir=tmp_path
                   / 'logs', **opts)
    assert_gone(list(separate.nodes.values()) + list(composed.nodes.values()))
    assert separate.ok and composed.ok, (separate.errors, composed.errors)
    game = load(game_file).with_horizons(horizons or {})
    # one container, one process a node
    assert len(composed.nodes) == 1 and len(separate.nodes) == game.N + 2
    assert composed.costs == separate.costs and composed.plant_costs == separate.plant_costs
    assert composed.cost_source == 'recording'
    ev_sep, ev_comp = evaluate(tmp_path / 'separate'), evaluate(tmp_path / 'composed')
    assert ev_comp.costs == ev_sep.costs
    _check_evaluation(ev_comp, stages, game.names)
    _check_evaluation(ev_sep, stages, game.names)
    truth = _simulated(game_file, dict(zip(game.names, game.horizons)), stages)
    for i, name in enumerate(game.names):
        assert rel_close(ev_comp.costs[name], truth.cost[i]), name
    check_recorded_run(tmp_path / 'composed', game, dict(zip(game.names, game.horizons)), stages)
    # each player solved its own auxiliary game once, in the container's one log
    log = (tmp_path / 'logs' / 'lqgame_container.log').read_text()
    for name in game.names:
        assert log.count(f'[lqgame_player_{name}]: {name}: horizon') == 1, log[:2000]
    spec = json.loads((tmp_path / 'logs' / 'lqgame_container.json').read_text())
    assert [n['node'] for n in spec['nodes']] == ['recorder'] + ['player'] * game.N + ['plant']


@pytest.mark.timeout(150)
def test_composed_authenticated_run(tmp_path):
    stages = 60
    plain = run(PAPER, stages, horizons=H, record=tmp_path / 'plain', compose=True, timeout=90)
    signed = run(PAPER, stages, horizons=H, record=tmp_path / 'signed', compose=True,
                 authenticate=True,
                 log_dir=tmp_path / 'logs', timeout=90)
    assert_gone(list(plain.nodes.values()) + list(signed.nodes.values()))
    assert plain.ok and signed.ok, (plain.errors, signed.errors)
    assert signed.costs == plain.costs
    key = read_key_file(tmp_path / 'logs' / 'key.hex')
    ev = evaluate(tmp_path / 'signed', key=key)
    assert ev.verified and ev.authenticated
    _check_evaluation(ev, stages, ['p1', 'p2'])
    assert ev.costs == evaluate(tmp_path / 'plain').costs
    # signed with the run's key, not another
    assert evaluate(tmp_path / 'signed', key=bytes(32)).stages == 0


@pytest.mark.timeout(120)
def test_composed_run_from_the_command_line(tmp_path):
    bag = tmp_path / 'bag'
    out = run_cli('run', PAPER, '--stages', 40, '--horizon', 'p1=3', '--horizon', 'p2=8',
                  '--compose',
                  '--record', bag, '--json', timeout=100)
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert payload['ok'] and payload['stages'] == 40 and list(payload['nodes']) == ['lqgame_plant']
    assert_gone([n['pid'] for n in payload['nodes'].values()])
    truth = _simulated(PAPER, H, 40)
    assert rel_close([payload['players'][n]['cost'] for n in ('p1', 'p2')], truth.cost)


@pytest.mark.timeout(120)
def test_interrupted_composed_run_stops_the_container_and_keeps_the_recording(tmp_path):
    bag = tmp_path / 'bag'
    # hold: a player late at 200 Hz on a loaded machine must not end the run before the signal
    launch = Launch(PAPER, 100000, horizons=H, record=bag, rate_hz=200, compose=True,
                    on_timeout='hold')
    with launch:
        assert launch.wait_for_stage(20, timeout=60) >= 20
        res = launch.interrupted_result()
    assert_gone(res.nodes.values())
    assert res.outcome == 'interrupted' and res.returncode == 130 and 20 <= res.stages < 100000
    ev = evaluate(bag, analytic=False)  # finalised by the recorder node's close() in the container
    assert not ev.truncated and 20 <= ev.stages <= res.stages


@pytest.mark.timeout(120)
@pytest.mark.parametrize('node,param,value,expected', [
    ('player', 'plant_wait_warn_s', '-1.0',
     'lqgame_container (lqgame_player_p2) exited with code 2 at start-up: plant_wait_warn_s: must '
     'be a number >= 0, '
     'got -1.0; e.g. -p plant_wait_warn_s:='),
    ('plant', 'recorder_window', '-1',
     'lqgame_container (lqgame_plant) exited with code 2 at start-up: recorder_window: must be an '
     'integer >= 0, '
     'got -1; stages the plant may run ahead of the recorder, e.g. -p recorder_window:=256'),
    ('plant', 'horizn', '3',
     "lqgame_container (lqgame_plant) exited with code 2 at start-up: horizn: lqgame_plant has no "
     "such parameter"),
])
def test_a_node_refusing_its_parameters_ends_the_composed_run(tmp_path, monkeypatch, node, param,
                                                              value, expected):
    """The strict parameter check of each node sees only its own parameters in the container."""
    override_node_parameter(monkeypatch, node, param, value)
    res = run(PAPER, 40, horizons=H, record=tmp_path / 'bag', compose=True, startup_timeout_s=300,
              timeout=80,
              log_dir=tmp_path / 'logs')
    assert_gone(res.nodes.values())
    assert res.returncode == 2 and not res.ok and res.outcome == 'failed' and res.stages == 0
    assert len(res.errors) == 1 and res.errors[0].startswith(expected), res.errors


@pytest.mark.parametrize('content,expected', [
    (None, 'spec: cannot read'),
    ('{"nodes": [', 'spec: '),
    ('{"nodes": [{"node": "plnt", "name": "x"}]}',
     "nodes[0].node: 'plnt' is no node kind; choose from plant, "
     'player, recorder'),
    ('{"nodes": [{"node": "player", "name": "a", "parameters": {}}]}',
     'nodes: a container holds exactly one plant'),
])
def test_a_bad_container_spec_is_one_line_and_exit_2(tmp_path, content, expected):
    spec = tmp_path / 'spec.json'
    if content is not None:
        spec.write_text(content)
    out = subprocess.run([PY, '-m', 'lqgame_ros.runtime.container', str(spec)],
                         capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and out.stdout == ''
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        expected) and 'Traceback' not in out.stderr, out.stderr


@pytest.mark.timeout(60)
def test_nodes_of_one_container_do_not_wait_for_each_other(monkeypatch):
    """
    At the end of a run a node waits for the readers of the state to leave.

    The nodes of its own container (``colocated``) are not counted, a node of another process is.
    """
    from rclpy.context import Context
    from sensor_msgs.msg import JointState
    import rclpy

    from lqgame_ros.launcher import allocate_domain, child_env
    from lqgame_ros.protocol import wire
    from lqgame_ros.runtime.common import STREAM_QOS, LqgameNode

    with allocate_domain() as lease:
        scope = child_env(lease.domain_id)['ROS_AUTOMATIC_DISCOVERY_RANGE']
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', scope)
        ours, other = Context(), Context()
        rclpy.init(context=ours, domain_id=lease.domain_id)
        rclpy.init(context=other, domain_id=lease.domain_id)
        try:
            names = ['lqgame_plant', 'lqgame_player_p1', 'lqgame_recorder']
            plant, p1, recorder = (LqgameNode(n, context=ours, colocated=names) for n in names)
            alone = LqgameNode('lqgame_player_p2', context=other)  # in another "process"
            for node in (p1, recorder, alone):
                node.create_subscription(JointState, wire.STATE_TOPIC, lambda msg: None,
                                         STREAM_QOS)
            deadline = time.monotonic() + 30
            while min(n.count_subscribers(wire.STATE_TOPIC) for n in (plant, recorder, alone)) < 3:
                assert (
                    time.monotonic() < deadline
                ), 'the graph never showed the three subscriptions'
                time.sleep(0.05)
            assert plant.readers_elsewhere(wire.STATE_TOPIC) == 1  # p2 only
            assert recorder.readers_elsewhere(wire.STATE_TOPIC) == 1
            # p1 and the recorder: not its container
            assert alone.readers_elsewhere(wire.STATE_TOPIC) == 2
            alone.destroy_node()
            deadline = time.monotonic() + 30
            while plant.readers_elsewhere(wire.STATE_TOPIC):
                assert time.monotonic() < deadline, 'p2 left, the plant still counts it'
                time.sleep(0.05)
            assert recorder.readers_elsewhere(wire.STATE_TOPIC) == 0
        finally:
            ours.try_shutdown()
            other.try_shutdown()

"""
Root cause first: a node that cannot start says why on /lqgame/failed; the plant names it.

Real node processes (``lqgame node ...``) on a leased domain; each test waits on the processes
ending, never on a time.
"""

import json
import subprocess
import time

import pytest
import yaml

from runtime_helpers import PAPER, PY, spawn_node, stop_processes

from lqgame_ros.launcher import allocate_domain, child_env
from lqgame_ros.protocol import wire


def _errors(log):
    with open(log, encoding='utf-8', errors='replace') as fh:
        return [line for line in fh.read().splitlines() if line.startswith('[ERROR]')]


def _paper(tmp_path, name, change=None, dump=None):
    with open(PAPER, encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    if change:
        change(data)
    path = tmp_path / name
    path.write_text(dump(data) if dump else yaml.safe_dump(data), encoding='utf-8')
    return str(path)


def _session(tmp_path, plant_params, players, recorder=None, timeout=90, wait_players=None):
    """
    Start a plant, players (name -> extra params) and a recorder; wait for them to end.

    ``wait_players``: the players whose exit codes the test needs (default all); the others
    are stopped once the plant has ended (one that never saw the plant waits on).
    """
    procs = {}
    result = tmp_path / 'result.json'
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        try:
            if recorder is not None:
                procs['recorder'] = spawn_node('recorder', recorder, env,
                                               tmp_path / 'recorder.log')
            for name, extra in players.items():
                procs[name] = spawn_node(
                    'player', ['-p', f'player:={name}', *extra], env, tmp_path / f'{name}.log'
                )
            procs['plant'] = spawn_node(
                'plant',
                ['-p', f'result_file:={result}', *plant_params],
                env,
                tmp_path / 'plant.log',
            )
            codes = {
                k: procs[k].wait(timeout=timeout) for k in ('recorder', 'plant') if k in procs
            }
            deadline = time.monotonic() + 30
            for name in players if wait_players is None else wait_players:
                try:
                    codes[name] = procs[name].wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    codes[name] = None
        finally:
            stop_processes(list(procs.values()), wait=5)
    summary = json.loads(result.read_text()) if result.exists() else None
    return codes, summary


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_player_with_another_model_refuses_and_the_plant_names_it(tmp_path):
    served = _paper(tmp_path, 'served.yaml', lambda d: d['A'][0].__setitem__(0, 0.35))
    codes, summary = _session(
        tmp_path,
        ['-p', f'game_file:={served}', '-p', 'stages:=3', '-p', 'startup_timeout_s:=300'],
        {'p1': ['-p', f'game_file:={PAPER}'], 'p2': []},
        wait_players=('p1',),
    )
    assert codes['p1'] == wire.EXIT_BAD_INPUT and codes['plant'] == wire.EXIT_ABORTED, codes
    errors = _errors(tmp_path / 'p1.log')
    assert len(errors) == 1, errors
    assert (
        "game mismatch with run " in errors[0]
        and "A[0][0]: this player's game file has 0.3, "
        "the run's game has 0.35; give this player the run's game file" in errors[0]
    ), errors
    failure = summary['startup_failure']
    assert failure['node'] == 'lqgame_player_p1' and failure['player'] == 'p1'
    assert failure['reason'] == 'mismatch' and 'A[0][0]' in failure['detail']
    assert failure['run_id'] == summary['run_id'] and summary['outcome'] == 'aborted'
    assert (
        summary['faults'][0]['reason'] == 'startup' and summary['faults'][0]['cause'] == 'mismatch'
    )
    plant = [e for e in _errors(tmp_path / 'plant.log') if 'cannot start' in e]
    assert plant and 'lqgame_player_p1 (p1) cannot start: game mismatch' in plant[0], plant


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_an_equal_game_written_differently_plays(tmp_path):
    def dump(data):
        data['players'][0]['reference'] = [1.0, 1.0]
        data['players'][0]['discount'] = 0.90
        return '# the same model, keys sorted\n' + yaml.safe_dump(data, sort_keys=True)

    mine = _paper(tmp_path, 'mine.yaml', dump=dump)
    codes, summary = _session(
        tmp_path,
        ['-p', f'game_file:={PAPER}', '-p', 'stages:=3'],
        {'p1': ['-p', f'game_file:={mine}'], 'p2': []},
    )
    assert codes == {'plant': 0, 'p1': 0, 'p2': 0}, codes
    assert summary['outcome'] == 'completed' and summary['stages'] == 3


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_recorder_that_cannot_start_is_named_by_the_plant(tmp_path):
    out = tmp_path / 'runs' / 'x'
    out.mkdir(parents=True)
    (out / 'keep').write_text('not empty')
    codes, summary = _session(
        tmp_path,
        [
            '-p',
            f'game_file:={PAPER}',
            '-p',
            'stages:=3',
            '-p',
            'wait_for_recorder:=true',
            '-p',
            'startup_timeout_s:=300',
        ],
        {'p1': [], 'p2': []},
        recorder=['-p', f'output:={out}'],
        wait_players=(),
    )
    assert codes['recorder'] == wire.EXIT_BAD_INPUT and codes['plant'] == wire.EXIT_ABORTED, codes
    failure = summary['startup_failure']
    assert failure['node'] == wire.RECORDER_NODE and failure['role'] == 'recorder'
    assert failure['reason'] == 'parameter' and failure['detail'].startswith('output: ')
    assert failure['line'].startswith('lqgame_recorder (recorder) cannot start: output: ')
    plant = [e for e in _errors(tmp_path / 'plant.log') if 'cannot start' in e]
    assert plant and 'lqgame_recorder (recorder) cannot start: output:' in plant[0]
    assert not any('hello from' in e for e in _errors(tmp_path / 'plant.log'))


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_hello_with_another_horizon_than_requested_is_refused(tmp_path):
    codes, summary = _session(
        tmp_path,
        [
            '-p',
            f'game_file:={PAPER}',
            '-p',
            'stages:=3',
            '-p',
            'horizons:=p2=8',
            '-p',
            'startup_timeout_s:=300',
        ],
        {'p1': [], 'p2': ['-p', 'horizon:=7']},
        wait_players=(),
    )
    assert codes['plant'] == wire.EXIT_ABORTED, codes
    failure = summary['startup_failure']
    assert failure['player'] == 'p2' and failure['reason'] == 'horizon'
    assert failure['detail'] == (
        'p2 announced horizon 7, the run asked for 8; start it with ' '-p horizon:=8'
    )
    assert summary['players']['p2']['rejected'] == {'horizon': 1}


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_player_cut_off_from_its_plant_leaves_on_its_own(tmp_path):
    import signal

    procs = {}
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=tmp_path)
        try:
            for name in ('p1', 'p2'):
                procs[name] = spawn_node(
                    'player',
                    ['-p', f'player:={name}', '-p', 'plant_lost_s:=2'],
                    env,
                    tmp_path / f'{name}.log',
                )
            procs['plant'] = spawn_node(
                'plant',
                [
                    '-p',
                    f'game_file:={PAPER}',
                    '-p',
                    'stages:=100000',
                    '-p',
                    'rate_hz:=50',
                    '-p',
                    'on_timeout:=hold',
                ],
                env,
                tmp_path / 'plant.log',
            )
            log = tmp_path / 'plant.log'
            while 'starting' not in log.read_text(errors='replace'):
                assert procs['plant'].poll() is None, log.read_text()
                time.sleep(0.1)  # polling the log: the condition is the plant's 'starting' line
            procs['plant'].send_signal(
                signal.SIGSTOP
            )  # silent from now on, as if the link were cut
            codes = {name: procs[name].wait(timeout=60) for name in ('p1', 'p2')}
        finally:
            if 'plant' in procs and procs['plant'].poll() is None:
                procs['plant'].send_signal(signal.SIGCONT)
            stop_processes(list(procs.values()), wait=5)
    assert codes == {'p1': wire.EXIT_LOST, 'p2': wire.EXIT_LOST}, codes
    errors = _errors(tmp_path / 'p1.log')
    assert len(errors) == 1 and 'lost the plant of run ' in errors[0], errors
    assert 'limit 2 s' in errors[0] and f'leaving with exit {wire.EXIT_LOST}' in errors[0]


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_belief_of_another_shape_is_refused_and_named(tmp_path):
    def three_players(data):
        import copy
        data['players'].append(dict(copy.deepcopy(data['players'][1]), name='p3'))
        for pl in data['players']:
            pl['R'] = {name: [[0.5]] for name in ('p1', 'p2', 'p3')}

    belief = _paper(tmp_path, 'belief.yaml', three_players)
    codes, summary = _session(
        tmp_path,
        ['-p', f'game_file:={PAPER}', '-p', 'stages:=3', '-p', 'startup_timeout_s:=300'],
        {'p1': [], 'p2': ['-p', f'belief_file:={belief}']},
        wait_players=('p2',),
    )
    assert codes['p2'] == wire.EXIT_BAD_INPUT and codes['plant'] == wire.EXIT_ABORTED, codes
    errors = _errors(tmp_path / 'p2.log')
    assert len(errors) == 1 and ']: belief_file: belief[p2].players: ' in errors[0], errors
    failure = summary['startup_failure']
    assert failure['player'] == 'p2' and failure['reason'] == 'belief'


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_strangers_subscription_does_not_make_up_a_players_control_subscribers(
    tmp_path, monkeypatch
):
    """A player says hello only once the plant named in ``waiting`` subscribes its controls."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from runtime_helpers import TestNode
    from lqgame_ros.gamefile import dumps_game, load_game
    from lqgame_ros.protocol.events import event_text, game_digest
    from lqgame_ros.runtime.common import HELLO_QOS, LATCHED_QOS, STATUS_QOS, STREAM_QOS

    text = dumps_game(load_game(PAPER))
    hellos = []
    with allocate_domain() as lease:
        with TestNode('rogue', lease.domain_id, monkeypatch, wait=0) as fake:
            node = fake.node
            game_pub = node.create_publisher(String, wire.GAME_TOPIC, LATCHED_QOS)
            status_pub = node.create_publisher(String, wire.STATUS_TOPIC, STATUS_QOS)
            state_pub = node.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS)
            node.create_subscription(String, wire.HELLO_TOPIC, hellos.append, HELLO_QOS)
            rogue_sub = node.create_subscription(
                JointState, wire.control_topic('p1'), lambda _m: None, STREAM_QOS
            )
            game_pub.publish(String(data=text))
            waiting = event_text(
                'waiting', 'rtest', wire.STATUS_TOPIC, players=['p1', 'p2'], stages=3,
                control_subscribers=1, recorder=False, game_sha256=game_digest(text),
                authenticated=False, noise=False, node=wire.PLANT_NODE,
            )
            status_pub.publish(String(data=waiting))
            env = child_env(lease.domain_id, log_dir=tmp_path)
            player = fake.popen(
                [PY, '-m', 'lqgame_ros.cli', 'node', 'player', '--ros-args', '-p', 'player:=p1',
                 '-p', 'run_id:=rtest'], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            fake.spin_until(
                lambda: rogue_sub.get_publisher_count() >= 1
                and state_pub.get_subscription_count() >= 1,
                60, 'the player never matched', alive=player,
            )
            # the player has everything but the plant's subscription: no hello for 2 s
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                fake.executor.spin_once(timeout_sec=0.05)
            assert not hellos, [h.data for h in hellos]
            plant = Node(wire.PLANT_NODE, context=fake.ctx)  # the plant the waiting event names
            plant.create_subscription(
                JointState, wire.control_topic('p1'), lambda _m: None, STREAM_QOS
            )
            fake.executor.add_node(plant)
            fake.spin_until(lambda: hellos, 60, 'no hello once the plant subscribed', alive=player)
            assert json.loads(hellos[0].data)['player'] == 'p1'
            fake.executor.remove_node(plant)
            plant.destroy_node()

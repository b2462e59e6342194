"""The recording: rosbag2 layout readable by ``rosbags``, self-contained, robust to signals."""

import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from runtime_helpers import (
    assert_gone, by_stage, cli_main, PAPER, PY, read_rosbags, run_cli, spawn_node,
    stop_processes, takes_ctrl_c, wait_until)

from lqgame_ros.bag import BagWriter, open_bag
from lqgame_ros.protocol import wire
from lqgame_ros.protocol.events import game_digest
from lqgame_ros.protocol.evaluate import evaluate
from lqgame_ros.launcher import Launch, run

H = {'p1': 3, 'p2': 8}
S = 40


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    bag = tmp_path_factory.mktemp('rec') / 'paper'
    res = run(PAPER, S, horizons=H, record=bag, timeout=120)
    assert_gone(res.nodes.values())
    assert res.ok, (res.errors, res.faults)
    return res


@pytest.mark.ros
@pytest.mark.timeout(60)
@pytest.mark.parametrize('bare', [False, True], ids=['directory', 'bare-mcap'])
def test_rosbags_reads_the_recording(recorded, tmp_path, bare):
    path = Path(recorded.record)
    if bare:  # the .mcap alone, without metadata.yaml
        mcap = next(path.glob('*.mcap'))
        path = tmp_path / 'alone.mcap'
        shutil.copy(mcap, path)
    conns, msgs = read_rosbags(path)
    assert conns['/lqgame/state'][0] == 'sensor_msgs/msg/JointState'
    assert conns['/lqgame/game'][0] == 'std_msgs/msg/String'
    assert conns['/lqgame/status'][0] == 'std_msgs/msg/String'
    for topic, (msgtype, qos) in conns.items():
        assert qos, f'{topic}: no offered_qos_profiles'
        want = wire.qos_for_topic(topic)
        assert qos[0].depth == want['depth']
        assert qos[0].reliability.name == 'RELIABLE'
        assert qos[0].durability.name == want['durability'].upper()
    for topic in ('/lqgame/state', '/lqgame/output', '/lqgame/control/p1', '/lqgame/control/p2'):
        table = by_stage(msgs, topic)
        assert sorted(table) == list(range(1, S + 1)) and all(len(v) == 1
                                                              for v in table.values()), topic
    times = [ts for _t, ts, _m in msgs]
    assert times == sorted(times)


@pytest.mark.ros
def test_mcap_schemas_and_metadata(recorded):
    from mcap.reader import make_reader
    mcap = next(Path(recorded.record).glob('*.mcap'))
    with open(mcap, 'rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == 'ros2'
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {'sensor_msgs/msg/JointState', 'std_msgs/msg/String'}
        assert all(s.encoding == 'ros2msg' for s in schemas.values())
        assert b'MSG: std_msgs/Header' in schemas['sensor_msgs/msg/JointState'].data
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr' and 'offered_qos_profiles' in ch.metadata
        meta = {m.name: m for m in reader.iter_metadata()}
    lq = meta['lqgame'].metadata
    assert json.loads(lq['horizons']) == H and lq['run_id'] == recorded.run_id and lq[
        'stages'] == str(S)
    assert 'players:' in lq['game'] and meta['lqgame_result'].metadata['outcome'] == 'completed'
    info = yaml.safe_load((Path(recorded.record)
                           / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap'
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts['/lqgame/state'] == S and counts['/lqgame/control/p1'] == S
    assert counts['/lqgame/hello'] >= 2 and lq['authenticated'] == 'false'


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_evaluate_needs_nothing_but_the_bag(recorded, tmp_path):
    """Copy the bag elsewhere, evaluate it there (no game file around): same numbers as the run."""
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    copy = shutil.copytree(recorded.record, elsewhere / 'copy')
    env = dict(os.environ)
    proc = run_cli('evaluate', 'copy', '--json', cwd=elsewhere, env=env)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['stages'] == S and out['truncated'] is False and out['outcome'] == 'completed'
    assert out['horizons'] == H
    for name in ('p1', 'p2'):
        assert out['players'][name]['cost'] == recorded.costs[name]
    mcap = next(Path(copy).glob('*.mcap'))
    bare = evaluate(mcap)
    assert bare.costs == recorded.costs


@pytest.mark.timeout(60)
def test_bad_bags_are_refused_in_one_line(tmp_path, capsys):
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    text = tmp_path / 'text.mcap'
    text.write_text('not a recording\n')
    emptydir = tmp_path / 'emptydir'
    emptydir.mkdir()
    nogame = tmp_path / 'nogame'
    with BagWriter(nogame) as w:
        w.add_topic('/lqgame/state', 'sensor_msgs/msg/JointState')
    for path, words in [(tmp_path / 'missing', 'no such file'), (empty, 'empty'),
                        (text, 'not an MCAP'),
                        (emptydir, 'no .mcap'), (nogame, 'no game')]:
        code, out, err = cli_main(capsys, 'evaluate', path)
        assert code == 2 and out == '', (path, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and words in lines[0] and 'Traceback' not in err, err


def _ros_pids(log_dir):
    """
    Pids of the nodes of a run, from their ROS log file names (<executable>_<pid>_<stamp>.log).

    The executable is the interpreter's name: ``python`` or ``python3`` depending on how
    pytest was started (``python -m pytest`` or the venv's ``pytest`` script).
    """
    return sorted({int(p.name.split('_')[-2]) for p in Path(log_dir).glob('python*_*_*.log')})


def _flushed_messages(bag):
    """Tell whether the recorder has flushed a chunk with messages (metadata.yaml counts them)."""
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())
        return info['rosbag2_bagfile_information']['message_count'] > 10
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return False


@pytest.mark.ros
@pytest.mark.timeout(90)
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT], ids=['SIGTERM', 'SIGINT'])
def test_signal_to_the_launcher_stops_everything_and_finalises_the_bag(tmp_path, sig):
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    proc = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'run', str(PAPER), '--stages', '100000',
                             '--rate', '100',
                             '--on-timeout', 'hold', '--record', str(bag), '--log-dir', str(logs)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=takes_ctrl_c)
    pids = []
    try:
        assert wait_until(lambda: _flushed_messages(bag), 30, 0.1), 'the run did not start'
        pids = _ros_pids(logs)
        assert len(pids) == 4
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert_gone(pids)
    reader = open_bag(bag)
    assert not reader.truncated  # the recorder finalised the file on SIGTERM
    conns, msgs = read_rosbags(bag)
    states = by_stage(msgs, '/lqgame/state')
    assert states and all(len(v) == 1 for v in states.values())
    ev = evaluate(bag)
    assert ev.stages >= 1 and not ev.truncated


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_recorder_killed_leaves_a_readable_truncated_bag(tmp_path):
    bag = tmp_path / 'bag'
    launch = Launch(PAPER, 100000, horizons=H, record=bag, rate_hz=100, on_timeout='hold')
    with launch:
        # > 1 s: the recorder has flushed a chunk
        assert launch.wait_for_stage(150, timeout=60) >= 150
        os.kill(launch.nodes['lqgame_recorder'], signal.SIGKILL)
        res = launch.wait(timeout=60)
    assert_gone(res.nodes.values())
    assert not res.ok and any('lqgame_recorder' in e for e in res.errors)
    ev = evaluate(bag)
    assert ev.truncated and ev.stages >= 1
    assert any('truncated' in n for n in ev.notes)
    conns, msgs = read_rosbags(bag)  # metadata.yaml counts exactly the flushed messages
    assert by_stage(msgs, '/lqgame/state')


# --------------------------------------------------------------------------- one run per recording

def _spawn(module, name, params, env, log_dir):
    return spawn_node(module, params, env, log_dir / f'{name}.log', name=name)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize('b_names', ['p', 'b'], ids=['B-players-p1-p3', 'B-players-b1-b3'])
def test_recorder_records_only_its_run_although_another_plant_came_first(tmp_path, b_names):
    """
    The recorder records only its run A, although plant B came first.

    Plant B (three players, run rB) is up and its latched game has reached the recorder before
    plant A (the paper example, run rA, the recorder's run) starts. The recording holds A's game
    only (also in its metadata, and only A's players' control topics), A's status events only, and
    plays back exactly; B's game and events are counted as not recorded ('run').

    The recorder used to take the first game it received: B's, whose players never publish, so it
    never became ready and run A could not start (its handshake timed out after 60 s).
    """
    from lqgame_ros.core import FiniteHorizonStrategy, simulate
    from lqgame_ros.gamefile import load_game
    from lqgame_ros.launcher import allocate_domain, child_env

    from runtime_helpers import THREE, check_recorded_run

    logs = tmp_path / 'logs'
    logs.mkdir()
    bag = tmp_path / 'bag'
    # B's players are p1..p3, or b1..b3. Plant B subscribes to its players' control topics: with
    # p1..p3 to A's players' too, and A's p1 took it for the recorder (its hello waited for 2
    # subscribers only): the recorder missed p1's first 9 controls, once in 4 tries. The players
    # now also wait until their run's recorder is ready and its subscription is known to them.
    game_b = tmp_path / 'b.yaml'
    game_b.write_text(re.sub(r'\bp([123])\b', b_names + r'\1', THREE.read_text()))
    procs = []
    with allocate_domain() as lease:
        env = child_env(lease.domain_id, log_dir=logs)
        try:
            plant_b = _spawn('lqgame_ros.runtime.plant', 'plant_b',
                             {'game_file': game_b, 'stages': 5, 'run_id': 'rB',
                              'startup_timeout_s': '120.0',
                              'result_file': tmp_path / 'b.json'}, env, logs)
            procs.append(plant_b)
            recorder = _spawn('lqgame_ros.runtime.recorder', 'recorder',
                              {'output': bag, 'run_id': 'rA'}, env, logs)
            procs.append(recorder)
            deadline = time.monotonic() + 60
            while 'a game received' not in (logs / 'recorder.log').read_text():
                assert recorder.poll() is None and time.monotonic() < deadline, (
                    logs / 'recorder.log').read_text()
                time.sleep(0.1)
            plant_a = _spawn('lqgame_ros.runtime.plant', 'plant_a',
                             {'game_file': PAPER, 'stages': S, 'run_id': 'rA',
                              'wait_for_recorder': 'true',
                              'result_file': tmp_path / 'a.json'}, env, logs)
            procs.append(plant_a)
            for name, T in H.items():
                procs.append(_spawn('lqgame_ros.runtime.player', f'a_{name}',
                                    {'player': name, 'horizon': T, 'run_id': 'rA',
                                     'game_file': PAPER}, env, logs))
            assert plant_a.wait(timeout=90) == 0, (logs / 'plant_a.log').read_text()[-3000:]
            for proc, name in zip(procs[1:], ['recorder', 'plant_a', 'a_p1', 'a_p2']):
                assert proc.wait(timeout=30) == 0, (name,
                                                    (logs / f'{name}.log').read_text()[-3000:])
            assert plant_b.poll() is None, 'plant B ended: it took part in run A'
        finally:
            stop_processes(procs)
    assert_gone([p.pid for p in procs])

    game = load_game(PAPER).with_horizons(H)
    conns, msgs = read_rosbags(bag)  # the independent reader
    assert list(load_game(game_b).names) == [f'{b_names}{k}' for k in (1, 2, 3)]
    assert set(conns) == {wire.GAME_TOPIC, wire.STATUS_TOPIC, wire.HELLO_TOPIC, wire.STATE_TOPIC,
                          wire.OUTPUT_TOPIC,
                          wire.control_topic('p1'), wire.control_topic('p2')}, sorted(conns)
    games = [m.data for topic, _ts, m in msgs if topic == wire.GAME_TOPIC]
    events = [json.loads(m.data) for topic, _ts, m in msgs if topic == wire.STATUS_TOPIC]
    waiting = [e for e in events if e['event'] == 'waiting']
    assert {e['run_id'] for e in events} == {'rA'} and len(waiting) == 1, events
    assert len(games) == 1 and game_digest(games[0]) == waiting[0]['game_sha256']
    assert load_game(game_b).name not in games[0] and game.name in games[0]
    check_recorded_run(bag, game, H, S)
    reader = open_bag(bag)
    assert reader.metadata['lqgame']['game'] == games[0] and reader.metadata['lqgame'][
        'run_id'] == 'rA'
    rejected = {topic: json.loads(v) for topic, v in reader.metadata['lqgame_rejected'].items()}
    assert rejected[wire.GAME_TOPIC] == {'run': 1}, rejected
    assert rejected[wire.STATUS_TOPIC].get('run', 0) >= 1 and set(rejected) == {wire.GAME_TOPIC,
                                                                                wire.STATUS_TOPIC}
    assert 'not recording a message on /lqgame/game (run)' in (logs / 'recorder.log').read_text()
    traj = simulate(game, FiniteHorizonStrategy(game, H), S)
    ev = evaluate(bag)
    assert ev.stages == S and ev.run_id == 'rA'
    for i, name in enumerate(game.names):
        assert abs(ev.costs[name] - traj.cost[i]) <= 1e-9 * max(1.0, abs(traj.cost[i]))

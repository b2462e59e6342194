"""
The live view with real ROS processes and a real Foxglove client (@foxglove/ws-protocol).

A client speaking the SDK's subprotocol (``foxglove.sdk.v1``) connects to ``lqgame run
--foxglove``, ``lqgame watch`` and ``lqgame replay --foxglove`` and decodes what it receives with
Foxglove's own CDR reader (@foxglove/rosmsg2-serialization, from the advertised ros2msg schema);
what it decodes is compared with the recording as the independent ``rosbags`` library reads it,
and Foxglove's MCAP reader (@mcap/core) reads the recording itself.
"""

import base64
import json
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from runtime_helpers import PAPER, PY, read_rosbags, rel_close, ROOT, stop_processes
from js_tools import node_command

from lqgame_ros.bag import open_bag
from lqgame_ros.protocol import wire

pytestmark = pytest.mark.ros

PARAMS = ROOT / 'config' / 'paper_example.params.yaml'
LAYOUT = ROOT / 'config' / 'lqgame_live.foxglove.json'
STAGES = 200
WAIT_S = 600  # a bound on waits for conditions (runs are slow on a loaded machine)
COST = '/lqgame/live/cost'
# a run with a client starts once the client has subscribed: a node client on a loaded machine
# can take longer than the default 10 s to start and connect
FOR_THE_CLIENT = ('--foxglove-wait', WAIT_S - 60, '--startup-timeout', WAIT_S)
EVENTS = '/lqgame/live/events'


def free_port():
    sock = socket.socket()
    sock.bind(('127.0.0.1', 0))
    port = sock.getsockname()[1]
    sock.close()
    return port


def lqgame(*args):
    return [PY, '-m', 'lqgame_ros.cli', *map(str, args)]


class Client:
    """The Node client (tests/js/client.js) of ws://127.0.0.1:PORT; its lines, parsed."""

    def __init__(self, port, out, *args):
        self.path = Path(out)
        self.proc = subprocess.Popen(
            node_command('client.js', f'ws://127.0.0.1:{port}', '--retry-s', WAIT_S, *args),
            stdout=open(self.path, 'w'),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def lines(self):
        text = self.path.read_text()
        return [json.loads(line) for line in text.splitlines(keepends=True) if line.endswith('\n')]

    def wait_for(self, kind):
        """Block until the client printed a line of ``kind`` (or exited); return the lines."""
        end = time.monotonic() + WAIT_S
        while time.monotonic() < end:
            lines = self.lines()
            if any(x['kind'] == kind for x in lines) or self.proc.poll() is not None:
                return self.lines()
            time.sleep(0.05)
        raise AssertionError(f'the client printed no {kind!r} line in {WAIT_S} s')

    def finish(self):
        """Wait until the server closed the connection (the client exits); return the lines."""
        self.proc.wait(timeout=WAIT_S)
        return self.lines()


def messages(lines, topic):
    return [x for x in lines if x['kind'] == 'message' and x['topic'] == topic]


def recorded(path):
    """``{topic: [raw CDR bytes]}`` of a recording, in order (lqgame_ros's reader)."""
    out = {}
    for msg in open_bag(path).messages():
        out.setdefault(msg.topic, []).append(bytes(msg.data))
    return out


def evaluate(path):
    res = subprocess.run(
        lqgame('evaluate', path, '--json'), capture_output=True, text=True, timeout=WAIT_S
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def final_costs(lines):
    last = messages(lines, COST)[-1]['message']
    return last['stage'], {n: p['cost'] for n, p in last['players'].items()}


# --------------------------------------------------------------------------- lqgame run --foxglove


@pytest.fixture(scope='module')
def served_run(tmp_path_factory):
    """
    Return ``(recording, client lines, run JSON)`` of a run served to a client.

    ``lqgame run config/paper_example.yaml --stages 200 --rate 20 --foxglove
    127.0.0.1:PORT`` with a client connected from the start.
    """
    tmp = tmp_path_factory.mktemp('served')
    port = free_port()
    client = Client(port, tmp / 'client.jsonl')
    run = None
    try:
        run = subprocess.run(
            lqgame(
                'run',
                PAPER,
                '--stages',
                STAGES,
                '--rate',
                20,
                # a player late by half a period on a loaded machine is held, not the run's end
                '--on-timeout',
                'hold',
                '--foxglove',
                f'127.0.0.1:{port}',
                *FOR_THE_CLIENT,
                '--record',
                tmp / 'rec',
                '--json',
            ),
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert run.returncode == 0, run.stderr
        lines = client.finish()
    finally:
        stop_processes([client.proc])
    return tmp / 'rec', lines, json.loads(run.stdout), run.stderr


def test_a_client_receives_every_stage_of_a_paced_run(served_run):
    rec, lines, result, _ = served_run
    assert result['outcome'] in ('completed', 'completed_with_faults'), result['errors']
    assert result['stages'] == STAGES and result['nodes'].keys() >= {'lqgame_watch'}
    _conns, bag = read_rosbags(rec)
    for topic in (wire.STATE_TOPIC, '/lqgame/control/p1', '/lqgame/control/p2', wire.OUTPUT_TOPIC):
        got = messages(lines, topic)
        want = [m for t, _ts, m in bag if t == topic]
        stages = [x['message']['header']['stamp']['sec'] for x in got]
        assert stages == list(range(1, STAGES + 1)), topic  # every stage, once, in order
        assert len(want) == STAGES
        for x, m in zip(got, want):  # Foxglove's decoding of what was served = the recording's
            assert x['message']['header']['frame_id'] == m.header.frame_id
            assert x['message']['name'] == list(m.name)
            assert x['message']['position'] == list(m.position)
    raw = recorded(rec)

    served = [base64.b64decode(x['data']) for x in messages(lines, wire.STATE_TOPIC)]
    assert served == raw[wire.STATE_TOPIC]  # the bytes that arrived, not re-encoded


def test_the_cost_channel_ends_at_the_costs_lqgame_evaluate_reads(served_run):
    rec, lines, result, _ = served_run
    ev = evaluate(rec)
    stage, costs = final_costs(lines)
    assert stage == STAGES == ev['stages']
    for name, p in ev['players'].items():
        assert rel_close(costs[name], p['cost'], 1e-12), name
    # noise-free, every player played as announced: the closed loop is the run itself (unless a
    # player was late on a loaded machine and held: then the run left the closed loop there)
    last = messages(lines, COST)[-1]['message']['players']
    if not result['faults']:
        assert all(rel_close(p['reference_cost'], p['cost'], 1e-9) for p in last.values())
    assert [x['message']['stage'] for x in messages(lines, COST)] == list(range(1, STAGES + 1))
    kinds = [x['message']['event'] for x in messages(lines, EVENTS)]
    assert 'start' in kinds and kinds[-1] == 'done'


def test_message_times_are_stage_times_at_the_runs_rate(served_run):
    _, lines, _, _ = served_run
    times = [int(x['log_time']) for x in messages(lines, wire.STATE_TOPIC)]
    assert np.allclose(np.diff(times), 1e9 / 20, rtol=0, atol=1)  # (t - 1) / rate after stage 1


def _field(schema_text, field):
    """Return the type of ``field`` in the first message of a ros2msg definition, or None."""
    for line in schema_text.split('\n=====')[0].splitlines():
        parts = line.split('#')[0].split()
        if len(parts) >= 2 and parts[1] == field:
            return parts[0]
    return None


def _resolve(value, path):
    """``value`` at a Foxglove message path such as ``.players.p1.cost`` or ``.position[0]``."""
    import re

    for name, index in re.findall(r'\.(\w+)(?:\[(\d+)\])?', path):
        value = value[name]
        if index:
            value = value[int(index)]
    return value


def test_the_shipped_layout_names_only_advertised_channels_and_fields(served_run):
    _, lines, _, _ = served_run
    channels = {c['topic']: c for x in lines if x['kind'] == 'advertise' for c in x['channels']}
    layout = json.loads(LAYOUT.read_text())
    checked = 0
    for panel, cfg in layout['configById'].items():
        refs = [p['value'] for p in cfg.get('paths', ())] + [
            cfg[k] for k in ('topicPath', 'topicToRender') if cfg.get(k)
        ]
        for ref in refs:
            topic = max(
                (t for t in channels if ref == t or ref.startswith(t + '.')), key=len, default=None
            )
            assert topic is not None, f'{panel}: {ref} is no advertised channel'
            path = ref[len(topic):]
            ch = channels[topic]
            if path:
                first = path[1:].split('.')[0].split('[')[0]
                if ch['schemaEncoding'] == 'ros2msg':
                    assert _field(ch['schema'], first) is not None, f'{panel}: {ref}'
                else:
                    assert first in json.loads(ch['schema'])['properties'], f'{panel}: {ref}'
                value = _resolve(messages(lines, topic)[-1]['message'], path)
                assert isinstance(value, (int, float)), f'{panel}: {ref} is no number'
            if panel.startswith('RosOut'):
                assert ch['schemaName'] == 'foxglove.Log'
            checked += 1
    assert checked >= 10


def test_foxglove_reads_the_projects_recording(served_run):
    """Foxglove's @mcap/core and CDR reader decode the recording as lqgame_ros reads it."""
    rec, _, _, _ = served_run
    mcap = next(Path(rec).glob('*.mcap'))
    res = subprocess.run(
        node_command('read_mcap.js', mcap), capture_output=True, text=True, timeout=WAIT_S
    )
    assert res.returncode == 0, res.stderr
    theirs = [json.loads(line) for line in res.stdout.splitlines()]
    ours = list(open_bag(rec).messages())
    assert [m['topic'] for m in theirs] == [m.topic for m in ours]
    vectors = 0
    for fox, msg in zip(theirs, ours):
        assert int(fox['log_time']) == msg.log_time_ns
        if wire.is_vector_topic(msg.topic):
            vec = wire.decode_vector(bytes(msg.data))
            assert fox['schema'] == wire.JOINT_STATE
            assert fox['message']['header']['stamp'] == {'sec': vec.stage, 'nanosec': vec.nanosec}
            assert fox['message']['header']['frame_id'] == vec.frame
            assert fox['message']['name'] == vec.names
            assert fox['message']['position'] == list(vec.position)
            vectors += 1
        else:
            assert fox['message']['data'] == wire.decode_string(bytes(msg.data))
    assert vectors == 4 * STAGES


# ----------------------------------------------------------------------- lqgame replay --foxglove


def test_replay_serves_every_recorded_message_once(served_run, tmp_path):
    rec = served_run[0]
    port = free_port()
    client = Client(port, tmp_path / 'client.jsonl')
    try:
        res = subprocess.run(
            lqgame('replay', rec, '--rate', 0, '--foxglove', f'127.0.0.1:{port}', '--json'),
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert res.returncode == 0, res.stderr
        lines = client.finish()
    finally:
        stop_processes([client.proc])

    raw = recorded(rec)
    for topic, data in raw.items():
        assert [base64.b64decode(x['data']) for x in messages(lines, topic)] == data, topic
    assert json.loads(res.stdout)['messages'] == sum(map(len, raw.values()))
    ev = evaluate(rec)
    stage, costs = final_costs(lines)
    assert stage == ev['stages'] and all(
        rel_close(costs[n], p['cost'], 1e-12) for n, p in ev['players'].items()
    )


def test_replay_on_a_port_in_use_exits_2(served_run):
    sock = socket.socket()
    sock.bind(('127.0.0.1', 0))
    sock.listen()
    try:
        res = subprocess.run(
            lqgame('replay', served_run[0], '--foxglove', sock.getsockname()[1]),
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
    finally:
        sock.close()
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert 'in use' in res.stderr and 'Traceback' not in res.stderr


# --------------------------------------------------------------------------- lqgame watch


def test_watch_serves_nodes_started_by_hand(tmp_path):
    """
    ``lqgame watch`` on a domain where the recorder.

    The players and the plant were started by hand (the plant told to wait for the watcher, as it
    waits for the recorder).
    """
    from lqgame_ros.launcher import isolated_domain

    port, stages = free_port(), 40
    procs = []
    with isolated_domain():
        try:
            watch = subprocess.Popen(
                lqgame('watch', '--client-wait', WAIT_S, '--foxglove', f'127.0.0.1:{port}'),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            procs.append(watch)
            client = Client(port, tmp_path / 'client.jsonl')
            procs.append(client.proc)
            ros = ['--ros-args', '--params-file', PARAMS]
            procs.append(
                subprocess.Popen(
                    lqgame('node', 'recorder', *ros, '-p', f'output:={tmp_path / "rec"}'),
                    start_new_session=True,
                )
            )
            for p in ('p1', 'p2'):
                procs.append(
                    subprocess.Popen(
                        lqgame('node', 'player', *ros, '-p', f'player:={p}'),
                        start_new_session=True,
                    )
                )
            plant = subprocess.Popen(
                lqgame(
                    'node',
                    'plant',
                    *ros,
                    '-p',
                    f'stages:={stages}',
                    '-p',
                    'wait_for_readers:=lqgame_watch',
                ),
                start_new_session=True,
            )
            procs.append(plant)
            assert plant.wait(timeout=WAIT_S) == 0
            out, err = watch.communicate(timeout=WAIT_S)
            assert watch.returncode == 0, err
            lines = client.finish()
        finally:
            stop_processes(procs)
    for topic in (wire.STATE_TOPIC, '/lqgame/control/p1', '/lqgame/control/p2'):
        stages_seen = [x['message']['header']['stamp']['sec'] for x in messages(lines, topic)]
        assert stages_seen == list(range(1, stages + 1)), topic
    raw = recorded(tmp_path / 'rec')

    assert [base64.b64decode(x['data']) for x in messages(lines, wire.STATE_TOPIC)] == raw[
        wire.STATE_TOPIC
    ]
    ev = evaluate(tmp_path / 'rec')
    stage, costs = final_costs(lines)
    assert stage == stages and all(
        rel_close(costs[n], p['cost'], 1e-12) for n, p in ev['players'].items()
    )
    assert ev['horizons'] == {'p1': 3, 'p2': 8}


def _hand_started_run(tmp_path, name, stages):
    """Start a recorder, the players and a plant that waits for the watcher; return the plant."""
    ros = ['--ros-args', '--params-file', PARAMS]
    procs = [subprocess.Popen(lqgame('node', 'recorder', *ros, '-p', f'output:={tmp_path / name}'),
                              start_new_session=True)]
    for p in ('p1', 'p2'):
        procs.append(subprocess.Popen(lqgame('node', 'player', *ros, '-p', f'player:={p}'),
                                      start_new_session=True))
    procs.append(subprocess.Popen(lqgame('node', 'plant', *ros, '-p', f'stages:={stages}',
                                         '-p', 'wait_for_readers:=lqgame_watch'),
                                  start_new_session=True))
    return procs


_PUBLISH_AND_LEAVE = """
import sys, time
import rclpy
from rclpy.duration import Duration
from sensor_msgs.msg import JointState
from lqgame_ros.runtime.common import STREAM_QOS
rclpy.init()
node = rclpy.create_node('writer')
pub = node.create_publisher(JointState, '/lqgame/control/p1', STREAM_QOS)
while pub.get_subscription_count() == 0:
    time.sleep(0.01)
for k in range(int(sys.argv[1])):
    pub.publish(JointState(name=['u'], position=[float(k)]))
acked = pub.wait_for_all_acked(Duration(seconds=60))
node.destroy_node()
rclpy.shutdown()
sys.exit(0 if acked else 3)
"""


def test_the_watchers_readers_keep_what_a_writer_left(monkeypatch):
    """
    The watcher takes its messages on its timer: those of a writer that has left are there.

    A writer that waits for its readers' acknowledgements before leaving (as a player
    does after ``done``) and ends its process: every message is still taken, in order.
    """
    from sensor_msgs.msg import JointState

    from runtime_helpers import TestNode
    from lqgame_ros.launcher import allocate_domain
    from lqgame_ros.live.watcher import PolledSubscription
    from lqgame_ros.runtime.common import STREAM_QOS

    count = 500
    with allocate_domain() as lease:
        with TestNode('reader', lease.domain_id, monkeypatch) as reader:
            sub = PolledSubscription(reader.node, JointState, '/lqgame/control/p1', STREAM_QOS)
            try:
                writer = reader.popen([PY, '-c', _PUBLISH_AND_LEAVE, str(count)], env=reader.env)
                assert writer.wait(timeout=WAIT_S) == 0
                taken = []
                sub.take_all('/lqgame/control/p1', taken)
            finally:
                sub.destroy()
    values = [wire.decode_vector(data).position for _, data, _ in taken]
    assert [list(v) for v in values] == [[float(k)] for k in range(count)]
    assert all(t > 0 for _, _, t in taken)


def test_watch_follow_serves_one_run_after_another(tmp_path):
    """
    ``lqgame watch --follow``: two runs played one after the other on its domain.

    Both served whole; Ctrl-C ends it (exit 0).
    """
    import signal

    from lqgame_ros.launcher import isolated_domain
    port, stages = free_port(), 15
    procs = []
    with isolated_domain():
        try:
            # the first run starts once the client is subscribed (the plant waits for the watcher)
            argv = lqgame('watch', '--follow', '--client-wait', WAIT_S, '--foxglove',
                          f'127.0.0.1:{port}')
            watch = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)
            procs.append(watch)
            client = Client(port, tmp_path / 'client.jsonl')
            procs.append(client.proc)
            for name in ('first', 'second'):
                run = _hand_started_run(tmp_path, name, stages)
                procs += run
                for proc in run:
                    assert proc.wait(timeout=WAIT_S) == 0, name
            end = time.monotonic() + WAIT_S   # the second run's last cost served
            while len(messages(client.lines(), COST)) < 2 * stages and time.monotonic() < end:
                time.sleep(0.05)
            watch.send_signal(signal.SIGINT)
            _out, err = watch.communicate(timeout=WAIT_S)
            assert watch.returncode == 0, err
            lines = client.finish()
        finally:
            stop_processes(procs)
    runs = [evaluate(tmp_path / name) for name in ('first', 'second')]
    assert runs[0]['run_id'] != runs[1]['run_id']
    for k, ev in enumerate(runs):
        mine = [x for x in messages(lines, wire.STATE_TOPIC)
                if x['message']['header']['frame_id'] == f'plant@{ev["run_id"]}']
        assert [x['message']['header']['stamp']['sec'] for x in mine] == list(
            range(1, stages + 1))
        costs = [x['message'] for x in messages(lines, COST)
                 if x['message']['run_id'] == ev['run_id']]
        assert [c['stage'] for c in costs] == list(range(1, stages + 1))
        assert all(rel_close(costs[-1]['players'][n]['cost'], p['cost'], 1e-12)
                   for n, p in ev['players'].items())


def test_an_authenticated_run_serves_signed_messages_only(tmp_path):
    """
    ``lqgame run --authenticate --foxglove``: the watcher takes the run's key.

    Every stage is served and every vector served carries the run's MAC (refusals:
    tests/test_live.py).
    """
    from lqgame_ros.protocol.auth import read_key_file, vector_mac
    from lqgame_ros.protocol.codec import parse_frame

    port, stages = free_port(), 30
    client = Client(port, tmp_path / 'client.jsonl')
    try:
        run = subprocess.run(
            lqgame(
                'run',
                PAPER,
                '--stages',
                stages,
                '--authenticate',
                '--foxglove',
                port,
                *FOR_THE_CLIENT,
                '--log-dir',
                tmp_path / 'logs',
                '--json',
            ),
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert run.returncode == 0, run.stderr
        lines = client.finish()
    finally:
        stop_processes([client.proc])
    key = read_key_file(tmp_path / 'logs' / 'key.hex')
    run_id = json.loads(run.stdout)['run_id']
    for topic in (wire.STATE_TOPIC, '/lqgame/control/p1', '/lqgame/control/p2'):
        got = messages(lines, topic)
        assert [x['message']['header']['stamp']['sec'] for x in got] == list(range(1, stages + 1))
        for x in got:
            sender, run, mac = parse_frame(x['message']['header']['frame_id'])
            assert run == run_id
            assert mac == vector_mac(
                key,
                topic,
                run_id,
                sender,
                x['message']['header']['stamp']['sec'],
                x['message']['position'],
            )


# ----------------------------------------------------------------------- a client that never reads


def test_a_client_that_never_reads_does_not_hold_up_the_run(tmp_path):
    from lqgame_ros.core import FiniteHorizonStrategy, simulate
    from lqgame_ros.gamefile import load_game

    from lqgame_ros.live.server import BACKLOG

    port, stages = free_port(), BACKLOG // 5 + 800  # more stage messages than its backlog
    client = Client(port, tmp_path / 'client.jsonl', '--stall')
    try:
        run = subprocess.run(
            lqgame('run', PAPER, '--stages', stages, '--foxglove', f'127.0.0.1:{port}',
                   *FOR_THE_CLIENT, '--json'),
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert run.returncode == 0, run.stderr
        lines = client.lines()
    finally:
        stop_processes([client.proc])
    assert any(x['kind'] == 'stalled' for x in lines)  # it subscribed, then stopped reading
    res = json.loads(run.stdout)
    assert res['ok'] and res['stages'] == stages
    game = load_game(PAPER)
    horizons = {n: p['horizon'] for n, p in res['players'].items()}
    tr = simulate(game, FiniteHorizonStrategy(game, horizons), stages)
    assert rel_close([res['players'][n]['cost'] for n in game.names], tr.cost, 1e-9)
    assert res['nodes'].keys() >= {'lqgame_watch'}

"""``lqgame replay``: republishes exactly the recorded messages, in order, byte for byte."""

import io
import json
import re
import subprocess

import pytest

from runtime_helpers import assert_gone, PAPER, PY, run_cli, TestNode

from lqgame_ros.bag import open_bag
from lqgame_ros.cli import build_parser
from lqgame_ros.protocol import wire
from lqgame_ros.launcher import allocate_domain, child_env, run


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('replay') / 'bag'
    res = run(PAPER, 30, horizons={'p1': 3, 'p2': 8}, record=path, timeout=120)
    assert_gone(res.nodes.values())
    assert res.ok, (res.errors, res.faults)
    return path


def _receive_replay(bag, monkeypatch, extra=(), topics=None):
    """
    Subscribe (raw) in this process on a fresh domain, run ``lqgame replay``.

    Return what arrived.
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from lqgame_ros.runtime.common import qos_profile

    recorded = open_bag(bag)
    topics = topics or list(recorded.topics)
    expected = {t: [] for t in topics}
    for msg in recorded.messages(topics):
        expected[msg.topic].append(bytes(msg.data))
    got = {t: [] for t in topics}
    with allocate_domain() as lease, TestNode('replay_listener', lease.domain_id, monkeypatch,
                                              wait=0) as listener:
        for topic in topics:
            cls = JointState if recorded.topics[topic] == wire.JOINT_STATE else String
            listener.node.create_subscription(cls, topic, lambda data,
                                              topic=topic: got[topic].append(bytes(data)),
                                              qos_profile(wire.qos_for_topic(topic)), raw=True)
        proc = listener.popen([PY, '-m', 'lqgame_ros.cli', 'replay', str(bag), '--json', *extra]
                              + (['--topics', *topics] if topics != list(recorded.topics) else []),
                              env=listener.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
        want = sum(map(len, expected.values()))
        listener.spin_until(lambda: proc.poll() is not None
                            and sum(map(len, got.values())) >= want, 60,
                            'the replay did not end, or not everything arrived')
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
    assert_gone([proc.pid])
    return expected, got, out


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_replay_everything_as_fast_as_possible(bag, monkeypatch):
    expected, got, out = _receive_replay(bag, monkeypatch, extra=['--rate', '0'])
    for topic in expected:
        assert got[topic] == expected[
            topic], f'{topic}: {len(got[topic])} of {len(expected[topic])} messages'
    assert '"messages"' in out


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_replay_selected_topics_at_recorded_pace(bag, monkeypatch):
    topics = ['/lqgame/state', '/lqgame/control/p2']
    expected, got, _out = _receive_replay(bag, monkeypatch, extra=['--rate', '1'], topics=topics)
    assert set(got) == set(topics)
    for topic in topics:
        assert got[topic] == expected[topic]


# --------------------------------------------------------------------------- flow control

LISTENER = r'''
import json, sys, time
import rclpy
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import JointState
from lqgame_ros.protocol import wire
from lqgame_ros.runtime.common import qos_profile
want = json.loads(sys.argv[1])
rclpy.init()
node = rclpy.create_node('count_listener')
got = dict.fromkeys(want, 0)
for topic in want:  # the wire contract's QoS: reliable, keep_last 1000
    node.create_subscription(JointState, topic, lambda _d, t=topic: got.__setitem__(t, got[t] + 1),
                             qos_profile(wire.qos_for_topic(topic)), raw=True)
# a subscriber that takes its messages as they come (the nodes' executor): the flow control
# bounds what is in flight, not a reader that stops taking messages (its history overflows)
executor = EventsExecutor()
executor.add_node(node)
print('ready', flush=True)
end = time.monotonic() + 120
quiet, before = time.monotonic(), 0
while got != want and time.monotonic() < end:
    executor.spin_once(timeout_sec=0.1)
    now = sum(got.values())
    if now != before or not now:
        quiet, before = time.monotonic(), now
    elif time.monotonic() - quiet > 15:  # nothing for 15 s: what is missing is lost
        break
print(json.dumps(got), flush=True)
'''


def _synthetic_bag(path, stages):
    """
    Return a recording of ``stages`` stages on the four streams, written directly.

    No run needed.
    """
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from lqgame_ros.bag import BagWriter

    streams = {wire.STATE_TOPIC: ('plant@rsynthetic', 3),
               wire.OUTPUT_TOPIC: ('plant@rsynthetic', 2),
               wire.control_topic('p1'): ('p1@rsynthetic', 1),
               wire.control_topic('p2'): ('p2@rsynthetic', 1)}
    with BagWriter(path) as writer:
        for topic in streams:
            writer.add_topic(topic, wire.JOINT_STATE, qos=wire.qos_for_topic(topic))
        ns = 1_000_000_000
        for t in range(1, stages + 1):
            for topic, (frame, size) in streams.items():
                msg = JointState()
                msg.header.stamp.sec = t
                msg.header.frame_id = frame
                msg.name = [f'v{k + 1}' for k in range(size)]
                msg.position = [float(t + k) for k in range(size)]
                ns += 1000
                writer.write(topic, serialize_message(msg), ns)
    return {topic: stages for topic in streams}


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_fast_replay_loses_nothing_for_a_contract_qos_subscriber(tmp_path):
    """
    A fast replay loses nothing for a subscriber with the contract's QoS.

    ``--rate 0`` of 4 x 3000 messages to a subscriber in another process with the contract's
    stream QoS (reliable, keep_last 1000). Without flow control the burst overran its history (it
    lost about half of a 4 x 5000 recording, every time); with it every message arrives.
    """
    bag = tmp_path / 'bag'
    want = _synthetic_bag(bag, 3000)
    with allocate_domain() as lease:
        env = child_env(lease.domain_id)
        listener = subprocess.Popen([PY, '-c', LISTENER, json.dumps(want)], env=env,
                                    stdout=subprocess.PIPE,
                                    text=True, start_new_session=True)
        proc = None
        try:
            assert listener.stdout.readline().strip() == 'ready'
            proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'replay', str(bag), '--rate', '0',
                                   '--json'],
                                  env=env, capture_output=True, text=True, timeout=150)
            got = json.loads(listener.communicate(timeout=150)[0].strip().splitlines()[-1])
        finally:
            if listener.poll() is None:
                listener.kill()
                listener.wait()
    assert_gone([listener.pid])
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['messages'] == sum(want.values())
    assert got == want, {t: f'{got[t]} of {n}' for t, n in want.items()}


def test_replay_window_must_be_non_negative(tmp_path):
    proc = run_cli('replay', tmp_path / 'nothing', '--window', '-1')
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    assert re.search(r'--window: must be >= 0, got -1; it counts messages between waits for '
                     r'acknowledgements, '
                     r'e\.g\. --window 100 \(0: no flow control\)', proc.stderr), proc.stderr


# --------------------------------------------------------------------------- progress bar

class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_replay_progress_bar_only_at_a_terminal(monkeypatch):
    """The bar follows the messages published; it steps aside under --json and when piped."""
    from lqgame_ros.cli import util as cliutil
    from lqgame_ros.cli import run as commands
    from lqgame_ros.runtime import replay as replay_module

    def fake_replay(path, progress=None, **kwargs):
        for k in range(1, 501):
            progress(k, 500)
        return {wire.STATE_TOPIC: 500}
    monkeypatch.setattr(replay_module, 'replay', fake_replay)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    def run(json_flag, tty):
        out, err = (_Tty(), _Tty()) if tty else (io.StringIO(), io.StringIO())
        monkeypatch.setattr(cliutil.sys, 'stdout', out)
        monkeypatch.setattr(cliutil.sys, 'stderr', err)
        monkeypatch.setattr(commands.sys, 'stderr', err)
        # the real parser: the command's arguments as `lqgame replay` gives them
        argv = ['replay', 'b', '--rate', '0', '--window', '100'] + (['--json'] if json_flag
                                                                    else [])
        args = build_parser().parse_args(argv)
        assert commands.cmd_replay(args) == 0
        return out.getvalue(), err.getvalue()

    _out, err = run(json_flag=False, tty=True)
    assert 'replay' in err and '/500' in err, err
    out, err = run(json_flag=True, tty=True)
    assert err == '' and json.loads(out)['messages'] == 500
    out, err = run(json_flag=False, tty=False)
    assert err == '' and '/lqgame/state' in out

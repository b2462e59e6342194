"""``lqgame replay``: republishes exactly the recorded messages, in order, byte for byte."""

import subprocess
import time

import pytest

from runtime_helpers import PAPER, PY, assert_gone

from lqgame_ros.bag import open_bag
from lqgame_ros.runtime import wire
from lqgame_ros.runtime.launch import allocate_domain, child_env, run


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('replay') / 'bag'
    res = run(PAPER, 30, horizons={'p1': 3, 'p2': 8}, record=path, timeout=120)
    assert_gone(res.nodes.values())
    assert res.ok, (res.errors, res.faults)
    return path


def _receive_replay(bag, monkeypatch, extra=(), topics=None):
    """Subscribe (raw) in this process on a fresh domain, run ``lqgame replay``; return what arrived."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from lqgame_ros.runtime.common import qos_profile

    recorded = open_bag(bag)
    topics = topics or list(recorded.topics)
    expected = {t: [] for t in topics}
    for msg in recorded.messages(topics):
        expected[msg.topic].append(bytes(msg.data))
    lease = allocate_domain()
    env = child_env(lease.domain_id)
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        monkeypatch.setenv(key, env[key])
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    node = proc = None
    got = {t: [] for t in topics}
    try:
        node = Node('replay_listener', context=ctx)
        for topic in topics:
            cls = JointState if recorded.topics[topic] == wire.JOINT_STATE else String
            node.create_subscription(cls, topic, lambda data, topic=topic: got[topic].append(bytes(data)),
                                     qos_profile(wire.qos_for_topic(topic)), raw=True)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        proc = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'replay', str(bag), '--json', *extra]
                                + (['--topics', *topics] if topics != list(recorded.topics) else []),
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        want = sum(map(len, expected.values()))
        end = time.monotonic() + 60
        while time.monotonic() < end and (proc.poll() is None or sum(map(len, got.values())) < want):
            executor.spin_once(timeout_sec=0.05)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        return expected, got, out
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()
        lease.release()
        if proc is not None:
            assert_gone([proc.pid])


@pytest.mark.timeout(90)
def test_replay_everything_as_fast_as_possible(bag, monkeypatch):
    expected, got, out = _receive_replay(bag, monkeypatch, extra=['--rate', '0'])
    for topic in expected:
        assert got[topic] == expected[topic], f'{topic}: {len(got[topic])} of {len(expected[topic])} messages'
    assert '"messages"' in out


@pytest.mark.timeout(90)
def test_replay_selected_topics_at_recorded_pace(bag, monkeypatch):
    topics = ['/lqgame/state', '/lqgame/control/p2']
    expected, got, _out = _receive_replay(bag, monkeypatch, extra=['--rate', '1'], topics=topics)
    assert set(got) == set(topics)
    for topic in topics:
        assert got[topic] == expected[topic]

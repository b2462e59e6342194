"""
``lqgame replay`` with no subscriber says at once that it waits, for what.

And how to skip the wait.
"""

import signal
import subprocess

import pytest

from runtime_helpers import assert_gone, PY, takes_ctrl_c

from lqgame_ros.protocol import wire
from lqgame_ros.launcher import allocate_domain, child_env

pytestmark = pytest.mark.ros

SKIP = ('start the subscribers now, or --wait-for-subscribers 0 replays without waiting '
        '(--wait-timeout S waits at most S seconds)')


def _bag(path, stages=3):
    """Return a recording of ``stages`` states, written directly (no run needed)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from lqgame_ros.bag import BagWriter

    with BagWriter(path) as writer:
        writer.add_topic(wire.STATE_TOPIC, wire.JOINT_STATE,
                         qos=wire.qos_for_topic(wire.STATE_TOPIC))
        for t in range(1, stages + 1):
            msg = JointState()
            msg.header.stamp.sec = t
            msg.header.frame_id = 'plant@rwait'
            msg.name = ['x1']
            msg.position = [float(t)]
            writer.write(wire.STATE_TOPIC, serialize_message(msg), 1_000_000_000 + 1000 * t)
    return path


def _replay(bag, env, *extra):
    return subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'replay', str(bag), *extra], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=takes_ctrl_c)


def test_the_notice_comes_while_it_waits(tmp_path):
    """
    With no time limit the replay would wait for ever.

    The first line must come during the wait.
    """
    bag = _bag(tmp_path / 'bag')
    with allocate_domain() as lease:
        proc = _replay(bag, child_env(lease.domain_id), '--wait-timeout', '0')
        try:
            line = proc.stderr.readline()
            waiting = proc.poll() is None
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
    assert_gone([proc.pid])
    assert waiting, line
    assert (
        line
        == f'lqgame replay: waiting for 1 subscriber on {wire.STATE_TOPIC} '
        f'(with no time limit); {SKIP}\n'
    )


def test_a_bounded_wait_says_so_then_replays(tmp_path):
    bag = _bag(tmp_path / 'bag')
    with allocate_domain() as lease:
        proc = _replay(bag, child_env(lease.domain_id), '--wait-timeout', '1', '--json')
        try:
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert_gone([proc.pid])
    assert proc.returncode == 0, err
    lines = err.splitlines()
    assert lines[0] == (f'lqgame replay: waiting for 1 subscriber on {wire.STATE_TOPIC} '
                        f'(up to 1 s, then replaying anyway); {SKIP}'), err
    assert lines[1] == (f'lqgame replay: warning: fewer than 1 subscribers on {wire.STATE_TOPIC} '
                        'after 1 s; '
                        'replaying anyway'), err
    assert '"messages": 3' in out


def test_no_wait_no_notice(tmp_path):
    bag = _bag(tmp_path / 'bag')
    with allocate_domain() as lease:
        proc = _replay(bag, child_env(lease.domain_id), '--wait-for-subscribers', '0', '--json')
        out, err = proc.communicate(timeout=60)
    assert_gone([proc.pid])
    assert proc.returncode == 0, err
    assert 'waiting' not in err and '"messages": 3' in out

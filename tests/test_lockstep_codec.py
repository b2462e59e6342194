"""
The lockstep path's raw CDR: ``VectorCodec`` and the Fast DDS profile of the launcher.

The plant and the players publish their vectors as CDR bytes filled into a
template and take them raw; a message that is not byte for byte what our
nodes send falls back to rclpy's deserializer and the full checks. Here: the
bytes are JointState for rclpy, ``wire.decode_vector`` and the independent
``rosbags`` (unsigned and signed); the shortcut takes nothing the full checks
would not answer the same way (player and plant, in their own processes);
the launcher's profile.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from runtime_helpers import PAPER, ROOT  # noqa: E402

from lqgame_ros.protocol import wire  # noqa: E402
from lqgame_ros.protocol.auth import vector_mac  # noqa: E402
from lqgame_ros.protocol.codec import VectorCodec, frame_id, parse_frame  # noqa: E402
from lqgame_ros.launcher import FASTDDS_PROFILE_ENV, use_fastdds_profile  # noqa: E402


KEY = bytes(range(32))
STREAMS = [('/lqgame/state', 'plant', 'r0123456789a', ['x1', 'x2', 'x3']),
           ('/lqgame/control/p1', 'p1', 'r0123456789a', ['p1.u1']),
           ('/lqgame/output', 'plant', 'r1', ['y1', 'y2']),
           ('/lqgame/control/p2', 'p2', 'rx', ['p2.u1', 'p2.u2', 'p2.u3', 'p2.u4']),
           ('/lqgame/control/nobody', 'nobody', 'r-_9', []),
           ('/lqgame/control/p', 'pä', 'r2', ['ü.u1', 'ü.u2'])]
KEYS = [None, KEY]


def vector_msg(frame, names):
    msg = JointState()
    msg.header.frame_id = frame
    msg.name = list(names)
    return msg


@pytest.mark.parametrize('key', KEYS, ids=['unsigned', 'signed'])
@pytest.mark.parametrize('topic, sender, run, names', STREAMS)
def test_encoded_bytes_are_the_joint_state_for_rclpy_wire_and_rosbags(topic, sender, run, names,
                                                                      key):
    codec = VectorCodec(topic, sender, run, names, key)
    size = len(names)
    values = np.linspace(-1.5, 2.25, size)
    for t in (1, 7, 2 ** 31 - 1):
        data = codec.encode(t, values)
        msg = deserialize_message(data, JointState)
        mac = None if key is None else vector_mac(key, topic, run, sender, t, values.tolist())
        frame = frame_id(sender, run, mac)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (t, 0,
                                                                                         frame)
        assert parse_frame(msg.header.frame_id) == (sender, run, mac)
        assert list(msg.name) == names and list(msg.position) == values.tolist()
        assert len(msg.velocity) == 0 and len(msg.effort) == 0 and len(msg.name) == len(
            msg.position)
        assert wire.decode_vector(data) == (t, 0, frame, names, tuple(values.tolist()), (0, 0))
    from rosbags.typesys import Stores, get_typestore
    decoded = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, 'sensor_msgs/msg/JointState')
    assert decoded.header.frame_id == frame and list(decoded.name) == names
    assert decoded.position.tolist() == values.tolist() and len(decoded.velocity) == 0


@pytest.mark.parametrize('key', KEYS, ids=['unsigned', 'signed'])
@pytest.mark.parametrize('topic, sender, run, names', STREAMS)
def test_match_takes_its_own_messages_only(topic, sender, run, names, key):
    codec = VectorCodec(topic, sender, run, names, key)
    size = len(names)
    values = np.arange(size, dtype=float) + 0.5
    t, got = codec.match(codec.encode(12, values))
    assert t == 12 and got.tolist() == values.tolist()
    frame = codec.frame if key is None else frame_id(sender, run, vector_mac(key, topic, run,
                                                                             sender, 12, values))

    def serialized(**change):
        msg = vector_msg(change.get('frame', frame), change.get('names', names))
        msg.header.stamp.sec = 12
        msg.header.stamp.nanosec = change.get('nanosec', 0)
        msg.position = change.get('position', values.tolist())
        msg.velocity = change.get('velocity', [])
        return bytes(serialize_message(msg))

    # rclpy's own bytes (its padding and length differ) and every other message: the full checks
    others = [serialized(), serialized(frame=frame + 'x'), serialized(names=names + ['extra']),
              serialized(position=values.tolist() + [1.0]), serialized(nanosec=1),
              serialized(velocity=[0.0] * size)]
    own = bytearray(codec.encode(12, values))
    own[8] = 1  # nanosec 1
    others.append(bytes(own))
    if names:
        own = bytearray(codec.encode(12, values))
        own[own.index(names[-1].encode())] ^= 1  # one label differs, same length
        others.append(bytes(own))
    own = bytearray(codec.encode(12, values))
    own[1] = 0  # big-endian encapsulation
    others.append(bytes(own))
    if key is not None:
        own = bytearray(codec.encode(12, values))
        at = own.index(b'#') + 1
        own[at] = ord('0') if own[at] != ord('0') else ord('1')  # one hex digit of the MAC differs
        others.append(bytes(own))
        if size:
            own = bytearray(codec.encode(12, values))
            own[-9] ^= 0x01  # the last value's lowest mantissa bit: the MAC no longer fits
            others.append(bytes(own))
        # another key
        others.append(VectorCodec(topic, sender, run, names, bytes(32)).encode(12, values))
    for data in others:
        assert codec.match(data) is None, data


def test_encode_reuses_no_returned_bytes():
    codec = VectorCodec('/lqgame/state', 'plant', 'r1', ['x1', 'x2'])
    first = codec.encode(1, [1.0, 2.0])
    codec.encode(2, [3.0, 4.0])
    assert wire.decode_vector(first) == (1, 0, 'plant@r1', ['x1', 'x2'], (1.0, 2.0), (0, 0))


# --------------------------------------------------------------------------- the shortcut vs the
# full checks

PLAYER_SCRIPT = textwrap.dedent("""
    import json, math, sys
    import numpy as np, rclpy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from lqgame_ros.gamefile import load_game
    from lqgame_ros.protocol import wire
    from lqgame_ros.protocol.codec import VectorCodec, labels
    from lqgame_ros.launcher import isolated_domain
    from lqgame_ros.runtime.player import PlayerNode

    game_file, signed = sys.argv[1], sys.argv[2] == 'signed'
    key = bytes(range(32)) if signed else None
    game = load_game(game_file)
    names = labels('state', game.n)
    codec = VectorCodec(wire.STATE_TOPIC, 'plant', 'rtest', names, key)
    x0 = np.asarray(game.require_x0(), dtype=float)

    def typed(t, x, nanosec=0, sender='plant', labels=names):
        # what rclpy makes of the same message: other bytes, the same content
        # (the MAC from our codec)
        from lqgame_ros.protocol.auth import vector_mac
        from lqgame_ros.protocol.codec import frame_id
        mac = (vector_mac(key, wire.STATE_TOPIC, 'rtest', sender, t, [float(v) for v in x])
               if key else None)
        frame = frame_id(sender, 'rtest', mac)
        msg = JointState()
        msg.header.frame_id, msg.name = frame, list(labels)
        msg.header.stamp.sec, msg.header.stamp.nanosec = t, nanosec
        msg.position = [float(v) for v in x]
        return bytes(serialize_message(msg))

    # (stage, values, extra): the same sequence twice, as our bytes (where they can be) and as
    # rclpy's
    cases = [(1, x0, {}), (2, x0 * 2, {}), (2, x0 * 3, {}), (1, x0, {}),
             (3, [math.nan, 0.0, 0.0], {}),
             (3, x0, {'nanosec': 5}), (5, x0, {}), (4, x0, {}), (11, x0, {}), (0, x0, {}),
             (6, x0, {'sender': 'rogue'}), (6, list(x0) + [1.0], {}), (6, x0, {})]
    out = {}
    with isolated_domain():
        for kind in ('codec', 'typed'):
            args = ['--ros-args', '-p', 'player:=p1', '-p', f'game_file:={game_file}']
            if key:
                import os, tempfile
                from lqgame_ros.protocol.auth import write_key_file
                kf = os.path.join(tempfile.mkdtemp(), 'key.hex')
                write_key_file(kf, key)
                args += ['-p', f'key_file:={kf}']
            rclpy.init(args=args)
            node = PlayerNode('lqgame_test_player')
            node.binding.offer({'event': 'waiting', 'run_id': 'rtest', 'stages': 10})
            node._bind_streams()
            sent = []
            node.control_pub.publish = lambda data: sent.append(list(wire.decode_vector(data)))
            trace = []
            for t, x, extra in cases:
                plain = not extra and len(x) == game.n
                data = codec.encode(t, x) if kind == 'codec' and plain else typed(t, x, **extra)
                if kind == 'codec' and plain:
                    assert codec.match(data) is not None
                node._on_state(data)
                trace.append([node.last, node.rejections.of('state'), len(sent)])
            out[kind] = {'trace': trace, 'sent': sent}
            node.destroy_node()
            rclpy.shutdown()
    print(json.dumps(out))
""")


def _run_script(code, *args):
    env = {k: v for k, v in os.environ.items() if not k.startswith('ROS_')}
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    res = subprocess.run([sys.executable, '-c', code, *args], capture_output=True, text=True,
                         env=env, timeout=120,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.ros
@pytest.mark.parametrize('signed', ['unsigned', 'signed'])
def test_player_shortcut_answers_exactly_what_the_full_checks_answer(signed):
    out = _run_script(PLAYER_SCRIPT, PAPER, signed)
    assert out['codec'] == out['typed']
    last = [row[0] for row in out['codec']['trace']]
    assert last == [1, 2, 2, 2, 2, 2, 5, 5, 5, 5, 5, 5, 6]
    assert out['codec']['trace'][-1][1] == {'stale': 3, 'non-finite': 1, 'stage': 3, 'sender': 1,
                                            'size': 1}
    sent = out['codec']['sent']
    assert [s[0] for s in sent] == [1, 2, 5, 6] and all(s[3] == ['p1.u1'] for s in sent)
    assert all(s[2].startswith('p1@rtest' + ('#' if signed == 'signed' else '')) for s in sent)


PLANT_SCRIPT = textwrap.dedent("""
    import json, math, os, sys, tempfile, time
    import numpy as np, rclpy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from lqgame_ros.protocol import wire
    from lqgame_ros.protocol.auth import vector_mac, write_key_file
    from lqgame_ros.protocol.codec import VectorCodec, frame_id
    from lqgame_ros.launcher import isolated_domain
    from lqgame_ros.runtime.plant import PlantNode

    game_file, signed = sys.argv[1], sys.argv[2] == 'signed'
    key = bytes(range(32)) if signed else None

    def typed(name, t, u, sender=None, labels=None, nanosec=0):
        sender = sender or name
        mac = vector_mac(key, wire.control_topic(name), 'rtest', sender, t, u) if key else None
        msg = JointState()
        msg.header.frame_id, msg.name = frame_id(sender, 'rtest', mac), labels or [f'{name}.u1']
        msg.header.stamp.sec, msg.header.stamp.nanosec = t, nanosec
        msg.position = [float(v) for v in u]
        return bytes(serialize_message(msg))

    # (player index, stage, values, extra)
    cases = [(0, 1, [0.5], {}), (0, 1, [0.7], {}), (1, 2, [0.1], {}), (1, 1, [math.inf], {}),
             (1, 1, [0.25, 1.0], {}), (1, 1, [0.2], {'sender': 'p1'}), (1, 1, [0.25], {}),
             (0, 2, [-0.5], {}), (1, 2, [0.75], {}), (0, 3, [1.0], {'labels': ['u']}),
             (0, 3, [1.0], {}),
             (1, 3, [2.0], {})]
    out = {}
    with isolated_domain():
        for kind in ('codec', 'typed'):
            args = ['--ros-args', '-p', f'game_file:={game_file}', '-p', 'stages:=3',
                    '-p', 'run_id:=rtest']
            if key:
                kf = os.path.join(tempfile.mkdtemp(), 'key.hex')
                write_key_file(kf, key)
                args += ['-p', f'key_file:={kf}']
            rclpy.init(args=args)
            node = PlantNode()
            names, ls = node.game.names, node.lockstep
            codecs = [VectorCodec(wire.control_topic(n), n, 'rtest', [f'{n}.u1'], key)
                      for n in names]
            published = []
            node.out.state_pub.publish = lambda data: published.append(
                ['x'] + list(wire.decode_vector(data)))
            node.out.output_pub.publish = lambda data: published.append(
                ['y'] + list(wire.decode_vector(data)))
            node.out.status_pub.publish = lambda msg: None
            node.hellos = {n: 20 for n in names}
            ls.start()
            trace = []
            for i, t, u, extra in cases:
                own = kind == 'codec' and not extra and len(u) == 1
                data = codecs[i].encode(t, u) if own else typed(names[i], t, u, **extra)
                node._on_control(i, data)
                trace.append([ls.t, ls.completed, node.rejections.total])
            out[kind] = {'trace': trace, 'published': published,
                         'rejected': node.rejections.counts,
                         'cost': ls.costs().tolist(), 'x': ls.x.tolist(), 'outcome': ls.outcome}
            node.destroy_node()
            rclpy.shutdown()
    print(json.dumps(out))
""")


@pytest.mark.ros
@pytest.mark.parametrize('signed', ['unsigned', 'signed'])
def test_plant_shortcut_applies_exactly_what_the_full_checks_apply(signed):
    out = _run_script(PLANT_SCRIPT, PAPER, signed)
    assert out['codec'] == out['typed']
    res = out['codec']
    assert res['outcome'] == 'completed' and [row[1] for row in res['trace']][-1] == 3
    assert res['rejected'] == {'p1': {'duplicate': 1, 'names': 1},
                               'p2': {'early': 1, 'non-finite': 1, 'size': 1, 'sender': 1}}
    assert [p[0] + str(p[1]) for p in res['published']] == ['x1', 'y1', 'x2', 'y2', 'x3', 'y3']


# --------------------------------------------------------------------------- the launcher's Fast
# DDS profile

def test_fastdds_profile_is_written_unless_the_user_has_one(tmp_path):
    env = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    path = use_fastdds_profile(env, tmp_path)
    assert path == str(tmp_path / 'fastdds_profile.xml') and env[FASTDDS_PROFILE_ENV] == path
    text = open(path, encoding='utf-8').read()
    assert 'nackSupressionDuration' in text and 'is_default_profile="true"' in text
    import xml.dom.minidom
    xml.dom.minidom.parseString(text)  # well-formed
    for env in ({FASTDDS_PROFILE_ENV: '/mine.xml'}, {'FASTDDS_DEFAULT_PROFILES_FILE': '/mine.xml'},
                {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}):
        before = dict(env)
        assert use_fastdds_profile(env, tmp_path / 'none') is None and env == before
    # across hosts: a suppressed NACK would wait for a heartbeat
    env = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    assert use_fastdds_profile(env, tmp_path / 'none',
                               network=True) is None and FASTDDS_PROFILE_ENV not in env


@pytest.mark.ros
def test_launched_nodes_get_the_profile_and_fast_dds_takes_it(tmp_path):
    from lqgame_ros.launcher import Launch
    logs = tmp_path / 'logs'
    # plain processes: /proc/PID/environ is the environment a process started with, and a
    # forked node (--spawn fork) takes the run's environment after its fork (os.environ; Fast
    # DDS reads it then: the leased ROS_DOMAIN_ID of every forked run proves the path)
    launch = Launch(PAPER, 100000, rate_hz=50, on_timeout='hold', log_dir=str(logs),
                    spawn='plain')
    try:
        launch.start()
        assert launch.wait_for_stage(3, timeout=60) >= 3
        for name, proc in launch.procs.items():
            with open(f'/proc/{proc.pid}/environ', 'rb') as fh:
                env = dict(item.split(b'=', 1) for item in fh.read().split(b'\0') if b'=' in item)
            assert env[FASTDDS_PROFILE_ENV.encode()] == str(logs
                                                            / 'fastdds_profile.xml').encode(), name
    finally:
        launch.stop()
    # Fast DDS names a profile it cannot parse on the node's output (its log): [XMLPARSER Error]
    # ...
    text = ''.join(p.read_text(errors='replace') for p in logs.glob('lqgame_*.log'))
    assert 'XMLPARSER' not in text, text[-2000:]

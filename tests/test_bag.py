"""Tests of lqgame_ros.bag: rosbag2-layout MCAP recordings, checked with rosbags too."""

import os
import shutil
import signal
import subprocess
import sys
import textwrap

import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from lqgame_ros.bag import BagError, BagWriter, message_definition, open_bag
from lqgame_ros.resources import prefixes, share_dirs

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
GAME_QOS = {'reliability': 'reliable', 'durability': 'transient_local', 'depth': 1}
TOPICS = {
    '/lqgame/game': 'std_msgs/msg/String',
    '/lqgame/status': 'std_msgs/msg/String',
    '/lqgame/state': 'sensor_msgs/msg/JointState',
    '/lqgame/control/p1': 'sensor_msgs/msg/JointState',
}
STAGES = 40


def msg_text(msgtype):
    """
    Return the installed ``.msg`` text of ``pkg/msg/Name``.

    a venv, /opt/ros or a sourced workspace.
    """
    package, _msg, name = msgtype.split('/')
    dirs = share_dirs(package)
    assert dirs, f'{package}: not installed under any of {prefixes()}'
    return (dirs[0] / 'msg' / f'{name}.msg').read_text()


def cdr(msg):
    """
    CDR bytes of msg as a raw subscription delivers them.

    rclpy's serialize_message (rmw_fastrtps) returns the estimated buffer size,
    which for JointState is 8 bytes longer than the CDR data; rosbags refuses
    more than 3 bytes of padding, so cut the data to its decoded length. The
    alignment padding bytes are not initialised, so serialize each message once.
    """
    raw = serialize_message(msg)
    msgdef = TYPESTORE.get_msgdef(type(msg).__module__.split('.')[0] + '/msg/'
                                  + type(msg).__name__)
    _, size = msgdef.deserialize_cdr_le(raw[4:], 0, msgdef.cls, TYPESTORE)
    return raw[:4 + size]


def joint_state(stage, frame_id, names, values):
    msg = JointState()
    msg.header.stamp.sec = stage
    msg.header.frame_id = frame_id
    msg.name = names
    msg.position = values
    return msg


def expected_messages():
    """(topic, log_time_ns, publish_time_ns, message, data) of a short lockstep run."""
    out = [('/lqgame/game', 1_000, 900, String(data='name: test\nA: [[0.5]]\n')),
           ('/lqgame/status', 2_000, 2_000, String(data='{"event": "start"}'))]
    for t in range(1, STAGES + 1):
        base = t * 1_000_000_000
        out.append(('/lqgame/state', base, base - 5,
                    joint_state(t, 'plant', ['x1', 'x2'], [0.1 * t, -2.0 * t])))
        out.append(('/lqgame/control/p1', base + 10, base + 7,
                    joint_state(t, 'p1', ['p1.u1'], [float(t) / 3])))
    return [(topic, log_ns, pub_ns, msg, cdr(msg)) for topic, log_ns, pub_ns, msg in out]


def write_bag(directory, messages, **options):
    with BagWriter(directory, **options) as writer:
        for topic, msgtype in TOPICS.items():
            writer.add_topic(topic, msgtype, GAME_QOS if topic == '/lqgame/game' else None)
        writer.add_metadata('lqgame', {'game': 'name: test\n', 'horizons': '{"p1": 20}'})
        for topic, log_ns, pub_ns, _, data in messages:
            writer.write(topic, data, log_ns, pub_ns)
    return writer


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Return a finished recording with several chunks, and what went into it."""
    messages = expected_messages()
    writer = write_bag(tmp_path_factory.mktemp('rec') / 'run', messages, chunk_size=1024)
    return writer, messages


def same_values(decoded, msg):
    if isinstance(msg, String):
        return decoded.data == msg.data
    return (decoded.header.stamp.sec == msg.header.stamp.sec
            and decoded.header.frame_id == msg.header.frame_id
            and list(decoded.name) == list(msg.name)
            and list(decoded.position) == list(msg.position))


def test_round_trip_with_our_reader(recorded):
    writer, messages = recorded
    bag = open_bag(writer.path)
    assert bag.path == writer.mcap_path == writer.path / 'run_0.mcap'
    assert not bag.truncated
    assert bag.topics == TOPICS
    assert bag.message_counts == {'/lqgame/game': 1, '/lqgame/status': 1,
                                  '/lqgame/state': STAGES, '/lqgame/control/p1': STAGES}
    got = list(bag.messages())
    assert [(m.topic, m.log_time_ns, m.publish_time_ns) for m in got] == \
           [(topic, log_ns, pub_ns) for topic, log_ns, pub_ns, _, _ in messages]
    for read, (topic, _, _, msg, data) in zip(got, messages):
        assert read.msgtype == TOPICS[topic]
        assert read.data == data
        assert same_values(read.message, msg)
    state = next(m.message for m in got if m.topic == '/lqgame/state')
    assert (state.header.stamp.sec, state.name, list(state.position)) == (1, ['x1', 'x2'],
                                                                          [0.1, -2.0])


def test_topic_filter_and_bare_mcap_path(recorded):
    writer, _ = recorded
    bag = open_bag(writer.mcap_path)
    controls = list(bag.messages(['/lqgame/control/p1', '/not/recorded']))
    assert [m.message.header.stamp.sec for m in controls] == list(range(1, STAGES + 1))


def test_schemas_channels_and_header(recorded):
    writer, _ = recorded
    with open(writer.mcap_path, 'rb') as file:
        reader = make_reader(file)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == 'ros2' and 'lqgame_ros' in header.library
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TOPICS.values())
    assert {s.encoding for s in schemas.values()} == {'ros2msg'}
    text = schemas['sensor_msgs/msg/JointState'].data.decode()
    sep = '\n' + '=' * 80 + '\n'
    assert text == (msg_text('sensor_msgs/msg/JointState')
                    + sep + 'MSG: std_msgs/Header\n' + msg_text('std_msgs/msg/Header')
                    + sep + 'MSG: builtin_interfaces/Time\n'
                    + msg_text('builtin_interfaces/msg/Time'))
    assert schemas['std_msgs/msg/String'].data.decode() == msg_text('std_msgs/msg/String')
    assert message_definition('sensor_msgs/msg/JointState') == text
    channels = {c.topic: c for c in summary.channels.values()}
    assert {c.message_encoding for c in channels.values()} == {'cdr'}
    game_qos = yaml.safe_load(channels['/lqgame/game'].metadata['offered_qos_profiles'])
    assert game_qos[0]['reliability'] == 'reliable'
    assert game_qos[0]['durability'] == 'transient_local'
    assert game_qos[0]['depth'] == 1
    assert channels['/lqgame/state'].metadata['topic_type_hash'].startswith('RIHS01_')


def test_metadata_yaml(recorded):
    writer, _ = recorded
    info = yaml.safe_load((writer.path
                           / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert (info['version'], info['storage_identifier'], info['ros_distro']) == (9, 'mcap',
                                                                                 'jazzy')
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['message_count'] == 2 + 2 * STAGES
    assert info['starting_time']['nanoseconds_since_epoch'] == 1_000
    assert info['duration']['nanoseconds'] == STAGES * 1_000_000_000 + 10 - 1_000
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == open_bag(writer.path).message_counts


@pytest.mark.parametrize('which', ['directory', 'mcap'])
def test_rosbags_reader(recorded, which):
    writer, messages = recorded
    path = writer.path if which == 'directory' else writer.mcap_path
    with Reader(path) as reader:
        assert reader.message_count == len(messages)
        connections = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in connections.items()} == TOPICS
        assert {t: c.msgcount for t, c in connections.items()} == open_bag(path).message_counts
        assert connections['/lqgame/state'].msgdef.data == \
            message_definition('sensor_msgs/msg/JointState')
        game_qos, = connections['/lqgame/game'].ext.offered_qos_profiles
        assert (game_qos.history, game_qos.depth) == (QosHistory.KEEP_LAST, 1)
        assert game_qos.reliability == QosReliability.RELIABLE
        assert game_qos.durability == QosDurability.TRANSIENT_LOCAL
        state_qos, = connections['/lqgame/state'].ext.offered_qos_profiles
        assert state_qos.durability == QosDurability.VOLATILE
        got = [(c.topic, t, TYPESTORE.deserialize_cdr(raw, c.msgtype)) for c, t,
               raw in reader.messages()]
    assert [(topic, t) for topic, t, _ in got] == [(topic, t) for topic, t, _, _, _ in messages]
    assert all(same_values(decoded, msg) for (_, _, decoded),
               (_, _, _, msg, _) in zip(got, messages))


def test_rosbags_anyreader_uses_the_embedded_definitions(recorded):
    writer, messages = recorded
    # AnyReader builds its types from our schemas and checks them against the RIHS01 hashes.
    with AnyReader([writer.path]) as reader:
        decoded = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert all(same_values(d, msg) for d, (_, _, _, msg, _) in zip(decoded, messages))
    assert len(decoded) == len(messages)


def test_metadata_records_round_trip(recorded):
    writer, _ = recorded
    expected = {'game': 'name: test\n', 'horizons': '{"p1": 20}'}
    bag = open_bag(writer.path)
    assert bag.metadata['lqgame'] == expected
    assert yaml.safe_load(bag.metadata['rosbag2']['serialized_metadata'])[
        'message_count'] == 2 + 2 * STAGES
    with open(writer.mcap_path, 'rb') as file:
        records = {m.name: m.metadata for m in make_reader(file).iter_metadata()}
    assert records['lqgame'] == expected


@pytest.mark.parametrize('cut', [4, 8, 30, 0.1, 0.25, 0.5, 0.75, 0.9, -200, -37, -9, -1])
def test_cut_file_reads_a_prefix(recorded, tmp_path, cut):
    writer, messages = recorded
    data = writer.mcap_path.read_bytes()
    end = int(len(data) * cut) if isinstance(cut, float) else cut % len(data)
    path = tmp_path / 'cut.mcap'
    path.write_bytes(data[:end])
    bag = open_bag(path)
    assert bag.truncated
    got = list(bag.messages())
    assert [m.data for m in got] == [data for *_, data in messages[:len(got)]]
    if isinstance(cut, float) and cut >= 0.5:
        assert got
    if cut < 0:
        assert len(got) == len(messages)  # the cut is in the summary; all chunks are intact


def test_damaged_tail_reads_a_prefix(recorded, tmp_path):
    writer, messages = recorded
    data = bytearray(writer.mcap_path.read_bytes())
    start = len(data) // 2
    # what a crash can leave: zeros after the last good block
    data[start:] = bytes(len(data) - start)
    path = tmp_path / 'zeroed.mcap'
    path.write_bytes(bytes(data))
    bag = open_bag(path)
    assert bag.truncated
    got = list(bag.messages())
    assert 0 < len(got) < len(messages)
    assert [m.data for m in got] == [data for *_, data in messages[:len(got)]]


KILLED_WRITER = textwrap.dedent('''
    import os, signal, sys
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from lqgame_ros.bag import BagWriter

    flushed = int(sys.argv[2])
    writer = BagWriter(sys.argv[1], chunk_size=4096)
    writer.add_topic('/lqgame/status', 'std_msgs/msg/String', {'depth': 5})
    writer.add_metadata('lqgame', {'game': 'name: killed'})
    for i in range(flushed + 3):
        writer.write('/lqgame/status', serialize_message(String(data=f'event {i}')),
                     (i + 1) * 1000)
        if i + 1 == flushed:
            writer.flush()
    os.kill(os.getpid(), signal.SIGKILL)
''')


@pytest.mark.parametrize('flushed', [0, 150])
def test_sigkilled_recording(tmp_path, flushed):
    directory = tmp_path / 'killed'
    proc = subprocess.run([sys.executable, '-c', KILLED_WRITER, str(directory), str(flushed)],
                          capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()

    # Every message of a finished chunk survives; the last 3 were still in the open chunk.
    bag = open_bag(directory)
    assert bag.truncated
    assert bag.metadata['lqgame'] == {'game': 'name: killed'}
    got = [m.message.data for m in bag.messages()]
    assert got == [f'event {i}' for i in range(flushed)]

    # The provisional end marker and metadata.yaml let rosbags open it, with correct counts.
    for path in (directory, bag.path):
        with Reader(path) as reader:
            assert reader.message_count == flushed
            decoded = [TYPESTORE.deserialize_cdr(raw, c.msgtype).data for c, _,
                       raw in reader.messages()]
        assert decoded == got


def test_writer_memory_is_one_chunk(tmp_path):
    chunk_size = 64 * 1024
    payloads = [cdr(String(data=f'x{i:05d}')) for i in range(100)]
    record = 31 + max(map(len, payloads))  # opcode, length, channel, sequence, two times
    with BagWriter(tmp_path / 'long', chunk_size=chunk_size, compression='none') as writer:
        writer.add_topic('/lqgame/status', 'std_msgs/msg/String')
        builder = writer._writer._Writer__chunk_builder  # the mcap Writer's only growing buffer
        submitted = 0
        for i in range(40_000):  # about 27 chunks
            writer.write('/lqgame/status', payloads[i % 100], i)
            submitted += 31 + len(payloads[i % 100])
            assert builder.count <= chunk_size + record
            if i % 1000 == 999:
                assert os.path.getsize(writer.mcap_path) >= submitted - chunk_size - record
    assert open_bag(writer.path).message_counts == {'/lqgame/status': 40_000}


def test_empty_recording_is_fine(tmp_path):
    with BagWriter(tmp_path / 'empty') as writer:
        writer.add_topic('/lqgame/state', 'sensor_msgs/msg/JointState')
    bag = open_bag(writer.path)
    assert (bag.truncated, bag.topics, bag.message_counts) == \
        (False, {'/lqgame/state': 'sensor_msgs/msg/JointState'}, {'/lqgame/state': 0})
    assert list(bag.messages()) == []
    with Reader(writer.path) as reader:
        assert reader.message_count == 0
        assert [c.topic for c in reader.connections] == ['/lqgame/state']


def test_close_is_idempotent_and_final(tmp_path):
    writer = BagWriter(tmp_path / 'twice')
    writer.add_topic('/lqgame/status', 'std_msgs/msg/String')
    writer.write('/lqgame/status', cdr(String(data='a')), 5)
    writer.close()
    size = writer.mcap_path.stat().st_size
    writer.close()
    assert writer.mcap_path.stat().st_size == size
    with pytest.raises(BagError, match='closed'):
        writer.write('/lqgame/status', cdr(String(data='b')), 6)
    shutil.copy(writer.mcap_path, tmp_path / 'copy.mcap')
    assert not open_bag(tmp_path / 'copy.mcap').truncated


def test_writer_refusals(tmp_path):
    (tmp_path / 'busy').mkdir()
    (tmp_path / 'busy' / 'file').write_text('x')
    with pytest.raises(BagError, match='not an empty directory'):
        BagWriter(tmp_path / 'busy')
    with BagWriter(tmp_path / 'ok') as writer:
        with pytest.raises(BagError, match='not added'):
            writer.write('/nope', b'', 0)
        with pytest.raises(BagError, match='qos.reliability'):
            writer.add_topic('/a', 'std_msgs/msg/String', {'reliability': 'sometimes'})
        with pytest.raises(BagError, match='not a message type'):
            writer.add_topic('/a', 'std_msgs/String')
        with pytest.raises(BagError, match='no .msg file'):
            writer.add_topic('/a', 'nonexistent_msgs/msg/Thing')
        writer.add_topic('/a', 'std_msgs/msg/String')
        with pytest.raises(BagError, match='already added'):
            writer.add_topic('/a', 'sensor_msgs/msg/JointState')
        writer.write('/a', cdr(String(data='late')), 10)
        with pytest.raises(BagError, match='must not decrease'):
            writer.write('/a', cdr(String(data='early')), 9)


def test_reader_errors(tmp_path):
    with pytest.raises(BagError, match='no such file or directory'):
        open_bag(tmp_path / 'missing')
    (tmp_path / 'empty.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='empty'):
        open_bag(tmp_path / 'empty.mcap')
    (tmp_path / 'text.mcap').write_text('rosbag2_bagfile_information: {}\n')
    with pytest.raises(BagError, match='not an MCAP file'):
        open_bag(tmp_path / 'text.mcap')
    (tmp_path / 'nomcap').mkdir()
    (tmp_path / 'nomcap' / 'metadata.yaml').write_text('x: 1\n')
    with pytest.raises(BagError, match='no .mcap file'):
        open_bag(tmp_path / 'nomcap')


RECORD = '`lqgame run GAME --stages S --record DIR`'
WHAT_A_RECORDING_IS = ('a recording is a directory with metadata.yaml and one .mcap file, '
                       f'made by {RECORD}')


def test_reader_errors_say_what_a_recording_is(tmp_path):
    """Each 'not a recording' message ends with what a recording is or how to make one."""
    game = tmp_path / 'game.yaml'
    game.write_text('A: [[1]]\n')
    text = tmp_path / 'notes.txt'
    text.write_text('not a recording\n')
    (tmp_path / 'empty.mcap').write_bytes(b'')
    (tmp_path / 'nomcap').mkdir()
    cases = [
        (tmp_path / 'missing',
         f'no such file or directory; check the path (recordings are made by {RECORD})'),
        (game,
         'not an MCAP file (bad magic bytes); this looks like a game file, not a recording '
         f'({RECORD} '
         'records a run of it)'),
        (text, f'not an MCAP file (bad magic bytes); {WHAT_A_RECORDING_IS}'),
        (tmp_path / 'empty.mcap',
         f'the file is empty; the recording never started (record again with {RECORD})'),
        (tmp_path / 'nomcap', f'the directory holds no .mcap file; {WHAT_A_RECORDING_IS}'),
    ]
    for path, tail in cases:
        with pytest.raises(BagError) as info:
            open_bag(path)
        assert str(info.value) == f'{path}: {tail}'


def test_writer_refuses_a_used_directory_with_hint(tmp_path):
    (tmp_path / 'used').mkdir()
    (tmp_path / 'used' / 'x').write_text('x')
    with pytest.raises(BagError,
                       match='already exists and is not an empty directory; '
                             'choose a new directory'):
        BagWriter(tmp_path / 'used')


def test_evaluate_cli_not_a_recording_one_line(tmp_path, capsys):
    from lqgame_ros import cli
    game = tmp_path / 'g.yaml'
    game.write_text('A: [[1]]\n')
    nogame = tmp_path / 'nogame'
    with BagWriter(nogame) as w:
        w.add_topic('/lqgame/state', 'sensor_msgs/msg/JointState')
    for path, tail in [(game, 'this looks like a game file, not a recording'),
                       (tmp_path / 'nope', f'(recordings are made by {RECORD})'),
                       (nogame, f'; is it an lqgame recording? {RECORD} makes one')]:
        assert cli.main(['evaluate', str(path)]) == 2
        out, err = capsys.readouterr()
        assert out == '' and 'Traceback' not in err
        assert len(err.splitlines()) == 1 and err.startswith(f'lqgame evaluate: {path}'), err
        assert tail in err, err

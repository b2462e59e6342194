"""
The contract's constants and CDR decoding, without ROS: topics, QoS, node names, exit codes.

``docs/protocol.md`` is the contract; this module is its table of names.
QoS settings are plain dicts (the form :class:`lqgame_ros.bag.BagWriter`
records); :mod:`lqgame_ros.runtime.common` turns them into rclpy profiles.
The message layouts are in :mod:`.codec` (vectors) and :mod:`.events` (JSON).
"""

import struct
from typing import NamedTuple

from ..core.text import horizon_json, horizon_text, horizon_value  # noqa: F401 (this API)

__all__ = [
    'GAME_TOPIC', 'STATE_TOPIC', 'OUTPUT_TOPIC', 'STATUS_TOPIC', 'CONTROL_PREFIX',
    'RECORDER_READY_TOPIC', 'RECORDER_PROGRESS_TOPIC', 'PROGRESS_EVERY', 'control_topic',
    'JOINT_STATE', 'STRING', 'QOS', 'qos_for_topic', 'PLANT_NODE', 'RECORDER_NODE', 'player_node',
    'decode_vector', 'decode_string', 'horizon_value', 'horizon_text', 'horizon_json', 'Vector',
    'ON_TIMEOUT', 'PROGRESS_PREFIX', 'EXIT_OK', 'EXIT_ABORTED', 'EXIT_BAD_INPUT', 'EXIT_FAULTS',
    'EXIT_INTERRUPTED', 'HELLO_TOPIC', 'DISTURBANCE_TOPIC', 'is_vector_topic', 'FAILED_TOPIC',
    'EXIT_LOST', 'NODE_TABLE', 'NODE_KINDS', 'NODE_MODULES',
]

GAME_TOPIC = '/lqgame/game'
STATE_TOPIC = '/lqgame/state'
OUTPUT_TOPIC = '/lqgame/output'
STATUS_TOPIC = '/lqgame/status'
CONTROL_PREFIX = '/lqgame/control/'
RECORDER_READY_TOPIC = '/lqgame/recorder/ready'
RECORDER_PROGRESS_TOPIC = '/lqgame/recorder/progress'
HELLO_TOPIC = '/lqgame/hello'
DISTURBANCE_TOPIC = '/lqgame/disturbance'
FAILED_TOPIC = '/lqgame/failed'
PROGRESS_EVERY = 16   # the recorder reports its progress every this many output stages

JOINT_STATE = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'

PLANT_NODE = 'lqgame_plant'
RECORDER_NODE = 'lqgame_recorder'

# The node kinds of a run: kind -> (its module, ``python -m`` runs it; its node class). The one
# table of them: the launcher's command lines, ``lqgame node``, the container and the run
# options' ``nodes`` take the kinds from it.
NODE_TABLE = {
    'plant': ('lqgame_ros.runtime.plant', 'PlantNode'),
    'player': ('lqgame_ros.runtime.player', 'PlayerNode'),
    'recorder': ('lqgame_ros.runtime.recorder', 'RecorderNode'),
}
NODE_KINDS = tuple(NODE_TABLE)
NODE_MODULES = {kind: module for kind, (module, _) in NODE_TABLE.items()}

ON_TIMEOUT = ('abort', 'hold', 'zero')

# A line the plant writes on stderr (only when asked to, from a timer) for the launcher.
PROGRESS_PREFIX = 'lqgame-progress'

# Exit codes of the nodes.
EXIT_OK = 0             # finished (plant: every stage played, no fault)
EXIT_ABORTED = 1        # plant: run aborted (fault under on_timeout=abort, startup failure)
EXIT_BAD_INPUT = 2      # bad parameters or game file
EXIT_FAULTS = 3         # plant: every stage played, but with faults (on_timeout hold/zero)
EXIT_LOST = 4           # player: heard nothing of its run's plant for plant_lost_s after the start
EXIT_INTERRUPTED = 130  # SIGINT/SIGTERM before the end (recorder: 0, it finalised the bag)

# Depth of the streams: the recorder is not in the lockstep loop, so a
# reliable keep_last history must absorb the most it may fall behind.
STREAM_DEPTH = 1000
STATUS_DEPTH = 200
HELLO_DEPTH = 64

QOS = {
    'latched': {'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                'durability': 'transient_local'},
    'status': {'history': 'keep_last', 'depth': STATUS_DEPTH, 'reliability': 'reliable',
               'durability': 'transient_local'},
    'stream': {'history': 'keep_last', 'depth': STREAM_DEPTH, 'reliability': 'reliable',
               'durability': 'volatile'},
    # one topic for every player's hello: a late reader gets each player's last HELLO_DEPTH
    'hello': {'history': 'keep_last', 'depth': HELLO_DEPTH, 'reliability': 'reliable',
              'durability': 'transient_local'},
}


def control_topic(player):
    return CONTROL_PREFIX + player


def player_node(player):
    return f'lqgame_player_{player}'


def is_vector_topic(topic):
    """
    Return True for the JointState streams.

    State, output, disturbance and every control topic.
    """
    return topic in (STATE_TOPIC, OUTPUT_TOPIC,
                     DISTURBANCE_TOPIC) or topic.startswith(CONTROL_PREFIX)


def qos_for_topic(topic):
    """Return the contract's QoS (as a dict) of a topic of the wire contract, else ``None``."""
    if topic in (GAME_TOPIC, RECORDER_READY_TOPIC):
        return dict(QOS['latched'])
    if topic in (HELLO_TOPIC, FAILED_TOPIC):
        return dict(QOS['hello'])
    if topic in (STATUS_TOPIC, RECORDER_PROGRESS_TOPIC):
        return dict(QOS['status'])
    if is_vector_topic(topic):
        return dict(QOS['stream'])
    return None


# --------------------------------------------------------------------------- CDR

_U32 = {True: struct.Struct('<I'), False: struct.Struct('>I')}
_I32 = {True: struct.Struct('<i'), False: struct.Struct('>i')}


def _endian(data):
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError('not a plain CDR message (unknown encapsulation)')
    return data[1] == 1


def decode_string(data):
    """Decode a CDR ``std_msgs/msg/String``."""
    le = _endian(data)
    n = _U32[le].unpack_from(data, 4)[0]
    return bytes(data[8:8 + n]).rstrip(b'\0').decode('utf-8')


class Vector(NamedTuple):
    """
    A decoded JointState: ``header.stamp``.

    Stage, nanosec; ``header.frame_id``, ``name``, ``position``.

    ``extra`` is the lengths of ``velocity`` and ``effort``.
    """

    stage: int
    nanosec: int
    frame: str
    names: list
    position: tuple
    extra: tuple = (0, 0)


def decode_vector(data):
    """
    Decode a CDR ``sensor_msgs/msg/JointState`` fast into a :class:`Vector`.

    ``position`` is a tuple of floats; of velocity and effort only their lengths are returned.
    Raises ``ValueError`` (or ``struct.error``, ``UnicodeDecodeError``) on
    malformed data.
    """
    le = _endian(data)
    u32 = _U32[le]
    body = memoryview(data)[4:]
    sec = _I32[le].unpack_from(body, 0)[0]
    nanosec = u32.unpack_from(body, 4)[0]
    off = 8
    n = u32.unpack_from(body, off)[0]
    frame = bytes(body[off + 4:off + 4 + n]).rstrip(b'\0').decode('utf-8')
    off += 4 + n
    off = (off + 3) & ~3
    count = u32.unpack_from(body, off)[0]
    off += 4
    names = []
    for _ in range(count):
        off = (off + 3) & ~3
        n = u32.unpack_from(body, off)[0]
        names.append(bytes(body[off + 4:off + 4 + n]).rstrip(b'\0').decode('utf-8'))
        off += 4 + n
    off = (off + 3) & ~3
    count = u32.unpack_from(body, off)[0]
    off += 4
    if count:
        off = (off + 7) & ~7
    if off + 8 * count > len(body):
        raise ValueError('truncated JointState')
    position = struct.unpack_from(('<' if le else '>') + f'{count}d', body, off)
    off += 8 * count
    extra = []
    for _ in range(2):  # velocity, effort: only their lengths
        off = (off + 3) & ~3
        if off + 4 > len(body):
            raise ValueError('truncated JointState')
        k = u32.unpack_from(body, off)[0]
        off += 4
        if k:
            off = (off + 7) & ~7
        if off + 8 * k > len(body):
            raise ValueError('truncated JointState')
        off += 8 * k
        extra.append(k)
    return Vector(sec, nanosec, frame, names, position, tuple(extra))

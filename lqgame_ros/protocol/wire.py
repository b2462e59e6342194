"""The ROS 2 wire contract without ROS: names, QoS, CDR.

This module imports no ROS code, so ``lqgame evaluate`` and the launcher stay
importable (and fast) without rclpy. QoS settings are plain dicts (the form
:class:`lqgame_ros.bag.BagWriter` records); :mod:`.common` turns them into
rclpy profiles.

Extensions of the contract (nothing in section 5 changes):

Start-up handshake
    1. The plant publishes the game (latched) and a latched ``/lqgame/status``
       ``waiting`` event: the players, and how many subscribers each control
       topic needs before its player may say hello (1 + 1 if a recorder is
       awaited).
    2. A player with the game and its gains whose state subscription is
       matched and whose control publisher has that many subscribers sends its
       hello: a stage-0 control ``name=['horizon'], position=[T^i]`` (``inf``
       allowed). Only once, unless more subscribers match before stage 1. If
       a recorder is awaited, the player first waits for its run's recorder
       ready message (step 3) and for that node's subscription to its control
       topic in its graph: a second plant subscribed to the same control topic
       would otherwise make up the count.
    3. The recorder, once its subscriptions to every topic (controls from the
       game message) have a publisher, publishes ``/lqgame/recorder/ready``
       (latched std_msgs/String, JSON ``{"state": "ready", ...}``).
    4. The plant starts (``start`` event, then x_1) when it has every hello,
       the recorder's ready (if ``wait_for_recorder``), and its own state
       publisher has N (+1) subscribers and output/status one each (+1).

Recorder flow control (the plant does not wait for the recorder in the
lockstep, and a reader that falls more than its history depth, 1000 samples,
behind loses samples): the recorder publishes ``/lqgame/recorder/progress``
(std_msgs/String, status QoS, JSON ``{"run_id": ..., "stage": t}``) after
writing every :data:`PROGRESS_EVERY`-th output y_t of its run. A plant with
``wait_for_recorder`` and ``recorder_window`` W > 0 does not publish x_t
while ``t - stage > W``; it goes on once the recorder is within W/2, or
after ``timeout_s`` without enough progress (a ``recorder_behind`` status
event; no more waiting in that run).

Shutdown (a reliable sample dies with its writer, and Fast DDS 2.14 can
deadlock when participants are torn down while peers leave): the plant's
``done`` event carries ``expect``, the last stage each topic carries; the
recorder closes the bag once it has all of it and publishes ``{"state":
"closed"}``; players leave on ``done`` once the recorder has closed (at
once without a recorder); the recorder leaves once the players are gone, and
the plant, which wrote its result already, last.

Run ids (two plants on one domain, a plant restarted: players never mix runs)
    Every status event carries the plant's ``run_id`` (section 5 already);
    the ``waiting`` event also carries ``game_sha256``, the SHA-256 of the
    /lqgame/game text, which stays the plain game YAML. Every JointState an
    lqgame node publishes (state, output, hello, control) ends its ``name``
    list with ONE extra entry ``run_id=<run id>`` after the component labels
    (so ``len(name) == len(position) + 1``; code that zips names with
    positions is unaffected). ``header.frame_id`` keeps meaning "sender".
    A vector without that entry is untagged: accepted as before (hand-written
    senders, old recordings).

    * Plant: rejects (reason ``run``, never applied) a control or hello tagged
      with another run id.
    * Player: binds to the run of its ``run_id`` parameter (the launcher sets
      it), else to the first ``waiting`` event it sees; it takes the game from
      /lqgame/game only if its digest is the bound run's ``game_sha256``;
      ignores states tagged with another run id and a second plant's
      ``waiting`` while its run is in progress. With ``exit_on_done:=false`` it
      re-binds once its run is ``done``: a ``waiting`` event of a new run
      (a restarted plant) resets it, and it says hello to the new run.
      A run whose ``waiting`` event has ``game_sha256`` (a plant that tags
      every vector) gets its states checked exactly: ``name`` is
      ``x1..xn, run_id=<run>`` (else reason ``run``, ``untagged`` or
      ``names``), frame_id ``plant`` (``sender``), an integer stamp in 1..S
      (``stage``), n finite values (``size``, ``non-finite``), a stage not
      answered yet (``stale``); bytes that do not decode as a JointState
      (published raw) are ``malformed``, for controls at the plant too. A
      rejected state is counted by reason and named in the log
      (rate-limited), never answered.
    * Recorder: bound the same way (``run_id`` parameter, else the first
      ``waiting``/``start`` event); it does not write vectors tagged with, or
      status events of, another run, nor a /lqgame/game other than the bound
      run's (its ``game_sha256``), nor state/output vectors the run's plant
      cannot have sent (the player's checks but ``stale``); it counts them in
      the MCAP metadata record ``lqgame_rejected``. Its ready/closed messages
      carry the ``run_id``. Plant and players ignore a recorder's ready/closed
      of another run.
    * ``lqgame evaluate`` skips vectors tagged with a run id that is not the
      recording's (the start event's).
"""

import json
import struct

from ..core.text import horizon_text, horizon_value  # noqa: F401 (part of this module's API)
from ..jsonutil import jsonable as _plain

__all__ = [
    'GAME_TOPIC', 'STATE_TOPIC', 'OUTPUT_TOPIC', 'STATUS_TOPIC', 'CONTROL_PREFIX',
    'RECORDER_READY_TOPIC', 'RECORDER_PROGRESS_TOPIC', 'PROGRESS_EVERY', 'control_topic', 'player_of_topic',
    'JOINT_STATE', 'STRING', 'QOS', 'qos_for_topic', 'PLANT_NODE', 'RECORDER_NODE', 'player_node',
    'decode_vector', 'decode_string', 'stamp_of', 'event_json', 'horizon_value', 'horizon_text',
    'parse_event', 'ON_TIMEOUT', 'PROGRESS_PREFIX', 'EXIT_OK', 'EXIT_ABORTED', 'EXIT_BAD_INPUT',
    'EXIT_FAULTS', 'EXIT_INTERRUPTED', 'RUN_TAG', 'run_tag', 'run_of', 'game_digest',
]

GAME_TOPIC = '/lqgame/game'
STATE_TOPIC = '/lqgame/state'
OUTPUT_TOPIC = '/lqgame/output'
STATUS_TOPIC = '/lqgame/status'
CONTROL_PREFIX = '/lqgame/control/'
RECORDER_READY_TOPIC = '/lqgame/recorder/ready'
RECORDER_PROGRESS_TOPIC = '/lqgame/recorder/progress'
PROGRESS_EVERY = 16   # the recorder reports its progress every this many output stages

JOINT_STATE = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'

PLANT_NODE = 'lqgame_plant'
RECORDER_NODE = 'lqgame_recorder'

ON_TIMEOUT = ('abort', 'hold', 'zero')

# A line the plant writes on stderr (only when asked to, from a timer) for the launcher.
PROGRESS_PREFIX = 'lqgame-progress'

# Exit codes of the nodes.
EXIT_OK = 0             # finished (plant: every stage played, no fault)
EXIT_ABORTED = 1        # plant: run aborted (fault under on_timeout=abort, startup failure)
EXIT_BAD_INPUT = 2      # bad parameters or game file
EXIT_FAULTS = 3         # plant: every stage played, but with faults (on_timeout hold/zero)
EXIT_INTERRUPTED = 130  # SIGINT/SIGTERM before the end (recorder: 0, it finalised the bag)

# Depth of the streams: the recorder is not in the lockstep loop, so a
# reliable keep_last history must absorb the most it may fall behind.
STREAM_DEPTH = 1000
STATUS_DEPTH = 200

QOS = {
    'latched': {'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
                'durability': 'transient_local'},
    'status': {'history': 'keep_last', 'depth': STATUS_DEPTH, 'reliability': 'reliable',
               'durability': 'transient_local'},
    'stream': {'history': 'keep_last', 'depth': STREAM_DEPTH, 'reliability': 'reliable',
               'durability': 'volatile'},
}


RUN_TAG = 'run_id='


def run_tag(run_id):
    """The trailing JointState ``name`` entry that tags a vector with its run."""
    return RUN_TAG + str(run_id)


def run_of(names):
    """The run id a JointState ``name`` list is tagged with (its last entry), or ``None`` if untagged."""
    if names:
        last = names[-1]
        if last.startswith(RUN_TAG):
            return last[len(RUN_TAG):]
    return None


def game_digest(text):
    """SHA-256 (hex) of a /lqgame/game text, as the ``waiting`` event's ``game_sha256`` carries it."""
    import hashlib
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


def control_topic(player):
    return CONTROL_PREFIX + player


def player_of_topic(topic):
    """``'/lqgame/control/p1'`` -> ``'p1'``; ``None`` for other topics."""
    return topic[len(CONTROL_PREFIX):] if topic.startswith(CONTROL_PREFIX) else None


def player_node(player):
    return f'lqgame_player_{player}'


def qos_for_topic(topic):
    """The contract's QoS (as a dict) of a topic of the wire contract, else ``None``."""
    if topic in (GAME_TOPIC, RECORDER_READY_TOPIC):
        return dict(QOS['latched'])
    if topic in (STATUS_TOPIC, RECORDER_PROGRESS_TOPIC):
        return dict(QOS['status'])
    if topic in (STATE_TOPIC, OUTPUT_TOPIC) or topic.startswith(CONTROL_PREFIX):
        return dict(QOS['stream'])
    return None


def event_json(event, run_id, **fields):
    """One status event: compact JSON with ``event`` and ``run_id`` first; inf/nan as strings."""
    return json.dumps({'event': event, 'run_id': run_id, **_plain(fields)}, separators=(',', ':'),
                      allow_nan=False)


# --------------------------------------------------------------------------- CDR

_U32 = {True: struct.Struct('<I'), False: struct.Struct('>I')}
_I32 = {True: struct.Struct('<i'), False: struct.Struct('>i')}


def _endian(data):
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError('not a plain CDR message (unknown encapsulation)')
    return data[1] == 1


def stamp_of(data):
    """``header.stamp.sec`` of a serialized message starting with a std_msgs/Header."""
    return _I32[_endian(data)].unpack_from(data, 4)[0]


def decode_string(data):
    """Decode a CDR ``std_msgs/msg/String``."""
    le = _endian(data)
    n = _U32[le].unpack_from(data, 4)[0]
    return bytes(data[8:8 + n]).rstrip(b'\0').decode('utf-8')


def decode_vector(data):
    """Decode a CDR ``sensor_msgs/msg/JointState`` fast: ``(stage, frame_id, names, position)``.

    ``position`` is a tuple of floats; velocity and effort are not returned.
    Raises ``ValueError`` (or ``struct.error``) on malformed data.
    """
    le = _endian(data)
    u32 = _U32[le]
    body = memoryview(data)[4:]
    sec = _I32[le].unpack_from(body, 0)[0]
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
    return sec, frame, names, position


def parse_event(text):
    """A status event (JSON object) from its text; ``ValueError`` if it is not one."""
    event = json.loads(text)
    if not isinstance(event, dict) or 'event' not in event:
        raise ValueError('not a status event')
    return event

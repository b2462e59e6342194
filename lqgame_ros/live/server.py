"""
The Foxglove WebSocket server of a watcher: its channels and what is logged on them.

A thin shell over the Foxglove SDK for Python (``foxglove-sdk``): one
``foxglove.Context`` per server, so that only its channels are served. The
SDK queues each client's messages (``message_backlog_size`` of them) and drops
that client's oldest when its queue is full: :meth:`LiveServer.log` never
waits for a client, so a slow or vanished client loses its own messages,
never the run's.

The server listens only from :meth:`LiveServer.start`: a client that connects
then is advertised every channel created so far in one message. (With
foxglove-sdk 0.30.3, a channel created while a client is connected can be
lost to that client: its subscription may arrive before the server knows the
channel, and is refused. So the watcher creates a run's channels first.)
"""

import collections
import json
import time

from ..bag import message_definition
from ..protocol import wire
from .address import require_sdk
from .channels import COST_SCHEMA, COST_TOPIC, EVENTS_SCHEMA, EVENTS_TOPIC

__all__ = ['LiveServer', 'BACKLOG']

BACKLOG = 16384  # messages queued per client before its oldest are dropped
SETTLE_S = 1.0  # a client subscribes to its topics in one burst: this long without a new one


def _subscriptions(foxglove):
    """Return the SDK server listener that notes when the last subscription arrived."""

    class Subscriptions(foxglove.websocket.ServerListener):
        """The other callbacks are the SDK's no-ops."""

        last = None   # monotonic seconds

        def on_subscribe(self, client, channel):
            self.last = time.monotonic()

    return Subscriptions()


class LiveServer:
    """
    A Foxglove WebSocket server of lqgame channels.

    Parameters
    ----------
    host, port : str, int
        Where to listen (checked by :func:`lqgame_ros.live.address.check_address` first).
    name : str, optional
        The server's name, shown by the app.

    Raises
    ------
    InputError
        The SDK is missing.

    """

    def __init__(self, host, port, name='lqgame'):
        foxglove = require_sdk()
        self._fox = foxglove
        self.host, self.port, self.name = host, port, name
        self.context = foxglove.Context()
        self.channels = {}
        self.server = None
        self.stopped = False
        self._held = None
        self.subscriptions = _subscriptions(foxglove)
        self.json_channel(COST_TOPIC, COST_SCHEMA)
        self.json_channel(EVENTS_TOPIC, EVENTS_SCHEMA)

    def start(self):
        """
        Listen for clients (once; again after :meth:`stop` does nothing).

        Raises
        ------
        RuntimeError
            The SDK could not bind (the port was taken since it was checked).

        """
        if (
            self.server is None and not self.stopped
        ):  # the stream channels of a run first: see above
            self.server = self._fox.start_server(
                name=self.name, host=self.host, port=self.port, context=self.context,
                message_backlog_size=BACKLOG, server_listener=self.subscriptions)
            self.port = self.server.port

    @property
    def listening(self):
        """Return True while clients can connect."""
        return self.server is not None

    def ros_channel(self, topic, msgtype):
        """Return the channel of a ROS topic (``ros2msg`` schema, ``cdr``), created once."""
        ch = self.channels.get(topic)
        if ch is None:
            schema = self._fox.Schema(
                name=msgtype, encoding='ros2msg', data=message_definition(msgtype).encode('utf-8')
            )
            ch = self.channels[topic] = self._fox.Channel(
                topic, schema=schema, message_encoding='cdr', context=self.context
            )
        return ch

    def json_channel(self, topic, schema):
        """Return a JSON channel with a JSON schema, created once."""
        ch = self.channels.get(topic)
        if ch is None:
            fs = self._fox.Schema(
                name=schema['title'],
                encoding='jsonschema',
                data=json.dumps(schema).encode('utf-8'),
            )
            ch = self.channels[topic] = self._fox.Channel(
                topic, schema=fs, message_encoding='json', context=self.context
            )
        return ch

    def log(self, topic, data, log_time_ns=None):
        """Log raw bytes (CDR) on a channel already created; never waits for a client."""
        entry = (self.channels[topic].base, bytes(data),
                 time.time_ns() if log_time_ns is None else log_time_ns)
        if self._held is None:
            entry[0].log(entry[1], entry[2])
        else:
            self._held.append(entry)

    def log_json(self, topic, obj, log_time_ns=None):
        """Log a JSON object (or its JSON text, encoded: ``bytes``) on a JSON channel."""
        data = (obj if isinstance(obj, bytes)
                else json.dumps(obj, separators=(',', ':'), allow_nan=False).encode('utf-8'))
        self.log(topic, data, log_time_ns)

    def hold(self):
        """
        Keep what is logged from now on until :meth:`release` hands it to the SDK, in bursts.

        The SDK's sending threads sleep when idle, and waking them for each
        message costs far more than sending it (docs/benchmarks.md): the watcher
        logs a tick's messages together.
        """
        if self._held is None:
            self._held = collections.deque()

    def release(self, limit=None):
        """
        Log what :meth:`hold` kept, in order: all of it, or the oldest ``limit`` messages.

        Once nothing is kept, log at once again; return the number still kept. A
        limit keeps a burst (a watcher catching up after the run took the CPU)
        within what a client that keeps up with the run reads before its
        backlog (:data:`BACKLOG`) fills.
        """
        held = self._held
        if held is None:
            return 0
        for _ in range(len(held) if limit is None else min(limit, len(held))):
            base, data, log_time = held.popleft()
            base.log(data, log_time)
        if not held:
            self._held = None
        return len(held)

    @property
    def held(self):
        """Return the number of messages :meth:`hold` keeps."""
        return 0 if self._held is None else len(self._held)

    def ros_types(self, topics):
        """Create the channels of ``{topic: msgtype}``."""
        for topic, msgtype in topics.items():
            self.ros_channel(topic, msgtype)

    def has_clients(self, topic):
        """Return True if a client subscribes to ``topic``."""
        ch = self.channels.get(topic)
        return ch is not None and ch.has_sinks()

    def client_settled(self, topic):
        """
        Return True once a client subscribes to ``topic`` and to every stream, or to no more.

        A client sends its subscriptions together once it is advertised the channels: settled
        at once when every vector channel (state, output, controls) has a subscriber, else
        after :data:`SETTLE_S` without a new subscription (a client that wants only some).
        """
        if not self.has_clients(topic):
            return False
        if all(ch.has_sinks() for t, ch in self.channels.items() if wire.is_vector_topic(t)):
            return True
        last = self.subscriptions.last
        return last is not None and time.monotonic() - last >= SETTLE_S

    def stop(self):
        """Stop serving (idempotent)."""
        self.stopped = True
        if self.server is not None:
            self.server.stop()
            self.server = None


def vector_type(topic):
    """Return the message type of an lqgame topic (JointState or String)."""
    return wire.JOINT_STATE if wire.is_vector_topic(topic) else wire.STRING

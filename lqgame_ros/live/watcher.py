"""
Serve one run's lqgame topics to Foxglove clients while it plays: the watcher node.

It subscribes like any observer (raw: the CDR bytes as they arrived are
forwarded, never re-encoded) and hands every message to a
:class:`~lqgame_ros.live.view.RunView`, which binds to one run (the
``run_id`` parameter, else the first ``waiting``/``start`` event; with
``follow``, the next run once it is done), checks it (``key_file``: only
messages whose MAC checks are served) and serves it with the derived
channels.

Start-up: the server listens once every channel of the run exists (at once
when the ``players`` parameter names them, else once the run's game is
known: with foxglove-sdk 0.30.3 a channel created while a client is
connected can be lost to it). The state and output subscriptions are created
only once every control subscription has matched its publisher, every
player's hello counts this node among its control's readers (at most
:data:`COUNTED_WAIT_S`) and a client subscribes to the state (or
``client_wait_s`` has passed), so a plant that waits for this node's state
subscription (its ``wait_for_readers`` parameter) starts after the watcher
can see every stream, and a client connected by then sees stage 1. With
``follow`` the plant's streams are dropped when a run is done and made
again for the next run in the same way.

Cheap beside the run: no executor sees its subscriptions
(:class:`PolledSubscription`), so no message wakes this process's Python:
the node's one timer takes every topic's messages every :data:`POLL_S`,
each with the time DDS received it, serves them in that order (a topic's
stream messages on one short path, the JSON topics in their place among
them) and hands the tick's messages to the SDK together
(:meth:`LiveServer.hold`): no SDK wake-up per message either. Its work
(this node's thread and the SDK's) runs at a raised nice value (``nice``),
so when the CPU is short the run's nodes go first; DDS's receiving keeps
the run's priority (:func:`lower_priority`).
"""

import os
import sys
import time

from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..protocol import wire
from ..runtime.common import (
    HELLO_QOS,
    LATCHED_QOS,
    STATUS_QOS,
    STREAM_QOS,
    LqgameNode,
    Param,
    ParameterError,
    node_main,
)
from ..runtime.plant import key_param, run_id_param
from . import WATCH_NODE
from .address import DEFAULT_HOST, DEFAULT_PORT, check_address
from .server import LiveServer
from .view import RunView

__all__ = ['WatchNode', 'PolledSubscription', 'main', 'PARAMETERS', 'WATCH_NODE']

UNMATCHED_WAIT_S = 2.0  # a run already playing whose control never matches: read the state anyway
COUNTED_WAIT_S = 10.0  # a waiting plant's player whose hello never counts the watcher: go anyway
POLL_S = 0.02  # the timer: serve the queued messages, cost the stages
RELEASE_MAX = 512  # messages handed to the SDK in one tick (25,600 a second; server.BACKLOG)

PARAMETERS = (
    Param('host', DEFAULT_HOST, 'the address the Foxglove server listens on'),
    Param('port', DEFAULT_PORT, 'its port'),
    Param('run_id', '', 'watch this run only (default: the first run that announces itself)',
          kind='any'),
    Param('key_file', '', "the run's key file (an authenticated run: only signed messages are "
          'served)'),
    Param('follow', False, 'after the run is done, serve the next run on the domain too'),
    Param('done_grace_s', 2.0, "after 'done': wait this long at most for messages still in flight "
          '(s)', kind='double'),
    Param('players', '', "the run's players, comma separated (known: the server listens at once)"),
    Param('client_wait_s', 10.0, 'wait this long at most for a client before the run may start '
          '(s; 0: none)', kind='double'),
    Param('nice', 10, "raise the nice value of the watcher's work (its node's and the SDK's "
          "threads, not DDS's) by this much: the run gets the CPU first (0: not)"),
    Param('linger_s', 0.5, 'after the run: serve this long before closing, for the clients to '
          'take the last messages (s)', kind='double'),
)


class WatchNode(LqgameNode):
    """Forwards one run's topics to a Foxglove WebSocket server, with its derived channels."""

    interrupted_exit_code = wire.EXIT_OK

    def __init__(self, node_name=WATCH_NODE, **kwargs):
        super().__init__(node_name, **kwargs)
        p = self.declare_all(PARAMETERS)
        if isinstance(p.port, bool) or not isinstance(p.port, int):
            raise ParameterError(
                'port', f'must be an integer, got {p.port!r}', 'e.g. -p port:=8765'
            )
        check_address(p.host, p.port, field='port')  # in use, not this host's: exit 2 at once
        self.nice = min(19, os.getpriority(os.PRIO_PROCESS, 0) + p.nice) if p.nice else None
        self._lower_priority()
        self.follow, self.done_grace_s, self.linger_s = p.follow, p.done_grace_s, p.linger_s
        self.server = LiveServer(p.host, p.port)
        self.view = RunView(
            self.server,
            key_param(p.key_file),
            run_id_param(p.run_id),
            p.follow,
            warn=self.get_logger().warn,
        )
        self.address = f'ws://{p.host}:{p.port}'
        self.subs = {}    # topic -> PolledSubscription, taken on the timer
        self.game = None
        self.since = None
        self.done_deadline = self.close_at = None
        self._sub(wire.GAME_TOPIC, String, LATCHED_QOS)
        self._sub(wire.STATUS_TOPIC, String, STATUS_QOS)
        self._sub(wire.HELLO_TOPIC, String, HELLO_QOS)
        self._sub(wire.RECORDER_READY_TOPIC, String, LATCHED_QOS)
        self._sub(wire.RECORDER_PROGRESS_TOPIC, String, STATUS_QOS)
        self.timer = self.create_timer(POLL_S, self._on_timer)
        self.client_wait_s, self.client_since, self.client_said = p.client_wait_s, None, False
        players = [n.strip() for n in p.players.split(',') if n.strip()]
        if players:
            for topic in (
                wire.STATE_TOPIC,
                wire.OUTPUT_TOPIC,
                wire.DISTURBANCE_TOPIC,
                *map(wire.control_topic, players),
            ):
                self.server.ros_channel(topic, wire.JOINT_STATE)
            self._listen()
        else:
            self.get_logger().info(
                f'waiting for a run; then serving Foxglove clients on {self.address}'
            )

    def _listen(self):
        """Start the server (once); False if it cannot bind (the node then ends with exit 2)."""
        if self.server.listening:
            return True
        try:
            self.server.start()
        except RuntimeError as err:
            self.get_logger().error(f'cannot serve on {self.address} ({err}); choose another port')
            self.finish(wire.EXIT_BAD_INPUT)
            return False
        self.client_since = time.monotonic()
        self._lower_priority()  # the SDK's threads too
        self.get_logger().info(f'serving Foxglove clients on {self.address}')
        return True

    def _lower_priority(self):
        """Lower the node's and the SDK's threads to ``self.nice`` (:func:`lower_priority`)."""
        if self.nice is not None and not lower_priority(self.nice):
            self.get_logger().warn(f"could not lower the watcher's priority (nice {self.nice})")
            self.nice = None

    def _sub(self, topic, cls, qos):
        if topic not in self.subs:
            self.subs[topic] = PolledSubscription(self, cls, topic, qos)

    def _take(self):
        """Return ``[(topic, CDR bytes, receive time), ...]`` of what DDS holds, in time order."""
        inbox = []
        for topic, sub in self.subs.items():
            sub.take_all(topic, inbox)
        inbox.sort(key=_received)
        return inbox

    def _poll(self):
        """
        Serve the queued messages: a topic's stream messages together, the others in order.

        The JSON topics keep their place among the streams (a ``start`` before its
        stages, a next run's after the last one's).
        """
        inbox = self._take()
        view, streams = self.view, {}
        for topic, data, now in inbox:
            if wire.is_vector_topic(topic):
                streams.setdefault(topic, []).append((data, now))
                continue
            for t, items in streams.items():
                view.take_many(t, items)
            streams = {}
            view.take(topic, data, now)
            if view.game is not None and view.game is not self.game:
                self._new_game()
        for t, items in streams.items():
            view.take_many(t, items)

    def _new_game(self):
        """Listen, and subscribe to the players' controls, once the run's game is known."""
        view = self.view
        self.game, self.since = view.game, time.monotonic()
        if not self._listen():
            return
        self.get_logger().info(
            f'run {view.run_id}: game {self.game.name}, players {", ".join(view.players)}'
        )
        for name in view.players:
            self._sub(wire.control_topic(name), JointState, STREAM_QOS)
        self._check_streams()

    def _check_streams(self):
        """
        Subscribe to the plant's streams once the players' controls reach this node.

        A run already playing (its ``start`` seen): at once if they do, else
        after :data:`UNMATCHED_WAIT_S`. A plant that waits for this node (the
        run not started): once every player's hello counts this node among its
        control's readers (:meth:`RunView.uncounted`), or, every control subscription
        matched, after :data:`COUNTED_WAIT_S` with a warning that names the
        players whose first controls may not reach this node.
        """
        view = self.view
        if view.game is None or view.binding.done or not self.server.listening:
            return  # no run, or one that is done (with ``follow``: until the next one's game)
        if wire.DISTURBANCE_TOPIC in view.streams:
            self._sub(wire.DISTURBANCE_TOPIC, JointState, STREAM_QOS)
        if wire.STATE_TOPIC in self.subs:
            return
        waited = time.monotonic() - self.since
        controls = [self.subs[wire.control_topic(n)] for n in view.players]
        matched = all(sub.get_publisher_count() >= 1 for sub in controls)
        uncounted = view.uncounted()  # see RunView.uncounted: hellos that count this node
        ready = (view.tracker is not None and (waited > UNMATCHED_WAIT_S or matched)
                 or matched and (not uncounted or waited > COUNTED_WAIT_S))
        if not ready or not self._client_here():
            return
        if uncounted and view.tracker is None:
            self.get_logger().warn(
                f'after {COUNTED_WAIT_S:g} s the hellos of {", ".join(uncounted)} do not count '
                'this watcher among their control\'s readers: their first controls may not be '
                'served'
            )
        self._sub(wire.OUTPUT_TOPIC, JointState, STREAM_QOS)
        self._sub(wire.STATE_TOPIC, JointState, STREAM_QOS)

    def _drop_plant_streams(self):
        """
        Unsubscribe from the plant's streams once a run is done (``follow``).

        The next run's plant waits for this node's state subscription: made
        again only once the next run's players count this node among their
        control's readers (:meth:`_check_streams`), it starts no stage whose
        controls this node would not receive.
        """
        for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC, wire.DISTURBANCE_TOPIC):
            sub = self.subs.pop(topic, None)
            if sub is not None:
                sub.destroy()

    def _client_here(self):
        """Return True once a client subscribes to the state, or ``client_wait_s`` has passed."""
        waited = time.monotonic() - self.client_since
        if self.server.client_settled(wire.STATE_TOPIC) or waited >= self.client_wait_s:
            return True
        if not self.client_said:
            self.client_said = True
            self.get_logger().info(
                f'waiting up to {self.client_wait_s:g} s for a Foxglove client on '
                f'{self.address} (then the run goes on without one)'
            )
        return False

    def _on_timer(self):
        self.server.hold()   # the tick's messages go to the SDK together
        try:
            self._poll()
            self.view.flush()
        finally:
            held = self.server.release(RELEASE_MAX)
        now = time.monotonic()
        if held:
            return  # catching up: the run's end (and the close) waits for these
        if self.close_at is not None:
            if now >= self.close_at:
                self.finish(wire.EXIT_OK)
            return
        self._check_streams()
        view = self.view
        if view.done is None:
            return
        if self.done_deadline is None:
            self.done_deadline = now + self.done_grace_s
        if view.everything_seen() or now > self.done_deadline:
            outcome = view.done.get('outcome')
            skipped = view.tracker.skipped if view.tracker is not None else []
            if skipped:
                self.get_logger().warn(f'no cost served for stages {skipped[:10]} (incomplete)')
            self.done_deadline = None
            if self.follow:
                self.get_logger().info(
                    f'run {view.run_id} done ({outcome}); waiting for the next run'
                )
                view.next_run()
                self._drop_plant_streams()
                return
            self.get_logger().info(f'run {view.run_id} done ({outcome})')
            self.close_at = now + self.linger_s

    def close(self):
        """Stop the server (its clients see the connection close)."""
        if self.view.rejections.total:
            self.get_logger().warn(f'not served: {self.view.rejections.text()}')
        self.server.stop()
        for sub in self.subs.values():
            sub.destroy()


class PolledSubscription:
    """
    A raw subscription of ``node`` that no executor sees: its owner takes its messages.

    rclpy's ``Node.create_subscription`` hands every subscription to the
    executor, which wakes the process's Python for each message (a callback,
    the GIL, a wake-up of the executor's thread): most of an observer's CPU
    beside a lockstep run. This keeps rclpy's own subscription handle, outside
    the node's entities: DDS fills its history in DDS's threads, and
    :meth:`take_all` empties it when its owner chooses.
    """

    def __init__(self, node, msg_type, topic, qos):
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.type_support import check_is_valid_msg_type

        check_is_valid_msg_type(msg_type)  # imports its type support
        self.msg_type = msg_type
        with node.handle:
            self.handle = rclpy_implementation.Subscription(
                node.handle, msg_type, topic, qos.get_c_qos_profile()
            )

    def get_publisher_count(self):
        """Return the number of publishers matched."""
        with self.handle:
            return self.handle.get_publisher_count()

    def take_all(self, topic, out):
        """Append ``(topic, CDR bytes, time DDS received it in ns)`` of each message held."""
        take, cls = self.handle.take_message, self.msg_type
        with self.handle:
            while (got := take(cls, True)) is not None:
                out.append((topic, got[0], got[1]['received_timestamp']))

    def destroy(self):
        """Destroy the subscription (before its node)."""
        self.handle.destroy_when_not_in_use()


def _received(entry):
    return entry[2]


def lower_priority(nice):
    """
    Give the threads of this process a nice value of at least ``nice``; False if not allowed.

    Linux keeps a nice value per thread (``os.nice`` changes the caller's only):
    this lowers the node's thread and the SDK's sending threads, not DDS's
    (named ``dds.*``). DDS's receiving must keep up with the run: a sample a
    writer's process left behind in shared memory as it exited, not yet taken
    by a receiving thread kept off the CPU, can be lost (a player's last
    controls were, as the player left at the run's end). Elsewhere, the
    calling thread only.
    """
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = None
    try:
        if tids is None:
            os.nice(max(0, nice - os.nice(0)))
            return True
        for tid in tids:
            try:
                with open(f'/proc/self/task/{tid}/comm') as fh:
                    if fh.read().startswith('dds.'):
                        continue
                if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                    os.setpriority(os.PRIO_PROCESS, tid, nice)
            except (ProcessLookupError, FileNotFoundError):
                continue  # a thread that ended meanwhile
    except OSError:
        return False
    return True


def main(args=None):
    return node_main(WatchNode, args, WATCH_NODE, PARAMETERS, __doc__.strip().splitlines()[0])


if __name__ == '__main__':
    sys.exit(main())

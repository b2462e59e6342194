"""
What a watcher serves of one run, decided message by message. ROS-free.

:class:`RunView` takes each message of the lqgame topics (the CDR bytes as
received, or as recorded) and logs on its server what a watcher serves: the
message itself, unchanged, if it belongs to the bound run and passes the
protocol's checks (:mod:`lqgame_ros.protocol.checks`, with the run's key in
an authenticated run), and the derived channels of :mod:`.channels`. The
watcher node (:mod:`.watcher`) feeds it from its subscriptions, and
:mod:`.recording` from a recording, so both serve the same channels.
"""

import struct
import time

from ..core.errors import GameError
from ..gamefile import loads_game
from ..protocol import wire
from ..protocol.checks import Rejections, Stream, StreamBytes, check_vector
from ..protocol.codec import labels
from ..protocol.events import Refused, RunBinding, game_digest, read_json
from .channels import (
    COST_TOPIC,
    EVENTS_TOPIC,
    ROS_TOPICS_JSON,
    WARNING,
    CostTracker,
    StageClock,
    event_line,
    log_message,
)

__all__ = ['RunView', 'PENDING_MAX']

PENDING_MAX = 64  # JSON messages held until a run is bound (hellos, the recorder's ready)


class RunView:
    """
    One run's messages, checked, forwarded and summed.

    Parameters
    ----------
    server : LiveServer
        Anything with ``ros_channel``, ``log``, ``log_json``.
    key : bytes, optional
        The run's key: only messages with a valid MAC are served.
    run_id : str, optional
        Serve this run only (default: the first that announces itself).
    follow : bool, optional
        Once the run is done, serve the next one.
    stage_times : bool, optional
        Stamp a stage's messages with the stage's time (:class:`~.channels.StageClock`);
        False: with the time given to :meth:`take` (a recording's log time).
    warn : callable, optional
        Called with a line for each refusal worth reporting.

    Attributes
    ----------
    game : Game or None
        The bound run's game, once known.
    done : dict or None
        The run's ``done`` event, once it arrived.
    rejections : Rejections
        What was not served, by topic and reason.

    """

    def __init__(self, server, key=None, run_id=None, follow=False, stage_times=True, warn=None):
        self.server, self.key, self.stage_times = server, key, stage_times
        self.binding = RunBinding(run_id, rebind=follow)
        self.warn = warn or (lambda line: None)
        self.rejections = Rejections(period_s=5.0)
        self.clock = StageClock()
        self.games = {}
        self.pending = []
        for topic in ROS_TOPICS_JSON:
            server.ros_channel(topic, wire.STRING)
        self._reset()

    def _reset(self):
        self.streams = {}
        self.game = None
        self.tracker = None
        self.done = None
        self.started = None      # the run's start event, once it came
        self.seen = {}
        self.times = {}          # stage -> its output's time, until its cost is served
        self.hellos = {}         # player -> its last hello of the run

    @property
    def run_id(self):
        """Return the bound run's id (``None`` before one)."""
        return self.binding.run_id

    @property
    def players(self):
        """Return the names of the bound run's players, or ``None`` before its game is known."""
        return None if self.game is None else list(self.game.names)

    def everything_seen(self):
        """Return True once the run is done and every stream reached the last stage it carries."""
        if self.done is None:
            return False
        expect = self.done.get('expect') or {}
        return all(self.seen.get(topic, 0) >= k for topic, k in expect.items())

    def uncounted(self):
        """
        Return the players whose hello does not yet count one more reader of its control.

        A watcher's control subscription matching a player's publisher does not
        mean the publisher has matched it (discovery goes both ways, each in its
        own time): a control published between the two is not sent to it. A
        player says again how many readers its control has when more match before
        stage 1. The plant's ``waiting`` event says how many it asked for
        (``control_subscribers``: itself, a recorder); a player's hello that
        counts more counts this watcher too. Empty when the plant's event does
        not say (an implementation without the count).
        """
        asked = (self.binding.event or {}).get('control_subscribers')
        if not isinstance(asked, int) or self.game is None:
            return []
        return [n for n in self.game.names
                if not (isinstance(h := self.hellos.get(n, {}).get('control_subscribers'), int)
                        and h > asked)]

    def next_run(self):
        """Forget the finished run (with ``follow``: the next one is bound when it comes)."""
        self.binding.done = True
        self.done = None

    # ------------------------------------------------------------------ taking messages
    def take(self, topic, data, now_ns=None):
        """
        Serve one message of ``topic`` if it is the run's (``data``: its CDR bytes).

        Parameters
        ----------
        topic : str
            The topic it came on.
        data : bytes
            Its CDR bytes.
        now_ns : int, optional
            Its receive time (default: now).

        """
        now = time.time_ns() if now_ns is None else now_ns
        if wire.is_vector_topic(topic):
            self._vector(topic, data, now)
        elif topic == wire.STATUS_TOPIC:
            self._status(data, now)
        elif topic == wire.GAME_TOPIC:
            self._game(data)
        elif topic in ROS_TOPICS_JSON:
            self._json_topic(topic, data, now)

    def take_many(self, topic, items):
        """
        Serve the messages ``[(data, now_ns), ...]`` of ``topic``, in order.

        As :meth:`take` each, with a stream's well-formed messages on a short path.
        """
        stream = self.streams.get(topic)
        if stream is None or not wire.is_vector_topic(topic):
            for data, now in items:
                self.take(topic, data, now)
            return
        accept, log, tracker = stream.accept, self.server.log, self.tracker
        paced = self.stage_times and self.clock.rate > 0
        output = tracker is not None and topic == wire.OUTPUT_TOPIC
        player = (topic[len(wire.CONTROL_PREFIX):]
                  if tracker is not None and topic.startswith(wire.CONTROL_PREFIX) else None)
        last = self.seen.get(topic, 0)
        for data, now in items:
            if now is None:
                now = time.time_ns()
            hit = accept(data)
            if hit is None:  # the long path names what is wrong, or accepts another encoding
                self.seen[topic] = last
                self._vector(topic, data, now)
                last = self.seen.get(topic, 0)
                continue
            t, values = hit
            when = self.clock.time(t, now) if paced else now
            log(topic, data, when)
            if t > last:
                last = t
            if output:
                tracker.output(t, values)
                self.times[t] = when
            elif player is not None:
                tracker.control(player, t, values)
        if last:
            self.seen[topic] = last

    def _event(self, level, text, kind, now, stage=None):
        self.server.log_json(
            EVENTS_TOPIC, log_message(level, text, now, kind, stage, self.run_id), now
        )

    def _reject(self, topic, reason, detail, now=None):
        if self.rejections.add(topic, reason) is not None:
            line = (f'not served: a message on {topic} ({reason}): {detail}; refused so far: '
                    f'{self.rejections.text()}')
            self.warn(line)
            self._event(WARNING, line, 'refused', time.time_ns() if now is None else now)

    def _json(self, topic, data, require=()):
        try:
            return read_json(wire.decode_string(data), topic, self.key, require)
        except (ValueError, UnicodeDecodeError, struct.error) as err:
            self._reject(
                topic,
                err.reason if isinstance(err, Refused) else 'malformed',
                str(err) or 'not a std_msgs/String',
            )
            return None

    def _json_topic(self, topic, data, now):
        obj = self._json(topic, data, ('run_id',))
        if obj is None:
            return
        following = self.binding.done and self.binding.rebind
        if self.run_id is None or following and obj['run_id'] != self.run_id:
            # before a run is bound, or a next run's hello before its plant's 'waiting'
            if len(self.pending) < PENDING_MAX:
                self.pending.append((topic, data, obj, now))
            return
        if obj['run_id'] != self.run_id:
            self._reject(
                topic, 'run', f'run {str(obj["run_id"])[:40]}, serving {self.run_id}', now
            )
            return
        self._hello(topic, obj)
        self.server.log(topic, data, now)

    def _hello(self, topic, obj):
        if topic == wire.HELLO_TOPIC and isinstance(obj.get('player'), str):
            self.hellos[obj['player']] = obj

    def _serve_pending(self):
        pending, self.pending = self.pending, []
        for topic, data, obj, when in pending:
            run = obj['run_id']
            if run == self.run_id:
                self._hello(topic, obj)
                self.server.log(topic, data, when)
            else:
                self._reject(topic, 'run', f'run {str(run)[:40]}, serving {self.run_id}', when)

    def _game(self, data):
        try:
            digest = game_digest(wire.decode_string(data))
        except (ValueError, UnicodeDecodeError, struct.error):
            self._reject(wire.GAME_TOPIC, 'malformed', 'not a std_msgs/String')
            return
        if len(self.games) >= 16:
            self.games.pop(next(iter(self.games)))
        self.games[digest] = data
        self._game_for_run()

    def _game_for_run(self):
        if self.game is not None or self.binding.event is None:
            return
        data = self.games.get(self.binding.game_sha256)
        if data is None:
            return
        try:
            game = loads_game(wire.decode_string(data), where=wire.GAME_TOPIC)
        except (GameError, ValueError) as err:
            self.warn(f'unusable game message: {err}')
            return
        self.game = game
        run, S, key = self.run_id, self.binding.stages, self.key
        self._stream(
            Stream(wire.STATE_TOPIC, 'plant', run, tuple(labels('state', game.n)), S, key)
        )
        self._stream(
            Stream(wire.OUTPUT_TOPIC, 'plant', run, tuple(labels('output', game.p)), S, key)
        )
        if (self.binding.event or {}).get('noise'):
            self._stream(
                Stream(
                    wire.DISTURBANCE_TOPIC,
                    'plant',
                    run,
                    tuple(labels('disturbance', game.n)),
                    S,
                    key,
                )
            )
        for name, m in zip(game.names, game.m):
            self._stream(
                Stream(
                    wire.control_topic(name), name, run, tuple(labels('control', m, name)), S, key
                )
            )
        self.server.log(wire.GAME_TOPIC, data)
        if self.started is not None and self.tracker is None:
            self._track(self.started)

    def _stream(self, stream):
        self.streams[stream.topic] = StreamBytes(stream)
        self.server.ros_channel(stream.topic, wire.JOINT_STATE)

    def _status(self, data, now):
        event = self._json(wire.STATUS_TOPIC, data, ('event', 'run_id'))
        if event is None:
            return
        kind = event['event']
        if kind in ('waiting', 'start'):
            verdict = self.binding.offer(event)
            if verdict == 'rebound':
                self._reset()
            if verdict in ('bound', 'rebound'):
                self._serve_pending()
        if not self.binding.mine(event):
            self._reject(
                wire.STATUS_TOPIC,
                'run',
                f'run {str(event.get("run_id"))[:40]}, serving {self.run_id}',
                now,
            )
            return
        self.server.log(wire.STATUS_TOPIC, data, now)
        level, text = event_line(event)
        self._event(level, text, kind, now, event.get('stage'))
        if kind == 'waiting':
            self._game_for_run()
        elif kind == 'start':
            self._start(event)
        elif kind == 'fault' and 'applied' in event and self.tracker is not None:
            try:
                self.tracker.applied(str(event['player']), int(event['stage']), event['applied'])
            except (KeyError, TypeError, ValueError):
                return
        elif kind == 'done' and self.done is None:
            self.done = event
            self.binding.done = True  # with follow, the next run may announce itself at once

    def _start(self, event):
        self.clock.start(event.get('rate_hz') or 0.0)
        self.started = event
        self._game_for_run()  # a game that comes later starts the cost channel then
        if self.game is not None and self.tracker is None:
            self._track(event)

    def _track(self, event):
        """Cost the run from its ``start`` event on, once its game is known too."""
        announced = event.get('horizons') or {}
        horizons = {n: announced.get(n, T) for n, T in zip(self.game.names, self.game.horizons)}
        try:
            game = self.game.with_horizons(horizons)
            self.tracker = CostTracker(game, self.run_id, event.get('x0') or game.x0, horizons)
        except (GameError, ValueError, TypeError) as err:
            self.warn(f'no cost channel for run {self.run_id}: {err}')

    def _time(self, stage, now):
        return self.clock.time(stage, now) if self.stage_times else now

    def _vector(self, topic, data, now):
        stream = self.streams.get(topic)
        if stream is None:
            self._reject(topic, 'run', 'before the run and its game are known', now)
            return
        hit = stream.accept(data)
        if hit is not None:
            t, values = hit
        else:
            try:
                vec = wire.decode_vector(data)
            except (ValueError, IndexError, struct.error, UnicodeDecodeError):
                self._reject(topic, 'malformed', 'not a JointState', now)
                return
            why = check_vector(
                stream.stream, vec.stage, vec.nanosec, vec.frame, vec.names, vec.position
            )
            if why is not None:
                self._reject(topic, *why, now)
                return
            t, values = vec.stage, vec.position
        when = self._time(t, now)
        self.server.log(topic, data, when)
        if t > self.seen.get(topic, 0):
            self.seen[topic] = t
        tracker = self.tracker
        if tracker is None:
            return
        if topic == wire.OUTPUT_TOPIC:
            tracker.output(t, values)
            self.times[t] = when
        elif topic.startswith(wire.CONTROL_PREFIX):
            tracker.control(topic[len(wire.CONTROL_PREFIX):], t, values)

    def flush(self):
        """
        Serve the cost messages of the stages complete since the last call (on a timer).

        A stage's cost message has the time of its output message.
        """
        if self.tracker is None:
            return
        for t, data in self.tracker.ready_json():
            when = self.times.pop(t, None)
            self.server.log_json(COST_TOPIC, data, time.time_ns() if when is None else when)
        if len(self.times) > 4 * self.tracker.window:   # stages given up: their times too
            for t in [t for t in self.times if t < self.tracker.next]:
                del self.times[t]

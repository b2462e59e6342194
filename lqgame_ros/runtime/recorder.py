"""
The recorder node: writes one run's lqgame topics, as received, to a rosbag2-layout MCAP.

``lqgame-recorder --help`` lists its parameters (:data:`PARAMETERS`).

One run per recording. The recorder binds to one run (the ``run_id``
parameter, else the first ``waiting``/``start`` event) and writes only that
run's messages, as received (``raw=True``: the CDR bytes are stored, never
re-encoded): the run's game (the one whose SHA-256 its ``waiting`` event
announces), its status events, hellos, states, outputs, controls (one topic
per player of the game) and, in a run with noise, disturbances. A vector
that fails the protocol's check (:func:`lqgame_ros.protocol.checks.check_vector`,
with the run's key in an authenticated run) is not written; what is not
written is counted by topic and reason, named in the log (the first of each
at once, then at most one line every 5 s, and a summary at the end) and
stored in the MCAP metadata record ``lqgame_rejected`` (topic -> JSON
``{reason: count}``).

Once every subscription is matched it publishes ``/lqgame/recorder/ready``.
The MCAP metadata record ``lqgame`` holds the game YAML, the players'
horizons, the run id and the stage count, so the recording alone is enough
to evaluate it; ``lqgame_result`` holds the outcome (``interrupted`` when a
signal ended the recording first). The bag is finalised on the plant's
``done`` event and on SIGINT/SIGTERM (exit 0 either way).
"""

import collections
import json
import struct
import sys
import time

from rclpy.event_handler import SubscriptionEventCallbacks
from std_msgs.msg import String
from sensor_msgs.msg import JointState

from ..bag import BagError, BagWriter
from ..core.errors import GameError
from ..gamefile import loads_game
from ..protocol import wire
from ..protocol.checks import Rejections, Stream, StreamBytes, check_vector
from ..protocol.codec import labels
from ..protocol.events import Refused, RunBinding, game_digest, json_text, read_json
from ..protocol.handshake import staying_node
from .common import (HELLO_QOS, LATCHED_QOS, STATUS_QOS, STREAM_QOS, LqgameNode, Param,
                     ParameterError, key_param, node_main, run_id_param)

__all__ = ['RecorderNode', 'main', 'PARAMETERS']

PARAMETERS = (
    Param('output', '', 'the recording directory, created: it must not exist or be empty',
          required=True,
          example='runs/my_run'),
    Param('chunk_size', 1024 * 1024, 'MCAP chunk size in bytes'),
    Param('compression', 'zstd', "chunk compression: 'zstd', 'lz4' or 'none'"),
    Param('flush_period_s', 1.0, 'write the open chunk at least this often (s; 0: only when full)',
          kind='double'),
    Param('done_grace_s', 5.0, "after 'done': wait this long for messages still in flight (s)",
          kind='double'),
    Param('run_id', '',
          'record this run only (default: the first run whose waiting or start event arrives)',
          kind='any'),
    Param('key_file', '',
          "the run's key file (an authenticated run: only signed messages are written)"),
)


class _RecentStages:
    """
    The stages of the last ``size`` acceptable messages of one topic (bounded memory).

    The 'done' bookkeeping asks whether the very stage the plant names was
    recorded: a "highest stage seen" would let a spoofed control for a later
    stage close the bag before the player's real last controls arrive.
    """

    def __init__(self, size=4096):
        self._order = collections.deque()
        self._set = set()
        self._size = size

    def add(self, t):
        if t in self._set:
            return
        self._order.append(t)
        self._set.add(t)
        if len(self._order) > self._size:
            self._set.discard(self._order.popleft())

    def __contains__(self, t):
        return t in self._set


class RecorderNode(LqgameNode):
    """Records the lqgame topics; ends itself on the plant's 'done' event."""

    interrupted_exit_code = wire.EXIT_OK  # the bag is finalised in close() either way

    def __init__(self, node_name=wire.RECORDER_NODE, **kwargs):
        super().__init__(node_name, **kwargs)
        self.start_or_report('recorder', self._init_parameters)

    def _init_parameters(self):
        p = self.declare_all(PARAMETERS)
        self.done_grace_s = p.done_grace_s
        self.binding = RunBinding(run_id_param(p.run_id))
        self.key = key_param(p.key_file)
        self.rejections = Rejections(period_s=5.0)  # topic -> {reason: messages not written}
        try:
            self.writer = BagWriter(p.output, chunk_size=p.chunk_size, compression=p.compression)
        except BagError as err:
            raise ParameterError('output', str(err)) from None
        try:
            self._init_graph(p.flush_period_s)
        except BaseException:
            # a recorder that did not start leaves nothing that blocks a rerun
            self.writer.discard()
            raise

    def _init_graph(self, flush_period):
        self.output = str(self.writer.path)
        self.last_ns = 0
        self.seen = {}            # topic -> _RecentStages of the run's vectors written
        self.progress = [0, 0]    # the last output stage reported written, fault events written
        # vector topic -> protocol.checks.StreamBytes, once the run and its game are known
        self.streams = {}
        self.game_yaml = None
        self.players = None
        # digest -> raw /lqgame/game message, until the bound run's is known
        self.games = {}
        self.start_event = None
        self.done_event = None
        self.done_deadline = None
        self.ready_sent = False
        self.closed = False
        self.leave_code = self.leave_deadline = None
        self.meta_written = False
        self.game_sha256 = None   # the recorded game's digest
        self.subs = {}
        self.beliefs = {}         # player -> the text of the belief its hello declares
        self.staying = set()      # nodes of players that stay after the run (their hellos)
        self.optional = set()     # topics whose publishers the ready message does not wait for

        matched = SubscriptionEventCallbacks(matched=lambda _info: self._check_ready())
        self.ready_pub = self.create_publisher(String, wire.RECORDER_READY_TOPIC, LATCHED_QOS)
        self.progress_pub = self.create_publisher(String, wire.RECORDER_PROGRESS_TOPIC, STATUS_QOS)
        self.progress_msg = String()
        self.matched = matched
        self._add(wire.GAME_TOPIC, wire.STRING, String, LATCHED_QOS, self._on_game)
        self._add(wire.STATUS_TOPIC, wire.STRING, String, STATUS_QOS, self._on_status)
        self._add(wire.HELLO_TOPIC, wire.STRING, String, HELLO_QOS, self._on_hello,
                  need_publisher=False)
        for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC):
            self._add(topic, wire.JOINT_STATE, JointState, STREAM_QOS, self._vector_cb(topic))
        self.timer = self.create_timer(0.1, self._on_timer)
        self.flush_period = flush_period
        self.last_flush = time.monotonic()
        self.get_logger().info(
            f'recording to {self.output}; waiting for the game on {wire.GAME_TOPIC}')

    @property
    def run_id(self):
        return self.binding.run_id

    # ------------------------------------------------------------------ topics
    def _add(self, topic, msgtype, cls, qos, callback, need_publisher=True):
        self.writer.add_topic(topic, msgtype, qos=wire.qos_for_topic(topic))
        self.subs[topic] = self.create_subscription(cls, topic, callback, qos, raw=True,
                                                    event_callbacks=self.matched)
        if not need_publisher:
            self.optional.add(topic)

    def _write(self, topic, data):
        if self.closed:
            return
        now = time.time_ns()
        if now < self.last_ns:  # log times must not decrease (wall clock stepped back)
            now = self.last_ns
        self.last_ns = now
        self.writer.write(topic, data, now)

    def _vector_cb(self, topic):
        """Write the run's vectors (those that pass the protocol's check once the run is known)."""
        seen, streams = self.seen, self.streams
        report, every = topic == wire.OUTPUT_TOPIC, wire.PROGRESS_EVERY

        def callback(data):
            stream = streams.get(topic)
            hit = stream.accept(data) if stream is not None else None
            if hit is not None:
                t = hit[0]
            else:  # not the sender's own encoding of a good message: decoded and checked in full
                try:
                    vec = wire.decode_vector(data)
                except (ValueError, IndexError, struct.error, UnicodeDecodeError):
                    self._reject(topic, 'malformed', 'not a JointState')
                    return
                if stream is None:  # the run or its game not known yet: kept as received
                    self._write(topic, data)
                    return
                why = check_vector(stream.stream, vec.stage, vec.nanosec, vec.frame, vec.names,
                                   vec.position, vec.extra)
                if why is not None:
                    self._reject(topic, *why)
                    return
                t = vec.stage
            self._write(topic, data)
            if report and t % every == 0:
                self.progress[0] = max(self.progress[0], t)
                self._report_progress()
            stages = seen.get(topic)
            if stages is None:
                stages = seen[topic] = _RecentStages()
            stages.add(t)
            if self.done_event is not None:
                self._check_done()
        return callback

    def _report_progress(self):
        """
        Tell the plant the last reported output stage and the fault events written.

        Its flow control: docs/protocol.md, "Flow control".
        """
        stage, faults = self.progress
        self.progress_msg.data = json_text({'run_id': self.run_id, 'stage': stage,
                                            'faults': faults},
                                           wire.RECORDER_PROGRESS_TOPIC,
                                           self.key)
        self.progress_pub.publish(self.progress_msg)

    def _json(self, topic, data, require=()):
        """
        Return the JSON object of a raw String message, or ``None``.

        counted; if it is refused.
        """
        try:
            return read_json(wire.decode_string(data), topic, self.key, require)
        except (ValueError, UnicodeDecodeError, struct.error) as err:
            reason = err.reason if isinstance(err, Refused) else 'malformed'
            self._reject(topic, reason, str(err) or 'not a std_msgs/String')
            return None

    def _on_hello(self, data):
        hello = self._json(wire.HELLO_TOPIC, data, ('player', 'run_id'))
        if hello is None:
            return
        if self.run_id is not None and hello['run_id'] != self.run_id:
            self._drop(wire.HELLO_TOPIC, hello['run_id'])
            return
        self._write(wire.HELLO_TOPIC, data)
        if staying_node(hello) and len(self.staying) < 64:
            self.staying.add(staying_node(hello))
        if isinstance(hello.get('belief'), str) and len(self.beliefs) < 64:
            self.beliefs[str(hello['player'])[:64]] = hello['belief']

    def _on_game(self, data):
        if self.players is not None:
            self._game_not_recorded(data)
            return
        try:
            digest = game_digest(wire.decode_string(data))
        except (ValueError, UnicodeDecodeError, struct.error):
            self._reject(wire.GAME_TOPIC, 'malformed', 'not a std_msgs/String')
            return
        if digest not in self.games and len(self.games) >= 16:
            self._reject(wire.GAME_TOPIC, 'run', 'too many games before the run was known')
            return
        new = digest not in self.games
        self.games.setdefault(digest, data)
        self._game_for_run()
        if new and self.players is None:
            self.get_logger().info(f'a game received (sha256 {digest[:12]}); held until the game '
                                   'of run '
                                   f'{self.run_id or "(not known yet)"} is known')

    def _game_not_recorded(self, data):
        try:
            digest = game_digest(wire.decode_string(data))
        except (ValueError, UnicodeDecodeError, struct.error):
            digest = None
        if digest == self.game_sha256:
            self._reject(wire.GAME_TOPIC, 'repeat', 'the game again (recorded once)')
        else:
            self._reject(wire.GAME_TOPIC, 'run',
                         f'a game that is not the one of run {self.run_id}')

    def _game_for_run(self):
        """
        Record the bound run's game (the one with its 'waiting' event's digest) once both are here.

        The other games received are not written; nor is a game that comes once the recording
        is closed (a run that ended in its handshake before its game message arrived).
        """
        if (self.closed or self.players is not None or self.binding.event is None
                or not self.games):
            return
        digest = self.binding.game_sha256
        data = self.games.pop(digest, None)
        if data is None:
            return
        for other in self.games.values():
            self._game_not_recorded(other)
        self.games.clear()
        self.game_sha256 = digest
        self._write(wire.GAME_TOPIC, data)
        try:
            text = wire.decode_string(data)
            game = loads_game(text, where=wire.GAME_TOPIC)
        except (GameError, ValueError) as err:
            self.get_logger().error(f'unusable game message: {err}')
            return
        self.game_yaml = text
        run, S, key = self.run_id, self.binding.stages, self.key
        self._set_stream(Stream(wire.STATE_TOPIC, 'plant', run, tuple(labels('state', game.n)), S,
                                key))
        self._set_stream(Stream(wire.OUTPUT_TOPIC, 'plant', run, tuple(labels('output', game.p)),
                                S, key))
        self.players = list(game.names)
        self.n = game.n
        self._disturbance_stream()
        for name, m in zip(self.players, game.m):
            topic = wire.control_topic(name)
            self._set_stream(Stream(topic, name, run, tuple(labels('control', m, name)), S, key))
            self._add(topic, wire.JOINT_STATE, JointState, STREAM_QOS, self._vector_cb(topic))
        self.get_logger().info(f'game {game.name}: recording players {", ".join(self.players)}')
        self._check_ready()

    def _disturbance_stream(self):
        """
        Return the check of /lqgame/disturbance.

        Once the run says it has noise and its game is known.
        """
        if self.players is not None and wire.DISTURBANCE_TOPIC in self.subs:
            self._set_stream(Stream(wire.DISTURBANCE_TOPIC, 'plant', self.run_id,
                                    tuple(labels('disturbance', self.n)),
                                    self.binding.stages, self.key))

    def _set_stream(self, stream):
        self.streams[stream.topic] = StreamBytes(stream)

    def _on_status(self, data):
        event = self._json(wire.STATUS_TOPIC, data, ('event',))
        if event is None:
            return
        kind = event['event']
        if kind in ('waiting', 'start'):
            verdict = self.binding.offer(event)
            if verdict == 'bound':
                self.get_logger().info(f'recording run {self.run_id}')
        if not self.binding.mine(event) and event.get('run_id') is not None:
            self._drop(wire.STATUS_TOPIC, event.get('run_id'))
            return
        self._write(wire.STATUS_TOPIC, data)
        if kind == 'fault':
            self.progress[1] += 1
            if self.progress[1] % wire.PROGRESS_EVERY == 0:
                self._report_progress()
        if kind == 'waiting':
            if event.get('noise') and wire.DISTURBANCE_TOPIC not in self.subs:
                self._add(wire.DISTURBANCE_TOPIC, wire.JOINT_STATE, JointState, STREAM_QOS,
                          self._vector_cb(wire.DISTURBANCE_TOPIC))
                self._disturbance_stream()
            if event.get('authenticated') and self.key is None:
                self.get_logger().warn(f'run {self.run_id} is authenticated but this recorder has '
                                       'no key: its '
                                       'messages are written unchecked (give -p key_file:=PATH to '
                                       'check them)')
            self._game_for_run()
        if kind == 'start':
            self.start_event = event
            self._write_metadata()
        elif kind == 'done' and self.done_event is None:
            self.done_event = event
            self.done_deadline = time.monotonic() + self.done_grace_s
            self._check_done()

    def _drop(self, topic, run):
        self._reject(topic, 'run',
                     f'messages of run {str(run)[:40]} (recording run {self.run_id})')

    def _reject(self, topic, reason, detail):
        """
        Count a message that is not written.

        Name the first of each kind at once, then at most one line every 5 s.
        """
        if self.rejections.add(topic, reason) is not None:
            self.get_logger().warn(f'not recording a message on {topic} ({reason}): {detail}; not '
                                   'recorded so far: '
                                   + self._rejected_text())

    def _rejected_text(self):
        return '; '.join(f'{topic} ' + self.rejections.text(topic)
                         for topic in sorted(self.rejections.counts)) \
            or 'none'

    # ------------------------------------------------------------------ handshake and the end
    def _check_ready(self):
        if self.ready_sent or self.players is None:
            return
        if self.run_id is not None and all(sub.get_publisher_count() >= 1 for topic,
                                           sub in self.subs.items()
                                           if topic not in self.optional):
            self.ready_sent = True
            self.ready_pub.publish(String(data=self._recorder_text('ready',
                                                                   topics=sorted(self.subs))))
            self.get_logger().info('every topic matched: ready')

    def _missing_after_done(self):
        expect = self.done_event.get('expect') or {}
        return {topic: k for topic, k in expect.items() if k not in self.seen.get(topic, ())}

    def _check_done(self):
        if not self._missing_after_done():
            self._finish_recording(wire.EXIT_OK)

    def _on_timer(self):
        now = time.monotonic()
        if self.leave_code is not None:
            self._maybe_leave(now)
            return
        self._check_ready()
        if self.done_event is not None and now > self.done_deadline:
            missing = self._missing_after_done()
            self.get_logger().error('plant done, but these topics never reached their last stage: '
                                    + ', '.join(f'{t} (stage {k})' for t, k in missing.items()))
            self._finish_recording(wire.EXIT_FAULTS)
        elif self.flush_period > 0 and now - self.last_flush >= self.flush_period:
            self.last_flush = now
            self.writer.flush()

    def _metadata(self):
        meta = {'format': '2', 'game': self.game_yaml or '', 'authenticated': json.dumps(
            bool((self.binding.event or {}).get('authenticated')))}
        if self.players is not None:
            meta['players'] = json.dumps(self.players)
        ev = self.start_event
        if ev is not None:
            meta.update(run_id=str(ev.get('run_id', '')), stages=str(ev.get('stages', '')),
                        horizons=json.dumps(ev.get('horizons', {})), x0=json.dumps(ev.get('x0')),
                        on_timeout=str(ev.get('on_timeout', '')),
                        rate_hz=str(ev.get('rate_hz', '')))
        return meta

    def _write_metadata(self):
        if self.game_yaml is not None:
            self.writer.add_metadata('lqgame', self._metadata())
            self.meta_written = True

    def _finish_recording(self, code):
        """Close the bag, say so on the ready topic, then leave once the players are gone."""
        if self.closed:
            return
        ev = self.done_event
        self.writer.add_metadata('lqgame_result', {
            'run_id': str(ev.get('run_id', '')), 'outcome': str(ev.get('outcome', '')),
            'stages': str(ev.get('stages', '')), 'final_state': json.dumps(ev.get('final_state')),
            'faults': str(ev.get('faults', '')), 'complete': json.dumps(code == wire.EXIT_OK)})
        self.close()
        self.get_logger().info(
            f'plant done ({ev.get("outcome")}, {ev.get("stages")} stages): closed {self.output}')
        self.ready_pub.publish(String(data=self._recorder_text('closed', complete=code
                                                               == wire.EXIT_OK)))
        # players leave on 'closed', then we do, then the plant: participants not all torn down at
        # once
        self.leave_code = code
        self.leave_deadline = time.monotonic() + 1.0
        self._maybe_leave(time.monotonic())

    def _recorder_text(self, state, **fields):
        """
        Return a ready/closed message.

        ``{"state", "run_id", "node", "output", ...}``, signed in an authenticated run.
        """
        return json_text({'state': state, 'run_id': self.run_id, 'node': self.get_name(),
                          'output': self.output,
                          **fields}, wire.RECORDER_READY_TOPIC, self.key)

    def _maybe_leave(self, now):
        # the players are gone once we are the last reader of the state (but for those that stay)
        if now > self.leave_deadline or not self.readers_elsewhere(wire.STATE_TOPIC,
                                                                   self.staying):
            self.finish(self.leave_code)

    def close(self):
        """Finalise the bag (idempotent; also run_node's ``finally`` after a signal)."""
        if self.closed:
            return
        self.closed = True
        try:
            if not self.meta_written and self.game_yaml is not None:
                self.writer.add_metadata('lqgame', self._metadata())
            # a signal ended the recording first
            if self.done_event is None and self.run_id is not None:
                self.writer.add_metadata('lqgame_result', {'run_id': self.run_id,
                                                           'outcome': 'interrupted',
                                                           'complete': 'false'})
            self.writer.add_metadata('lqgame_beliefs', dict(self.beliefs))
            rejected = {topic: json.dumps(reasons, sort_keys=True)
                        for topic, reasons in self.rejections.counts.items()}
            self.writer.add_metadata('lqgame_rejected', rejected)
            if self.rejections.counts:
                self.get_logger().warn(
                    f'not recorded (other runs, not the plant\'s): {self._rejected_text()}')
        finally:
            self.writer.close()


def main(args=None):
    return node_main(RecorderNode, args, wire.RECORDER_NODE, PARAMETERS,
                     __doc__.strip().splitlines()[0])


if __name__ == '__main__':
    sys.exit(main())

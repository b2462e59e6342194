"""The recorder node: writes every lqgame topic, as received, to a rosbag2-layout MCAP.

Parameters
----------
output : str (required)     recording directory (created; must not exist or be empty)
chunk_size : int            MCAP chunk size in bytes (default 1048576)
compression : str           'zstd' (default), 'lz4' or 'none'
flush_period_s : double     write the open chunk at least this often (default 1.0; 0 = only when full)
done_grace_s : double       after the plant's 'done' event, how long to wait for the last
                            messages still in flight on other topics (default 5.0)
run_id : str                record this run only (default: the first run whose 'waiting' or
                            'start' event arrives): vectors tagged with another run id and other
                            runs' status events are not written (wire.py, "Run ids")

One run per recording. The recorder binds to one run id (the ``run_id``
parameter, else the first 'waiting'/'start' event) and writes only that run's
messages:

* /lqgame/game: only the game whose SHA-256 is the bound run's
  ``game_sha256`` (its 'waiting' event), once; it is also the game of the
  ``lqgame`` metadata and the one whose players' control topics are
  recorded. A second plant's game (another digest), and any later game
  message, are not written. (A plant that announces no digest: the first game
  received, as before.)
* /lqgame/status: the bound run's events (and events without a run id).
* vectors: not those tagged with another run id. /lqgame/state and
  /lqgame/output have one sender, the run's plant, whose vectors are exactly
  known once its 'waiting' event announced the game's digest: names
  ``x1..xn`` / ``y1..yp`` and the run tag, frame_id ``plant``, an integer stamp
  in 1..S, n / p finite values. Anything else there is not the plant's and is
  not written. Controls are written as received (a hand-written player may
  send untagged controls; ``lqgame evaluate`` applies the plant's checks).

What is not written is counted by topic and reason (``run``, ``untagged``,
``names``, ``sender``, ``stage``, ``size``, ``non-finite``, ``malformed``,
``repeat``), named in the log (the first of each at once, then at most one
line every 5 s, and a summary at the end) and stored in the MCAP metadata
record ``lqgame_rejected`` (topic -> JSON ``{reason: count}``).

Subscribes (``raw=True``: the CDR bytes are stored as received, never
re-encoded) to /lqgame/game, /lqgame/status, /lqgame/state, /lqgame/output and
/lqgame/control/<player> for every player of the game message, with the
publishers' QoS. Once each of those subscriptions is matched it publishes
/lqgame/recorder/ready (latched). MCAP metadata record ``lqgame`` holds the
game YAML, the players' horizons, the run id and the stage count, so the
recording alone is enough to evaluate it; ``lqgame_result`` holds the outcome.
The bag is finalised on the plant's 'done' event (exit 0) and on
SIGINT/SIGTERM (exit 0).
"""

import collections
import json
import math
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
from .common import LATCHED_QOS, STATUS_QOS, STREAM_QOS, LqgameNode, node_main

__all__ = ['RecorderNode', 'main']



class _RecentStages:
    """The stages of the last ``size`` acceptable messages of one topic (bounded memory).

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

    def __init__(self):
        super().__init__(wire.RECORDER_NODE)
        output = self.param('output', '', 'recording directory (must not exist or be empty)')
        # 1 MiB: each chunk written also rewrites metadata.yaml (about 7 ms of YAML), 4-5 times a second
        # with 256 KiB chunks in a 2,000-stage/s lockstep; the open chunk is flushed every
        # flush_period_s anyway, so what a SIGKILL can lose does not grow
        chunk_size = self.param('chunk_size', 1024 * 1024, 'MCAP chunk size (bytes)')
        compression = self.param('compression', 'zstd', "chunk compression: 'zstd', 'lz4' or 'none'")
        flush_period = self.param_float('flush_period_s', 1.0, 'flush the open chunk this often (s)')
        self.done_grace_s = self.param_float('done_grace_s', 5.0, "wait this long for in-flight messages after 'done'")
        run_id = self.param('run_id', '', 'record this run id only (default: the first run seen)', dynamic=True)
        self.run_id = str(run_id) if run_id not in ('', None) else None
        self.rejected = {}          # topic -> {reason: messages not written}
        self.reject_log_at = 0.0    # rate limit of the 'not recording' warnings
        if not output:
            raise GameError('output', 'parameter is required (the recording directory)', 'e.g. -p output:=runs/demo')
        try:
            self.writer = BagWriter(output, chunk_size=chunk_size, compression=compression)
        except BagError as err:
            raise GameError('output', str(err)) from None
        try:
            self._init_graph(flush_period)
        except BaseException:
            self.writer.discard()  # a recorder that did not start leaves nothing that blocks a rerun
            raise

    def _init_graph(self, flush_period):
        self.output = str(self.writer.path)
        self.last_ns = 0
        self.seen = {}            # topic -> _RecentStages of acceptable messages (JointState topics)
        self.sizes = {}           # topic -> vector size, once the game is known
        self.game_yaml = None
        self.players = None
        self.games = {}           # digest -> raw /lqgame/game message, until the bound run's is known
        self.game_sha256 = None   # the recorded game's digest
        self.run_sha256 = None    # the bound run's game digest (its 'waiting' event)
        self.run_waiting = False  # the bound run's 'waiting' event arrived
        self.run_stages = None    # S of the bound run
        self.plant_names = {}     # state/output topic -> the plant's exact name list (once known)
        self.start_event = None
        self.done_event = None
        self.done_deadline = None
        self.ready_sent = False
        self.closed = False
        self.leave_code = self.leave_deadline = None
        self.meta_written = False
        self.subs = {}

        matched = SubscriptionEventCallbacks(matched=lambda _info: self._check_ready())
        self.ready_pub = self.create_publisher(String, wire.RECORDER_READY_TOPIC, LATCHED_QOS)
        self.progress_pub = self.create_publisher(String, wire.RECORDER_PROGRESS_TOPIC, STATUS_QOS)
        self.progress_msg = String()
        self._add(wire.GAME_TOPIC, wire.STRING, String, wire.QOS['latched'], LATCHED_QOS, self._on_game, matched)
        self._add(wire.STATUS_TOPIC, wire.STRING, String, wire.QOS['status'], STATUS_QOS, self._on_status, matched)
        for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC):
            self._add(topic, wire.JOINT_STATE, JointState, wire.QOS['stream'], STREAM_QOS,
                      self._vector_cb(topic, 'plant'), matched)
        self.matched = matched
        self.timer = self.create_timer(0.1, self._on_timer)
        self.flush_period = flush_period
        self.last_flush = time.monotonic()
        self.get_logger().info(f'recording to {self.output}; waiting for the game on {wire.GAME_TOPIC}')

    # ------------------------------------------------------------------ topics
    def _add(self, topic, msgtype, cls, qos_dict, qos, callback, matched):
        self.writer.add_topic(topic, msgtype, qos=qos_dict)
        self.subs[topic] = self.create_subscription(cls, topic, callback, qos, raw=True, event_callbacks=matched)

    def _write(self, topic, data):
        if self.closed:
            return
        now = time.time_ns()
        if now < self.last_ns:  # log times must not decrease (wall clock stepped back)
            now = self.last_ns
        self.last_ns = now
        self.writer.write(topic, data, now)

    def _vector_cb(self, topic, sender):
        """Write the run's messages; for the 'done' bookkeeping count only what the plant would accept."""
        seen, sizes = self.seen, self.sizes
        plant_topic = sender == 'plant'
        report, every = topic == wire.OUTPUT_TOPIC, wire.PROGRESS_EVERY

        def callback(data):
            try:
                t, frame, names, position = wire.decode_vector(data)
            except (ValueError, IndexError, struct.error, UnicodeDecodeError):
                if plant_topic and topic in self.plant_names:
                    self._reject(topic, 'malformed', 'not a JointState')
                    return
                self._write(topic, data)  # recorded as received, but it counts for nothing
                return
            run = wire.run_of(names)
            if run is not None and self.run_id is not None and run != self.run_id:
                self._drop(topic, run)
                return
            if plant_topic and topic in self.plant_names:
                why = self._not_the_plants(topic, data, t, frame, names, position)
                if why is not None:
                    self._reject(topic, *why)
                    return
            self._write(topic, data)
            if report and t % every == 0:
                self._report_progress(t)
            size = sizes.get(topic)
            if frame == sender and (size is None or len(position) == size) and all(map(math.isfinite, position)):
                stages = seen.get(topic)
                if stages is None:
                    stages = seen[topic] = _RecentStages()
                stages.add(t)
            if self.done_event is not None:
                self._check_done()
        return callback

    def _report_progress(self, t):
        """Tell the plant that y_t is written (its flow control: wire.py, "Recorder flow control")."""
        self.progress_msg.data = json.dumps({'run_id': self.run_id, 'stage': t})
        self.progress_pub.publish(self.progress_msg)

    def _not_the_plants(self, topic, data, t, frame, names, position):
        """``(reason, detail)`` if a state/output vector tagged with this run (or untagged) cannot be
        the plant's, else ``None``. Repeated stages are written (and reported by ``lqgame evaluate``):
        which copy is genuine cannot be told."""
        if names != self.plant_names[topic]:
            if wire.run_of(names) is None:
                return 'untagged', f'stage {t}: no run tag (the plant of run {self.run_id} tags every vector)'
            return 'names', f'stage {t}: labels are not those of the plant'
        if frame != 'plant':
            return 'sender', f'stage {t}: frame_id {frame[:40]!r}'
        nanosec = struct.unpack_from('<I' if data[1] == 1 else '>I', data, 8)[0]
        if nanosec or t < 1 or (self.run_stages is not None and t > self.run_stages):
            return 'stage', f'stamp {t}.{nanosec:09d} s is not a stage of the run'
        if len(position) != self.sizes[topic]:
            return 'size', f'stage {t}: {len(position)} values, expected {self.sizes[topic]}'
        if not all(map(math.isfinite, position)):
            return 'non-finite', f'stage {t}: NaN or inf'
        return None

    def _on_game(self, data):
        if self.players is not None:
            self._game_not_recorded(data)
            return
        try:
            digest = wire.game_digest(wire.decode_string(data))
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
            self.get_logger().info(f'a game received (sha256 {digest[:12]}); held until the game of run '
                                   f'{self.run_id or "(not known yet)"} is known')

    def _game_not_recorded(self, data):
        try:
            digest = wire.game_digest(wire.decode_string(data))
        except (ValueError, UnicodeDecodeError, struct.error):
            digest = None
        if digest == self.game_sha256:
            self._reject(wire.GAME_TOPIC, 'repeat', 'the game again (recorded once)')
        else:
            self._reject(wire.GAME_TOPIC, 'run', f'a game that is not the one of run {self.run_id}')

    def _game_for_run(self):
        """Record the bound run's game: the one with its 'waiting' event's digest (if it gives one,
        else the first received) once both are here; the other games received are not written."""
        if self.players is not None or self.run_id is None or not self.run_waiting or not self.games:
            return
        digest = self.run_sha256 if self.run_sha256 is not None else next(iter(self.games))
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
        if self.run_sha256 is not None:  # a plant of this version: its vectors are exactly known
            tag = wire.run_tag(self.run_id)
            self.plant_names = {wire.STATE_TOPIC: [f'x{k + 1}' for k in range(game.n)] + [tag],
                                wire.OUTPUT_TOPIC: [f'y{k + 1}' for k in range(game.p)] + [tag]}
        self.players = list(game.names)
        self.sizes.update({wire.STATE_TOPIC: game.n, wire.OUTPUT_TOPIC: game.p})
        for name, m in zip(self.players, game.m):
            topic = wire.control_topic(name)
            self.sizes[topic] = m
            self._add(topic, wire.JOINT_STATE, JointState, wire.QOS['stream'], STREAM_QOS,
                      self._vector_cb(topic, name), self.matched)
        self.get_logger().info(f'game {game.name}: recording players {", ".join(self.players)}')
        self._check_ready()

    def _on_status(self, data):
        try:
            event = wire.parse_event(wire.decode_string(data))
        except (ValueError, UnicodeDecodeError, struct.error):
            self._write(wire.STATUS_TOPIC, data)
            return
        kind = event.get('event')
        run = event.get('run_id')
        if self.run_id is None and kind in ('waiting', 'start') and run:
            self.run_id = str(run)
            self.get_logger().info(f'recording run {run}')
        if run is not None and self.run_id is not None and str(run) != self.run_id:
            self._drop(wire.STATUS_TOPIC, run)
            return
        self._write(wire.STATUS_TOPIC, data)
        if kind in ('waiting', 'start') and run is not None and not self.run_waiting:
            sha, stages = event.get('game_sha256'), event.get('stages')
            self.run_sha256 = sha if isinstance(sha, str) else None
            self.run_stages = stages if isinstance(stages, int) and not isinstance(stages, bool) else None
            self.run_waiting = True
            self._game_for_run()
        if kind == 'start':
            self.start_event = event
            self._write_metadata()
        elif kind == 'done' and self.done_event is None:
            self.done_event = event
            self.done_deadline = time.monotonic() + self.done_grace_s
            self._check_done()

    def _drop(self, topic, run):
        self._reject(topic, 'run', f'messages of run {str(run)[:40]} (recording run {self.run_id})')

    def _reject(self, topic, reason, detail):
        """Count a message that is not written; name the first of each kind at once, then at most one
        line every 5 s."""
        reasons = self.rejected.setdefault(topic, {})
        n = reasons[reason] = reasons.get(reason, 0) + 1
        now = time.monotonic()
        if n == 1 or now >= self.reject_log_at:
            self.reject_log_at = now + 5.0
            self.get_logger().warn(f'not recording a message on {topic} ({reason}): {detail}; not recorded so far: '
                                   + self._rejected_text())

    def _rejected_text(self):
        return '; '.join(f'{topic} ' + ', '.join(f'{r} {n}' for r, n in sorted(reasons.items()))
                         for topic, reasons in sorted(self.rejected.items())) or 'none'

    # ------------------------------------------------------------------ handshake and the end
    def _check_ready(self):
        if self.ready_sent or self.players is None:
            return
        if all(sub.get_publisher_count() >= 1 for sub in self.subs.values()):
            self.ready_sent = True
            self.ready_pub.publish(String(data=json.dumps({'state': 'ready', 'node': self.get_name(),
                                                           'output': self.output, 'topics': sorted(self.subs),
                                                           **self._run_field()})))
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
        meta = {'format': '1', 'game': self.game_yaml or ''}
        if self.players is not None:
            meta['players'] = json.dumps(self.players)
        ev = self.start_event
        if ev is not None:
            meta.update(run_id=str(ev.get('run_id', '')), stages=str(ev.get('stages', '')),
                        horizons=json.dumps(ev.get('horizons', {})), x0=json.dumps(ev.get('x0')),
                        on_timeout=str(ev.get('on_timeout', '')), rate_hz=str(ev.get('rate_hz', '')))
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
        self.get_logger().info(f'plant done ({ev.get("outcome")}, {ev.get("stages")} stages): closed {self.output}')
        self.ready_pub.publish(String(data=json.dumps({'state': 'closed', 'node': self.get_name(),
                                                       'output': self.output, 'complete': code == wire.EXIT_OK,
                                                       **self._run_field()})))
        # players leave on 'closed', then we do, then the plant: participants not all torn down at once
        self.leave_code = code
        self.leave_deadline = time.monotonic() + 1.0
        self._maybe_leave(time.monotonic())

    def _run_field(self):
        return {} if self.run_id is None else {'run_id': self.run_id}

    def _maybe_leave(self, now):
        # the players are gone once we are the last reader of the state
        if now > self.leave_deadline or self.count_subscribers(wire.STATE_TOPIC) <= 1:
            self.finish(self.leave_code)

    def close(self):
        """Finalise the bag (idempotent; also run_node's ``finally`` after a signal)."""
        if self.closed:
            return
        self.closed = True
        try:
            if not self.meta_written and self.game_yaml is not None:
                self.writer.add_metadata('lqgame', self._metadata())
            if self.rejected:
                self.writer.add_metadata('lqgame_rejected', {topic: json.dumps(reasons, sort_keys=True)
                                                             for topic, reasons in self.rejected.items()})
                self.get_logger().warn(f'not recorded (other runs, not the plant\'s): {self._rejected_text()}')
        finally:
            self.writer.close()


def main(args=None):
    return node_main(RecorderNode, args, wire.RECORDER_NODE)


if __name__ == '__main__':
    sys.exit(main())

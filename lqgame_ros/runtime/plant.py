"""
The plant node: owns the state, runs the stages in lockstep with the players.

``lqgame-plant --help`` lists its parameters (:data:`PARAMETERS`). It
publishes /lqgame/game, /lqgame/status, /lqgame/state and /lqgame/output
and subscribes to /lqgame/hello, /lqgame/failed and /lqgame/control/<player>
for every player; ``docs/protocol.md`` is the contract it implements. The
stage loop itself is :class:`lqgame_ros.protocol.lockstep.Lockstep` (ROS-free);
this node decodes, checks, publishes and keeps time.
"""

import json
import math
import os
import sys
import time
from functools import partial

import numpy as np
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core.errors import choice_hint
from ..core.noise import Disturbance, parse_noise, parse_seed
from ..core.text import parse_vector
from ..gamefile import dumps_game, load_game
from ..protocol import wire
from ..protocol.checks import Rejections, Stream, StreamBytes, check_vector
from ..protocol.codec import VectorCodec, labels, new_run_id
from ..protocol.events import Refused, event_text, game_digest, read_json
from ..protocol.handshake import (failure_line, read_failed, read_hello, requested_horizons,
                                  startup_missing, staying_node)
from ..protocol.lockstep import MIN_WINDOW, Drain, Lockstep, Sink
from ..resources import resolve_param_path
from .common import (HELLO_QOS, LATCHED_QOS, STATUS_QOS, STREAM_QOS, LqgameNode, Param,
                     ParameterError, key_param, node_main, run_id_param)
from .stall import StallWatch, check_stall_timeout

__all__ = ['PlantNode', 'main', 'PARAMETERS']

PARAMETERS = (
    Param('game_file', '', 'the game file, or the name of a shipped game', required=True,
          example='paper_example'),
    Param('stages', 60, 'number of stages S to play'),
    Param('x0', '', "initial state override, e.g. [1.0, 0.0, 2.0] (empty: the game file's)",
          kind='any'),
    Param('timeout_s', 10.0, 'lockstep: seconds to wait for each control', kind='double'),
    Param('on_timeout', 'abort',
          "a late or missing control: 'abort', 'hold' (its last control) or 'zero'"),
    Param('rate_hz', 0.0, '0: lockstep as fast as possible; > 0: one stage every 1/rate_hz s',
          kind='double'),
    Param('wait_for_recorder', False, 'start only once the recorder of this run is ready'),
    Param('wait_for_readers', '', 'start only once these nodes (comma separated) subscribe to the '
          'state, e.g. a watcher (lqgame_watch)'),
    Param('recorder_window', 256, 'with wait_for_recorder: stages it may run ahead of the '
          f'recorder (0: any; else at least {MIN_WINDOW})'),
    Param('startup_timeout_s', 60.0, 'give up if the handshake is not complete by then (s)',
          kind='double'),
    Param('drain_timeout_s', 10.0,
          "after 'done': wait this long at most for the recorder to close the bag", kind='double'),
    Param('stall_timeout_s', 30.0, "exit 1, every thread's Python stack on stdout, when no "
          'callback has run for this long (s; 0: never)', kind='double'),
    Param('result_file', '', 'write a JSON summary here at the end (atomically)'),
    Param('run_id', '', 'the run id every message carries (default: a random one)', kind='any'),
    Param('progress_period_s', 0.0, '> 0: write lqgame-progress lines on stderr this often (s)',
          kind='double'),
    Param('key_file', '', 'authenticate the run with this key file (64 hex digits, mode 0600)'),
    Param('noise', '', 'process noise: a standard deviation, one per state, or an n x n '
          'covariance (empty: none)', kind='any'),
    Param('seed', 0, 'seed of the process noise (equal seeds give equal runs)'),
    Param('horizons', '',
          'horizons the players must announce, e.g. [p2=8] (refused otherwise; ' 'empty: any)',
          kind='any'),
)


def _claimed_player(text, run_id):
    """Return the ``player`` a hello of run ``run_id`` names, read without trusting it."""
    try:
        obj = json.loads(text)
    except ValueError:
        return None
    return obj.get('player') if isinstance(obj, dict) and obj.get('run_id') == run_id else None


def write_json_atomic(path, payload):
    """Write ``payload`` as JSON to ``path`` via a temporary file and ``os.replace``."""
    tmp = f'{path}.tmp{os.getpid()}'
    with open(tmp, 'w', encoding='utf-8') as fh:
        json.dump(payload, fh, indent=2, allow_nan=False)
        fh.write('\n')
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _integer(value, field, example, minimum=1):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        what = 'a positive integer' if minimum == 1 else f'an integer >= {minimum}'
        raise ParameterError(field, f'must be {what}, got {value!r}', example)
    return value


def read_parameters(p):
    """
    Check the plant's parameters (a namespace of :data:`PARAMETERS`); return the game too.

    Raises
    ------
    ParameterError, GameError

    """
    _integer(p.stages, 'stages', 'e.g. -p stages:=60')
    if p.on_timeout not in wire.ON_TIMEOUT:
        choices = ', '.join(wire.ON_TIMEOUT)
        raise ParameterError('on_timeout', f'must be one of {choices}, got {p.on_timeout!r}',
                             choice_hint(p.on_timeout, wire.ON_TIMEOUT, f'choose from {choices}'))
    if not p.timeout_s > 0 or not math.isfinite(p.timeout_s):
        raise ParameterError('timeout_s', f'must be a positive number, got {p.timeout_s}',
                             'seconds to wait for each control, e.g. -p timeout_s:=10.0')
    window = _integer(p.recorder_window, 'recorder_window', 'stages the plant may run ahead '
                      'of the recorder, e.g. -p recorder_window:=256', minimum=0)
    if 0 < window < MIN_WINDOW:
        raise ParameterError('recorder_window',
                             f'must be 0 or at least {MIN_WINDOW}, got {window} '
                             f'(the recorder reports its progress every {wire.PROGRESS_EVERY} '
                             'outputs)', f'e.g. -p recorder_window:={MIN_WINDOW}')
    check_stall_timeout(p.stall_timeout_s)
    if not p.rate_hz >= 0 or not math.isfinite(p.rate_hz):
        raise ParameterError('rate_hz', f'must be >= 0, got {p.rate_hz}', 'stages per second, '
                             'e.g. -p rate_hz:=20.0 (0: lockstep, as fast as possible)')
    game = load_game(resolve_param_path(p.game_file))
    x0 = parse_vector(p.x0, 'x0', 'e.g. -p x0:=[1.0,0.0,2.0]')
    if x0 is not None:
        game = game.with_x0(x0)
    noise = parse_noise(None if p.noise in ('', None) else p.noise, game.n)
    noise = None if noise.is_zero else Disturbance(game, noise, parse_seed(p.seed))
    requested = requested_horizons(p.horizons if p.horizons not in (None, '') else '', game.names)
    return game, noise, requested


class _Wire(Sink):
    """The lockstep's sink: the plant's publishers (CDR templates) and its logger."""

    def __init__(self, node, game, noise):
        run, key = node.run_id, node.key
        matched = PublisherEventCallbacks(matched=node.on_matched)
        self.node = node
        self.status_pub = node.create_publisher(String, wire.STATUS_TOPIC, STATUS_QOS,
                                                event_callbacks=matched)
        self.state_pub = node.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS,
                                               event_callbacks=matched)
        self.output_pub = node.create_publisher(JointState, wire.OUTPUT_TOPIC, STREAM_QOS,
                                                event_callbacks=matched)
        self.disturbance_pub = self.disturbance_codec = None
        if noise is not None:
            self.disturbance_pub = node.create_publisher(JointState, wire.DISTURBANCE_TOPIC,
                                                         STREAM_QOS, event_callbacks=matched)
            self.disturbance_codec = VectorCodec(wire.DISTURBANCE_TOPIC, 'plant', run,
                                                 labels('disturbance', game.n), key)
        self.state_codec = VectorCodec(wire.STATE_TOPIC, 'plant', run, labels('state', game.n),
                                       key)
        self.output_codec = VectorCodec(wire.OUTPUT_TOPIC, 'plant', run, labels('output', game.p),
                                        key)
        self.status_msg = String()
        self.run_id, self.key = run, key
        self.logger = node.get_logger()

    def state(self, t, x):
        self.state_pub.publish(self.state_codec.encode(t, x))

    def output(self, t, y):
        self.output_pub.publish(self.output_codec.encode(t, y))

    def disturbance(self, t, w):
        self.disturbance_pub.publish(self.disturbance_codec.encode(t, w))

    def event(self, kind, **fields):
        self.status_msg.data = event_text(kind, self.run_id, wire.STATUS_TOPIC, self.key, **fields)
        self.status_pub.publish(self.status_msg)

    def log(self, level, text):
        getattr(self.logger, level)(text)

    def ended(self, outcome):
        self.node.on_ended(outcome)

    def counts(self):
        """Return the subscriber counts the handshake needs."""
        dist = self.disturbance_pub
        return {'state': self.state_pub.get_subscription_count(),
                'output': self.output_pub.get_subscription_count(),
                'status': self.status_pub.get_subscription_count(),
                'disturbance': dist.get_subscription_count() if dist is not None else None}


class PlantNode(LqgameNode):
    """Plays ``x[t+1] = A x + B u``, ``y = C x + D u`` with the players' controls."""

    def __init__(self, node_name=wire.PLANT_NODE, **kwargs):
        super().__init__(node_name, **kwargs)
        self._init_parameters()  # no 'failed' message: nobody but a plant listens
        self._init_graph()
        self._announce()
        self.stall.arm()

    def _init_parameters(self):
        p = self.declare_all(PARAMETERS)
        self.run_id = run_id_param(p.run_id) or new_run_id()
        self.key = key_param(p.key_file)
        self.game, noise, self.requested = read_parameters(p)
        self.result_file, self.report = p.result_file, p.progress_period_s
        self.wait_for_recorder = p.wait_for_recorder
        self.readers = tuple(n.strip() for n in p.wait_for_readers.split(',') if n.strip())
        self.startup_timeout_s, self.drain_timeout_s = p.startup_timeout_s, p.drain_timeout_s
        self.stall = StallWatch(p.stall_timeout_s)  # re-armed by _supervise: runtime/stall.py
        self.startup_deadline = time.monotonic() + p.startup_timeout_s
        self.out = _Wire(self, self.game, noise)
        window = p.recorder_window if self.wait_for_recorder else 0
        self.lockstep = Lockstep(self.game, p.stages, self.out, timeout_s=p.timeout_s,
                                 on_timeout=p.on_timeout, rate_hz=p.rate_hz, window=window,
                                 noise=noise)
        self.rejections = Rejections(period_s=1.0, per_kind=True)  # player -> reason -> count
        self.hellos = {}
        self.beliefs = {}  # player -> the digest of the belief its hello declares
        self.staying = set()  # nodes of players that stay after the run (their hellos say so)
        self.recorder_ready = not self.wait_for_recorder
        self.recorder_closed = False
        self.failure = None  # the 'failed' message that ended the handshake
        self.drain = self.done_code = None

    def _init_graph(self):
        """Subscriptions, the game and the timers."""
        game, run, key, S = self.game, self.run_id, self.key, self.lockstep.stages
        streams = [Stream(wire.control_topic(name), name, run, tuple(labels('control', m, name)),
                          S, key) for name, m in zip(game.names, game.m)]
        self.control_bytes = [StreamBytes(st) for st in streams]  # the fast path; .stream: check
        self.control_subs = [  # raw: the CDR bytes (see _on_control)
            self.create_subscription(JointState, wire.control_topic(name),
                                     partial(self._on_control, i), STREAM_QOS, raw=True)
            for i, name in enumerate(game.names)
        ]
        self.create_subscription(String, wire.HELLO_TOPIC, self._on_hello, HELLO_QOS)
        self.create_subscription(String, wire.FAILED_TOPIC, self._on_failed, HELLO_QOS)
        if self.wait_for_recorder:
            self.create_subscription(String, wire.RECORDER_READY_TOPIC, self._on_recorder_ready,
                                     LATCHED_QOS)
        if self.lockstep.flow:
            self.create_subscription(String, wire.RECORDER_PROGRESS_TOPIC,
                                     self._on_recorder_progress, STATUS_QOS)
        self.game_text = dumps_game(game)
        game_pub = self.create_publisher(String, wire.GAME_TOPIC, LATCHED_QOS)
        game_pub.publish(String(data=self.game_text))
        ls = self.lockstep
        self.create_timer(min(0.05, ls.timeout_s / 5), self._supervise)
        self.pacer = self.grace = None
        if ls.rate_hz > 0:  # created now (not in callbacks), started at stage 1
            self.pacer = self.create_timer(1.0 / ls.rate_hz, self._tick)
            self.pacer.cancel()
            self.grace = self.create_timer(0.5 / ls.rate_hz, self._on_grace)
            self.grace.cancel()
        if self.report > 0:
            self.create_timer(self.report, lambda: ls.running and self._progress())

    def _announce(self):
        ls, game = self.lockstep, self.game
        self.out.event('waiting', players=list(game.names), stages=ls.stages,
                       control_subscribers=1 + (1 if self.wait_for_recorder else 0),
                       recorder=self.wait_for_recorder, game_sha256=game_digest(self.game_text),
                       authenticated=self.key is not None, noise=ls.noise is not None,
                       node=self.get_name())
        pace = 'lockstep' if ls.rate_hz == 0 else f'{ls.rate_hz:g} Hz'
        self.get_logger().info(
            f'{game.name}: {game.N} players ({", ".join(game.names)}), {ls.stages} stages, '
            f'{pace}, on_timeout={ls.on_timeout}, run {self.run_id}'
            + (', authenticated' if self.key is not None else '')
            + '; waiting for players'
            + (' and recorder' if self.wait_for_recorder else ''))

    def _progress(self, mark='run'):
        """Write ``lqgame-progress <completed> <S> start|run|done`` on stderr, for the launcher."""
        ls = self.lockstep
        sys.stderr.write(f'{wire.PROGRESS_PREFIX} {ls.completed} {ls.stages} {mark}\n')
        sys.stderr.flush()

    # ------------------------------------------------------------------ handshake
    def on_matched(self, _info):
        """Check the handshake again when a publisher of ours matches."""
        self._check_ready()

    def _on_recorder_ready(self, msg):
        try:
            info = read_json(msg.data, wire.RECORDER_READY_TOPIC, self.key,
                             require=('state', 'run_id'))
        except Refused as err:
            self._refused_message(wire.RECORDER_READY_TOPIC, err)
            return
        if info['run_id'] != self.run_id:
            return  # the recorder of another run on this domain
        if info['state'] == 'closed':
            self.recorder_closed = True
        elif not self.recorder_ready:
            self.recorder_ready = True
            self.get_logger().info(f'recorder ready: {msg.data}')
            self._check_ready()

    def _on_recorder_progress(self, msg):
        try:
            info = read_json(msg.data, wire.RECORDER_PROGRESS_TOPIC, self.key,
                             require=('run_id', 'stage'))
            run, stage = info['run_id'], int(info['stage'])
            faults = info.get('faults')
            faults = None if faults is None else int(faults)
        except Refused as err:
            self._refused_message(wire.RECORDER_PROGRESS_TOPIC, err)
            return
        except (ValueError, TypeError):
            return
        if run == self.run_id:  # else the recorder of another run on this domain
            self.lockstep.recorder_progress(stage, faults)

    def _on_hello(self, msg):
        """Take a player's hello on /lqgame/hello: ``{"player", "run_id", "horizon", ...}``."""
        names = self.game.names
        try:
            hello = read_json(msg.data, wire.HELLO_TOPIC, self.key,
                              require=('player', 'run_id', 'horizon'))
        except Refused as err:
            claimed = _claimed_player(msg.data, self.run_id)
            if claimed in names:  # said to be from one of our players: a 'rejected' event
                self._reject(names.index(claimed), err.reason, 0, f'hello refused ({err})')
            else:
                self._refused_message(wire.HELLO_TOPIC, err)
            return
        verdict = read_hello(hello, self.run_id, names, self.requested)
        if verdict.kind == 'stranger':
            self._refused_message(wire.HELLO_TOPIC, Refused('sender', verdict.detail))
        elif verdict.kind == 'refused':
            self._reject(names.index(verdict.player), verdict.reason, 0, verdict.detail)
            if verdict.reason == 'horizon':
                self._startup_failed({'node': wire.player_node(verdict.player), 'role': 'player',
                                      'player': verdict.player, 'run_id': self.run_id,
                                      'reason': 'horizon', 'detail': verdict.detail})
        elif verdict.kind == 'ok':
            if verdict.player not in self.hellos:
                T = wire.horizon_text(verdict.horizon)
                self.get_logger().info(f'{verdict.player} ready (horizon {T})')
            T = verdict.horizon
            self.hellos[verdict.player] = wire.horizon_json(T)
            if isinstance(hello.get('belief_sha256'), str):  # a declared private model
                self.beliefs[verdict.player] = hello['belief_sha256'][:64]
            if staying_node(hello) and len(self.staying) < 64:
                self.staying.add(staying_node(hello))
            self._check_ready()

    def _on_failed(self, msg):
        """Take a node's ``failed`` message: a node of this run cannot start."""
        try:
            info = read_json(msg.data, wire.FAILED_TOPIC, self.key,
                             require=('node', 'role', 'reason', 'detail'))
        except Refused as err:
            self._refused_message(wire.FAILED_TOPIC, err)
            if err.reason == 'auth':
                self.get_logger().warn('an unsigned failure report (not acted on in an '
                                       f'authenticated run): {msg.data[:300]}')
            return
        info = read_failed(info, self.run_id, self.game.names, self.wait_for_recorder)
        if info is not None:
            self._startup_failed(info)

    def _startup_failed(self, info):
        """Return a node of this run cannot start: a ``startup`` fault naming it, then the end."""
        ls = self.lockstep
        self.get_logger().error(failure_line(info))
        if ls.t != 0 or ls.outcome is not None:
            return
        self.failure = {k: info.get(k)
                        for k in ('node', 'role', 'player', 'run_id', 'reason', 'detail')}
        self.failure['line'] = failure_line(info)
        fault = {'player': info.get('player'), 'stage': 0, 'reason': 'startup',
                 'node': info.get('node'), 'cause': info.get('reason'),
                 'detail': info.get('detail'), 'missing': self._missing()}
        ls.faults.append(fault)
        self.out.event('fault', **fault)
        ls.finish('aborted')

    def _missing(self):
        players_up = [name for name, sub in zip(self.game.names, self.control_subs)
                      if sub.get_publisher_count() > 0]
        return startup_missing(
            self.game.names,
            self.hellos,
            recorder_ready=self.recorder_ready,
            wait_for_recorder=self.wait_for_recorder,
            players_up=players_up,
            counts=self.out.counts(),
            readers=self.readers,
            readers_there={i.node_name for i in self.get_subscriptions_info_by_topic(
                wire.STATE_TOPIC)} if self.readers else ())

    def _check_ready(self):
        ls = self.lockstep
        if ls.t != 0 or ls.outcome is not None or self._missing():
            return
        noise = ({} if ls.noise is None
                 else {'noise_covariance': ls.noise.noise.cov, 'seed': ls.noise.seed})
        self.out.event('start', stages=ls.stages, players=list(self.game.names),
                       horizons={name: self.hellos[name] for name in self.game.names}, x0=ls.x,
                       on_timeout=ls.on_timeout, rate_hz=ls.rate_hz, timeout_s=ls.timeout_s,
                       game=self.game.name, beliefs=self.beliefs, **noise)
        self.get_logger().info('every player and the recorder are matched: starting'
                               if self.wait_for_recorder else 'every player is matched: starting')
        if self.report > 0:
            self._progress('start')
        ls.start()
        if self.pacer is not None:
            self.pacer.reset()

    # ------------------------------------------------------------------ controls
    def _on_control(self, i, data):
        """
        Take a control (its CDR bytes).

        Player i's control for the current stage, exactly as our player node
        sends it (sender, labels, size and MAC), with finite values, is
        applied at once; anything else is deserialized and goes through
        :meth:`_check_control`.
        """
        hit = self.control_bytes[i].accept(data)
        if hit is not None and self.lockstep.due(i, hit[0]):
            self.lockstep.accept(i, hit[0], hit[1])
            self._after_accept()
            return
        try:
            msg = deserialize_message(data, JointState)
        except RuntimeError:  # rclpy's RMWError: bytes published raw that are no JointState
            self._reject(i, 'malformed', self.lockstep.t,
                         f'{len(data)} bytes that are not a sensor_msgs/JointState')
            return
        self._check_control(i, msg)

    def _check_control(self, i, msg):
        """Check with the protocol's vector check, then the stage due, once per stage."""
        t = msg.header.stamp.sec
        why = check_vector(self.control_bytes[i].stream, t, msg.header.stamp.nanosec,
                           msg.header.frame_id, msg.name, msg.position,
                           extra=(len(msg.velocity), len(msg.effort)))
        if why is None:
            why = self.lockstep.offer(i, t, np.array(msg.position, dtype=float))
            self._after_accept()
        if why is not None:
            self._reject(i, why[0], t, why[1])

    def _after_accept(self):
        """Paced mode: once a stage completed after its tick, the grace timer is not needed."""
        if self.grace is not None and not self.lockstep.tick_due:
            self.grace.cancel()

    def _refused_message(self, topic, err):
        """Count a JSON message refused (malformed, or without this run's MAC) under its topic."""
        n = self.rejections.add(topic, err.reason)
        if n is not None:
            self.get_logger().warn(f'refused a message on {topic} ({err.reason}): {err}; '
                                   f'{n} so far')

    def _reject(self, i, reason, t, detail):
        name = self.game.names[i]
        n = self.rejections.add(name, reason)
        if n is not None:  # a log line and a status event at most once a second per player, reason
            self.get_logger().warn(f'rejected control from {name}: {detail}')
            self.out.event('rejected', player=name, reason=reason, stage=t,
                           at_stage=self.lockstep.t, detail=detail, count=n)

    # ------------------------------------------------------------------ timers
    def _supervise(self):
        self.stall.arm()
        ls = self.lockstep
        if self.drain is not None:
            if self.drain.done(self.recorder_closed, self._readers_left):
                self.finish(self.done_code)
            return
        if ls.t == 0 and ls.outcome is None:
            self._check_ready()
            if ls.t == 0 and time.monotonic() > self.startup_deadline:
                self._startup_timeout()
            return
        ls.supervise()

    def _startup_timeout(self):
        missing = self._missing()
        fault = {'player': None, 'stage': 0, 'reason': 'startup', 'missing': missing}
        self.lockstep.faults.append(fault)
        self.out.event('fault', **fault)
        self.get_logger().error(
            f'handshake not complete after {self.startup_timeout_s:g} s; missing: '
            f'{", ".join(missing)}; start the missing nodes with the same ROS_DOMAIN_ID and '
            'discovery range, or raise startup_timeout_s')
        self.lockstep.finish('aborted')

    def _tick(self):
        """
        Paced mode: publish x_{t+1} now if stage t is complete, else give it half a period.

        The grace absorbs scheduling jitter and the executor running this timer before
        control messages that arrived just in time.
        """
        if self.lockstep.tick():
            self.grace.reset()

    def _on_grace(self):
        """Paced mode: stage t is still incomplete half a period after its tick: it is late."""
        self.grace.cancel()
        self.lockstep.grace()

    # ------------------------------------------------------------------ the end
    def summary(self):
        """Build the JSON summary of the run (its ``result_file``)."""
        ls = self.lockstep
        cost = ls.costs()
        out = {'run_id': self.run_id, 'game': self.game.name, 'outcome': ls.outcome,
               'stages': ls.completed, 'requested_stages': ls.stages, 'final_state': ls.x.tolist(),
               'x0': ls.x1.tolist(),
               'players': {name: {'cost': float(cost[i]), 'rejected': self.rejections.of(name),
                                  'horizon': self.hellos.get(name)}
                           for i, name in enumerate(self.game.names)},
               'faults': ls.faults, 'rejected': self.rejections.total,
               'authenticated': self.key is not None, 'elapsed_s': ls.elapsed_s,
               'stages_per_second': ls.stages_per_second, 'on_timeout': ls.on_timeout,
               'rate_hz': ls.rate_hz, 'recorder_waits': {'count': ls.holds, 'seconds': ls.held_s}}
        if self.failure is not None:
            out['startup_failure'] = self.failure
        return out

    def on_ended(self, outcome):
        """Return the lockstep ended: ``done``, the result file, then the drain."""
        for timer in (self.pacer, self.grace):
            if timer is not None:
                timer.cancel()
        if self.report > 0:
            self._progress('done')
        s, ls = self.summary(), self.lockstep
        self.out.event('done', outcome=outcome, stages=s['stages'], requested_stages=ls.stages,
                       final_state=s['final_state'],
                       costs={n: p['cost'] for n, p in s['players'].items()},
                       faults=len(ls.faults),
                       rejected={n: self.rejections.of(n) for n in self.game.names},
                       stages_per_second=s['stages_per_second'], expect=ls.expectations())
        log = self.get_logger().info if outcome == 'completed' else self.get_logger().error
        log(f'{outcome}: {s["stages"]} of {ls.stages} stages, {s["stages_per_second"]:.0f} '
            f'stages/s, {len(ls.faults)} faults, {self.rejections.total} rejected messages')
        self._write_result()
        self.done_code = {'completed': wire.EXIT_OK, 'completed_with_faults': wire.EXIT_FAULTS
                          }.get(outcome, wire.EXIT_ABORTED)
        # Leave last. A reliable sample dies with its writer, so stay until the recorder has
        # closed the bag (it then holds every message) and the players, which leave on 'done',
        # are gone. This also keeps the participants from tearing down all at once (Fast DDS
        # 2.14 can deadlock in destroy_participant while peers leave). Waiting spins the
        # executor; wait_for_all_acked would block discovery. Bounded: a killed player stays
        # matched until its lease expires.
        # (no recorder to wait for when it is the node that could not start)
        recorder = self.wait_for_recorder and (self.failure or {}).get('role') != 'recorder'
        self.drain = Drain(recorder, self.drain_timeout_s)
        if self.drain.done(self.recorder_closed, self._readers_left):
            self.finish(self.done_code)

    def _readers_left(self):
        """Return the readers of the state to wait for; players that stay: until they ack all."""
        left = self.readers_elsewhere(wire.STATE_TOPIC, self.staying)
        if left or not self.staying:
            return left
        # a kept player that missed 'done' would not re-bind to the next run
        pubs = (self.out.status_pub, self.out.state_pub)
        return int(not all(pub.wait_for_all_acked(Duration()) for pub in pubs))

    def _write_result(self):
        if self.result_file:
            try:
                write_json_atomic(self.result_file, self.summary())
            except (OSError, ValueError) as err:
                self.get_logger().error(f'cannot write result_file {self.result_file}: {err}')

    def close(self):
        """Write the result of a run a signal interrupted."""
        self.stall.disarm()
        if self.lockstep.outcome is None:
            self.lockstep.interrupt()
            self._write_result()


def main(args=None):
    return node_main(PlantNode, args, wire.PLANT_NODE, PARAMETERS, __doc__.strip().splitlines()[0])


if __name__ == '__main__':
    sys.exit(main())

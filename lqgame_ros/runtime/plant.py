"""The plant node: owns the state, runs the stages in lockstep with the players.

``lqgame-plant --help`` lists its parameters (:data:`PARAMETERS`). It
publishes /lqgame/game, /lqgame/status, /lqgame/state and /lqgame/output
and subscribes to /lqgame/hello and /lqgame/control/<player> for every
player; ``docs/protocol.md`` is the contract it implements.
"""

import json
import math
import os
import sys
import time
import uuid
from functools import partial

import numpy as np
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core import output_stage_costs
from ..core.noise import Disturbance, parse_noise, parse_seed
from ..core.errors import choice_hint
from ..core.text import parse_vector
from ..gamefile import dumps_game, load_game
from ..protocol import wire
from ..resources import resolve_param_path
from ..protocol.auth import read_key_file
from ..protocol.checks import Rejections, Stream, StreamBytes, check_vector
from ..protocol.codec import RUN_ID_RE, VectorCodec, labels
from ..protocol.events import Refused, event_text, game_digest, read_json
from .common import (HELLO_QOS, LATCHED_QOS, STATUS_QOS, STREAM_QOS, LqgameNode, Param, ParameterError,
                     node_main)

__all__ = ['PlantNode', 'main', 'new_run_id', 'PARAMETERS']

PARAMETERS = (
    Param('game_file', '', 'the game file, or the name of a shipped game', required=True,
          example='paper_example'),
    Param('stages', 60, 'number of stages S to play'),
    Param('x0', '', "initial state override, e.g. [1.0, 0.0, 2.0] (empty: the game file's)", kind='any'),
    Param('timeout_s', 10.0, 'lockstep: seconds to wait for each control', kind='double'),
    Param('on_timeout', 'abort', "a late or missing control: 'abort', 'hold' (its last control) or 'zero'"),
    Param('rate_hz', 0.0, '0: lockstep as fast as possible; > 0: one stage every 1/rate_hz s', kind='double'),
    Param('wait_for_recorder', False, 'start only once the recorder of this run is ready'),
    Param('wait_for_readers', '', 'start only once these nodes (comma separated) subscribe to the '
          'state, e.g. a watcher (lqgame_watch)'),
    Param('recorder_window', 256, 'with wait_for_recorder: stages it may run ahead of the recorder (0: any)'),
    Param('startup_timeout_s', 60.0, 'give up if the handshake is not complete by then (s)', kind='double'),
    Param('drain_timeout_s', 10.0, "after 'done': wait this long at most for the recorder to close the bag",
          kind='double'),
    Param('result_file', '', 'write a JSON summary here at the end (atomically)'),
    Param('run_id', '', 'the run id every message carries (default: a random one)', kind='any'),
    Param('progress_period_s', 0.0, '> 0: write lqgame-progress lines on stderr this often (s)', kind='double'),
    Param('key_file', '', 'authenticate the run with this key file (64 hex digits, mode 0600)'),
    Param('noise', '', 'process noise: a standard deviation, one per state, or an n x n covariance '
                       '(empty: none)', kind='any'),
    Param('seed', 0, 'seed of the process noise (equal seeds give equal runs)'),
)


def run_id_param(value, field='run_id'):
    """The ``run_id`` parameter: ``None`` if empty, else a valid run id (:class:`ParameterError` if not)."""
    if value in ('', None):
        return None
    text = str(value)
    if not RUN_ID_RE.fullmatch(text):
        raise ParameterError(field, f'{text[:40]!r} is not a run id (1-64 letters, digits, _ or -)',
                             f'e.g. -p {field}:=r{uuid.uuid4().hex[:11]}')
    return text


def key_param(path, field='key_file'):
    """The ``key_file`` parameter: ``None`` if empty, else the key it holds."""
    return read_key_file(path, field) if path else None


def _claimed_player(text, run_id):
    """The ``player`` a hello of run ``run_id`` names, read without trusting it (for the report of a refusal)."""
    try:
        obj = json.loads(text)
    except ValueError:
        return None
    return obj.get('player') if isinstance(obj, dict) and obj.get('run_id') == run_id else None


def new_run_id():
    """A fresh run id; starts with a letter so that ``-p run_id:=...`` stays a string."""
    return 'r' + uuid.uuid4().hex[:11]


def write_json_atomic(path, payload):
    """Write ``payload`` as JSON to ``path`` via a temporary file and ``os.replace``."""
    tmp = f'{path}.tmp{os.getpid()}'
    with open(tmp, 'w', encoding='utf-8') as fh:
        json.dump(payload, fh, indent=2, allow_nan=False)
        fh.write('\n')
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class PlantNode(LqgameNode):
    """Plays ``x[t+1] = A x + B u``, ``y = C x + D u`` with the players' controls."""

    def __init__(self, node_name=wire.PLANT_NODE, **kwargs):
        super().__init__(node_name, **kwargs)
        p = self.declare_all(PARAMETERS)
        self.stages, self.timeout_s, self.on_timeout, self.rate_hz = p.stages, p.timeout_s, p.on_timeout, p.rate_hz
        self.wait_for_recorder, self.window = p.wait_for_recorder, p.recorder_window
        self.readers = tuple(n.strip() for n in p.wait_for_readers.split(',') if n.strip())
        self.startup_timeout_s, self.drain_timeout_s, self.result_file = (p.startup_timeout_s, p.drain_timeout_s,
                                                                         p.result_file)
        self.run_id = run_id_param(p.run_id) or new_run_id()
        self.key = key_param(p.key_file)
        progress = p.progress_period_s
        self.report = progress > 0
        if isinstance(self.stages, bool) or not isinstance(self.stages, int) or self.stages < 1:
            raise ParameterError('stages', f'must be a positive integer, got {self.stages!r}', 'e.g. -p stages:=60')
        if self.on_timeout not in wire.ON_TIMEOUT:
            choices = ', '.join(wire.ON_TIMEOUT)
            raise ParameterError('on_timeout', f'must be one of {choices}, got {self.on_timeout!r}',
                                 choice_hint(self.on_timeout, wire.ON_TIMEOUT, f'choose from {choices}'))
        if not self.timeout_s > 0 or not math.isfinite(self.timeout_s):
            raise ParameterError('timeout_s', f'must be a positive number, got {self.timeout_s}',
                                 'seconds to wait for each control, e.g. -p timeout_s:=10.0')
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 0:
            raise ParameterError('recorder_window', f'must be an integer >= 0, got {self.window!r}',
                                 'stages the plant may run ahead of the recorder, e.g. -p recorder_window:=256')
        if not self.rate_hz >= 0 or not math.isfinite(self.rate_hz):
            raise ParameterError('rate_hz', f'must be >= 0, got {self.rate_hz}',
                                 'stages per second, e.g. -p rate_hz:=20.0 (0: lockstep, as fast as possible)')
        game_file, x0, noise = resolve_param_path(p.game_file), p.x0, p.noise
        game = load_game(game_file)
        x0 = parse_vector(x0, 'x0', 'e.g. -p x0:=[1.0,0.0,2.0]')
        if x0 is not None:
            game = game.with_x0(x0)
        self.game = game
        noise = parse_noise(None if noise in ('', None) else noise, game.n)
        self.noise = None if noise.is_zero else Disturbance(game, noise, parse_seed(p.seed))
        self.x = np.array(game.require_x0(), dtype=float)
        self.x1 = self.x.copy()

        # --- everything the lockstep path needs, computed once -----------------------
        self.N, self.names, self.slices = game.N, game.names, game.slices
        self.sizes = game.m
        self.A, self.B, self.C, self.D = game.A, game.B, game.C, game.D
        self.u = np.zeros(game.M)
        self.Y = np.empty((min(self.stages, 4096), game.p))  # outputs and controls played (for the costs)
        self.U = np.empty((min(self.stages, 4096), game.M))
        self.last_u = [None] * self.N      # last applied control per player (for 'hold')
        self.last_accepted = [0] * self.N  # last stage whose control each player sent and we applied
        self.last_state = 0                # last stage whose state was published
        self.have = [False] * self.N
        self.missing = self.N
        self.t = 0                          # stage whose controls we wait for (0: not started)
        self.completed = 0
        self.running = False
        self.outcome = None
        self.faults = []
        self.rejections = Rejections(period_s=1.0, per_kind=True)  # player -> reason -> count; events at most 1/s each
        self.hellos = {}
        self.recorder_ready = not self.wait_for_recorder
        self.flow = self.wait_for_recorder and self.window > 0  # wait for the recorder's progress
        self.recorded = 0                   # last output stage the recorder says it has written
        self.held = self.held_since = None  # stage whose x_t waits for the recorder, since when
        self.holds, self.held_s = 0, 0.0
        self.recorder_closed = False
        self.draining = False
        self.drain_deadline = self.players_deadline = None
        self.t_start = self.t_end = None
        self.deadline = None
        self.startup_deadline = time.monotonic() + self.startup_timeout_s
        self.need_control_subs = 1 + (1 if self.wait_for_recorder else 0)
        # the lockstep streams as CDR templates (protocol.codec); controls: what each player must send
        run, key = self.run_id, self.key
        self.state_codec = VectorCodec(wire.STATE_TOPIC, 'plant', run, labels('state', game.n), key)
        self.output_codec = VectorCodec(wire.OUTPUT_TOPIC, 'plant', run, labels('output', game.p), key)
        self.disturbance_codec = (VectorCodec(wire.DISTURBANCE_TOPIC, 'plant', run, labels('disturbance', game.n), key)
                                  if self.noise is not None else None)
        self.control_streams = [Stream(wire.control_topic(name), name, run, tuple(labels('control', m, name)),
                                       self.stages, key) for name, m in zip(self.names, self.sizes)]
        self.control_bytes = [StreamBytes(st) for st in self.control_streams]  # the fast path
        self.status_msg = String()

        # --- graph --------------------------------------------------------------------------
        matched = PublisherEventCallbacks(matched=self._on_matched)
        self.game_pub = self.create_publisher(String, wire.GAME_TOPIC, LATCHED_QOS)
        self.status_pub = self.create_publisher(String, wire.STATUS_TOPIC, STATUS_QOS, event_callbacks=matched)
        self.state_pub = self.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS, event_callbacks=matched)
        self.output_pub = self.create_publisher(JointState, wire.OUTPUT_TOPIC, STREAM_QOS,
                                                event_callbacks=matched)
        self.disturbance_pub = (self.create_publisher(JointState, wire.DISTURBANCE_TOPIC, STREAM_QOS,
                                                      event_callbacks=matched) if self.noise is not None else None)
        self.control_subs = [  # raw: the CDR bytes (see _on_control)
            self.create_subscription(JointState, wire.control_topic(name), partial(self._on_control, i), STREAM_QOS,
                                     raw=True)
            for i, name in enumerate(self.names)]
        self.hello_sub = self.create_subscription(String, wire.HELLO_TOPIC, self._on_hello, HELLO_QOS)
        if self.wait_for_recorder:
            self.ready_sub = self.create_subscription(String, wire.RECORDER_READY_TOPIC, self._on_recorder_ready,
                                                      LATCHED_QOS)
        if self.flow:
            self.progress_sub = self.create_subscription(String, wire.RECORDER_PROGRESS_TOPIC,
                                                         self._on_recorder_progress, STATUS_QOS)
        game_text = dumps_game(game)
        self.game_pub.publish(String(data=game_text))
        self._status('waiting', players=list(self.names), stages=self.stages,
                     control_subscribers=self.need_control_subs, recorder=self.wait_for_recorder,
                     game_sha256=game_digest(game_text), authenticated=self.key is not None,
                     noise=self.noise is not None)
        period = min(0.05, self.timeout_s / 5)
        self.supervisor = self.create_timer(period, self._supervise)
        self.pacer = self.grace = None
        self.tick_due = False
        if self.rate_hz > 0:  # created now (entities are not created in callbacks), started at stage 1
            self.pacer = self.create_timer(1.0 / self.rate_hz, self._tick)
            self.pacer.cancel()
            self.grace = self.create_timer(0.5 / self.rate_hz, self._on_grace)
            self.grace.cancel()
        if progress > 0:
            self.progress_timer = self.create_timer(progress, lambda: self.running and self._progress())
        self.get_logger().info(
            f'{game.name}: {self.N} players ({", ".join(self.names)}), {self.stages} stages, '
            f'{"lockstep" if self.rate_hz == 0 else f"{self.rate_hz:g} Hz"}, on_timeout={self.on_timeout}, '
            f'run {self.run_id}' + (', authenticated' if self.key is not None else '') + '; waiting for players'
            + (' and recorder' if self.wait_for_recorder else ''))

    # ------------------------------------------------------------------ status events
    def _status(self, event, **fields):
        self.status_msg.data = event_text(event, self.run_id, wire.STATUS_TOPIC, self.key, **fields)
        self.status_pub.publish(self.status_msg)

    def _progress(self, mark='run'):
        """``lqgame-progress <completed> <S> start|run|done`` on stderr, for the launcher."""
        sys.stderr.write(f'{wire.PROGRESS_PREFIX} {self.completed} {self.stages} {mark}\n')
        sys.stderr.flush()

    # ------------------------------------------------------------------ handshake
    def _on_matched(self, _info):
        self._check_ready()

    def _on_recorder_ready(self, msg):
        try:
            info = read_json(msg.data, wire.RECORDER_READY_TOPIC, self.key, require=('state', 'run_id'))
        except Refused as err:
            self._refused_message(wire.RECORDER_READY_TOPIC, err)
            return
        state = info['state']
        if info['run_id'] != self.run_id:
            return  # the recorder of another run on this domain
        if state == 'closed':
            self.recorder_closed = True
            return
        if not self.recorder_ready:
            self.recorder_ready = True
            self.get_logger().info(f'recorder ready: {msg.data}')
            self._check_ready()

    def _on_recorder_progress(self, msg):
        try:
            info = read_json(msg.data, wire.RECORDER_PROGRESS_TOPIC, self.key, require=('run_id', 'stage'))
            run, stage = info['run_id'], int(info['stage'])
        except Refused as err:
            self._refused_message(wire.RECORDER_PROGRESS_TOPIC, err)
            return
        except (ValueError, TypeError):
            return
        if run != self.run_id:
            return  # the recorder of another run on this domain
        self.recorded = max(self.recorded, stage)
        if self.held is not None and self.running and self.held - self.recorded <= self.window // 2:
            self._release_held()

    def _release_held(self):
        t, self.held = self.held, None
        self.held_s += time.monotonic() - self.held_since
        self._begin_stage(t)

    def _missing_for_start(self):
        out = [f'hello from {name}' for name in self.names if name not in self.hellos]
        rec = 1 if self.wait_for_recorder else 0
        if not self.recorder_ready:
            out.append('recorder ready')
        n = self.state_pub.get_subscription_count()
        if n < self.N + rec + len(self.readers):
            out.append(f'state subscribers ({n} of {self.N + rec + len(self.readers)})')
        if self.readers:
            there = {i.node_name for i in self.get_subscriptions_info_by_topic(wire.STATE_TOPIC)}
            out += [f'state subscriber {name}' for name in self.readers if name not in there]
        if rec and self.output_pub.get_subscription_count() < 1:
            out.append('output subscriber (recorder)')
        if rec and self.status_pub.get_subscription_count() < 1:
            out.append('status subscriber (recorder)')
        if rec and self.disturbance_pub is not None and self.disturbance_pub.get_subscription_count() < 1:
            out.append('disturbance subscriber (recorder)')
        return out

    def _noise_fields(self):
        """The ``start`` event's description of the process noise (none: no keys)."""
        if self.noise is None:
            return {}
        return {'noise_covariance': self.noise.noise.cov, 'seed': self.noise.seed}

    def _check_ready(self):
        if self.t != 0 or self.outcome is not None or self._missing_for_start():
            return
        horizons = {name: self.hellos[name] for name in self.names}
        self._status('start', stages=self.stages, players=list(self.names), horizons=horizons,
                     x0=self.x, on_timeout=self.on_timeout, rate_hz=self.rate_hz, timeout_s=self.timeout_s,
                     game=self.game.name, **self._noise_fields())
        self.get_logger().info('every player and the recorder are matched: starting' if self.wait_for_recorder
                               else 'every player is matched: starting')
        self.running = True
        if self.report:
            self._progress('start')
        self.t_start = time.monotonic()
        self._begin_stage(1)
        if self.pacer is not None:
            self.pacer.reset()

    # ------------------------------------------------------------------ lockstep
    def _begin_stage(self, t):
        """Publish x_t and wait for every player's u_t (unless the recorder is too far behind: then
        x_t waits for its progress, see :meth:`_on_recorder_progress`)."""
        if self.flow and t - self.recorded > self.window:
            if self.held is None:
                self.held, self.held_since = t, time.monotonic()
                self.holds += 1
            return
        self.t = t
        self.have = [False] * self.N
        self.missing = self.N
        self.state_pub.publish(self.state_codec.encode(t, self.x))
        self.last_state = t
        self.deadline = time.monotonic() + self.timeout_s

    def _on_control(self, i, data):
        """A control (its CDR bytes): player i's control for the current stage, exactly as our player
        node sends it (sender, labels, size and MAC), with finite values, is applied at once; anything
        else is deserialized and goes through :meth:`_check_control`."""
        hit = self.control_bytes[i].accept(data)
        if hit is not None and self.running and hit[0] == self.t and not self.have[i]:
            self._accept(i, hit[0], hit[1])
            return
        try:
            msg = deserialize_message(data, JointState)
        except RuntimeError:  # rclpy's RMWError: bytes published raw that are no JointState
            self._reject(i, 'malformed', self.t, f'{len(data)} bytes that are not a sensor_msgs/JointState')
            return
        self._check_control(i, msg)

    def _check_control(self, i, msg):
        """The protocol's vector check, then: the stage due, and only one control per stage."""
        t = msg.header.stamp.sec
        why = check_vector(self.control_streams[i], t, msg.header.stamp.nanosec, msg.header.frame_id, msg.name,
                           msg.position)
        if why is not None:
            self._reject(i, why[0], t, why[1])
        elif not self.running or t != self.t:
            self._reject(i, 'stage', t, f'stage {t} while ' + (f'at stage {self.t}' if self.running else 'not running'))
        elif self.have[i]:
            self._reject(i, 'duplicate', t, f'second control for stage {t}')
        else:
            self._accept(i, t, np.array(msg.position, dtype=float))

    def _accept(self, i, t, u):
        """Apply player i's control ``u`` for stage t; the stage is complete once all are in."""
        self.u[self.slices[i]] = u
        self.last_u[i] = u
        self.last_accepted[i] = t
        self.have[i] = True
        self.missing -= 1
        if self.missing == 0:
            self._complete_stage()
            if self.running and (self.rate_hz == 0 or self.tick_due):
                if self.tick_due:  # its tick has passed: no need to wait for the next one
                    self.tick_due = False
                    self.grace.cancel()
                self._begin_stage(self.t + 1)

    def _on_hello(self, msg):
        """A player's hello on /lqgame/hello: ``{"player", "run_id", "horizon", ...}`` of this run."""
        try:
            hello = read_json(msg.data, wire.HELLO_TOPIC, self.key, require=('player', 'run_id', 'horizon'))
        except Refused as err:
            claimed = _claimed_player(msg.data, self.run_id)
            if claimed in self.names:  # a hello said to be from one of our players: a 'rejected' event, like a control
                self._reject(self.names.index(claimed), err.reason, 0, f'hello refused ({err})')
            else:
                self._refused_message(wire.HELLO_TOPIC, err)
            return
        name, run = hello['player'], hello['run_id']
        if run != self.run_id:
            return  # a player of another run on this domain
        if name not in self.names:
            self._refused_message(wire.HELLO_TOPIC, Refused('sender', f'hello from {str(name)[:40]!r}, not a player '
                                                                      f'of this game ({", ".join(self.names)})'))
            return
        T = hello['horizon']
        if T in ('inf', math.inf):
            T = math.inf
        elif isinstance(T, bool) or not isinstance(T, int) or T < 1:
            self._reject(self.names.index(name), 'malformed', 0, f'hello with horizon {str(T)[:20]!r}')
            return
        if name not in self.hellos:
            self.get_logger().info(f'{name} ready (horizon {wire.horizon_text(T)})')
        self.hellos[name] = 'inf' if T == math.inf else T
        self._check_ready()

    def _refused_message(self, topic, err):
        """A JSON message refused (malformed, or without this run's MAC): counted under its topic."""
        n = self.rejections.add(topic, err.reason)
        if n is not None:
            self.get_logger().warn(f'refused a message on {topic} ({err.reason}): {err}; {n} so far')

    def _reject(self, i, reason, t, detail):
        name = self.names[i]
        n = self.rejections.add(name, reason)
        if n is not None:  # a log line and a status event at most once a second per player and reason
            self.get_logger().warn(f'rejected control from {name}: {detail}')
            self._status('rejected', player=name, reason=reason, stage=t, at_stage=self.t, detail=detail, count=n)

    def _complete_stage(self):
        """All controls of stage t are in (or substituted): publish y_t, step the state."""
        t, x, u = self.t, self.x, self.u
        y = self.C @ x + self.D @ u
        self.output_pub.publish(self.output_codec.encode(t, y))
        if t > len(self.Y):
            self.Y = np.concatenate([self.Y, np.empty_like(self.Y)])
            self.U = np.concatenate([self.U, np.empty_like(self.U)])
        self.Y[t - 1], self.U[t - 1] = y, u
        self.x = self.A @ x + self.B @ u
        if self.noise is not None:
            w = self.noise.sample(t)
            self.disturbance_pub.publish(self.disturbance_codec.encode(t, w))
            self.x += w
        self.completed = t
        self.deadline = None
        if t >= self.stages:
            self._finish('completed' if not self.faults else 'completed_with_faults')

    def _handle_missing(self, reason):
        """Stage t's deadline passed: a fault per missing player, then the on_timeout policy."""
        t = self.t
        for i, name in enumerate(self.names):
            if self.have[i]:
                continue
            fault = {'player': name, 'stage': t, 'reason': reason, 'policy': self.on_timeout}
            if self.on_timeout == 'abort':
                self.faults.append(fault)
                self._status('fault', **fault)
                self.get_logger().error(f'{name} did not answer stage {t} ({reason}): aborting; '
                                        'raise timeout_s or set on_timeout:=hold|zero')
                self._finish('aborted')
                return
            if self.on_timeout == 'hold' and self.last_u[i] is not None:
                u = self.last_u[i]
            else:
                u = np.zeros(self.sizes[i])
            fault['applied'] = u.tolist()
            self.u[self.slices[i]] = u
            self.last_u[i] = u
            self.have[i] = True
            self.faults.append(fault)
            self._status('fault', **fault)
            self.get_logger().warn(f'{name} did not answer stage {t} ({reason}): applied {self.on_timeout} '
                                   f'{u.tolist()}', throttle_duration_sec=1.0)
        self.missing = 0
        self._complete_stage()

    def _supervise(self):
        if self.draining:
            self._drain()
            return
        now = time.monotonic()
        if self.t == 0 and self.outcome is None:
            self._check_ready()
            if self.t == 0 and now > self.startup_deadline:
                missing = self._missing_for_start()
                fault = {'player': None, 'stage': 0, 'reason': 'startup', 'missing': missing}
                self.faults.append(fault)
                self._status('fault', **fault)
                self.get_logger().error(f'handshake not complete after {self.startup_timeout_s:g} s; '
                                        f'missing: {", ".join(missing)}; start the missing nodes with the same '
                                        'ROS_DOMAIN_ID and discovery range, or raise startup_timeout_s')
                self._finish('aborted')
            return
        if self.held is not None and self.running and now - self.held_since > self.timeout_s:
            lag = self.held - self.recorded
            self.get_logger().warn(f'the recorder is {lag} stages behind after {self.timeout_s:g} s of waiting at '
                                   f'stage {self.held}: going on without waiting for it (it may miss stages); '
                                   'raise timeout_s, or check the recorder\'s CPU')
            self._status('recorder_behind', stage=self.held, recorded=self.recorded, waited_s=self.timeout_s)
            self.flow = False
            self._release_held()
        if self.running and self.rate_hz == 0 and self.deadline is not None and now > self.deadline:
            self._handle_missing('timeout')
            if self.running:
                self._begin_stage(self.t + 1)

    def _tick(self):
        """Paced mode: publish x_{t+1} now if stage t is complete, else give it half a period more.

        The grace absorbs scheduling jitter and the executor running this timer before
        control messages that arrived just in time.
        """
        if not self.running:
            return
        if self.completed >= self.t:
            self._begin_stage(self.t + 1)
        else:
            self.tick_due = True
            self.grace.reset()

    def _on_grace(self):
        """Paced mode: stage t is still incomplete half a period after its tick: it is late."""
        self.grace.cancel()
        if not (self.running and self.tick_due):
            return
        self.tick_due = False
        self._handle_missing('late')
        if self.running:
            self._begin_stage(self.t + 1)

    # ------------------------------------------------------------------ the end
    def _expectations(self):
        """Last stage each topic carries, for the recorder to know it has everything."""
        out = {}
        if self.last_state:
            out[wire.STATE_TOPIC] = self.last_state
        if self.completed:
            out[wire.OUTPUT_TOPIC] = self.completed
        for name, k in zip(self.names, self.last_accepted):
            if k:
                out[wire.control_topic(name)] = k
        if self.noise is not None and self.completed:
            out[wire.DISTURBANCE_TOPIC] = self.completed
        return out

    def costs(self):
        """Every player's discounted cost over the stages played (the core's stage-cost formula)."""
        S = self.completed
        if not S:
            return np.zeros(self.N)
        disc = self.game.delta[None, :] ** np.arange(S)[:, None]
        return (disc * output_stage_costs(self.game, self.Y[:S], self.U[:S], 1)).sum(axis=0)

    def summary(self):
        cost = self.costs()
        elapsed = (self.t_end or time.monotonic()) - self.t_start if self.t_start else 0.0
        return {
            'run_id': self.run_id, 'game': self.game.name, 'outcome': self.outcome,
            'stages': self.completed, 'requested_stages': self.stages,
            'final_state': self.x.tolist(), 'x0': self.x1.tolist(),
            'players': {name: {'cost': float(cost[i]), 'rejected': self.rejections.of(name),
                               'horizon': self.hellos.get(name)}
                        for i, name in enumerate(self.names)},
            'faults': self.faults, 'rejected': self.rejections.total, 'authenticated': self.key is not None,
            'elapsed_s': elapsed,
            'stages_per_second': self.completed / elapsed if elapsed > 0 and self.completed else 0.0,
            'on_timeout': self.on_timeout, 'rate_hz': self.rate_hz,
            'recorder_waits': {'count': self.holds, 'seconds': self.held_s},
        }

    def _finish(self, outcome):
        if self.outcome is not None:
            return
        self.outcome = outcome
        self.running = False
        self.t_end = time.monotonic()
        for timer in (self.pacer, self.grace):
            if timer is not None:
                timer.cancel()
        if self.report:
            self._progress('done')
        s = self.summary()
        self._status('done', outcome=outcome, stages=s['stages'], requested_stages=self.stages,
                     final_state=s['final_state'], costs={n: p['cost'] for n, p in s['players'].items()},
                     faults=len(self.faults), rejected={n: self.rejections.of(n) for n in self.names},
                     stages_per_second=s['stages_per_second'],
                     expect=self._expectations())
        log = self.get_logger().info if outcome == 'completed' else self.get_logger().error
        log(f'{outcome}: {s["stages"]} of {self.stages} stages, {s["stages_per_second"]:.0f} stages/s, '
            f'{len(self.faults)} faults, {self.rejections.total} rejected messages')
        self._write_result()
        self.done_code = {'completed': wire.EXIT_OK, 'completed_with_faults': wire.EXIT_FAULTS}.get(
            outcome, wire.EXIT_ABORTED)
        # Leave last. A reliable sample dies with its writer, so stay until the recorder has closed the
        # bag (it then holds every message) and the players, which leave on 'done', are gone. This
        # also keeps the participants from tearing down all at once (Fast DDS 2.14 can deadlock in
        # destroy_participant while peers leave). Waiting spins the executor; wait_for_all_acked
        # would block discovery. Bounded: a killed player stays matched until its lease expires.
        self.draining = True
        self.drain_deadline = time.monotonic() + (self.drain_timeout_s if self.wait_for_recorder else 0.0)
        self._drain()

    def _drain(self):
        now = time.monotonic()
        if self.wait_for_recorder and not self.recorder_closed and now < self.drain_deadline:
            return
        if self.players_deadline is None:
            self.players_deadline = now + 1.0
        # players (and then the recorder) are gone once nobody reads the state any more
        if now < self.players_deadline and self.readers_elsewhere(wire.STATE_TOPIC):
            return
        self.finish(self.done_code)

    def _write_result(self):
        if self.result_file:
            try:
                write_json_atomic(self.result_file, self.summary())
            except (OSError, ValueError) as err:
                self.get_logger().error(f'cannot write result_file {self.result_file}: {err}')

    def close(self):
        if self.outcome is None:  # interrupted (SIGINT/SIGTERM) before the end
            self.outcome = 'interrupted'
            self.t_end = time.monotonic()
            self._write_result()


def main(args=None):
    return node_main(PlantNode, args, wire.PLANT_NODE, PARAMETERS, __doc__.splitlines()[0])


if __name__ == '__main__':
    sys.exit(main())

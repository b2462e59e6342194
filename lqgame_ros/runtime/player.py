"""
A player node: the finite-horizon strategy of ONE player.

``lqgame-player --help`` lists its parameters (:data:`PARAMETERS`).

At start-up the player solves its own auxiliary T^i-stage game once (all
players at horizon T^i, paper section 3) and keeps only its own first-stage
row: ``u^i_t = K^i_1(T^i) x_t + L^i_1(T^i; t)``. Each stage is then one
matrix-vector product (plus one over the reference window while a
time-varying reference has not settled). It never computes another player's
applied control.

The node name defaults to ``lqgame_player_<player>`` when ``-p player:=NAME``
is on the command line, so one params file can hold every player. The
protocol it speaks (binding to a run, the hello, the state checks) is
``docs/protocol.md``.
"""

import math
import os
import sys
import time
from functools import partial

import numpy as np
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core import FiniteHorizonStrategy
from ..core.belief import check_belief
from ..core.errors import GameError, SolverError, solver_hint, with_hint
from ..gamefile import dumps_game, load_game, loads_game
from ..protocol import wire
from ..resources import resolve_param_path
from ..protocol.checks import Rejections, Stream, StreamBytes, check_vector
from ..protocol.codec import VectorCodec, labels
from ..protocol.events import Refused, RunBinding, game_digest, json_text, read_json
from ..protocol.models import difference_text, game_difference, model_digest
from .common import (HELLO_QOS, LATCHED_QOS, STATUS_QOS, STREAM_QOS, LqgameNode, Param,
                     ParameterError,
                     key_param, node_main, parse_horizon_param, run_id_param)

__all__ = ['PlayerNode', 'main', 'default_node_name', 'no_plant_message', 'PARAMETERS']

PLANT_WAIT_WARN_S = 30.0
PLANT_LOST_S = 10.0

PARAMETERS = (
    Param('player', '', "this player's name in the game", required=True, example='p1'),
    Param('horizon', '', "T^i: a positive integer or 'inf' (default: the game file's)",
          kind='any'),
    Param('game_file', '',
          'game file or shipped game name (default: take the game from /lqgame/game)'),
    Param('exit_on_done', True,
          "exit on the plant's 'done' event (false: stay, and play the next run)"),
    Param('run_id', '', 'play this run only (default: the first run whose waiting event arrives)',
          kind='any'),
    Param('plant_wait_warn_s', PLANT_WAIT_WARN_S,
          'warn once if no plant is seen by then (s; 0: never)',
          kind='double'),
    Param('key_file', '', "the run's key file (an authenticated run)"),
    Param('belief_file', '', "this player's own model of the game (same players and sizes): it "
                             'plans with it while the plant plays the run\'s game (empty: none)'),
    Param('plant_lost_s', 0.0, "leave (exit 4) when the run's plant is silent this long after the "
                               f"start (s; 0: {PLANT_LOST_S:g} s, or twice the run's timeout_s or "
                               "two "
                               'stage periods if longer)', kind='double'),
)


class PlayerNode(LqgameNode):
    """Answers every state ``x_t`` on /lqgame/state with ``u^i_t`` on /lqgame/control/<player>."""

    def __init__(self, node_name='lqgame_player', **kwargs):
        super().__init__(node_name, **kwargs)
        self.start_or_report('player', self._init_parameters)
        self._init_graph()
        if self.belief is not None:
            self._setup(self.belief, f'belief {self.belief_source}')
        elif self.own_game is not None:
            self._setup(self.own_game, self.game_source)
        else:
            self.get_logger().info('no game_file: waiting for the game on ' + wire.GAME_TOPIC)

    def _init_parameters(self):
        p = self.declare_all(PARAMETERS)
        self.player, self.exit_on_done = p.player, p.exit_on_done
        plant_wait = p.plant_wait_warn_s
        if not plant_wait >= 0 or not math.isfinite(plant_wait):
            raise ParameterError('plant_wait_warn_s', f'must be a number >= 0, got {plant_wait}',
                                 f'e.g. -p plant_wait_warn_s:={PLANT_WAIT_WARN_S:g} (0: never '
                                 'warn)')
        self.horizon = parse_horizon_param(p.horizon)
        self.key = key_param(p.key_file)
        self.binding = RunBinding(run_id_param(p.run_id), rebind=not self.exit_on_done)
        self.own_game = self.game_source = None  # the model this player plays (its game file's)
        if p.game_file:
            self.game_source = resolve_param_path(p.game_file)
            self.own_game = load_game(self.game_source)
            self.own_game.index(self.player)
        self.belief = self.belief_source = None  # a declared private model (belief_file)
        if p.belief_file:
            self.belief_source = resolve_param_path(p.belief_file)
            try:
                self.belief = load_game(self.belief_source)
            except GameError as err:
                raise ParameterError('belief_file', str(err)) from None
            self.belief.index(self.player)
        self.plant_wait_warn_s = plant_wait
        self.plant_lost_s = p.plant_lost_s
        if not self.plant_lost_s >= 0 or not math.isfinite(self.plant_lost_s):
            raise ParameterError('plant_lost_s', f'must be a number >= 0, got {self.plant_lost_s}',
                                 f'e.g. -p plant_lost_s:={PLANT_LOST_S:g} (0: from the run)')
        # the one warning
        self.plant_warn_at = time.monotonic() + plant_wait if plant_wait > 0 else None

    def _init_graph(self):
        self.strategy = None
        self.last = 0                 # last stage answered
        self.need_subscribers = None  # from the plant's 'waiting' event
        self.hello_count = 0          # control subscribers when the last hello went out
        self.control_codec = None     # the bound run's control messages (CDR template)
        # the bound run's states as its plant sends them (the fast path)
        self.state_bytes = None
        self.state_stream = None      # what the bound run's states must be (protocol.checks)
        self.games = {}               # /lqgame/game texts by digest, until the bound run's arrives
        self.game_ok = None           # the run whose game was found equal to this player's model
        self.ignored_runs = set()
        self.rejections = Rejections(period_s=5.0)  # states (and messages) not taken, by reason
        self.labels = None            # ['<player>.u1', ..], once the game is known
        self.plant_seen = False       # a 'waiting' event, a state or a state publisher was seen
        # after the start: when the plant was last heard, limit
        self.heard = self.lost_after = None
        self.control_pub = self.create_publisher(
            JointState, wire.control_topic(self.player), STREAM_QOS,
            event_callbacks=PublisherEventCallbacks(matched=lambda _info: self._try_hello()))
        self.state_sub = self.create_subscription(  # raw: the CDR bytes (see _on_state)
            JointState, wire.STATE_TOPIC, self._on_state, STREAM_QOS, raw=True,
            event_callbacks=SubscriptionEventCallbacks(matched=lambda _info: self._try_hello()))
        self.ready_sub = self.create_subscription(String, wire.RECORDER_READY_TOPIC,
                                                  self._on_recorder,
                                                  LATCHED_QOS)
        self.hello_pub = self.create_publisher(String, wire.HELLO_TOPIC, HELLO_QOS)
        self.recorder_expected = False
        self.recorder_closed = False
        # run id -> its recorder's node name (its 'ready'), for the hello
        self.recorder_ready = {}
        self.done_at = None
        # backs up the matched events; the exit
        self.timer = self.create_timer(0.1, self._on_timer)
        self.status_sub = self.create_subscription(String, wire.STATUS_TOPIC, self._on_status,
                                                   STATUS_QOS)
        self.game_sub = self.create_subscription(String, wire.GAME_TOPIC, self._on_game,
                                                 LATCHED_QOS)

    # ------------------------------------------------------------------ start-up
    def _on_game(self, msg):
        # kept even while the bound run's game is known: a re-binding player (exit_on_done
        # false) needs the next run's game, which its plant publishes once (latched) before
        # the last run's 'done' may have arrived
        self.games.pop(game_digest(msg.data), None)
        self.games[game_digest(msg.data)] = msg.data   # the newest last; at most 16 kept
        while len(self.games) > 16:
            self.games.pop(next(iter(self.games)))
        if self.game_ok is not None and self.game_ok == self.run_id:
            return  # the bound run's game is known and equal to ours
        self._game_for_run()

    def _game_for_run(self):
        """
        Check the bound run's game (the one with its digest) against this player's model.

        Without a game file the first run's game becomes the model; a game
        file (or a later run's game) must equal it by content, else the player
        says so on /lqgame/failed and leaves (exit 2): a model mismatch is
        never played in silence.
        """
        if self.binding.event is None or not self.games or self.game_ok == self.run_id:
            return
        text = self.games.get(self.binding.game_sha256)
        if text is None:
            return
        try:
            served = loads_game(text, where=wire.GAME_TOPIC)
        except GameError as err:
            self.get_logger().error(f'{err}')
            self.finish(wire.EXIT_BAD_INPUT)
            return
        if self.belief is not None:
            try:
                check_belief(served, self.belief, self.player)
            except GameError as err:
                self._fail('belief', f'belief_file: {err} (run {self.run_id})',
                           wire.EXIT_BAD_INPUT)
                return
        if self.own_game is None:
            self.own_game = served
            if self.belief is None:
                self._setup(served, wire.GAME_TOPIC)
        else:
            found = game_difference(self.own_game, served)
            if found is not None:
                self._fail('mismatch', f'game mismatch with run {self.run_id}: '
                           + difference_text(found) + '; give this player the run\'s game file, '
                           'or no game_file (it then takes the run\'s game)', wire.EXIT_BAD_INPUT)
                return
        self.game_ok = self.run_id
        self._try_hello()

    def _fail(self, reason, line, code):
        """
        Leave because this player cannot play its run.

        One line, a 'failed' message, ``code``.
        """
        self.get_logger().error(line)
        self.report_failure('player', reason, line)
        self.finish(code)

    def _setup(self, game, source):
        """Solve this player's auxiliary game once; everything per stage is precomputed here."""
        i = game.index(self.player)
        T = game.players[i].horizon if self.horizon is None else self.horizon
        try:
            strategy = FiniteHorizonStrategy(game, {name: T for name in game.names}).player(i)
        except SolverError as err:
            self._fail('unsolvable', with_hint(f'cannot solve the {wire.horizon_text(T)}-stage '
                                               'auxiliary game: '
                                               f'{err}', solver_hint(str(err))), wire.EXIT_ABORTED)
            return
        self.game = game
        self.n = game.n
        self.T = T
        self.K = strategy.K
        self.offset = strategy.offset  # L, or the offset map (cached once the references settle)
        self.labels = labels('control', strategy.K.shape[0], self.player)
        self._bind_streams()
        self.strategy = strategy
        self.get_logger().info(f'{self.player}: horizon {wire.horizon_text(T)}, game {game.name} '
                               f'from {source}, '
                               f'K = {np.array2string(self.K, precision=4)}')
        self._try_hello()

    @property
    def run_id(self):
        return self.binding.run_id

    def _on_status(self, msg):
        data = msg.data
        if '"waiting"' not in data and '"done"' not in data and '"start"' not in data:
            return  # a cheap test before parsing
        try:
            event = read_json(msg.data, wire.STATUS_TOPIC, self.key, require=('event', 'run_id'))
        except Refused as err:
            self._refused(wire.STATUS_TOPIC, err.reason, str(err))
            return
        if event['event'] == 'waiting':
            self._on_waiting(event)
        elif event['event'] == 'start' and self.binding.mine(event):
            self._on_start(event)
        elif event['event'] == 'done' and self.binding.mine(event) and not self.binding.done:
            self.binding.done = True
            self.heard = None
            self.get_logger().info(f'plant done ({event.get("outcome")}), run {self.run_id}' + (
                f'; rejected states in all: {self.rejections.text()}' if self.rejections.total
                else ''))
            if self.exit_on_done:
                self.done_at = time.monotonic()
                self._maybe_exit()

    def _on_start(self, event):
        """Return the run started: from now on a plant silent for ``lost_after`` s is lost."""
        limit = self.plant_lost_s
        if not limit:
            timeout, rate = event.get('timeout_s'), event.get('rate_hz')
            limit = max(PLANT_LOST_S, 2 * timeout if isinstance(timeout, (int, float)) else 0,
                        2 / rate if isinstance(rate, (int, float)) and rate > 0 else 0)
        self.lost_after = limit
        self.heard = time.monotonic()

    def _on_waiting(self, event):
        """Bind to a run (or re-bind once ours is done); ignore a second plant's run otherwise."""
        self.plant_seen = True
        before = self.run_id
        verdict = self.binding.offer(event)
        if verdict.startswith('ignored'):
            self._ignore_run(str(event['run_id']), verdict.split(': ', 1)[-1])
            return
        if verdict == 'rebound':
            self.get_logger().info(f'run {before} is done: re-binding to run {self.run_id}')
            self.last = 0
            self.hello_count = 0
            self.recorder_closed = False
        if verdict in ('bound', 'rebound'):
            if event.get('authenticated') and self.key is None:
                self.get_logger().error(f'run {self.run_id} is authenticated: give this player '
                                        'the run\'s key '
                                        '(-p key_file:=PATH, the file lqgame run --authenticate '
                                        'wrote)')
                self.finish(wire.EXIT_BAD_INPUT)
                return
            self._bind_streams()
            self.get_logger().info(f'bound to run {self.run_id}')
        self.need_subscribers = int(event.get('control_subscribers', 1))
        self.recorder_expected = bool(event.get('recorder'))
        self._game_for_run()
        self._try_hello()

    def _bind_streams(self):
        """
        Return the bound run's state check and message templates.

        Once the game and the run are known.
        """
        if self.labels is None or self.run_id is None:
            return
        run, key = self.run_id, self.key
        self.state_stream = Stream(wire.STATE_TOPIC, 'plant', run, tuple(labels('state', self.n)),
                                   self.binding.stages, key)
        self.state_bytes = StreamBytes(self.state_stream)
        self.control_codec = VectorCodec(wire.control_topic(self.player), self.player, run,
                                         self.labels, key)

    def _ignore_run(self, run, why):
        if run not in self.ignored_runs:
            self.ignored_runs.add(run)
            self.get_logger().warn(f'ignoring run {run} ({why})')

    def _on_recorder(self, msg):
        try:
            info = read_json(msg.data, wire.RECORDER_READY_TOPIC, self.key,
                             require=('state', 'run_id'))
        except Refused as err:
            self._refused(wire.RECORDER_READY_TOPIC, err.reason, str(err))
            return
        run = str(info['run_id'])
        if info['state'] == 'ready':
            if len(self.recorder_ready) < 16:
                self.recorder_ready[run] = str(info.get('node', ''))
            self._try_hello()
        elif info['state'] == 'closed' and run == self.run_id:
            self.recorder_closed = True
            self._maybe_exit()

    def _maybe_exit(self):
        """
        After 'done': leave once the recorder has closed the bag and our controls are acked.

        A reliable sample dies with its writer, so our last controls must be recorded first, and
        reach every other reader (a watcher) too; at most 10 s later.
        """
        if self.done_at is None:
            return
        if time.monotonic() < self.done_at + 10.0 and (
                (self.recorder_expected and not self.recorder_closed)
                or not self.control_pub.wait_for_all_acked(Duration())):
            return
        self.finish(wire.EXIT_OK)

    def _on_timer(self):
        self._try_hello()
        self._maybe_exit()
        if self.heard is not None and not self.binding.done and self.finished.done() is False:
            self._check_plant_heard()
        if self.plant_warn_at is not None:
            self._check_plant_seen()

    def _check_plant_heard(self):
        """Leave (exit 4) once the run's plant has been silent for ``lost_after`` s."""
        silent = time.monotonic() - self.heard
        if silent >= self.lost_after:
            self.heard = None
            self.get_logger().error(
                f'lost the plant of run {self.run_id}: nothing heard for {silent:.1f} s (limit '
                f'{self.lost_after:g} s) after stage {self.last}; leaving with exit '
                f'{wire.EXIT_LOST} (the '
                'plant ended or the link to it is cut: docs/reliability.md, "Across hosts")')
            self.finish(wire.EXIT_LOST)

    def _check_plant_seen(self):
        """Return the one 'no plant' warning: a player started by hand must not wait in silence."""
        if not self.plant_seen and self.state_sub.get_publisher_count() > 0:
            self.plant_seen = True
        if self.plant_seen:
            self.plant_warn_at = None
        elif time.monotonic() >= self.plant_warn_at:
            self.plant_warn_at = None
            self.get_logger().warn(no_plant_message(self.plant_wait_warn_s))

    def _try_hello(self):
        """
        Return the hello on /lqgame/hello once the gains exist and the plant (and recorder) match.

        Sent when the control publisher has the subscribers the plant's
        'waiting' event asks for and the state subscription is matched; sent
        again only if more subscribers match before the first state.
        """
        if self.last > 0 or self.binding.done:
            return
        if (self.strategy is None or self.run_id is None or self.need_subscribers is None
                or self.game_ok != self.run_id or self.state_sub.get_publisher_count() < 1):
            return
        if self.recorder_expected and not self._recorder_matched():
            return
        if not self._plant_matched():
            return
        count = self.control_pub.get_subscription_count()
        if count >= self.need_subscribers and count > self.hello_count:
            self.hello_count = count
            hello = {'player': self.player, 'run_id': self.run_id,
                     'horizon': wire.horizon_value(self.T),
                     'control_subscribers': count, 'node': self.get_name()}
            if not self.exit_on_done:  # the plant and the recorder need not wait for it to leave
                hello['stays'] = True
            if self.belief is not None:  # a declared model mismatch: its digest and its text
                hello.update(belief_sha256=model_digest(self.belief),
                             belief=dumps_game(self.belief))
            self.hello_pub.publish(String(data=json_text(hello, wire.HELLO_TOPIC, self.key)))
            self.get_logger().info(
                f'ready: hello sent ({count} control subscribers, {self.need_subscribers} needed)')

    def _plant_matched(self):
        """
        Return the bound run's plant.

        The node its 'waiting' event names; subscribes our controls.
        """
        node = (self.binding.event or {}).get('node')
        return not isinstance(node, str) or any(
            info.node_name == node
            for info in self.get_subscriptions_info_by_topic(wire.control_topic(self.player)))

    def _recorder_matched(self):
        """
        Tell whether the bound run's recorder is ready and known here to subscribe our controls.

        The subscriber count alone would also count a second plant's
        subscription to this player's topic, and the recorder would then miss
        the first controls.
        """
        node = self.recorder_ready.get(self.run_id)
        if node is None:
            return False
        return not node or any(info.node_name == node for info in
                               self.get_subscriptions_info_by_topic(
                                   wire.control_topic(self.player)))

    # ------------------------------------------------------------------ lockstep
    def _on_state(self, data):
        """
        Return a state (its CDR bytes): the plant's next state is answered at once.

        Anything else is deserialized and goes through :meth:`_check_state`.

        The shortcut takes only a message that is byte for byte what the bound run's plant sends
        (sender, run, labels, size and MAC exact), for a stage in 1..S not answered yet, with
        finite values: exactly what :meth:`_check_state` would answer.
        """
        hit = self.state_bytes.accept(data) if self.state_bytes is not None else None
        if hit is not None and self.last < hit[0] and not self.binding.done:
            self._answer(*hit)
            return
        try:
            msg = deserialize_message(data, JointState)
        except RuntimeError:  # rclpy's RMWError: bytes published raw that are no JointState
            if (self.strategy is not None and self.state_stream is not None
                    and not self.binding.done):
                self._refused('state', 'malformed',
                              f'{len(data)} bytes that are not a sensor_msgs/JointState')
            return
        self._check_state(msg)

    def _check_state(self, msg):
        """
        Answer a state of the bound run.

        Reject (count, name, never answer) anything else: the protocol's vector check, then whether
        the stage was answered already (``stale``).
        """
        if self.strategy is None or self.state_stream is None or self.binding.done:
            self.plant_seen = True
            return  # not ready (no state of ours is due), or the run is over
        t = msg.header.stamp.sec
        why = check_vector(self.state_stream, t, msg.header.stamp.nanosec, msg.header.frame_id,
                           msg.name,
                           msg.position, (len(msg.velocity), len(msg.effort)))
        if why is not None:
            self._refused('state', why[0], f'stage {t}: {why[1]}')
        elif t <= self.last:
            self._refused('state', 'stale',
                          f'stage {t} was answered already (last answered: {self.last})')
        else:
            self._answer(t, np.array(msg.position, dtype=float))

    def _answer(self, t, x):
        """Publish ``u^i_t = K x_t + L_t``."""
        self.last = t
        self.heard = time.monotonic() if self.heard is not None else None
        self.control_pub.publish(self.control_codec.encode(t, self.K @ x + self.offset(t)))

    def _refused(self, what, reason, detail):
        """
        Count a message not taken; warn on the first of each reason at once.

        Then at most once every 5 s (no line per stage).
        """
        if self.rejections.add(what, reason) is not None:
            self.get_logger().warn(f'rejected a {what} message ({reason}): {detail}; rejected so '
                                   'far: '
                                   + self.rejections.text())

    def close(self):
        if self.rejections.total:
            self.get_logger().warn(f'rejected in all: {self.rejections.text()}')


def no_plant_message(waited_s, environ=None):
    """
    Return the player's warning when no plant has shown up.

    With the discovery settings in use.
    """
    env = os.environ if environ is None else environ
    domain = env.get('ROS_DOMAIN_ID', '').strip() or '0 (unset)'
    discovery = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() or 'unset'
    return (f'no plant seen on {wire.STATE_TOPIC} after {waited_s:g} s (ROS_DOMAIN_ID {domain}, '
            'discovery '
            f'{discovery}); start the plant with the same ROS_DOMAIN_ID, and use '
            'ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (lqgame run --network) across hosts')


def default_node_name(args):
    """``lqgame_player_<NAME>`` if ``-p player:=NAME`` is among the ROS arguments."""
    args = list(args or ())
    for k, arg in enumerate(args[:-1]):
        if arg in ('-p', '--param') and args[k + 1].startswith('player:='):
            name = args[k + 1].split(':=', 1)[1].strip().strip('"\'')
            if name and all(ch.isalnum() or ch == '_' for ch in name):
                return wire.player_node(name)
    return 'lqgame_player'


def main(args=None):
    argv = sys.argv if args is None else args
    return node_main(partial(PlayerNode, default_node_name(argv)), argv, 'lqgame_player',
                     PARAMETERS,
                     __doc__.strip().splitlines()[0])


if __name__ == '__main__':
    sys.exit(main())

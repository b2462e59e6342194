"""A player node: the finite-horizon strategy of ONE player.

Parameters
----------
player : str (required)   the player's name in the game
horizon : int or 'inf'    T^i (default: the game file's)
game_file : str           optional; without it the game comes from the latched /lqgame/game
exit_on_done : bool       exit when the plant's 'done' status event arrives (default true);
                          false: stay, and re-bind to the next run once this one is done
run_id : str              bind to this run only (default: the first run whose 'waiting' event
                          arrives); see wire.py, "Run ids"
plant_wait_warn_s : double  warn once if no plant is seen by then (no 'waiting' event, no state
                          and no publisher on /lqgame/state; default 30, 0: never); the player
                          keeps waiting either way

At start-up the player solves its own auxiliary T^i-stage game once (all
players at horizon T^i, paper section 3) and keeps only its own first-stage
row: ``u^i_t = K^i_1(T^i) x_t + L^i_1(T^i; t)``. Each stage is then one
matrix-vector product (plus one over the reference window while a
time-varying reference has not settled). It never computes another player's
applied control.

The node name defaults to ``lqgame_player_<player>`` when ``-p player:=NAME``
is on the command line, so one params file can hold every player.
"""

import json
import math
import os
import sys
import time
from functools import partial

import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core import FiniteHorizonStrategy
from ..core.errors import GameError, SolverError, solver_hint, with_hint
from ..gamefile import load_game, loads_game
from ..protocol import wire
from .common import (LATCHED_QOS, STATUS_QOS, STREAM_QOS, LqgameNode, VectorCodec, node_main,
                     parse_horizon_param, vector_msg)

__all__ = ['PlayerNode', 'main', 'default_node_name', 'no_plant_message']

PLANT_WAIT_WARN_S = 30.0


class PlayerNode(LqgameNode):
    """Answers every state ``x_t`` on /lqgame/state with ``u^i_t`` on /lqgame/control/<player>."""

    def __init__(self, node_name='lqgame_player'):
        super().__init__(node_name)
        self.player = self.param('player', '', 'this player\'s name in the game')
        horizon = self.param('horizon', '', "T^i: positive integer or 'inf' (default: the game file's)",
                             dynamic=True)
        game_file = self.param('game_file', '', 'game YAML (default: take it from /lqgame/game)')
        self.exit_on_done = self.param('exit_on_done', True, "exit on the plant's 'done' status event")
        run_id = self.param('run_id', '', 'bind to this run id only (default: the first run seen)', dynamic=True)
        self.wanted_run = str(run_id) if run_id not in ('', None) else None
        plant_wait = self.param_float('plant_wait_warn_s', PLANT_WAIT_WARN_S,
                                      'warn once if no plant is seen by then (s; 0: never)')
        if not self.player:
            raise GameError('player', 'parameter is required (the player\'s name in the game)',
                            'e.g. --ros-args -p player:=p1')
        if not plant_wait >= 0 or not math.isfinite(plant_wait):
            raise GameError('plant_wait_warn_s', f'must be a number >= 0, got {plant_wait}',
                            f'e.g. -p plant_wait_warn_s:={PLANT_WAIT_WARN_S:g} (0: never warn)')
        self.horizon = parse_horizon_param(horizon)
        self.strategy = None
        self.last = 0                 # last stage answered
        self.need_subscribers = None  # from the plant's 'waiting' event
        self.hello_count = 0          # control subscribers when the last hello went out
        self.control_codec = None     # the bound run's control messages (CDR template)
        self.state_codec = None       # the bound run's states as its plant sends them (the fast path)
        self.run_id = None            # the run we are bound to (wire.py, "Run ids")
        self.run_done = False         # its 'done' event arrived
        self.game_sha256 = None       # its game's digest, from its 'waiting' event
        self.games = {}               # /lqgame/game texts by digest, until the bound run's arrives
        self.ignored_runs = set()
        self.rejected_states = {}     # reason -> states not answered (see _on_state)
        self.reject_log_at = 0.0      # rate limit of the rejection warnings
        self.run_stages = None        # S of the bound run (its 'waiting' event)
        self.run_tags = False         # the bound run's plant tags every vector (its 'waiting' has game_sha256)
        self.state_names = None       # ['x1', .., 'xn', 'run_id=<run>']: the bound run's state labels
        self.labels = None            # ['<player>.u1', ..], once the game is known
        self.plant_wait_warn_s = plant_wait
        self.plant_seen = False       # a 'waiting' event, a state or a state publisher was seen
        self.plant_warn_at = time.monotonic() + plant_wait if plant_wait > 0 else None  # the one warning

        self.control_pub = self.create_publisher(
            JointState, wire.control_topic(self.player), STREAM_QOS,
            event_callbacks=PublisherEventCallbacks(matched=lambda _info: self._try_hello()))
        self.state_sub = self.create_subscription(  # raw: the CDR bytes (see _on_state)
            JointState, wire.STATE_TOPIC, self._on_state, STREAM_QOS, raw=True,
            event_callbacks=SubscriptionEventCallbacks(matched=lambda _info: self._try_hello()))
        self.ready_sub = self.create_subscription(String, wire.RECORDER_READY_TOPIC, self._on_recorder,
                                                  LATCHED_QOS)
        self.recorder_expected = False
        self.recorder_closed = False
        self.recorder_ready = {}      # run id -> its recorder's node name (its 'ready'), for the hello
        self.done_at = None
        self.timer = self.create_timer(0.1, self._on_timer)  # backs up the matched events; the exit
        self.status_sub = self.create_subscription(String, wire.STATUS_TOPIC, self._on_status, STATUS_QOS)
        if game_file:
            self._setup(load_game(game_file), game_file)
        else:
            self.get_logger().info('no game_file: waiting for the game on ' + wire.GAME_TOPIC)
            self.game_sub = self.create_subscription(String, wire.GAME_TOPIC, self._on_game, LATCHED_QOS)

    # ------------------------------------------------------------------ start-up
    def _on_game(self, msg):
        if self.strategy is not None:
            return
        if len(self.games) < 16:
            self.games[wire.game_digest(msg.data)] = msg.data
        self._game_for_run()

    def _game_for_run(self):
        """Without game_file: set up with the bound run's game (its digest; any game if not announced)."""
        if self.strategy is not None or self.run_id is None or not self.games:
            return
        if self.game_sha256 is None:
            text = next(iter(self.games.values()))
        else:
            text = self.games.get(self.game_sha256)
            if text is None:
                return
        self.games.clear()
        try:
            self._setup(loads_game(text, where=wire.GAME_TOPIC), wire.GAME_TOPIC)
        except GameError as err:
            self.get_logger().error(f'{err}')
            self.finish(wire.EXIT_BAD_INPUT)

    def _setup(self, game, source):
        """Solve this player's auxiliary game once; everything per stage is precomputed here."""
        i = game.index(self.player)
        T = game.players[i].horizon if self.horizon is None else self.horizon
        try:
            strategy = FiniteHorizonStrategy(game, {name: T for name in game.names}).player(i)
        except SolverError as err:
            self.get_logger().error(with_hint(f'cannot solve the {wire.horizon_text(T)}-stage auxiliary game: {err}',
                                              solver_hint(str(err))))
            self.finish(wire.EXIT_ABORTED)
            return
        self.game = game
        self.n = game.n
        self.T = T
        self.K = strategy.K
        self.offset = strategy.offset  # L, or the offset map (cached once the references settle)
        self.labels = [f'{self.player}.u{k + 1}' for k in range(strategy.K.shape[0])]
        self._bind_streams()
        self.strategy = strategy
        self.get_logger().info(f'{self.player}: horizon {wire.horizon_text(T)}, game {game.name} from {source}, '
                               f'K = {np.array2string(self.K, precision=4)}')
        self._try_hello()

    def _on_status(self, msg):
        if '"waiting"' in msg.data or '"done"' in msg.data:  # cheap test before parsing
            try:
                event = wire.parse_event(msg.data)
            except ValueError:
                return
            run = event.get('run_id')
            if event.get('event') == 'waiting':
                self._on_waiting(str(run), event)
            elif event.get('event') == 'done' and not self.run_done and run == (
                    self.run_id if self.run_id is not None else self.wanted_run or run):
                self.run_done = True
                self.get_logger().info(f'plant done ({event.get("outcome")}), run {run}' + (
                    f'; rejected states in all: {self._rejected_text()}' if self.rejected_states else ''))
                if self.exit_on_done:
                    self.done_at = time.monotonic()
                    self._maybe_exit()

    def _on_waiting(self, run, event):
        """Bind to a run (or re-bind once ours is done); ignore a second plant's run otherwise."""
        self.plant_seen = True
        if self.wanted_run is not None and run != self.wanted_run:
            self._ignore_run(run, f'not run {self.wanted_run}')
            return
        if self.run_id is not None and run != self.run_id:
            if not self.run_done:
                self._ignore_run(run, f'bound to run {self.run_id}, still in progress')
                return
            self.get_logger().info(f'run {self.run_id} is done: re-binding to run {run}')
            self.last = 0
            self.hello_count = 0
            self.recorder_closed = False
        if run != self.run_id:
            self.run_id, self.run_done = run, False
            self.game_sha256 = event.get('game_sha256')
            self.run_tags = self.game_sha256 is not None  # a plant of this version: every vector tagged
            stages = event.get('stages')
            self.run_stages = stages if isinstance(stages, int) and not isinstance(stages, bool) else None
            self._bind_streams()
            self.get_logger().info(f'bound to run {run}')
        self.need_subscribers = int(event.get('control_subscribers', 1))
        self.recorder_expected = bool(event.get('recorder'))
        self._game_for_run()
        self._try_hello()

    def _bind_streams(self):
        """The bound run's state labels and message templates (once the game and the run are known)."""
        if self.labels is None or self.run_id is None:
            return
        tag = wire.run_tag(self.run_id)
        self.state_names = [f'x{k + 1}' for k in range(self.n)] + [tag]
        self.state_codec = VectorCodec('plant', self.state_names, self.n)
        self.control_codec = VectorCodec(self.player, self.labels + [tag], len(self.labels))

    def _ignore_run(self, run, why):
        if run not in self.ignored_runs:
            self.ignored_runs.add(run)
            self.get_logger().warn(f'ignoring run {run} ({why})')

    def _on_recorder(self, msg):
        if '"ready"' in msg.data:
            try:
                ready = json.loads(msg.data)
                run, node = str(ready['run_id']), str(ready.get('node', ''))
            except (ValueError, AttributeError, KeyError, TypeError):
                return
            if len(self.recorder_ready) < 16:
                self.recorder_ready[run] = node
            self._try_hello()
        elif '"closed"' in msg.data:
            try:
                run = json.loads(msg.data).get('run_id', self.run_id)
            except (ValueError, AttributeError):
                run = self.run_id
            if run == self.run_id:
                self.recorder_closed = True
                self._maybe_exit()

    def _maybe_exit(self):
        """After 'done': leave once the recorder has closed the bag (a reliable sample dies with its
        writer, so our last controls must be recorded first); at most 10 s later."""
        if self.done_at is None:
            return
        if self.recorder_expected and not self.recorder_closed and time.monotonic() < self.done_at + 10.0:
            return
        self.finish(wire.EXIT_OK)

    def _on_timer(self):
        self._try_hello()
        self._maybe_exit()
        if self.plant_warn_at is not None:
            self._check_plant_seen()

    def _check_plant_seen(self):
        """The one 'no plant' warning: a player started by hand must not wait in silence."""
        if not self.plant_seen and self.state_sub.get_publisher_count() > 0:
            self.plant_seen = True
        if self.plant_seen:
            self.plant_warn_at = None
        elif time.monotonic() >= self.plant_warn_at:
            self.plant_warn_at = None
            self.get_logger().warn(no_plant_message(self.plant_wait_warn_s))

    def _try_hello(self):
        """Stage-0 hello ``['horizon'], [T^i]`` once the gains exist and the plant (and recorder) match.

        Sent when the control publisher has the subscribers the plant's
        'waiting' event asks for and the state subscription is matched; sent
        again only if more subscribers match before the first state.
        """
        if self.last > 0 or self.run_done:
            return
        if self.strategy is None or self.run_id is None or self.need_subscribers is None or self.state_sub.get_publisher_count() < 1:
            return
        if self.recorder_expected and not self._recorder_matched():
            return
        count = self.control_pub.get_subscription_count()
        if count >= self.need_subscribers and count > self.hello_count:
            self.hello_count = count
            hello = vector_msg(self.player, ['horizon', wire.run_tag(self.run_id)])
            hello.position = [float(self.T)]
            self.control_pub.publish(hello)
            self.get_logger().info(f'ready: hello sent ({count} control subscribers, {self.need_subscribers} needed)')

    def _recorder_matched(self):
        """The bound run's recorder is ready and its subscription to our controls is known here: the
        subscriber count alone would also count a second plant's subscription to this player's
        topic (seen: the recorder then missed the first 9 controls)."""
        node = self.recorder_ready.get(self.run_id)
        if node is None:
            return False
        return not node or any(info.node_name == node for info in
                               self.get_subscriptions_info_by_topic(wire.control_topic(self.player)))

    # ------------------------------------------------------------------ lockstep
    def _on_state(self, data):
        """A state (its CDR bytes): the plant's next state is answered at once; anything else is
        deserialized and goes through :meth:`_check_state`.

        The shortcut takes only a message that is byte for byte what the bound run's plant sends
        (labels, sender and size exact), for a stage in 1..S not answered yet, with finite values:
        exactly what :meth:`_check_state` would answer."""
        hit = self.state_codec.match(data) if self.state_codec is not None else None
        if hit is not None:
            t, x = hit
            if (self.last < t and (self.run_stages is None or t <= self.run_stages) and not self.run_done
                    and np.isfinite(x).all()):
                self._answer(t, x)
                return
        try:
            msg = deserialize_message(data, JointState)
        except RuntimeError:  # rclpy's RMWError: bytes published raw that are no JointState
            if self.strategy is not None and self.run_id is not None and not self.run_done:
                self._reject_state('malformed', '?', f'{len(data)} bytes that are not a sensor_msgs/JointState')
            return
        self._check_state(msg)

    def _check_state(self, msg):
        """Answer a state of the bound run; reject (count, name, never answer) anything else.

        Checked in this order, so that the reason does not depend on timing: the run tag (another
        run's, or none although this run's plant tags every vector), the labels ``x1..xn``, the
        sender ``plant``, the stage (an integer stamp in 1..S), the size, finiteness, and last
        whether the stage was answered already (stale or repeated)."""
        t = msg.header.stamp.sec
        if self.strategy is None or self.run_id is None or self.run_done:
            self.plant_seen = True  # (once bound, its 'waiting' event said so already)
            return  # not ready (no state of ours is due), or the run is over
        if msg.name != self.state_names and self._bad_state_names(msg.name, t):
            return
        if self.run_tags and msg.header.frame_id != 'plant':
            self._reject_state('sender', t, f'frame_id {msg.header.frame_id[:40]!r}, not the plant')
            return
        if msg.header.stamp.nanosec or t < 1 or (self.run_stages is not None and t > self.run_stages):
            self._reject_state('stage', t, f'stamp {t}.{msg.header.stamp.nanosec:09d} s is not a stage of '
                                           f'this run (1..{self.run_stages or "S"})')
            return
        if len(msg.position) != self.n:
            self._reject_state('size', t, f'{len(msg.position)} values, expected {self.n}')
            return
        x = np.array(msg.position, dtype=float)
        if not np.isfinite(x).all():
            self._reject_state('non-finite', t, 'NaN or inf in the state')
            return
        if t <= self.last:
            self._reject_state('stale', t, f'stage {t} was answered already (last answered: {self.last})')
            return
        self._answer(t, x)

    def _answer(self, t, x):
        """Publish ``u^i_t = K x_t + L_t``."""
        self.last = t
        self.control_pub.publish(self.control_codec.encode(t, self.K @ x + self.offset(t)))

    def _bad_state_names(self, names, t):
        """A state whose ``name`` is not exactly this run's labels: reject it unless it is untagged and
        this run's plant does not tag (an older plant: accepted as before, whatever its labels)."""
        run = wire.run_of(names)
        if run is not None and run != self.run_id:
            self._reject_state('run', t, f'ignoring states of run {run[:40]} (bound to run {self.run_id})')
        elif run is None and self.run_tags:
            self._reject_state('untagged', t, f'the last name entry is not {wire.RUN_TAG}<id>, and the plant of '
                                              f'run {self.run_id} tags every state')
        elif run is not None:
            shown = ', '.join(str(n)[:20] for n in names[:-1][:self.n + 1])
            self._reject_state('names', t, f'labels [{shown}], expected x1..x{self.n}')
        else:
            return False
        return True

    def _reject_state(self, reason, t, detail):
        """Count a state that is not answered; warn at once on the first of each reason, else at most
        once every 5 s (no line per stage)."""
        n = self.rejected_states[reason] = self.rejected_states.get(reason, 0) + 1
        now = time.monotonic()
        if n == 1 or now >= self.reject_log_at:
            self.reject_log_at = now + 5.0
            self.get_logger().warn(f'rejected a state of stage {t} ({reason}): {detail}; rejected states so far: '
                                   + self._rejected_text())

    def _rejected_text(self):
        return ', '.join(f'{reason} {n}' for reason, n in sorted(self.rejected_states.items())) or 'none'

    def close(self):
        if self.rejected_states:
            self.get_logger().warn(f'rejected states in all: {self._rejected_text()}')


def no_plant_message(waited_s, environ=None):
    """The player's warning when no plant has shown up, with the discovery settings in use."""
    env = os.environ if environ is None else environ
    domain = env.get('ROS_DOMAIN_ID', '').strip() or '0 (unset)'
    discovery = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() or 'unset'
    return (f'no plant seen on {wire.STATE_TOPIC} after {waited_s:g} s (ROS_DOMAIN_ID {domain}, discovery '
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
    return node_main(partial(PlayerNode, default_node_name(argv)), argv, 'lqgame_player')


if __name__ == '__main__':
    sys.exit(main())

"""
The channels a watcher serves, and the derived ones computed from a run's messages. ROS-free.

Every lqgame topic is served as its ROS message (``ros2msg`` schema, ``cdr``
encoding, the bytes as they arrived). Two channels are derived, JSON with a
JSON schema, and docs/live.md describes them:

* ``/lqgame/live/cost``: one message per stage ``t``, per player the stage
  cost, the discounted cost so far (as ``lqgame evaluate`` sums it), and the
  same for the noise-free closed loop of the announced horizon profile;
* ``/lqgame/live/events``: one ``foxglove.Log`` message per status event
  (start, faults, rejections, done) and per refusal of the watcher, as a
  readable line (the app's Log panel shows them).
"""

import json
import math

import numpy as np

from ..core import FiniteHorizonStrategy, output_stage_costs
from ..core.errors import GameError, SolverError
from ..protocol import wire

__all__ = [
    'COST_TOPIC',
    'EVENTS_TOPIC',
    'COST_SCHEMA',
    'EVENTS_SCHEMA',
    'ROS_TOPICS_JSON',
    'CostTracker',
    'event_line',
    'log_message',
    'StageClock',
]

COST_TOPIC = '/lqgame/live/cost'
EVENTS_TOPIC = '/lqgame/live/events'
# the std_msgs/String topics served as they are (their text is JSON)
ROS_TOPICS_JSON = (
    wire.GAME_TOPIC,
    wire.STATUS_TOPIC,
    wire.HELLO_TOPIC,
    wire.RECORDER_READY_TOPIC,
    wire.RECORDER_PROGRESS_TOPIC,
)

_PLAYER_COST = {
    'type': 'object',
    'properties': {
        'stage_cost': {'type': 'number', 'description': 'this stage, undiscounted'},
        'cost': {'type': 'number', 'description': 'discounted cost of stages 1..t'},
        'reference_stage_cost': {
            'type': ['number', 'null'],
            'description': 'this stage of the noise-free closed loop',
        },
        'reference_cost': {
            'type': ['number', 'null'],
            'description': 'discounted cost of stages 1..t of the noise-free closed loop',
        },
    },
    'required': ['stage_cost', 'cost', 'reference_stage_cost', 'reference_cost'],
}
COST_SCHEMA = {
    'title': 'lqgame.LiveCost',
    'type': 'object',
    'properties': {
        'run_id': {'type': 'string'},
        'stage': {'type': 'integer', 'minimum': 1},
        'players': {'type': 'object', 'additionalProperties': _PLAYER_COST},
    },
    'required': ['run_id', 'stage', 'players'],
}
# foxglove.Log, so the app's Log panel shows the events; ``event`` and ``stage`` added
EVENTS_SCHEMA = {
    'title': 'foxglove.Log',
    'type': 'object',
    'properties': {
        'timestamp': {
            'type': 'object',
            'properties': {'sec': {'type': 'integer'}, 'nsec': {'type': 'integer'}},
            'required': ['sec', 'nsec'],
        },
        'level': {
            'type': 'integer',
            'description': '1 debug, 2 info, 3 warning, 4 error, 5 fatal',
        },
        'message': {'type': 'string'},
        'name': {'type': 'string'},
        'file': {'type': 'string'},
        'line': {'type': 'integer'},
        'event': {'type': 'string'},
        'stage': {'type': ['integer', 'null']},
        'run_id': {'type': ['string', 'null']},
    },
    'required': ['timestamp', 'level', 'message', 'name', 'file', 'line', 'event'],
}

INFO, WARNING, ERROR = 2, 3, 4
REFERENCE_CHUNK = 64   # stages of the noise-free closed loop played ahead at a time


def event_line(event):
    """
    Return ``(level, text)`` of a status event, as one readable line.

    Parameters
    ----------
    event : dict
        A decoded ``/lqgame/status`` event.

    Returns
    -------
    tuple of (int, str)

    """
    kind = str(event.get('event'))
    if kind == 'waiting':
        return INFO, (
            f'run {event.get("run_id")}: waiting for '
            f'{", ".join(map(str, event.get("players") or []))}'
            f' ({event.get("stages")} stages)'
        )
    if kind == 'start':
        horizons = ', '.join(f'{n}={v}' for n, v in (event.get('horizons') or {}).items())
        rate = event.get('rate_hz')
        pace = 'lockstep' if not rate else f'{rate:g} Hz'
        return (
            INFO,
            f'start: {event.get("game")}, {event.get("stages")} stages, {pace}, '
            f'horizons {horizons}',
        )
    if kind == 'fault':
        what = {'timeout': 'did not answer', 'late': 'was late for'}.get(
            event.get('reason'), event.get('reason')
        )
        applied = f', applied {event["applied"]}' if 'applied' in event else ''
        return ERROR, (
            f'fault: player {event.get("player")} {what} stage {event.get("stage")} '
            f'(on_timeout={event.get("policy")}{applied})'
        )
    if kind == 'rejected':
        return WARNING, (
            f'rejected: {event.get("count")} control(s) of {event.get("player")} '
            f'({event.get("reason")}): {event.get("detail", "")}'.rstrip(': ')
        )
    if kind == 'done':
        return (
            INFO,
            f'done: {event.get("outcome")}, {event.get("stages")} stages, '
            f'faults {event.get("faults", 0)}',
        )
    rest = {k: v for k, v in event.items() if k not in ('event', 'run_id')}
    return INFO, f'{kind}: {json.dumps(rest, separators=(",", ":"))[:200]}'


def log_message(level, text, log_time_ns, event, stage=None, run_id=None):
    """Return the ``/lqgame/live/events`` message (``foxglove.Log``, ``event``, ``stage``)."""
    return {
        'timestamp': {
            'sec': int(log_time_ns // 1_000_000_000),
            'nsec': int(log_time_ns % 1_000_000_000),
        },
        'level': int(level),
        'message': text,
        'name': 'lqgame',
        'file': '',
        'line': 0,
        'event': event,
        'stage': stage,
        'run_id': run_id,
    }


class StageClock:
    """
    The time of a stage's messages.

    Paced (``rate_hz > 0``): stage ``t`` is at ``t0 + (t - 1) / rate_hz``,
    ``t0`` the time stage 1 was received; lockstep: the receive time.
    """

    def __init__(self):
        self.rate = 0.0
        self.t0 = None

    def start(self, rate_hz):
        """Begin a run played at ``rate_hz`` (0: lockstep)."""
        self.rate = float(rate_hz or 0.0)
        self.t0 = None

    def time(self, stage, now_ns):
        """Return the log time in ns of a message of ``stage`` received at ``now_ns``."""
        if self.rate <= 0 or stage is None or stage < 1:
            return now_ns
        if self.t0 is None:
            self.t0 = now_ns - int((stage - 1) * 1e9 / self.rate)
        return self.t0 + int((stage - 1) * 1e9 / self.rate)


class CostTracker:
    """
    Each stage's costs, from the run's outputs and controls, beside the noise-free closed loop.

    Feed it :meth:`output` (y_t), :meth:`control` (u^i_t) and :meth:`applied`
    (a fault's applied control, which replaces the player's); :meth:`ready`
    returns the cost messages of the stages now complete, in order. The sums
    are those of :func:`lqgame_ros.protocol.evaluate.evaluate`: stage costs by
    :func:`~lqgame_ros.core.output_stage_costs`, discounted by
    ``(delta^i)^(t-1)``.

    Parameters
    ----------
    game : Game
        With the run's horizons.
    run_id : str
    x1 : array_like
        The first state (the ``start`` event's ``x0``).
    horizons : dict, optional
        Player -> T^i announced (default: the game's).
    window : int, optional
        Stages held while an earlier one waits for a message; beyond that
        the oldest incomplete stage is given up (its costs are not served).

    """

    def __init__(self, game, run_id, x1, horizons=None, window=256):
        self.game, self.run_id, self.window = game, run_id, window
        self.names = list(game.names)
        self.next = 1
        self.cost = np.zeros(game.N)
        self.ref_cost = np.zeros(game.N)
        self.skipped = []
        self._y, self._u, self._applied = {}, {}, {}
        self.strategy = None
        self.ref_x = np.asarray(x1, dtype=float)
        self.ref_first, self.ref_costs = 1, np.zeros((0, game.N))
        self._json = None
        try:
            self.strategy = FiniteHorizonStrategy(
                game, horizons or dict(zip(game.names, game.horizons))
            )
        except (SolverError, GameError, ValueError):
            self.strategy = None  # no reference: its fields are null

    def output(self, t, y):
        """Take y_t."""
        if t >= self.next:
            self._y[t] = np.asarray(y, dtype=float)

    def control(self, player, t, u):
        """Take u^player_t (unless a fault already said what was applied)."""
        if t >= self.next and (player, t) not in self._applied:
            self._u.setdefault(t, {})[player] = np.asarray(u, dtype=float)

    def applied(self, player, t, u):
        """Take the control the plant applied for ``player`` at ``t`` (a fault's ``applied``)."""
        if t >= self.next:
            self._applied[(player, t)] = True
            self._u.setdefault(t, {})[player] = np.asarray(u, dtype=float)

    def _complete(self, t):
        return t in self._y and len(self._u.get(t, ())) == len(self.names)

    def ready(self):
        """
        Return the cost messages of the stages complete since the last call, in order.

        The stages complete since the last call are costed together (one
        :func:`~lqgame_ros.core.output_stage_costs` call for them, one for their
        reference): call it on a timer rather than after every message.
        """
        out = []
        for ts, rows in self._batches():
            for t, row in zip(ts, rows):
                players = {}
                for name, (c, cost, rc, rcost) in zip(self.names, row):
                    players[name] = {'stage_cost': c, 'cost': cost,
                                     'reference_stage_cost': rc, 'reference_cost': rcost}
                out.append({'run_id': self.run_id, 'stage': t, 'players': players})
        return out

    def ready_json(self):
        """
        Return :meth:`ready`'s messages as ``[(stage, JSON bytes), ...]``.

        The text ``json.dumps`` writes of them (compact), without building them.
        """
        if self._json is None:
            head = '{"run_id":' + json.dumps(self.run_id) + ',"stage":'
            self._json = head, [json.dumps(n) + ':{"stage_cost":' for n in self.names]
        head, keys = self._json
        out = []
        for ts, rows in self._batches():
            for t, row in zip(ts, rows):
                parts = [f'{head}{t},"players":{{']
                for i, (key, (c, cost, rc, rcost)) in enumerate(zip(keys, row)):
                    parts.append(f'{"," if i else ""}{key}{_text(c)},"cost":{_text(cost)},'
                                 f'"reference_stage_cost":{_text(rc)},'
                                 f'"reference_cost":{_text(rcost)}}}')
                parts.append('}}')
                out.append((t, ''.join(parts).encode('utf-8')))
        return out

    def _batches(self):
        """Return the runs of stages complete since the last call: ``[(stages, rows), ...]``."""
        out = []
        while True:
            run, t = [], self.next
            while self._complete(t):
                run.append(t)
                t += 1
            if run:
                out.append(self._stages(run))
                continue
            if not self._y or max(self._y) - self.next < self.window:
                return out
            self.skipped.append(self.next)  # an incomplete stage, too far behind: given up
            self._drop(self.next)
            self._reference(self.next, 1)
            self.next += 1

    def _drop(self, t):
        self._y.pop(t, None)
        self._u.pop(t, None)
        for name in self.names:
            self._applied.pop((name, t), None)

    def _reference(self, t, k):
        """
        Return the noise-free closed loop's stage costs at ``t .. t+k-1`` (None without one).

        Played a chunk of stages ahead at a time; ``t`` only grows.
        """
        if self.strategy is None:
            return None
        g = self.game
        while t + k > self.ref_first + len(self.ref_costs):
            x, t0 = self.ref_x, self.ref_first + len(self.ref_costs)
            X, U = np.empty((REFERENCE_CHUNK, g.n)), np.empty((REFERENCE_CHUNK, g.M))
            for j in range(REFERENCE_CHUNK):
                u = self.strategy.controls(x, t0 + j)
                X[j], U[j] = x, u
                x = g.A @ x + g.B @ u
            keep = self.ref_costs[max(0, t - self.ref_first):]
            self.ref_x, self.ref_first = x, t0 - len(keep)
            self.ref_costs = np.vstack([keep, output_stage_costs(g, X @ g.C.T + U @ g.D.T, U, t0)])
        return self.ref_costs[t - self.ref_first:t - self.ref_first + k]

    def _stages(self, ts):
        """
        Cost the complete stages ``ts`` (consecutive) together; return ``(ts, rows)``.

        ``rows[k][i]`` is player i's ``(stage cost, cost, reference stage cost, reference
        cost)`` at ``ts[k]``, each a float or None (not finite, or no reference). The sums
        run stage by stage, as one at a time would.
        """
        g, t0, n = self.game, ts[0], len(ts)
        Y = np.array([self._y[t] for t in ts])
        U = np.array([np.concatenate([self._u[t][name].ravel() for name in self.names])
                      for t in ts])
        c = output_stage_costs(g, Y, U, t0)
        disc = g.delta[None, :] ** np.arange(t0 - 1, t0 - 1 + n)[:, None]
        table = np.empty((n, g.N, 4))
        table[:, :, 0] = c
        table[:, :, 1] = np.cumsum(np.vstack([self.cost, disc * c]), axis=0)[1:]
        self.cost = table[-1, :, 1].copy()
        rc = self._reference(t0, n)
        if rc is None:
            table[:, :, 2:] = np.nan
        else:
            table[:, :, 2] = rc
            table[:, :, 3] = np.cumsum(np.vstack([self.ref_cost, disc * rc]), axis=0)[1:]
            self.ref_cost = table[-1, :, 3].copy()
        for t in ts:
            self._drop(t)
        self.next = ts[-1] + 1
        rows = table.tolist()
        if not np.isfinite(table).all():
            rows = [[[_num(v) for v in p] for p in row] for row in rows]
        return ts, rows


def _text(v):
    """Return the JSON of a float or None (as ``json.dumps`` writes it)."""
    return 'null' if v is None else repr(v)


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None

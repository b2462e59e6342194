"""
Which stages a recording holds: the one reading that ``lqgame evaluate`` and the plots share.

A recording (MCAP, rosbag2 layout) holds what the recorder received: the
run's messages, and possibly well-formed copies someone else published on
the run's topics. :func:`read_recording` applies the protocol's checks
(:func:`lqgame_ros.protocol.checks.check_vector`, with the run's key when
given) to every vector and keeps, per stage, every candidate that passes;
:func:`select_stages` then picks, for each stage 1, 2, ..., the state,
output, controls (and disturbance) of the run: the single candidate, or
where a stage holds several, the combination the recorded dynamics confirm
(least ``|y - Cx - Du| + |x+ - Ax - Bu - w|``, at most 256 combinations); a
control the plant reports in a fault event (on_timeout hold/zero) is
authoritative. The stages run from 1 to the last S with an output and every
player's control.
"""

import itertools
import json
import math
from dataclasses import dataclass, field

import numpy as np

from ..bag import BagError, open_bag
from ..core.errors import GameError
from ..core.text import read_horizon
from ..gamefile import loads_game
from . import wire
from .checks import Stream, check_vector
from .codec import labels, parse_frame
from .events import Refused, read_json

__all__ = ['Recording', 'read_recording', 'Stages', 'select_stages', 'MAX_COMBINATIONS',
           'recorded_beliefs', 'first_state', 'metadata_horizons', 'declared_models',
           'played_profile']

MAX_COMBINATIONS = 256


@dataclass(eq=False)
class Recording:
    """
    The checked contents of a recording.

    Attributes
    ----------
    reader : lqgame_ros.bag.BagReader
    game : lqgame_ros.core.Game
    run_id : str
    authenticated : bool
        The recording says the run was authenticated.
    verified : bool
        MACs were checked with the run's key.
    states, outputs, disturbances : dict
        stage -> list of candidate value arrays (in recorded order).
    controls : dict
        player -> {stage -> list of candidate arrays}.
    hellos : dict
        player -> the horizon of its (first) hello.
    events : list of dict
        The run's status events, in order.
    refused : dict
        topic -> {reason: count} of vectors that failed the checks.
    malformed : dict
        topic -> count of messages that do not decode.

    """

    reader: object
    game: object
    run_id: str
    authenticated: bool
    verified: bool
    states: dict
    outputs: dict
    disturbances: dict
    controls: dict
    hellos: dict
    events: list
    refused: dict = field(default_factory=dict)
    malformed: dict = field(default_factory=dict)

    def duplicates(self):
        """Map each topic to its stages that hold more than one candidate."""
        out = {}
        for topic, table in ((wire.STATE_TOPIC, self.states), (wire.OUTPUT_TOPIC, self.outputs),
                             (wire.DISTURBANCE_TOPIC, self.disturbances)):
            again = sorted(t for t, vals in table.items() if len(vals) > 1)
            if again:
                out[topic] = again
        for name, table in self.controls.items():
            again = sorted(t for t, vals in table.items() if len(vals) > 1)
            if again:
                out[wire.control_topic(name)] = again
        return out


def _string(msg):
    try:
        return wire.decode_string(msg.data)
    except (ValueError, UnicodeDecodeError, IndexError):
        return msg.message.data


def _vector(msg):
    """Return the decoded vector, or ``None`` if it does not decode."""
    try:
        return wire.decode_vector(msg.data)
    except Exception:  # noqa: BLE001 - ValueError, struct.error, UnicodeDecodeError...
        pass
    try:
        m = msg.message
        return wire.Vector(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                           list(m.name),
                           tuple(m.position))
    except Exception:  # noqa: BLE001 - whatever the schema decoder raises on garbage
        return None


def read_recording(path, key=None):
    """
    Read and check a recording.

    Parameters
    ----------
    path : str or os.PathLike
        Recording directory or bare ``.mcap`` file.
    key : bytes, optional
        The run's key: vectors and JSON messages without a valid MAC are
        refused (``auth``).

    Returns
    -------
    Recording

    Raises
    ------
    BagError
        The path is missing, empty, not MCAP, or holds no usable game.

    """
    reader = open_bag(path)
    meta = reader.metadata.get('lqgame') or {}
    messages = list(reader.messages())
    game = _recorded_game(path, meta, messages)
    refused, malformed = {}, {}
    events, run = _read_events(messages, meta.get('run_id') or None, key, refused)
    if run is None:  # no metadata and no event: the run of the first state
        first = next((v for v in map(_vector, (m for m in messages if m.topic == wire.STATE_TOPIC))
                      if v), None)
        run = parse_frame(first.frame).run_id if first is not None else ''
    waiting = next((e for e in events if e.get('event') == 'waiting'), {})
    stages = waiting.get('stages') if isinstance(waiting.get('stages'), int) else None
    authenticated = str(meta.get('authenticated',
                                 '')).lower() == 'true' or bool(waiting.get('authenticated'))
    streams = _streams(game, run, stages, key)
    tables = {topic: {} for topic in streams}
    hellos = {}
    for m in messages:
        if m.topic == wire.HELLO_TOPIC:
            _read_hello(m, game, run, key, hellos, refused)
        elif m.topic in streams:
            _read_vector(m, streams[m.topic], tables[m.topic], refused, malformed)
    controls = {name: tables[wire.control_topic(name)] for name in game.names}
    return Recording(reader=reader, game=game, run_id=run, authenticated=authenticated,
                     verified=key is not None,
                     states=tables[wire.STATE_TOPIC], outputs=tables[wire.OUTPUT_TOPIC],
                     disturbances=tables[wire.DISTURBANCE_TOPIC], controls=controls, hellos=hellos,
                     events=events, refused=refused, malformed=malformed)


def _refuse(refused, topic, reason):
    """Count one refused message of ``topic`` for ``reason``."""
    by = refused.setdefault(topic, {})
    by[reason] = by.get(reason, 0) + 1


def _recorded_game(path, meta, messages):
    """Return the recording's game: its lqgame metadata's, else its game topic's first message."""
    game_yaml = meta.get('game') or None
    if game_yaml is None:
        game_yaml = next((_string(m) for m in messages if m.topic == wire.GAME_TOPIC), None)
    if not game_yaml:
        raise BagError(f'{path}: no game in the recording (neither lqgame metadata nor a '
                       f'{wire.GAME_TOPIC} '
                       'message); is it an lqgame recording? `lqgame run GAME --stages S --record '
                       'DIR` makes one')
    try:
        return loads_game(game_yaml, where=f'{path}: recorded game')
    except GameError as err:
        raise BagError(str(err)) from None


def _read_events(messages, run, key, refused):
    """
    Return the run's status events and its run id.

    Parameters
    ----------
    messages : list
        The recording's messages.
    run : str or None
        The run id of the metadata; None: the first ``waiting`` or ``start``
        event's.
    key : bytes or None
        The run's key.
    refused : dict
        Where the refused events are counted.

    Returns
    -------
    (list of dict, str or None)

    """
    events = []
    for m in messages:
        if m.topic != wire.STATUS_TOPIC:
            continue
        try:
            event = read_json(_string(m), wire.STATUS_TOPIC, key, require=('event',))
        except Refused as err:
            _refuse(refused, wire.STATUS_TOPIC, err.reason)
            continue
        if run is None and event.get('event') in ('waiting', 'start'):
            run = str(event.get('run_id'))
        if run is None or event.get('run_id') in (None, run):
            events.append(event)
    return events, run


def _streams(game, run, stages, key):
    """Return topic -> the :class:`~.checks.Stream` its vectors are checked against."""
    streams = {wire.STATE_TOPIC: Stream(wire.STATE_TOPIC, 'plant', run,
                                        tuple(labels('state', game.n)), stages, key),
               wire.OUTPUT_TOPIC: Stream(wire.OUTPUT_TOPIC, 'plant', run,
                                         tuple(labels('output', game.p)), stages,
                                         key),
               wire.DISTURBANCE_TOPIC: Stream(wire.DISTURBANCE_TOPIC, 'plant', run,
                                              tuple(labels('disturbance', game.n)), stages, key)}
    for name, m in zip(game.names, game.m):
        topic = wire.control_topic(name)
        streams[topic] = Stream(topic, name, run, tuple(labels('control', m, name)), stages, key)
    return streams


def _read_hello(m, game, run, key, hellos, refused):
    """Keep the horizon of a player's first hello of the run; count a refused one."""
    try:
        hello = read_json(_string(m), m.topic, key, require=('player', 'horizon'))
        if hello.get('run_id') == run and hello['player'] in game.names:
            hellos.setdefault(hello['player'], read_horizon(hello['horizon']))
    except Refused as err:
        _refuse(refused, m.topic, err.reason)
    except (ValueError, TypeError):
        _refuse(refused, m.topic, 'malformed')


def _read_vector(m, stream, table, refused, malformed):
    """Add a vector that passes its stream's checks to ``table`` (stage -> candidates)."""
    vec = _vector(m)
    if vec is None:
        malformed[m.topic] = malformed.get(m.topic, 0) + 1
        return
    why = check_vector(stream, vec.stage, vec.nanosec, vec.frame, vec.names, vec.position,
                       vec.extra)
    if why is not None:
        if why[0] != 'run':  # another run's messages are not this recording's business
            _refuse(refused, m.topic, why[0])
        return
    table.setdefault(vec.stage, []).append(np.asarray(vec.position, dtype=float))


@dataclass(frozen=True, eq=False)
class Stages:
    """
    The stages 1..S of a recorded run, one value per topic and stage.

    Attributes
    ----------
    S : int
    x : ndarray, shape (S + 1, n)
        ``x[t-1]`` is x_t; NaN rows where the state of a stage was not recorded.
    y : ndarray, shape (S, p)
    u : ndarray, shape (S, M)
        The stacked controls the plant applied.
    w : ndarray, shape (S, n)
        The disturbances (zeros in a run without noise).
    ambiguous : list of int
        Stages where several candidates had to be told apart.

    """

    S: int
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    w: np.ndarray
    ambiguous: list


def _applied(events, game):
    """(player, stage) -> the control a fault event says the plant applied (hold/zero)."""
    out = {}
    for e in events:
        if e.get('event') == 'fault' and 'applied' in e and e.get('player') in game.names:
            try:
                u = np.asarray(e['applied'], dtype=float)
                out[(e['player'], int(e['stage']))] = u
            except (ValueError, TypeError, KeyError):
                continue
    return out


def select_stages(rec):
    """
    Pick each stage's values from a :class:`Recording` (see the module docstring).

    Returns
    -------
    Stages

    """
    g = rec.game
    applied = _applied(rec.events, g)
    xs, ys, us, ws, ambiguous = [], [], [], [], []
    t = 1
    nan = np.full(g.n, np.nan)
    while t in rec.outputs:
        options = []
        for name in g.names:
            a = applied.get((name, t))
            cands = [a] if a is not None else rec.controls[name].get(t, [])
            if not cands:
                break
            options.append(cands)
        if len(options) < g.N:
            break
        cy = rec.outputs[t]
        cx = rec.states.get(t) or [None]
        cn = rec.states.get(t + 1) or [None]
        cw = rec.disturbances.get(t) or [None]
        combos = list(itertools.islice(itertools.product(*options), MAX_COMBINATIONS))
        if len(combos) == 1 and len(cy) == len(cx) == len(cn) == len(cw) == 1:
            best = (np.concatenate(combos[0]), cy[0], cx[0], cw[0])
        else:
            ambiguous.append(t)
            best, best_r = None, math.inf
            for parts in combos:
                u = np.concatenate(parts)
                for y, x, xn, w in itertools.product(cy, cx, cn, cw):
                    r = 0.0 if x is None else float(np.abs(y - g.C @ x - g.D @ u).sum())
                    if x is not None and xn is not None:
                        r += float(np.abs(xn - g.A @ x - g.B @ u
                                          - (0.0 if w is None else w)).sum())
                    if r < best_r:  # strict: ties keep the first recorded
                        best, best_r = (u, y, x, w), r
        u, y, x, w = best
        us.append(u)
        ys.append(y)
        xs.append(nan if x is None else x)
        ws.append(np.zeros(g.n) if w is None else w)
        t += 1
    S = len(ys)
    after = rec.states.get(S + 1)
    # the state after the last stage (if recorded): the candidate the dynamics confirm
    if S and after:
        u, x, w = us[-1], xs[-1], ws[-1]
        xs.append(min(after, key=lambda v: 0.0 if np.isnan(x).any()
                      else float(np.abs(v - g.A @ x - g.B @ u - w).sum())))
    elif not S and after:
        xs.append(after[0])
    else:
        xs.append(nan)
    shape = lambda rows, k: np.array(rows, dtype=float).reshape(-1, k)  # noqa: E731
    return Stages(S=S, x=shape(xs, g.n), y=shape(ys, g.p), u=shape(us, g.M), w=shape(ws, g.n),
                  ambiguous=ambiguous)


def first_state(rec):
    """
    Return the run's x1: the recorded stage-1 state, else the start event's x0, else the game's.

    Parameters
    ----------
    rec : Recording
        From :func:`read_recording`.

    Returns
    -------
    ndarray or None
        None when neither the recording nor its game says.

    """
    if 1 in rec.states:
        return rec.states[1][0]
    start = next((e for e in rec.events if isinstance(e, dict) and e.get('event') == 'start'),
                 None)
    if start is not None and start.get('x0') is not None:
        return np.asarray(start['x0'], dtype=float)
    return rec.game.x0


def metadata_horizons(rec):
    """
    Map each player to its horizon: the metadata, else the start event, else the hellos.

    ``None`` for players whose horizon it does not say.
    """
    meta = rec.reader.metadata.get('lqgame') or {}
    start = next((e for e in rec.events if e.get('event') == 'start'), {})
    source = None
    if meta.get('horizons'):
        source = json.loads(meta['horizons'])
    elif start.get('horizons'):
        source = start['horizons']
    if source:
        return {n: read_horizon(v) for n, v in dict(source).items() if n in rec.game.names}
    return dict(rec.hellos)


def recorded_beliefs(rec):
    """
    Return player -> the text of the belief (its private model) it declared, from a recording.

    The ``lqgame_beliefs`` metadata record (empty for a run in which every
    player planned with the run's game).

    Parameters
    ----------
    rec : Recording
        From :func:`read_recording`.

    Returns
    -------
    dict

    """
    return dict(rec.reader.metadata.get('lqgame_beliefs') or {})


def declared_models(rec, notes=None):
    """
    Return player -> the model it declared (the recording's belief texts), checked.

    Parameters
    ----------
    rec : Recording
        From :func:`read_recording`.
    notes : list of str, optional
        Where a belief that is ignored (no such player, unusable) is noted.

    Returns
    -------
    dict
        Player name -> :class:`~lqgame_ros.core.game.Game` (empty when every
        player planned with the run's game).

    """
    from ..core.belief import check_belief
    game = rec.game
    notes = [] if notes is None else notes
    models = {}
    for name, text in recorded_beliefs(rec).items():
        if name not in game.names:
            notes.append(f'a belief recorded for {name!r}, who is no player of the game; ignored')
            continue
        try:
            model = loads_game(text, where=f'belief of {name}')
            check_belief(game, model, name)
        except GameError as err:
            notes.append(f'the belief recorded for {name} is unusable ({err}); ignored')
            continue
        models[name] = model
    return models


def played_profile(game, horizons, models=None):
    """
    Return the profile the players declared: their finite-horizon strategies, each on its model.

    Parameters
    ----------
    game : Game
        The run's game.
    horizons : mapping
        Player name -> its horizon.
    models : mapping, optional
        Player name -> the model it declared (:func:`declared_models`);
        the others plan with ``game``.

    Returns
    -------
    FiniteHorizonStrategy or MixedProfile

    """
    from ..core import FiniteHorizonStrategy
    if not models:
        return FiniteHorizonStrategy(game, horizons)
    from ..core.belief import MixedProfile, models_of
    return MixedProfile(game, models_of(game, models), horizons)

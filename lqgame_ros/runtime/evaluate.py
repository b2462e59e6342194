"""Costs from a recording alone (DESIGN.md section 4, ``lqgame evaluate``). ROS-free.

The game travels inside the recording (MCAP metadata ``lqgame``, else the
/lqgame/game message). For the recorded stages ``t = 1..S``::

    cost^i = 1/2 sum_t [(y_t - l^i_t)' Q^i (y_t - l^i_t) + sum_j u^j_t' R^{ij} u^j_t] (delta^i)^(t-1)

with each stage's recorded output ``y_t`` and the control ``u^j_t`` the plant
applied: the valid recorded control of player j tagged t (frame_id j,
right size, finite; what the plant accepts; where a stage holds several,
the one the recorded dynamics confirm), or, for a stage the plant
filled in after a timeout (on_timeout hold/zero), the value its fault event
reports. ``S`` is the longest run of consecutive stages from 1 that have an
output and every player's control.
"""

import itertools
import json
import math
from dataclasses import dataclass, field

import numpy as np

from ..bag import BagError, open_bag
from ..core import FiniteHorizonStrategy, closed_loop_costs, limit_fne
from ..core.errors import GameError, SolverError
from ..gamefile import loads_game
from ..protocol import wire

__all__ = ['Evaluation', 'evaluate', 'recorded_stages']


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What :func:`evaluate` found in a recording."""

    path: str
    game: object
    stages: int                  # consecutive stages 1..S with output and every control
    costs: dict                  # player -> realised discounted cost over the S stages
    analytic_costs: dict         # player -> closed-loop infinite-horizon cost at the recorded horizons
    limit_costs: dict            # player -> cost of the limiting FNE (None if it does not exist)
    horizons: dict               # player -> T^i (int or inf)
    x1: list
    run_id: str
    outcome: str                 # from the plant's done event ('' if none was recorded)
    requested_stages: int
    truncated: bool
    faults: list
    rejected: dict
    events: dict                 # status event kind -> count
    duplicates: dict             # topic -> repeated stage tags
    message_counts: dict
    max_output_residual: float   # max |y_t - (C x_t + D u_t)| over the stages with a state
    max_state_residual: float    # max |x_{t+1} - (A x_t + B u_t)|
    notes: list = field(default_factory=list)

    def payload(self):
        """The ``lqgame evaluate --json`` object."""
        return {
            'record': self.path, 'stages': self.stages, 'requested_stages': self.requested_stages,
            'outcome': self.outcome, 'run_id': self.run_id, 'truncated': self.truncated,
            'game': self.game.name,
            'horizons': {n: wire.horizon_value(T) for n, T in self.horizons.items()},
            'x1': self.x1,
            'players': {n: {'cost': self.costs[n], 'analytic_cost': self.analytic_costs.get(n),
                            'limit_cost': self.limit_costs.get(n),
                            'horizon': wire.horizon_value(self.horizons[n])}
                        for n in self.game.names},
            'faults': self.faults, 'rejected': self.rejected, 'events': self.events,
            'duplicates': self.duplicates, 'message_counts': self.message_counts,
            'max_output_residual': self.max_output_residual, 'max_state_residual': self.max_state_residual,
            'notes': self.notes,
        }


def _decode_vector(msg):
    """Fast CDR path; the schema-driven decoder of the bag for anything it does not handle;
    ``None`` if neither decodes it (bytes someone published raw that are no JointState)."""
    try:
        return wire.decode_vector(msg.data)
    except Exception:  # noqa: BLE001 - ValueError, struct.error, UnicodeDecodeError...
        pass
    try:
        m = msg.message
        return m.header.stamp.sec, m.header.frame_id, list(m.name), tuple(m.position)
    except Exception:  # noqa: BLE001 - whatever the schema decoder raises on garbage
        return None


def _decode_string(msg):
    try:
        return wire.decode_string(msg.data)
    except Exception:  # noqa: BLE001
        return msg.message.data


def recorded_stages(path):
    """Read a recording into per-topic tables (shared by :func:`evaluate` and the tests).

    Returns a dict with ``reader``, ``game_yaml``, ``states``/``outputs``
    (stage -> tuple, first occurrence), ``controls`` (player -> list of
    ``(stage, frame_id, names, position)`` in recorded order), ``events`` (status
    events in order), ``duplicates`` (topic -> stages seen more than once) and
    ``copies`` ((topic, stage) -> every recorded value, for those stages).
    Vectors tagged with, and status events of, a run other than the
    recording's (its ``lqgame`` metadata ``run_id``) are skipped, and so are
    vector messages that do not decode (``malformed``: topic -> count).
    """
    reader = open_bag(path)
    states, outputs, controls, events = {}, {}, {}, []
    duplicates, copies, malformed = {}, {}, {}
    meta = reader.metadata.get('lqgame') or {}
    game_yaml = meta.get('game') or None
    run = meta.get('run_id') or None

    def foreign(names):
        tag = wire.run_of(names)
        return run is not None and tag is not None and tag != run

    for msg in reader.messages():
        topic = msg.topic
        vector = topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC) or topic.startswith(wire.CONTROL_PREFIX)
        decoded = _decode_vector(msg) if vector else None
        if vector and decoded is None:
            malformed[topic] = malformed.get(topic, 0) + 1
        elif topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC):
            t, _frame, names, pos = decoded
            if foreign(names):
                continue
            table = states if topic == wire.STATE_TOPIC else outputs
            if t in table:
                duplicates.setdefault(topic, []).append(t)
                copies.setdefault((topic, t), [table[t]]).append(pos)
            else:
                table[t] = pos
        elif topic.startswith(wire.CONTROL_PREFIX):
            t, frame, names, pos = decoded
            if foreign(names):
                continue
            controls.setdefault(wire.player_of_topic(topic), []).append((t, frame, names, pos))
        elif topic == wire.STATUS_TOPIC:
            try:
                event = wire.parse_event(_decode_string(msg))
            except ValueError:
                continue
            if run is None or event.get('run_id') in (None, run):
                events.append(event)
        elif topic == wire.GAME_TOPIC and game_yaml is None:
            game_yaml = _decode_string(msg)
    return {'reader': reader, 'game_yaml': game_yaml, 'states': states, 'outputs': outputs,
            'controls': controls, 'events': events, 'duplicates': duplicates, 'copies': copies,
            'malformed': malformed}


class _Disambiguation:
    """Stage ``t`` -> ``(u, y, x, x_next)`` from the recording (``None`` if a part is missing).

    The plant sends one state and one output a stage and applies one control
    per player, but anyone on the domain can publish well-formed copies (a
    stale state, a control for a stage already played), and the transport may
    deliver such a copy first. Where a stage holds several candidates, the
    combination the recorded dynamics confirm (least ``|y - Cx - Du| +
    |x+ - Ax - Bu|``, at most 256 combinations tried) is taken; a control the
    plant reports in a fault event (hold/zero) is authoritative.
    """

    MAX_COMBINATIONS = 256

    def __init__(self, game, rec, applied, controls):
        self.game, self.applied, self.controls = game, applied, controls
        self.states, self.outputs, self.copies = rec['states'], rec['outputs'], rec['copies']
        self.ambiguous = []

    def _values(self, topic, t, size):
        table = self.states if topic == wire.STATE_TOPIC else self.outputs
        if t not in table:
            return []
        vals = self.copies.get((topic, t), [table[t]])
        return [np.asarray(v, dtype=float) for v in vals if len(v) == size]

    def __call__(self, t):
        g = self.game
        options = []
        for i, name in enumerate(g.names):
            a = self.applied.get((name, t))
            cands = [a] if a is not None else self.controls[name].get(t, [])
            if not cands:
                return None
            options.append(cands)
        ys = self._values(wire.OUTPUT_TOPIC, t, g.p)
        if not ys:
            return None
        xs = self._values(wire.STATE_TOPIC, t, g.n) or [None]
        xns = self._values(wire.STATE_TOPIC, t + 1, g.n) or [None]
        combos = [list(c) for c in itertools.islice(itertools.product(*options), self.MAX_COMBINATIONS)]
        if len(combos) == 1 and len(ys) == 1 and len(xs) == 1 and len(xns) == 1:
            return np.concatenate(combos[0]), ys[0], xs[0], xns[0]
        self.ambiguous.append(t)
        best, best_r = None, math.inf
        for us in combos:
            u = np.concatenate(us)
            for y in ys:
                for x in xs:
                    for xn in xns:
                        r = 0.0 if x is None else float(np.abs(y - g.C @ x - g.D @ u).sum())
                        if x is not None and xn is not None:
                            r += float(np.abs(xn - g.A @ x - g.B @ u).sum())
                        if r < best_r:   # strict: ties keep the first recorded
                            best, best_r = (u, y, x, xn), r
        return best


def _horizon(value):
    if value in ('inf', 'Infinity') or (isinstance(value, float) and math.isinf(value)):
        return math.inf
    return int(value)


def evaluate(path, analytic=True):
    """Evaluate a recording.

    Parameters
    ----------
    path : str or os.PathLike
        Recording directory or bare ``.mcap`` file.
    analytic : bool
        Also compute the analytic closed-loop and limiting-FNE costs.

    Returns
    -------
    Evaluation

    Raises
    ------
    BagError
        The path is missing, empty, not MCAP, or holds no usable game.
    """
    rec = recorded_stages(path)
    reader = rec['reader']
    if not rec['game_yaml']:
        raise BagError(f'{path}: no game in the recording (neither lqgame metadata nor a {wire.GAME_TOPIC} message); '
                       'is it an lqgame recording? `lqgame run GAME --stages S --record DIR` makes one')
    try:
        game = loads_game(rec['game_yaml'], where=f'{path}: recorded game')
    except GameError as err:
        raise BagError(str(err)) from None
    meta = reader.metadata.get('lqgame') or {}
    result_meta = reader.metadata.get('lqgame_result') or {}
    events = rec['events']
    start = next((e for e in events if e.get('event') == 'start'), None)
    done = next((e for e in events if e.get('event') == 'done'), None)
    notes = []

    # horizons: metadata, else the start event, else the hellos, else the game file's
    hellos = {}
    for name, msgs in rec['controls'].items():
        for t, frame, names, pos in msgs:
            if t == 0 and names[:1] == ['horizon'] and frame == name and pos:
                hellos[name] = math.inf if math.isinf(pos[0]) else int(pos[0])
    horizons = dict(zip(game.names, game.horizons))
    source = None
    try:
        if meta.get('horizons'):
            source = json.loads(meta['horizons'])
        elif start is not None and start.get('horizons'):
            source = start['horizons']
        source = {n: _horizon(v) for n, v in dict(source or {}).items() if n in horizons}
    except (ValueError, TypeError):
        notes.append('unreadable horizons in the recording\'s metadata; ignored')
        source = None
    if source:
        horizons.update(source)
    else:
        horizons.update({n: T for n, T in hellos.items() if n in horizons})
        if len(hellos) < game.N:
            notes.append('horizons not recorded for every player; the game file\'s defaults were used')

    # the controls the plant applied
    applied = {}
    faults = [e for e in events if e.get('event') == 'fault']
    for f in faults:
        if 'applied' in f and f.get('player') in horizons:
            applied[(f['player'], int(f['stage']))] = np.asarray(f['applied'], dtype=float)
    controls = {name: {} for name in game.names}       # stage -> every valid candidate, in recorded order
    for i, name in enumerate(game.names):
        for t, frame, _names, pos in rec['controls'].get(name, ()):
            if t < 1 or frame != name or len(pos) != game.m[i]:
                continue
            u = np.asarray(pos, dtype=float)
            if np.isfinite(u).all():
                controls[name].setdefault(t, []).append(u)

    states, outputs = rec['states'], rec['outputs']
    picked = _Disambiguation(game, rec, applied, controls)
    cost = np.zeros(game.N)
    disc = np.ones(game.N)
    S = 0
    out_res = state_res = 0.0
    u = np.empty(game.M)
    t = 1
    while t in outputs:
        stage = picked(t)
        if stage is None:
            break
        u, y, x, xn = stage
        e = y[None, :] - game.references(t, 1)[0]
        cost += disc * 0.5 * (np.einsum('ip,ipq,iq->i', e, game.Q, e) + np.einsum('j,ijk,k->i', u, game.Rblk, u))
        disc = disc * game.delta
        if x is not None:
            out_res = max(out_res, float(np.max(np.abs(y - game.C @ x - game.D @ u), initial=0.0)))
            if xn is not None:
                state_res = max(state_res, float(np.max(np.abs(xn - game.A @ x - game.B @ u), initial=0.0)))
        S = t
        t += 1
    if picked.ambiguous:
        shown = ', '.join(map(str, picked.ambiguous[:5])) + (', ...' if len(picked.ambiguous) > 5 else '')
        notes.append(f'{len(picked.ambiguous)} stage(s) (t = {shown}) hold more than one well-formed value for a '
                     'state, output or control: evaluated with the one the recorded dynamics '
                     '(y = Cx + Du, x+ = Ax + Bu) confirm')

    if 1 in states and len(states[1]) == game.n:
        x1 = np.asarray(states[1], dtype=float)
    elif start is not None and start.get('x0') is not None:
        x1 = np.asarray(start['x0'], dtype=float)
    else:
        x1 = game.x0
    try:
        requested = int((start or {}).get('stages') or meta.get('stages') or 0)
    except (ValueError, TypeError):
        requested = 0
    outcome = (done or {}).get('outcome') or result_meta.get('outcome') or ''
    if done is not None and int(done.get('stages', S)) != S:
        notes.append(f'the plant played {done.get("stages")} stages but {S} are complete in the recording')
    if reader.truncated:
        notes.append('the recording is truncated (not finalised); evaluated what it holds')

    analytic_costs, limit_costs = {}, {}
    if analytic and x1 is not None:
        try:
            strat = FiniteHorizonStrategy(game, horizons)
            analytic_costs = dict(zip(game.names, map(float, closed_loop_costs(game, strat, x1))))
        except (SolverError, GameError) as err:
            notes.append(f'analytic closed-loop cost unavailable: {err}')
        try:
            lim = limit_fne(game)
            if lim.ok:
                limit_costs = dict(zip(game.names, map(float, lim.costs(x1))))
        except (SolverError, GameError) as err:
            notes.append(f'limiting FNE cost unavailable: {err}')

    kinds = {}
    for e in events:
        kinds[e.get('event')] = kinds.get(e.get('event'), 0) + 1
    rejected = {}
    if done is not None and isinstance(done.get('rejected'), dict):
        rejected = done['rejected']
    else:
        for e in events:
            if e.get('event') == 'rejected':
                rejected.setdefault(e.get('player'), {})[e.get('reason')] = e.get('count')
    dup = {topic: ts for topic, ts in rec['duplicates'].items()}
    for name, msgs in rec['controls'].items():
        seen, again = set(), []
        for t, *_ in msgs:
            if t >= 1:
                (again.append(t) if t in seen else seen.add(t))
        if again:
            dup[wire.control_topic(name)] = again
    for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC):
        again = sorted(set(dup.get(topic, ())))
        if again:
            shown = ', '.join(map(str, again[:5])) + (', ...' if len(again) > 5 else '')
            notes.append(f'{topic} holds more than one message for {len(again)} stage(s) (t = {shown}); the '
                         'plant sends one: something else published on this run\'s topics (keep runs on their '
                         'own domain)')
    for topic, count in sorted(rec['malformed'].items()):
        notes.append(f'{topic}: {count} message(s) that do not decode as a JointState were skipped (published '
                     'raw by something else on the domain)')
    return Evaluation(
        path=str(path), game=game, stages=S, costs=dict(zip(game.names, map(float, cost))),
        analytic_costs=analytic_costs, limit_costs=limit_costs, horizons=horizons,
        x1=None if x1 is None else np.asarray(x1, dtype=float).tolist(),
        run_id=str((start or {}).get('run_id') or meta.get('run_id') or ''), outcome=outcome,
        requested_stages=requested, truncated=reader.truncated, faults=faults, rejected=rejected,
        events=kinds, duplicates=dup, message_counts=dict(reader.message_counts),
        max_output_residual=out_res, max_state_residual=state_res, notes=notes)

"""
Costs from a recording alone (``lqgame evaluate``). ROS-free.

The game travels inside the recording (MCAP metadata ``lqgame``, else the
/lqgame/game message). For the recorded stages ``t = 1..S``::

    cost^i = 1/2 sum_t [(y_t - l^i_t)' Q^i (y_t - l^i_t) + sum_j u^j_t' R^{ij} u^j_t]
    (delta^i)^(t-1)

with each stage's recorded output ``y_t`` and the control ``u^j_t`` the plant
applied, as :func:`lqgame_ros.protocol.recording.select_stages` picks them
(the same stages ``lqgame plot run`` shows). ``S`` is the longest run of
consecutive stages from 1 that have an output and every player's control.

It also checks the recording against itself (``y = Cx + Du``, ``x+ = Ax +
Bu + w``) and each player's recorded controls against the finite-horizon
strategy it declared (``strategy_deviation``).
"""

from dataclasses import dataclass, field

import numpy as np

from ..core import output_stage_costs
from ..core.analytic import analytic_costs as analytic_costs_of
from ..core.noise import expected_costs
from ..core.errors import GameError, SolverError
from ..protocol import wire
from ..protocol.faults import fault_ranges
from ..protocol.recording import (declared_models, first_state, metadata_horizons, played_profile,
                                  read_recording, select_stages)

__all__ = ['Evaluation', 'evaluate', 'infer_horizons', 'DEVIATION_RTOL']

# A player whose recorded controls differ from its declared strategy by more than this (relative to
# the size of its controls) did not play it.
DEVIATION_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What :func:`evaluate` found in a recording."""

    path: str
    game: object
    stages: int                  # consecutive stages 1..S with output and every control
    costs: dict                  # player -> realised discounted cost over the S stages
    # player -> closed-loop infinite-horizon cost at the recorded horizons
    analytic_costs: dict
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
    max_state_residual: float    # max |x_{t+1} - (A x_t + B u_t + w_t)|
    # player -> max_t |u^i_t - strategy|_inf (None: no state)
    strategy_deviation: dict = field(default_factory=dict)
    # player -> max_t |strategy's u^i_t|_inf
    strategy_scale: dict = field(default_factory=dict)
    authenticated: bool = False  # the recording says the run was authenticated
    verified: bool = False       # MACs were checked with the run's key
    # topic -> {reason: count} of recorded messages that fail the checks
    refused: dict = field(default_factory=dict)
    noise: bool = False          # the run had process noise (disturbances recorded)
    # player -> E[cost] over the S stages (noisy runs)
    expected_costs: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    inference: dict = field(default_factory=dict)  # player -> core.inference.HorizonFit
    beliefs: list = field(default_factory=list)    # players that planned with a declared model
    matched_costs: dict = field(default_factory=dict)  # with beliefs: every player on the game

    def deviates(self, name):
        """
        Return True if player ``name``'s recorded controls are not its declared strategy's.

        The test is relative: a deviation above :data:`DEVIATION_RTOL` times
        ``1 + max |u^i_t|`` (the strategy's largest control) is not rounding.
        """
        d = self.strategy_deviation.get(name)
        return d is not None and d > DEVIATION_RTOL * (1.0 + self.strategy_scale.get(name, 0.0))

    @property
    def fault_ranges(self):
        """
        Return the faults as ranges of consecutive stages per player.

        :func:`.faults.fault_ranges`.
        """
        return fault_ranges(self.faults)

    def _belief_block(self, name):
        """Return the belief keys of one player's JSON block (none for a run without beliefs)."""
        if not self.beliefs:
            return {}
        played, matched = self.analytic_costs.get(name), self.matched_costs.get(name)
        diff = None if played is None or matched is None else played - matched
        return {'belief': name in self.beliefs, 'matched_cost': matched, 'mismatch_cost': diff}

    def payload(self):
        """Return the ``lqgame evaluate --json`` object."""
        return {
            'record': self.path, 'stages': self.stages, 'requested_stages': self.requested_stages,
            'outcome': self.outcome, 'run_id': self.run_id, 'truncated': self.truncated,
            'game': self.game.name,
            'horizons': {n: wire.horizon_value(T) for n, T in self.horizons.items()},
            'x1': self.x1,
            'players': {n: {'cost': self.costs[n], 'analytic_cost': self.analytic_costs.get(n),
                            'limit_cost': self.limit_costs.get(n),
                            'horizon': wire.horizon_value(self.horizons[n]),
                            'strategy_deviation': self.strategy_deviation.get(n),
                            'plays_strategy': (None if self.strategy_deviation.get(n) is None
                                               else not self.deviates(n)),
                            'expected_cost': self.expected_costs.get(n),
                            **self._belief_block(n),
                            **_inference_block(self.inference.get(n), self.horizons[n])}
                        for n in self.game.names},
            'authenticated': self.authenticated, 'verified': self.verified,
            'refused': self.refused,
            'noise': self.noise,
            'faults': self.faults, 'fault_ranges': [r.payload() for r in self.fault_ranges],
            'rejected': self.rejected, 'events': self.events,
            'duplicates': self.duplicates, 'message_counts': self.message_counts,
            'max_output_residual': self.max_output_residual,
            'max_state_residual': self.max_state_residual,
            'notes': self.notes,
        }


def _inference_block(fit, announced):
    """Return the ``--infer-horizons`` keys of one player's JSON block (none without inference)."""
    if fit is None:
        return {}
    nxt = fit.next_horizon
    return {'inferred_horizon': wire.horizon_value(fit.inferred),
            'inferred_deviation': fit.inferred_deviation,
            'next_horizon': None if nxt is None else wire.horizon_value(nxt),
            'next_deviation': fit.next_deviation,
            'announced_horizon': wire.horizon_value(announced)}


def infer_horizons(game, st, max_horizon=200, models=None):
    """
    Fit every player's horizon to its recorded controls.

    See :func:`~lqgame_ros.core.inference.fit_horizons`.

    Parameters
    ----------
    game : Game
        The validated game.
    st : Stages
        From :func:`~lqgame_ros.protocol.recording.select_stages`.
    max_horizon : int
        The largest horizon tried.
    models : mapping, optional
        Player name -> the model it declared (default: the game).

    Returns
    -------
    dict
        Player name -> :class:`~lqgame_ros.core.inference.HorizonFit`
        (players without a usable stage are left out).

    """
    from ..core.inference import fit_horizons
    S = st.S
    has_x = ~np.isnan(st.x[:S]).any(axis=1)
    ts = np.flatnonzero(has_x) + 1
    out = {}
    if not len(ts):
        return out
    for i, name in enumerate(game.names):
        model = (models or {}).get(name, game)
        out[name] = fit_horizons(model, i, ts, st.x[ts - 1], st.u[ts - 1][:, game.slices[i]],
                                 max_horizon=max_horizon)
    return out


def evaluate(path, analytic=True, key=None, infer=False, max_horizon=200):
    """
    Evaluate a recording.

    Parameters
    ----------
    path : str or os.PathLike
        Recording directory or bare ``.mcap`` file.
    analytic : bool
        Also compute the analytic closed-loop and limiting-FNE costs.
    key : bytes, optional
        The run's key (:func:`lqgame_ros.protocol.auth.read_key_file`): only
        messages with a valid MAC are evaluated.
    infer : bool
        Also fit each player's horizon to its recorded controls
        (:func:`infer_horizons`, candidates ``1..max_horizon`` and ``inf``).
    max_horizon : int
        The largest horizon tried with ``infer``.

    Returns
    -------
    Evaluation

    Raises
    ------
    BagError
        The path is missing, empty, not MCAP, or holds no usable game.

    """
    rec = read_recording(path, key)
    game, reader, events = rec.game, rec.reader, rec.events
    meta = reader.metadata.get('lqgame') or {}
    result_meta = reader.metadata.get('lqgame_result') or {}
    start = next((e for e in events if e.get('event') == 'start'), None)
    done = next((e for e in events if e.get('event') == 'done'), None)
    notes = []
    horizons = _horizons(game, rec, notes)
    st = select_stages(rec)
    S = st.S
    cost = _recorded_costs(game, st)
    has_x, out_res, state_res = _residuals(game, st)
    if st.ambiguous:
        notes.append(f'{len(st.ambiguous)} stage(s) (t = {_shown(st.ambiguous)}) hold more than '
                     'one well-formed value for a '
                     'state, output or control: evaluated with the one the recorded dynamics '
                     '(y = Cx + Du, x+ = Ax + Bu + w) confirm')
    x1 = first_state(rec)
    outcome = (done or {}).get('outcome') or result_meta.get('outcome') or ''
    _run_notes(rec, done, S, notes)
    models = declared_models(rec, notes)
    strat = _strategy(game, horizons, models, notes)
    deviation, scales = _deviations(game, st, strat, has_x)
    analytic_costs, limit_costs, matched = {}, {}, {}
    if analytic and x1 is not None:
        analytic_costs, limit_costs, matched = _analytic(game, horizons, x1, strat, models, notes)
    cov = (start or {}).get('noise_covariance')
    expected = _expected(game, rec, strat, S, cov, x1, notes)
    inference = _inference(game, st, max_horizon, models, notes) if infer else {}
    dup = rec.duplicates()
    _message_notes(rec, dup, notes)
    return Evaluation(
        path=str(path), game=game, stages=S, costs=dict(zip(game.names, map(float, cost))),
        analytic_costs=analytic_costs, limit_costs=limit_costs, horizons=horizons,
        x1=None if x1 is None else np.asarray(x1, dtype=float).tolist(),
        run_id=str((start or {}).get('run_id') or meta.get('run_id') or rec.run_id or ''),
        outcome=outcome,
        requested_stages=_requested(start, meta), truncated=reader.truncated,
        faults=[e for e in events if e.get('event') == 'fault'],
        rejected=_rejected(done, events), events=_event_counts(events), duplicates=dup,
        message_counts=dict(reader.message_counts),
        max_output_residual=out_res, max_state_residual=state_res, strategy_deviation=deviation,
        strategy_scale=scales, authenticated=rec.authenticated, verified=rec.verified,
        refused=rec.refused,
        noise=bool(rec.disturbances) or cov is not None, expected_costs=expected, notes=notes,
        inference=inference, beliefs=sorted(models), matched_costs=matched)


def _shown(stages):
    """Return at most five stages as text, ``...`` when there are more."""
    return ', '.join(map(str, stages[:5])) + (', ...' if len(stages) > 5 else '')


def _horizons(game, rec, notes):
    """Return player -> horizon: the recorded ones over the game file's; notes what is missing."""
    horizons = dict(zip(game.names, game.horizons))
    try:
        recorded = metadata_horizons(rec)
    except (ValueError, TypeError):
        notes.append('unreadable horizons in the recording\'s metadata; ignored')
        recorded = dict(rec.hellos)
    horizons.update(recorded)
    if len(recorded) < game.N:
        notes.append('horizons not recorded for every player; the game file\'s defaults were used')
    return horizons


def _recorded_costs(game, st):
    """Return each player's discounted cost over the recorded stages (zeros without one)."""
    if not st.S:
        return np.zeros(game.N)
    disc = game.delta[None, :] ** np.arange(st.S)[:, None]
    return (disc * output_stage_costs(game, st.y, st.u, 1)).sum(axis=0)


def _residuals(game, st):
    """
    Return the stages with a state and the largest residuals of the recorded dynamics.

    Returns
    -------
    (ndarray of bool, float, float)
        Which of the ``S`` stages have a recorded state, the output and the
        state residual (0 where nothing can be checked).

    """
    S = st.S
    has_x = ~np.isnan(st.x[:S]).any(axis=1)
    out_res = state_res = 0.0
    if has_x.any():
        xs, us = st.x[:S][has_x], st.u[has_x]
        out_res = float(np.abs(st.y[has_x] - xs @ game.C.T - us @ game.D.T).max(initial=0.0))
        nxt = has_x & ~np.isnan(st.x[1:S + 1]).any(axis=1)
        if nxt.any():
            pred = st.x[:S][nxt] @ game.A.T + st.u[nxt] @ game.B.T + st.w[nxt]
            state_res = float(np.abs(st.x[1:S + 1][nxt] - pred).max(initial=0.0))
    return has_x, out_res, state_res


def _requested(start, meta):
    """Return the stages the run asked for (0 when the recording does not say)."""
    try:
        return int((start or {}).get('stages') or meta.get('stages') or 0)
    except (ValueError, TypeError):
        return 0


def _run_notes(rec, done, S, notes):
    """Note a stage count that differs from the plant's, truncation and unchecked MACs."""
    if done is not None and int(done.get('stages', S)) != S:
        notes.append(
            f'the plant played {done.get("stages")} stages but {S} are complete in the recording')
    if rec.reader.truncated:
        notes.append('the recording is truncated (not finalised); evaluated what it holds')
    if rec.authenticated and not rec.verified:
        notes.append(
            'the run was authenticated; the MACs were not checked (give --key-file KEY to check '
            'them)')


def _strategy(game, horizons, models, notes):
    """Return the profile the players declared, or None (noted) when it cannot be computed."""
    try:
        return played_profile(game, horizons, models)
    except (SolverError, GameError) as err:
        notes.append(f'strategy of the recorded horizons unavailable: {err}')
        return None


def _inference(game, st, max_horizon, models, notes):
    """Return :func:`infer_horizons` of the recording, its notes added to ``notes``."""
    inference = infer_horizons(game, st, max_horizon, models)
    if not inference:
        notes.append('no stage with a recorded state: no horizon can be inferred')
    notes += [f'{n}: {fit.note}' for n, fit in inference.items() if fit.note]
    return inference


def _deviations(game, st, strat, has_x):
    """
    Return each player's largest deviation from its declared strategy, and its controls' size.

    Returns
    -------
    (dict, dict)
        Player -> the largest absolute difference (None without a strategy
        or a recorded state); player -> the largest control the strategy asks.

    """
    deviation, scales = {}, {}
    for i, name in enumerate(game.names):
        sl = game.slices[i]
        if strat is None or not has_x.any():
            deviation[name] = None
            continue
        pl = strat.player(i)
        ts = np.flatnonzero(has_x) + 1
        want = np.array([pl.control(st.x[t - 1], t) for t in ts]).reshape(len(ts), -1)
        got = st.u[ts - 1][:, sl]
        deviation[name] = float(np.abs(got - want).max(initial=0.0))
        scales[name] = float(np.abs(want).max(initial=0.0))
    return deviation, scales


def _analytic(game, horizons, x1, strat, models, notes):
    """Return the analytic closed-loop, limiting-FNE and matched costs from ``x1``."""
    costs = analytic_costs_of(game, horizons, x1, strategy=strat)
    notes += [n for n in costs.notes if not n.startswith('analytic closed-loop')]
    matched = {}
    if models:
        matched = analytic_costs_of(game, horizons, x1, limit=getattr(strat, 'limit', None))
        matched = matched.closed_loop
    return costs.closed_loop, costs.limit, matched


def _expected(game, rec, strat, S, cov, x1, notes):
    """Return each player's expected cost under the recorded noise (empty when it cannot be)."""
    if cov is not None and strat is not None and S and x1 is not None:
        try:
            exp = expected_costs(game, strat, S, np.asarray(cov, dtype=float), x1)
            return dict(zip(game.names, map(float, exp.expected)))
        except (GameError, SolverError, ValueError) as err:
            notes.append(f'expected cost under the recorded noise unavailable: {err}')
    elif rec.disturbances and cov is None:
        notes.append(
            'disturbances recorded but the noise covariance is not (no start event): no expected '
            'cost')
    return {}


def _event_counts(events):
    """Return event kind -> how many the recording holds."""
    kinds = {}
    for e in events:
        kinds[e.get('event')] = kinds.get(e.get('event'), 0) + 1
    return kinds


def _rejected(done, events):
    """Return player -> reason -> count refused: the done event's, else the rejected events'."""
    if done is not None and isinstance(done.get('rejected'), dict):
        return done['rejected']
    rejected = {}
    for e in events:
        if e.get('event') == 'rejected':
            rejected.setdefault(e.get('player'), {})[e.get('reason')] = e.get('count')
    return rejected


def _message_notes(rec, dup, notes):
    """Note duplicated stages, messages that do not decode and messages the checks refuse."""
    for topic in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC):
        again = dup.get(topic, ())
        if again:
            notes.append(f'{topic} holds more than one message for {len(again)} stage(s) (t = '
                         f'{_shown(again)}); the '
                         'plant sends one: something else published on this run\'s topics (keep '
                         'runs on their '
                         'own domain, or authenticate the run)')
    for topic, count in sorted(rec.malformed.items()):
        notes.append(f'{topic}: {count} message(s) that do not decode as a JointState were '
                     'skipped (published '
                     'raw by something else on the domain)')
    for topic, by in sorted(rec.refused.items()):
        notes.append(f'{topic}: recorded messages that fail the protocol checks were skipped ('
                     + ', '.join(f'{r} {n}' for r, n in sorted(by.items())) + ')')

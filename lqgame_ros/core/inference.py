"""
Horizons read back from play: which ``T`` explains a player's controls best.

A player with horizon ``T`` plays ``u^i_t = K^i_1(T) x_t + L^i_1(T; t)``
(its finite-horizon strategy, on its own model), whatever the others play
and whatever noise moves the state, so its recorded controls and the
recorded states single out ``T``: for every candidate ``T = 1..max`` (one
backward recursion of the model serves them all) and ``inf`` (the limiting
FNE gain), the deviation is ``max_t |u^i_t - K^i_1(T) x_t - L^i_1(T; t)|``;
the horizon with the smallest is the inferred one.
"""

import math
from dataclasses import dataclass

import numpy as np

from .errors import GameError, SolverError

__all__ = ['HorizonFit', 'fit_horizons']


@dataclass(frozen=True, eq=False)
class HorizonFit:
    """
    How well each candidate horizon explains one player's controls.

    Attributes
    ----------
    player : str
    horizons : tuple
        The candidates: ``1..max`` and ``inf`` if the limit exists.
    deviation : ndarray
        ``max_t |u^i_t - strategy(T)|_inf`` per candidate.
    inferred : int or float
        The candidate with the smallest deviation.
    inferred_deviation : float
    next_horizon : int or float or None
        The second best candidate.
    next_deviation : float or None
    scale : float
        ``max_t |u^i_t|_inf`` of the recorded controls.
    note : str
        Why ``inf`` is not a candidate, if it is not.

    """

    player: str
    horizons: tuple
    deviation: np.ndarray
    inferred: float
    inferred_deviation: float
    next_horizon: object
    next_deviation: object
    scale: float
    note: str = ''


def _finite_predictions(model, i, ts, x, max_horizon):
    """Return ``pred`` (max_horizon, k, m_i): player i's controls at every T = 1..max."""
    from .closedloop import OffsetMap
    from .riccati import affine_maps, backward_steps
    from .strategy import own_offset_maps, sweep_gains
    sl = model.slices[i]
    hs = np.arange(1, max_horizon + 1)
    if model.constant_reference:
        K, L = sweep_gains(model, hs, None)
        return np.einsum('Tmn,kn->Tkm', K[:, sl], x) + L[:, None, sl]
    pred = np.empty((max_horizon, len(ts), sl.stop - sl.start))
    maps = []
    for k, st in enumerate(backward_steps(model, max_horizon, references=False), start=1):
        maps.append(affine_maps(model, st))
        om = OffsetMap(model, own_offset_maps(maps, k, sl))
        offsets = np.array([om(int(t)) for t in ts])
        pred[k - 1] = x @ st.K[sl].T + offsets
    return pred


def _limit_prediction(model, i, ts, x):
    from .strategy import FiniteHorizonStrategy
    hz = [1] * model.N
    hz[i] = math.inf
    pl = FiniteHorizonStrategy(model, hz).player(i)
    return np.array([pl.control(xt, int(t)) for xt, t in zip(x, ts)]).reshape(len(ts), -1)


def fit_horizons(model, player, ts, x, u, max_horizon=200, with_inf=True):
    """
    Find the horizon whose finite-horizon strategy best explains a player's controls.

    Parameters
    ----------
    model : Game
        The model the player plans with (the game, or its declared belief).
    player : str or int
        The player, by name or index.
    ts : array_like of int, shape (k,)
        Stages of the samples.
    x : array_like, shape (k, n)
        The state at each of those stages.
    u : array_like, shape (k, m_i)
        The player's recorded control at each of them.
    max_horizon : int
        Candidates ``1..max_horizon``.
    with_inf : bool
        Also the limiting FNE gain (when the limit exists).

    Returns
    -------
    HorizonFit

    Raises
    ------
    GameError
        ``max_horizon`` below 1, or no samples.

    """
    i = model.index(player)
    if isinstance(max_horizon, bool) or not isinstance(max_horizon, (int, np.integer)) \
            or max_horizon < 1:
        raise GameError('max_horizon', f'must be a positive integer, got {max_horizon!r}',
                        'e.g. 200')
    ts = np.asarray(ts, dtype=int)
    x = np.asarray(x, dtype=float).reshape(len(ts), model.n)
    u = np.asarray(u, dtype=float).reshape(len(ts), -1)
    if not len(ts):
        raise GameError('stages', 'no stage with a state and the player\'s control',
                        'a recording with the plant\'s states is needed')
    pred = _finite_predictions(model, i, ts, x, int(max_horizon))
    dev = list(np.abs(pred - u[None]).max(axis=(1, 2)))
    horizons = list(range(1, int(max_horizon) + 1))
    note = ''
    if with_inf:
        try:
            dev.append(float(np.abs(_limit_prediction(model, i, ts, x) - u).max()))
            horizons.append(math.inf)
        except (GameError, SolverError) as err:
            note = f'inf is no candidate: {err}'
    dev = np.array(dev)
    order = np.argsort(dev, kind='stable')
    best = int(order[0])
    second = int(order[1]) if len(order) > 1 else None
    return HorizonFit(player=model.names[i], horizons=tuple(horizons), deviation=dev,
                      inferred=horizons[best], inferred_deviation=float(dev[best]),
                      next_horizon=None if second is None else horizons[second],
                      next_deviation=None if second is None else float(dev[second]),
                      scale=float(np.abs(u).max(initial=0.0)), note=note)

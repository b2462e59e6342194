"""
Process noise: ``x[t+1] = A x[t] + sum_i B^i u^i[t] + w[t]``, ``w[t] ~ N(0, Sigma)`` i.i.d.

* :func:`parse_noise` reads the noise spec (a standard deviation, one per
  state, or a covariance) into a :class:`Noise`; :func:`parse_seed` a seed.
* :class:`Disturbance` is the seeded sequence ``w_1, w_2, ...``: ``w_t`` is a
  function of the seed and ``t`` alone (the same seed gives the same run,
  whatever order the stages are asked in).
* :func:`expected_costs` is the closed-form expected discounted cost over
  stages ``1..S`` under the finite-horizon profile (certainty equivalence:
  the players' strategies do not change with the noise).
* :func:`simulate_noisy` plays the profile with given disturbances, for one
  run or a batch of runs at once.
"""

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from .errors import GameError
from .fields import parse_array, parse_symmetric
from .closedloop import simulate

__all__ = ['Noise', 'parse_noise', 'parse_seed', 'Disturbance', 'ExpectedCost', 'expected_costs',
           'NoisyRun', 'simulate_noisy', 'BLOCK']

# w_t are drawn in blocks of BLOCK stages, block b (stages b*BLOCK+1 .. (b+1)*BLOCK) from its own
# PCG64 stream seeded by SeedSequence(seed, spawn_key=(b,)).
BLOCK = 256

FORMS = ('a standard deviation (e.g. 0.1), one per state (a list of n numbers), or an n x n '
         'covariance '
         '(nested, or flat row-major with n*n numbers)')


@dataclass(frozen=True, eq=False)
class Noise:
    """
    The law ``N(0, cov)`` of the process noise.

    Attributes
    ----------
    cov : ndarray, shape (n, n)
        ``Sigma``, symmetric positive semidefinite.
    factor : ndarray, shape (n, n)
        ``cov = factor @ factor.T`` (from the eigendecomposition, so a
        singular covariance is fine); ``w = factor @ z`` with ``z ~ N(0, I)``.

    """

    cov: np.ndarray
    factor: np.ndarray

    @property
    def n(self):
        return self.cov.shape[0]

    @property
    def is_zero(self):
        return not np.any(self.cov)


def _from_cov(cov):
    w, V = np.linalg.eigh(cov)
    return Noise(cov=cov, factor=V * np.sqrt(np.clip(w, 0.0, None)))


def parse_noise(value, n, where='noise'):
    """
    Read a noise spec into a :class:`Noise` for a game with ``n`` states.

    Parameters
    ----------
    value : None, number, str, sequence or nested sequence
        ``None`` or ``0``: no noise. A number ``s >= 0``: standard deviation
        of every state (``Sigma = s^2 I``). A list of ``n`` numbers ``>= 0``:
        one standard deviation per state (``Sigma = diag(s^2)``). An ``n x n``
        nested list, or a flat list of ``n*n`` numbers (row-major, as a ROS
        double-array parameter holds it): the covariance ``Sigma`` itself,
        symmetric positive semidefinite. A string holds one of these as comma
        separated numbers (``'0.1'``, ``'0.1,0,0.2'``), as a command line gives it.
    n : int
        Number of states.
    where : str
        Field name for errors.

    Returns
    -------
    Noise

    Raises
    ------
    GameError
        Naming ``where``: not numbers, negative standard deviations, a
        length that fits no form, an asymmetric or indefinite covariance.

    """
    if value is None:
        return _from_cov(np.zeros((n, n)))
    if isinstance(value, str):
        text = value.strip()
        try:
            value = [float(v) for v in text.split(',')] if text else None
        except ValueError:
            raise GameError(where, f'expected comma-separated numbers, got {text!r}',
                            f'give {FORMS}') from None
        if value is None:
            raise GameError(where, 'is empty', f'give {FORMS}')
        if len(value) == 1:
            value = value[0]
    if isinstance(value, dict) or isinstance(value, bool):
        raise GameError(where, f'expected numbers, got {type(value).__name__}', f'give {FORMS}')
    arr = parse_array(value, where)
    if arr.ndim == 0 or (arr.ndim == 1 and arr.size == n):
        std = np.broadcast_to(arr, (n,)) if arr.ndim else np.full(n, float(arr))
        if np.any(std < 0):
            k = int(np.argmax(std < 0))
            at = '' if arr.ndim == 0 else f' at [{k}]'
            raise GameError(where, f'a standard deviation must be >= 0, got {std[k]:g}{at}',
                            'write its absolute value (the noise is symmetric)')
        return _from_cov(np.diag(std * std))
    if arr.ndim == 1 and arr.size == n * n:
        arr = arr.reshape(n, n)
    if arr.ndim == 2:
        cov = parse_symmetric(arr, where, n, 'psd',
                              sizes=f'a covariance is n x n with n = {n} states',
                              hint='a covariance needs every eigenvalue >= 0')
        return _from_cov(cov)
    raise GameError(where, f'{arr.size} numbers fit none of its forms for n = {n} states',
                    f'give {FORMS}')


def parse_seed(value, where='seed'):
    """Return a seed: an integer ``>= 0`` (or its decimal string)."""
    hint = 'e.g. 0 or 42 (an integer >= 0; equal seeds give equal runs)'
    if isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            raise GameError(where, f'must be an integer >= 0, got {value!r}', hint) from None
    if isinstance(value, bool) or not isinstance(value, (Integral, Real)):
        raise GameError(where, f'must be an integer >= 0, got {value!r}', hint)
    if isinstance(value, Real) and not isinstance(value, Integral):
        if not math.isfinite(value) or not float(value).is_integer():
            raise GameError(where, f'must be an integer >= 0, got {value!r}', hint)
        value = int(value)
    if value < 0:
        raise GameError(where, f'must be an integer >= 0, got {value}', hint)
    return int(value)


class Disturbance:
    """
    The seeded disturbance sequence ``w_1, w_2, ...`` of one run.

    Parameters
    ----------
    game : Game
        For the state size ``n``.
    noise : Noise or noise spec
        Anything :func:`parse_noise` reads.
    seed : int
        ``>= 0``; equal seeds give equal sequences.

    Notes
    -----
    ``w_t`` depends only on ``(seed, t)``: stage ``t`` lies in block
    ``b = (t-1) // BLOCK``, whose standard normals come from a PCG64 stream
    seeded by ``SeedSequence(seed, spawn_key=(b,))``. A plant calls
    :meth:`sample` once per stage (amortised O(n^2): the last block is
    cached); tests take many stages at once with :meth:`samples`.

    Examples
    --------
    >>> d = Disturbance(game, 0.1, seed=7)        # doctest: +SKIP
    >>> x_next = game.A @ x + game.B @ u + d.sample(t)   # doctest: +SKIP

    """

    def __init__(self, game, noise, seed=0):
        self.noise = noise if isinstance(noise, Noise) else parse_noise(noise, game.n)
        if self.noise.n != game.n:
            raise GameError('noise', f'is for {self.noise.n} states, the game has {game.n}',
                            'parse it with the game\'s n')
        self.seed = parse_seed(seed)
        self._block = (None, None)

    def _draw(self, b):
        if self._block[0] != b:
            ss = np.random.SeedSequence(self.seed, spawn_key=(b,))
            z = np.random.Generator(np.random.PCG64(ss)).standard_normal((BLOCK, self.noise.n))
            self._block = (b, z @ self.noise.factor.T)
        return self._block[1]

    def sample(self, t):
        """``w_t`` for stage ``t >= 1``, shape (n,)."""
        t = int(t)
        if t < 1:
            raise GameError('stage', f'must be >= 1, got {t}', 'stages count from 1')
        b, k = divmod(t - 1, BLOCK)
        return self._draw(b)[k].copy()

    def samples(self, stages, first=1):
        """``w_first, ..., w_{first+stages-1}``, shape (stages, n)."""
        out = np.empty((int(stages), self.noise.n))
        t, row = int(first), 0
        while row < stages:
            b, k = divmod(t - 1, BLOCK)
            take = min(BLOCK - k, stages - row)
            out[row:row + take] = self._draw(b)[k:k + take]
            row += take
            t += take
        return out


@dataclass(frozen=True, eq=False)
class ExpectedCost:
    """
    Expected discounted cost over stages ``1..S`` under process noise, per player.

    Attributes
    ----------
    stages : int
        ``S``.
    deterministic : ndarray, shape (N,)
        The cost of the noise-free run over the same stages.
    noise : ndarray, shape (N,)
        The noise term ``1/2 sum_{k=1}^{S-1} delta_i^k tr(Pi^i_{S-k} Sigma)``.
    expected : ndarray, shape (N,)
        ``deterministic + noise``.

    """

    stages: int
    deterministic: np.ndarray
    noise: np.ndarray
    expected: np.ndarray


def _closed_loop_weights(game, K):
    """Return ``F = A + B K`` and the stage weights ``W^i = G'Q^iG + K'R^iK`` (G = C + D K)."""
    F = game.A + game.B @ K
    G = game.C + game.D @ K
    W = np.swapaxes(G, 0, 1)[None] @ game.Q @ G[None] + K.T[None] @ game.Rblk @ K[None]
    return F, 0.5 * (W + np.swapaxes(W, 1, 2))


def expected_costs(game, strategy, stages, noise, x0=None):
    """
    Closed-form expected discounted cost of every player over stages ``1..S`` with process noise.

    With ``u_t = K x_t + o_t`` (the profile's stacked gain ``K`` is constant,
    only the offsets ``o_t`` follow the references), the state is the
    noise-free state plus ``e_t``, ``e_1 = 0``, ``e_{t+1} = F e_t + w_t``,
    ``F = A + B K``; the stage cost's cross terms in ``e_t`` have mean zero,
    so::

        E J^i_S = J^i_S(noise-free) + 1/2 sum_{k=1}^{S-1} delta_i^k tr(Pi^i_{S-k} Sigma)
        Pi^i_1 = W^i,  Pi^i_j = W^i + delta_i F' Pi^i_{j-1} F,  W^i = G'Q^iG + K'R^iK,  G = C + D K

    (``Pi^i_j`` is player i's closed-loop value matrix over ``j`` stages:
    ``w_k`` enters at stage ``k+1`` and is paid for ``S-k`` stages.) Exact
    for constant and time-varying references.

    Parameters
    ----------
    game : Game
        The validated game.
    strategy : FiniteHorizonStrategy
        The profile played (its ``K`` is constant).
    stages : int
        ``S >= 1``.
    noise : Noise or noise spec
        The process noise (:func:`parse_noise` reads a spec).
    x0 : array_like, optional
        The initial state (default: the game's x0).

    Returns
    -------
    ExpectedCost

    """
    S = _stages(stages)
    noise = noise if isinstance(noise, Noise) else parse_noise(noise, game.n)
    det = simulate(game, strategy, S, x0).cost
    F, W = _closed_loop_weights(game, np.asarray(strategy.K, dtype=float))
    extra = np.zeros(game.N)
    if not noise.is_zero and S > 1:
        dlt = game.delta
        Pi = W.copy()                                    # Pi_j, j = 1 .. S-1
        terms = np.empty((S - 1, game.N))                # terms[j-1] = tr(Pi_j Sigma)
        for j in range(1, S):
            if j > 1:
                Pi = W + dlt[:, None, None] * (F.T[None] @ Pi @ F[None])
                Pi = 0.5 * (Pi + np.swapaxes(Pi, 1, 2))
            terms[j - 1] = np.einsum('ijk,kj->i', Pi, noise.cov)
        k = np.arange(1, S)                              # w_k, paid with Pi_{S-k}
        extra = 0.5 * np.einsum('ki,ki->i', dlt[None, :] ** k[:, None], terms[S - 1 - k])
    return ExpectedCost(stages=S, deterministic=det, noise=extra, expected=det + extra)


def _stages(S):
    if isinstance(S, bool) or not isinstance(S, Integral) or S < 1:
        raise GameError('stages', f'must be a positive integer, got {S!r}', 'e.g. 60')
    return int(S)


@dataclass(frozen=True, eq=False)
class NoisyRun:
    """
    Runs with process noise; a leading run axis when a batch was simulated.

    ``x`` (..., S+1, n), ``u`` (..., S, M), ``y`` (..., S, p), ``w`` (..., S, n)
    with ``x[t] = A x[t-1] + B u[t-1] + w[t-1]`` (row ``t-1`` is stage ``t``);
    ``cost`` (..., N) the discounted cost over the ``S`` stages.
    """

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    w: np.ndarray
    cost: np.ndarray


def simulate_noisy(game, strategy, disturbances, x0=None):
    """
    Play ``strategy`` with the process noise ``disturbances``; one run or a batch.

    Parameters
    ----------
    game : Game
        The validated game.
    strategy : FiniteHorizonStrategy
        (any profile with ``K`` and ``offsets(t)``).
    disturbances : array_like, shape (S, n) or (R, S, n)
        ``w_1..w_S`` (e.g. ``Disturbance(game, noise, seed).samples(S)``),
        or R runs of them stacked.
    x0 : array_like, optional
        The initial state (default: the game's x0).

    Returns
    -------
    NoisyRun

    """
    w = np.asarray(disturbances, dtype=float)
    single = w.ndim == 2
    if single:
        w = w[None]
    if w.ndim != 3 or w.shape[2] != game.n:
        raise GameError('disturbances',
                        f'must have shape (S, {game.n}) or (R, S, {game.n}), got {w.shape}',
                        'one row of n numbers per stage')
    R, S, n = w.shape
    x = np.broadcast_to(game.require_x0(x0), (R, n)).copy()
    K = np.asarray(strategy.K, dtype=float)
    X = np.empty((R, S + 1, n))
    U = np.empty((R, S, game.M))
    Y = np.empty((R, S, game.p))
    cost = np.zeros((R, game.N))
    X[:, 0] = x
    disc = np.ones(game.N)
    for t in range(1, S + 1):
        u = x @ K.T + strategy.offsets(t)
        y = x @ game.C.T + u @ game.D.T
        e = y[:, None, :] - game.references(t, 1)[0][None]                    # (R, N, p)
        c = 0.5 * (np.einsum('rip,ipq,riq->ri', e, game.Q, e)
                   + np.einsum('rj,ijk,rk->ri', u, game.Rblk, u))
        cost += disc * c
        disc = disc * game.delta
        U[:, t - 1], Y[:, t - 1] = u, y
        x = x @ game.A.T + u @ game.B.T + w[:, t - 1]
        X[:, t] = x
    run = NoisyRun(x=X, u=U, y=Y, w=w, cost=cost)
    if single:
        run = NoisyRun(x=X[0], u=U[0], y=Y[0], w=w[0], cost=cost[0])
    return run

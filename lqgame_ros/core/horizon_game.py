"""
The horizon-selection game: each player picks its horizon to lower its own cost.

A normal-form game whose actions are horizons ``T^i`` (a range, and ``inf``
for the limiting FNE gain) and whose payoffs are the exact closed-loop costs
``J~^i(T^1, ..., T^N)`` of the finite-horizon profile on the
infinite-horizon game, plus ``c_i T^i`` when a price per stage of look-ahead
is given. Every profile comes from ONE backward recursion (player i's rows
at ``T`` are row block i of ``K_1(T)``, the same for every profile) and one
batched closed-loop evaluation (numpy's stacked solves of the discounted
Lyapunov equations of all profiles and players at once).

A deviation counts only when it lowers the payoff by more than ``rtol``
relative to it (``RTOL``): payoffs of long horizons agree to rounding, and
a tie is no reason to move. With that rule a profile is a pure Nash
equilibrium when every player's horizon is among its best responses, and
best-response dynamics move a player only off a horizon that is not.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .closedloop import stationary_costs_many
from .errors import GameError

__all__ = ['HorizonGame', 'horizon_game', 'profile_costs', 'RTOL']

# a deviation must lower the payoff by more than this, relative to the payoff
RTOL = 1e-12
# profiles evaluated per batched solve (bounds the memory of the stacked Lyapunov systems)
_CHUNK = 1024
# best-response dynamics stop after this many rounds without an end or a cycle
_MAX_ROUNDS = 1000


def _first_stage_gains(game, actions):
    """
    Return ``K`` (a, M, n) and offsets ``Off`` (a, ts, M) of stage 1..ts for every action.

    One recursion to the largest finite action; ``inf`` is the limiting FNE.
    ``ts`` is the stage the references settle on: from it on the offsets of
    every profile are constant.
    """
    from .limit import limit_offset_map, limit_fne
    from .riccati import affine_maps, backward_steps
    from .strategy import own_offset_maps, sweep_gains
    from .closedloop import OffsetMap

    ts = game.reference_settles_at
    finite = np.array([T for T in actions if T != math.inf], dtype=int)
    a, M, n = len(actions), game.M, game.n
    K = np.empty((a, M, n))
    Off = np.empty((a, ts, M))
    rows = slice(0, M)
    if finite.size and game.constant_reference:
        Kf, Lf = sweep_gains(game, finite, None)
        K[: finite.size], Off[: finite.size] = Kf, Lf[:, None, :]
    elif finite.size:
        maps, j = [], 0
        for k, st in enumerate(backward_steps(game, int(finite[-1]), references=False), start=1):
            maps.append(affine_maps(game, st))
            if k == finite[j]:
                om = OffsetMap(game, own_offset_maps(maps, k, rows))
                K[j] = st.K
                Off[j] = [om(t) for t in range(1, ts + 1)]
                j += 1
    if a > finite.size:
        lim = limit_fne(game).require()
        K[-1] = lim.K
        if game.constant_reference:
            Off[-1] = lim.L
        else:
            om = OffsetMap(game, limit_offset_map(game, lim, rows))
            Off[-1] = [om(t) for t in range(1, ts + 1)]
    return K, Off


def profile_costs(game, K, Off, x):
    """
    Return the exact infinite-horizon costs of many profiles at once, shape (k, N).

    Parameters
    ----------
    game : Game
        The game played.
    K : ndarray, shape (k, M, n)
        Stacked gains of each profile.
    Off : ndarray, shape (k, ts, M)
        Offsets of stages ``1..ts``; constant from stage ``ts`` on.
    x : ndarray, shape (n,)
        Initial state.

    Returns
    -------
    ndarray, shape (k, N)
        The stages before ``ts`` summed (batched), the rest by the discounted
        Lyapunov closed form (``inf`` where a player's cost diverges).

    """
    k, ts = K.shape[0], Off.shape[1]
    xs = np.broadcast_to(np.asarray(x, dtype=float), (k, game.n)).copy()
    head = np.zeros((k, game.N))
    disc = np.ones(game.N)
    for t in range(1, ts):
        u = np.einsum('kmn,kn->km', K, xs) + Off[:, t - 1]
        e = (xs @ game.C.T + u @ game.D.T)[:, None, :] - game.references(t, 1)  # (k, N, p)
        head += (
            disc
            * 0.5
            * (
                np.einsum('kip,ipq,kiq->ki', e, game.Q, e)
                + np.einsum('kj,ijl,kl->ki', u, game.Rblk, u)
            )
        )
        disc = disc * game.delta
        xs = xs @ game.A.T + u @ game.B.T
    out = np.empty((k, game.N))
    for lo in range(0, k, _CHUNK):
        hi = min(k, lo + _CHUNK)
        out[lo:hi] = stationary_costs_many(game, K[lo:hi], Off[lo:hi, ts - 1], xs[lo:hi], ts)
    return head + disc * out


@dataclass(frozen=True, eq=False)
class HorizonGame:
    """
    The horizon-selection game and what it says (:func:`horizon_game`).

    Attributes
    ----------
    actions : tuple
        The horizons every player may pick (ints, then ``inf`` if included).
    names : tuple of str
    cost : ndarray, shape (a, ..., a, N)
        ``J~^i`` at every profile (axis i: player i's action index).
    payoff : ndarray, shape (a, ..., a, N)
        ``cost`` plus ``c_i T^i``.
    compute_cost : ndarray, shape (N,)
        ``c_i`` per player.
    equilibria : list of tuple
        Every pure Nash equilibrium, as action-index tuples.
    best_response : list of ndarray
        ``best_response[i]``: player i's best-response action index for each
        profile of the others (axis i of length 1).
    dynamics : list of tuple
        The profiles of best-response dynamics from the start, in order.
    dynamics_end : str
        ``'equilibrium'`` or ``'cycle'`` (``cycle`` then holds the repeating profiles).
    cycle : list of tuple
    social_optimum : tuple
        The profile with the lowest total payoff.

    """

    actions: tuple
    names: tuple
    cost: np.ndarray
    payoff: np.ndarray
    compute_cost: np.ndarray
    equilibria: list
    best_response: list
    dynamics: list
    dynamics_end: str
    cycle: list
    social_optimum: tuple

    def horizons(self, profile):
        """Return the horizons of an action-index profile, game order."""
        return tuple(self.actions[a] for a in profile)


def _payoffs(cost, actions, c):
    """Return ``cost`` plus ``c_i T^i`` (none on a player with ``c_i = 0``, even at ``inf``)."""
    N = cost.shape[-1]
    out = cost.copy()
    T = np.array(actions, dtype=float)
    for i in range(N):
        if c[i]:
            shape = [1] * N
            shape[i] = len(actions)
            out[..., i] += (c[i] * T).reshape(shape)
    return out


def _best_sets(payoff, rtol):
    """Return per player the mask of best responses (within ``rtol``) and the least of them."""
    N = payoff.shape[-1]
    masks, first = [], []
    for i in range(N):
        p = payoff[..., i]
        low = np.min(p, axis=i, keepdims=True)
        with np.errstate(invalid='ignore'):
            mask = p <= low + rtol * np.abs(low)
        mask |= np.isinf(low) & np.isinf(p)  # every action diverges: none is better
        masks.append(mask)
        first.append(np.argmax(mask, axis=i))  # the shortest best-response horizon
    return masks, first


def _dynamics(masks, first, start):
    """Return best-response dynamics from ``start``: players in turn leave non-best horizons."""
    prof = tuple(start)
    path, seen = [prof], {prof: 0}
    N = len(start)
    for _ in range(_MAX_ROUNDS):
        moved = False
        for i in range(N):
            if masks[i][prof]:
                continue
            new = list(prof)
            new[i] = int(first[i][prof[:i] + prof[i + 1:]])
            prof = tuple(new)
            moved = True
            if prof in seen:
                path.append(prof)
                return path, 'cycle', path[seen[prof]:-1]
            seen[prof] = len(path)
            path.append(prof)
        if not moved:
            return path, 'equilibrium', []
    return path, 'cycle', []


def horizon_game(
    game, horizons, with_inf=False, compute_cost=None, start=None, x0=None, rtol=RTOL
):
    """
    Build and solve the horizon-selection game.

    Parameters
    ----------
    game : Game
        The game.
    horizons : iterable of int
        The finite horizons every player may pick.
    with_inf : bool
        Also ``inf`` (the limiting FNE gain) as an action.
    compute_cost : mapping or sequence, optional
        ``c_i`` per player (name -> price per stage of look-ahead); default 0.
    start : sequence or mapping, optional
        Start of the best-response dynamics (horizons in the range); default
        the game file's horizons, each moved to the nearest action.
    x0 : array_like, optional
        Initial state (default the game's).
    rtol : float
        A deviation counts when it lowers the payoff by more than this, relative.

    Returns
    -------
    HorizonGame

    Raises
    ------
    GameError
        An empty or non-positive range, a negative price, a start outside it.

    """
    hs = sorted({int(T) for T in horizons})
    if not hs or hs[0] < 1:
        raise GameError('horizons', 'must be positive integers', 'e.g. 1:30')
    actions = tuple(hs) + ((math.inf,) if with_inf else ())
    x = game.require_x0(x0)
    c = _prices(game, compute_cost)
    K, Off = _first_stage_gains(game, actions)
    N, a = game.N, len(actions)
    grid = np.array(list(itertools.product(range(a), repeat=N)), dtype=int)  # (a^N, N)
    Kp = np.empty((grid.shape[0], game.M, game.n))
    Offp = np.empty((grid.shape[0], Off.shape[1], game.M))
    for i, sl in enumerate(game.slices):
        Kp[:, sl] = K[grid[:, i]][:, sl]
        Offp[:, :, sl] = Off[grid[:, i]][:, :, sl]
    cost = profile_costs(game, Kp, Offp, x).reshape((a,) * N + (N,))
    payoff = _payoffs(cost, actions, c)
    masks, first = _best_sets(payoff, rtol)
    every = np.logical_and.reduce(masks)
    equilibria = [tuple(int(v) for v in p) for p in np.argwhere(every)]
    total = payoff.sum(axis=-1)
    social = tuple(int(v) for v in np.unravel_index(int(np.argmin(total)), total.shape))
    path, end, cycle = _dynamics(masks, first, _start(game, actions, start))
    return HorizonGame(
        actions=actions,
        names=game.names,
        cost=cost,
        payoff=payoff,
        compute_cost=c,
        equilibria=equilibria,
        best_response=first,
        dynamics=path,
        dynamics_end=end,
        cycle=cycle,
        social_optimum=social,
    )


def _prices(game, compute_cost):
    c = np.zeros(game.N)
    if compute_cost is None:
        return c
    items = compute_cost.items() if isinstance(compute_cost, dict) else enumerate(compute_cost)
    for key, value in items:
        i = game.index(key)
        v = float(value)
        if not v >= 0.0 or not math.isfinite(v):
            raise GameError(
                f'compute_cost[{game.names[i]}]',
                f'must be a finite number >= 0, got {value!r}',
                'a price per stage of look-ahead, e.g. 0.01',
            )
        c[i] = v
    return c


def _start(game, actions, start):
    """Return the start profile as action indices (default: the game's horizons, nearest)."""
    if start is None:
        want = game.horizons
    elif isinstance(start, dict):
        want = game.with_horizons(start).horizons
    else:
        want = tuple(start)
    out = []
    for i, T in enumerate(want):
        if start is not None and T not in actions:
            raise GameError(
                f'start[{game.names[i]}]',
                f'horizon {T} is not an action of the game',
                'start inside the range (or add --with-inf for inf)',
            )
        if T in actions:
            out.append(actions.index(T))
        else:
            fin = [k for k, A in enumerate(actions) if A != math.inf]
            out.append(min(fin, key=lambda k: abs(actions[k] - T)) if T != math.inf else fin[-1])
    return tuple(out)

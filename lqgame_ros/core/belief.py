"""
Private models: each player plans with its own model of the game (its belief).

Player i computes its finite-horizon strategy ``u^i_t = K^i_1(T^i) x_t +
L^i_1(T^i; t)`` from its own model (a game with the same players, names and
dimensions, its own ``A``, ``B^j``, ``C``, ``D^j``, ``Q^j``, ``R^{jk}``,
references or discounts); the plant plays the true game. The profile played
is therefore mixed: each player's rows come from a different recursion.

:func:`mismatch` evaluates it on the true game exactly: the closed-loop cost
of the mixed profile (the discounted Lyapunov closed form of
:func:`~lqgame_ros.core.closedloop.closed_loop_costs`, or the sum over ``S``
stages), the cost of the same horizons with every player on the true model
(the matched cost), their difference (the price of the mismatch) and each
player's best-response gap against the mixed profile
(:func:`~lqgame_ros.core.gap.nash_gap` on that profile).
"""

import math
from dataclasses import dataclass

import numpy as np

from .closedloop import closed_loop_costs, simulate
from .errors import GameError

__all__ = ['MixedProfile', 'Mismatch', 'check_belief', 'mismatch', 'models_of', 'scaled_model']


def check_belief(game, belief, player):
    """
    Refuse a belief that is not a model of ``game``'s shape.

    Parameters
    ----------
    game : Game
        The true game.
    belief : Game
        The model ``player`` plans with.
    player : str
        Whose belief it is (names the field in the error).

    Raises
    ------
    GameError
        Field ``belief[<player>].<what>``: another number of players, other
        names or order, or another size of ``A``, ``C``, ``B^j`` or ``D^j``.

    """
    where = f'belief[{player}]'
    if belief.names != game.names:
        raise GameError(
            f'{where}.players',
            f'names {", ".join(belief.names)}, but the game has ' f'{", ".join(game.names)}',
            'a belief has the same players, names and order as the game',
        )
    checks = [('A', belief.A.shape, game.A.shape), ('C', belief.C.shape, game.C.shape)]
    for k, (pb, pg) in enumerate(zip(belief.players, game.players)):
        checks += [
            (f'players[{k}].B', pb.B.shape, pg.B.shape),
            (f'players[{k}].D', pb.D.shape, pg.D.shape),
        ]
    for what, got, want in checks:
        if got != want:
            raise GameError(
                f'{where}.{what}',
                f'is {got[0]}x{got[1]} but the game\'s is {want[0]}x{want[1]}',
                'a belief has the dimensions of the game (only the numbers may differ)',
            )


def models_of(game, beliefs):
    """
    Return each player's model, game order: its belief, else ``game``.

    Parameters
    ----------
    game : Game
        The true game.
    beliefs : mapping or None
        Player name (or index) -> its model (a :class:`Game`); checked by
        :func:`check_belief`.

    Returns
    -------
    tuple of Game

    """
    models = [game] * game.N
    for key, model in dict(beliefs or {}).items():
        i = game.index(key)
        check_belief(game, model, game.names[i])
        models[i] = model
    return tuple(models)


class MixedProfile:
    """
    The profile in which each player's rows come from its own model.

    Player i's rows are those of
    :class:`~lqgame_ros.core.strategy.FiniteHorizonStrategy` built on its
    model at the horizons ``horizons`` (player i reads step ``T^i`` of its
    model's recursion; its offsets follow its model's references). It has
    the profile interface (``K``, ``offsets(t)``, ``controls(x, t)``,
    ``settles_at``, ``horizons``, ``players``), so the closed-loop costs,
    simulation and the Nash gap of the true game take it as it is.

    Parameters
    ----------
    game : Game
        The true game.
    models : sequence of Game
        One model per player (:func:`models_of`).
    horizons : sequence or mapping, optional
        ``T^i`` per player; default the game's.

    """

    def __init__(self, game, models, horizons=None):
        from .strategy import FiniteHorizonStrategy

        if horizons is None:
            horizons = game.horizons
        profiles = {}
        for model in models:
            if id(model) not in profiles:
                profiles[id(model)] = FiniteHorizonStrategy(model, horizons)
        self.models = tuple(models)
        self.limit = None        # the limits of the models are theirs, not the game's
        self.strategies = tuple(profiles[id(m)] for m in models)
        self.horizons = self.strategies[0].horizons
        K = np.empty((game.M, game.n))
        for i, s in enumerate(self.strategies):
            K[game.slices[i]] = s.K[game.slices[i]]
        self.game, self.K = game, K
        self.players = tuple(s.players[i] for i, s in enumerate(self.strategies))
        self.settles_at = max(s.settles_at for s in self.strategies)
        self._constant = all(s.settles_at == 1 for s in self.strategies)
        self._L = self._stack(1) if self._constant else None

    def _stack(self, t):
        return np.concatenate([ps.offset(t) for ps in self.players])

    def offsets(self, t):
        """Stacked applied offsets at stage ``t``, shape (M,)."""
        return self._L if self._constant else self._stack(t)

    def controls(self, x, t):
        """Stacked controls ``u_t`` of every player at state ``x``, stage ``t``."""
        return self.K @ x + self.offsets(t)

    def player(self, player):
        """Return the :class:`~lqgame_ros.core.strategy.PlayerStrategy` one player applies."""
        return self.players[self.game.index(player)]


@dataclass(frozen=True, eq=False)
class Mismatch:
    """
    What a profile of private models costs on the true game (:func:`mismatch`).

    Attributes
    ----------
    horizons : tuple
        ``T^i`` per player, game order.
    stages : int or None
        ``S`` for costs over ``S`` stages; ``None``: infinite horizon.
    cost : ndarray, shape (N,)
        Closed-loop cost of the mixed profile on the true game.
    matched_cost : ndarray, shape (N,)
        The same horizons with every player on the true model.
    mismatch_cost : ndarray, shape (N,)
        ``cost - matched_cost``: the price of the mismatch.
    gap : ndarray, shape (N,) or None
        Each player's best-response gain against the mixed profile (infinite
        horizon); ``None`` when not asked for.
    nash_gap : NashGap or None
    profile : MixedProfile
    believers : tuple of str
        The players planning with a model other than the game.

    """

    horizons: tuple
    stages: object
    cost: np.ndarray
    matched_cost: np.ndarray
    mismatch_cost: np.ndarray
    gap: object
    nash_gap: object
    profile: MixedProfile
    believers: tuple


def mismatch(game, beliefs, horizons=None, x0=None, stages=None, gap=True):
    """
    Evaluate the profile in which players plan with their own models, on the true game.

    Parameters
    ----------
    game : Game
        The true game (what the plant plays).
    beliefs : mapping
        Player name -> its model (a :class:`Game` of the same shape). Players
        left out plan with ``game``.
    horizons : sequence or mapping, optional
        ``T^i`` per player; default the game's.
    x0 : array_like, optional
        Initial state (default the game's).
    stages : int, optional
        Costs over ``S`` stages (the exact sum); default the infinite-horizon
        closed form.
    gap : bool
        Also each player's best-response gap against the mixed profile.

    Returns
    -------
    Mismatch

    Raises
    ------
    GameError
        A belief of another shape (field ``belief[<player>]...``), or a gap
        that is undefined (see :func:`~lqgame_ros.core.gap.nash_gap`).
    SolverError
        A best response the DARE cannot deliver.

    """
    from .strategy import FiniteHorizonStrategy

    x = game.require_x0(x0)
    models = models_of(game, beliefs)
    if horizons is not None and isinstance(horizons, dict):
        horizons = game.with_horizons(horizons).horizons
    mixed = MixedProfile(game, models, horizons)
    matched = FiniteHorizonStrategy(game, mixed.horizons)
    if stages is None:
        cost = closed_loop_costs(game, mixed, x)
        matched_cost = closed_loop_costs(game, matched, x)
    else:
        if isinstance(stages, bool) or not isinstance(stages, (int, np.integer)) or stages < 1:
            raise GameError('stages', f'must be a positive integer, got {stages!r}', 'e.g. 60')
        cost = simulate(game, mixed, int(stages), x).cost
        matched_cost = simulate(game, matched, int(stages), x).cost
    ng = None
    if gap:
        from .gap import nash_gap

        inf_cost = cost if stages is None else closed_loop_costs(game, mixed, x)
        ng = nash_gap(game, x0=x, strategy=mixed, cost=inf_cost)
    with np.errstate(invalid='ignore'):
        diff = np.where(
            np.isfinite(cost) | np.isfinite(matched_cost), cost - matched_cost, math.nan
        )
    believers = tuple(game.names[i] for i, m in enumerate(models) if m is not game)
    return Mismatch(
        horizons=tuple(mixed.horizons),
        stages=stages,
        cost=cost,
        matched_cost=matched_cost,
        mismatch_cost=diff,
        gap=None if ng is None else ng.gap,
        nash_gap=ng,
        profile=mixed,
        believers=believers,
    )


SCALABLE = ('A', 'B', 'Q')


def scaled_model(game, what, factor):
    """
    Return ``game`` with one parameter scaled: a model a player may believe.

    Parameters
    ----------
    game : Game
        The true game.
    what : str
        ``'A'``, ``'B.<player>'`` (that player's ``B^j``) or ``'Q.<player>'``.
    factor : float
        The scale.

    Returns
    -------
    Game

    Raises
    ------
    GameError
        Field ``scale`` for another parameter or an unknown player.

    """
    from dataclasses import replace
    kind, _, name = what.partition('.')
    if kind not in SCALABLE or (kind == 'A') != (name == ''):
        raise GameError('scale', f'cannot scale {what!r}',
                        "scale 'A', 'B.<player>' or 'Q.<player>', e.g. A or B.p1")
    if kind == 'A':
        return replace(game, A=factor * game.A)
    try:
        i = game.index(name)
    except GameError:
        raise GameError('scale', f'unknown player {name!r} in {what!r}',
                        game.players_hint(name)) from None
    players = list(game.players)
    players[i] = replace(players[i], **{kind: factor * getattr(players[i], kind)})
    return replace(game, players=tuple(players))

"""
Game model and the single input checker.

A :class:`Game` is an immutable, validated description of the N-player LQ
game of the paper (eq. 1-2)::

    x[t+1] = A x[t] + sum_i B^i u^i[t]
    y[t]   = C x[t] + sum_i D^i u^i[t]
    J^i    = 1/2 sum_t [(y-l^i_t)' Q^i (y-l^i_t) + sum_j u^j' R^{ij} u^j] (delta^i)^(t-1)

Everything that enters the core goes through :func:`make_game`, which cleans
arrays, checks shapes, finiteness, symmetry and definiteness with relative
tolerances, and raises :class:`~lqgame_ros.core.errors.GameError` naming the
user-facing field (``players[1].R[p2]``). The checks of single fields
(matrices, vectors, symmetric matrices, horizons) are :mod:`.fields`.
"""

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from numbers import Integral, Real

import numpy as np

from .errors import GameError, choice_hint, did_you_mean
# the field checks, also importable from here (their home until they had a module of their own)
from .fields import (  # noqa: F401
    HORIZON_FORMS, INF, MATRIX_EXAMPLE, ODD_HINT, PD_RTOL, PSD_RTOL, SYM_RTOL, VECTOR_EXAMPLE,
    identity_literal, parse_array, parse_horizon, parse_matrix, parse_sized_vector,
    parse_symmetric, yaml_literal)
from .names import check_name as _name, free_name

__all__ = ['Game', 'Player', 'Reference', 'make_game', 'parse_horizon', 'INF']


@dataclass(frozen=True, eq=False)
class Reference:
    """
    Reference output trajectory ``l^i_1, l^i_2, ...`` of one player.

    ``values`` has shape ``(k, p)``: row ``t-1`` is ``l_t``; stages after ``k``
    hold the last row. ``k == 1`` is a constant reference.
    """

    values: np.ndarray

    @property
    def is_constant(self):
        """Tell whether every stage has the same reference."""
        return bool(np.all(self.values == self.values[0]))

    @property
    def is_zero(self):
        return not np.any(self.values)

    @property
    def settles_at(self):
        """First stage from which the reference no longer changes."""
        v = self.values
        k = len(v)
        while k > 1 and np.array_equal(v[k - 1], v[k - 2]):
            k -= 1
        return k

    def at(self, t):
        """``l_t`` for stage ``t >= 1`` (held at its last value)."""
        return self.values[min(t, len(self.values)) - 1]

    def window(self, t, length):
        """``l_t, ..., l_{t+length-1}`` as an array of shape ``(length, p)``."""
        idx = np.minimum(np.arange(t, t + length), len(self.values)) - 1
        return self.values[idx]


@dataclass(frozen=True, eq=False)
class Player:
    """
    One player's data; ``R`` holds ``R^{ij}`` for every player ``j`` in game order.

    By name: :meth:`Game.R` (``game.R('p1', 'p2')`` is ``R^{12}``).
    """

    name: str
    B: np.ndarray
    D: np.ndarray
    Q: np.ndarray
    R: tuple
    discount: float
    reference: Reference
    horizon: float  # int >= 1, or INF for the limiting FNE gain

    @property
    def m(self):
        return self.B.shape[1]


@dataclass(frozen=True, eq=False)
class Game:
    """A validated N-player LQ game (build it with :func:`make_game`)."""

    name: str
    A: np.ndarray
    C: np.ndarray
    players: tuple
    x0: np.ndarray = None
    source: dict = field(default=None, repr=False)

    # --- sizes -----------------------------------------------------------
    @property
    def n(self):
        return self.A.shape[0]

    @property
    def p(self):
        return self.C.shape[0]

    @property
    def N(self):
        return len(self.players)

    @cached_property
    def m(self):
        return tuple(pl.m for pl in self.players)

    @cached_property
    def M(self):
        return sum(self.m)

    @cached_property
    def names(self):
        return tuple(pl.name for pl in self.players)

    @cached_property
    def slices(self):
        """``slices[i]``: rows of player ``i`` in stacked controls ``u = col(u^1..u^N)``."""
        out, start = [], 0
        for m in self.m:
            out.append(slice(start, start + m))
            start += m
        return tuple(out)

    @cached_property
    def owner(self):
        """``owner[r]``: player index owning row ``r`` of the stacked control."""
        return np.repeat(np.arange(self.N), self.m)

    def index(self, player):
        """Index of a player given by index or name."""
        if isinstance(player, Integral):
            if not 0 <= player < self.N:
                raise GameError('player', f'index {player} out of range 0..{self.N - 1}',
                                f'use 0..{self.N - 1} or a name ({", ".join(self.names)})')
            return int(player)
        try:
            return self.names.index(player)
        except ValueError:
            raise GameError('player', f'unknown player {player!r}',
                            self.players_hint(player)) from None

    def player(self, player):
        """
        Return the :class:`Player` given by name or index.

        Parameters
        ----------
        player : str or int
            A name (``'p1'``) or an index in game order.

        Returns
        -------
        Player

        Raises
        ------
        GameError
            For an unknown name (with the near miss, if any) or an index out of range.

        """
        return self.players[self.index(player)]

    def R(self, i, j):
        """
        ``R^{ij}``: player ``i``'s cost weight on player ``j``'s control, shape ``(m_j, m_j)``.

        ``Player.R`` holds the same matrices as a tuple in game order
        (``game.players[i].R[j]``); this looks them up by name as well. A pair
        the game file leaves out is the zero matrix.

        Parameters
        ----------
        i, j : str or int
            Players by name or index.

        Returns
        -------
        numpy.ndarray

        Raises
        ------
        GameError
            For an unknown player (field ``R[i, j]``).

        Examples
        --------
        >>> game.R('p1', 'p2')          # doctest: +SKIP
        array([[0.1]])

        """
        try:
            return self.players[self.index(i)].R[self.index(j)]
        except GameError as err:
            raise GameError(f'R[{i!r}, {j!r}]', err.reason) from None

    def players_hint(self, word):
        """``did you mean 'p1'? (the game has p1, p2)``, or just the list."""
        return choice_hint(word, self.names, 'the game has ' + ', '.join(self.names))

    # --- stacked data (computed once) -----------------------------------------
    @cached_property
    def B(self):
        return np.hstack([pl.B for pl in self.players])

    @cached_property
    def D(self):
        return np.hstack([pl.D for pl in self.players])

    @cached_property
    def Q(self):
        return np.stack([pl.Q for pl in self.players])

    @cached_property
    def delta(self):
        return np.array([pl.discount for pl in self.players])

    @cached_property
    def Rblk(self):
        """``Rblk[i] = diag(R^{i1}, ..., R^{iN})``, shape ``(N, M, M)``."""
        out = np.zeros((self.N, self.M, self.M))
        for i, pl in enumerate(self.players):
            for j, sl in enumerate(self.slices):
                out[i, sl, sl] = pl.R[j]
        return out

    @property
    def horizons(self):
        return tuple(pl.horizon for pl in self.players)

    @property
    def zero_reference(self):
        return all(pl.reference.is_zero for pl in self.players)

    @property
    def constant_reference(self):
        return all(pl.reference.is_constant for pl in self.players)

    @property
    def reference_settles_at(self):
        return max(pl.reference.settles_at for pl in self.players)

    def references(self, t, length=1):
        """Stacked references ``l_t..l_{t+length-1}``, shape ``(length, N, p)``."""
        return np.stack([pl.reference.window(t, length) for pl in self.players], axis=1)

    # --- variants ---------------------------------------------------------------
    def with_horizons(self, horizons):
        """Copy with player horizons replaced; ``horizons`` maps name/index -> T."""
        players = list(self.players)
        for key, value in dict(horizons).items():
            if isinstance(key, str) and key not in self.names:
                raise GameError(f'horizon[{key}]', f'unknown player {key!r}',
                                self.players_hint(key))
            i = self.index(key)
            players[i] = replace(players[i], horizon=parse_horizon(
                value, f'horizon[{players[i].name}]'))
        return replace(self, players=tuple(players))

    def with_x0(self, x0):
        return replace(self, x0=parse_sized_vector(x0, 'x0', self.n, _x0_sizes(self.n)))

    def require_x0(self, x0=None):
        """``x0`` if given, else the game's own; a clear error if neither exists."""
        if x0 is not None:
            return parse_sized_vector(x0, 'x0', self.n, _x0_sizes(self.n))
        if self.x0 is None:
            raise GameError('x0', 'no initial state',
                            f'add x0 ({self.n} numbers, one per state) to the game file '
                            'or give --x0')
        return self.x0


# ----------------------------------------------------------------------------
# the checker
# ----------------------------------------------------------------------------
#
# Messages: "<field>: <fact>; <what to do>" (GameError's hint), one line.

TEMPLATE_HINT = '`lqgame init NAME` writes a commented template'

# what a missing key holds, for "missing; add ..."
KEY_HELP = {
    'A': 'the n x n state matrix', 'C': 'the p x n output matrix',
    'players': 'the list of players',
    'name': 'the player name, e.g. p1', 'B': 'the n x m input matrix of this player',
    'D': 'the p x m feedthrough matrix (zeros if the control does not reach y)',
    'Q': 'the p x p output cost (symmetric PSD)',
    'R': 'the control costs {name: matrix}, at least this player\'s own R^ii',
    'discount': 'a number in (0, 1], 1 = no discounting',
}

# the keys of a player's mapping, and those it must have
PLAYER_KEYS = frozenset({'name', 'B', 'D', 'Q', 'R', 'discount', 'reference', 'horizon'})
REQUIRED_PLAYER_KEYS = ('name', 'B', 'D', 'Q', 'R', 'discount')


def _reference(value, where, p):
    if value is None:
        return Reference(np.zeros((1, p)))
    if isinstance(value, dict):
        if set(value) != {'sequence'}:
            other = next((k for k in value if k != 'sequence'), 'sequence')
            near = did_you_mean(other, ['sequence'])
            raise GameError(where, 'a mapping reference must be {sequence: [[...], ...]}',
                            "did you mean 'sequence'?" if near else
                            f'or give a constant vector of length {p} (one entry per output)')
        seq = parse_array(value['sequence'], f'{where}.sequence')
        if seq.ndim != 2 or seq.shape[0] == 0:
            raise GameError(f'{where}.sequence',
                            f'must be a non-empty list of vectors of length {p}',
                            f'one row of {p} numbers per stage, e.g. '
                            f'[{yaml_literal(np.zeros(p))}, {yaml_literal(np.ones(p))}]')
        if seq.shape[1] != p:
            raise GameError(f'{where}.sequence',
                            f'each entry must have length {p} (outputs), got {seq.shape[1]}',
                            f'one number per output (C has {p} rows)')
        return Reference(seq)
    sizes = f'a reference has one entry per output (C has {p} rows)'
    return Reference(parse_sized_vector(value, where, p, sizes).reshape(1, p))


def _unused_name(players, taken):
    """
    Return a valid name that an R mapping uses and no other player has, or ``None``.

    It is the fix for a bad or repeated player name that lets the game load.
    """
    for raw in players:
        R = raw.get('R') if isinstance(raw, dict) else None
        for key in R if isinstance(R, dict) else ():
            if isinstance(key, str) and key not in taken:
                try:
                    return _name(key, 'R')
                except GameError:
                    pass
    return None


def _player_name(players, k, where):
    """Return player ``k``'s checked name; the hint's example is one the R mappings use if any."""
    raw = players[k]['name']
    others = [r.get('name') for j, r in enumerate(players) if j != k and isinstance(r, dict)]
    try:
        return _name(raw, where, taken=others, example=_unused_name(players, others))
    except GameError as err:
        in_R = isinstance(raw, str) and any(isinstance(r, dict) and isinstance(r.get('R'), dict)
                                            and raw in r['R']
                                            for r in players)
        if not in_R:
            raise
        raise GameError(err.field, err.reason[:-len(err.hint) - 2],
                        f'{err.hint} (here and as the key in the R mappings)') from None


def _game_name(name):
    """Refuse a game name that is not a non-empty string."""
    if not isinstance(name, str) or not name:
        raise GameError('name', 'must be a non-empty string'
                        + ('' if isinstance(name, str) else f', got {name!r}'),
                        "e.g. 'my_game'")


def _system(A, C):
    """Return the checked ``A`` (n x n) and ``C`` (p x n)."""
    A = parse_matrix(A, 'A', square=True)
    n = A.shape[0]
    if A.shape[1] != n:
        raise GameError('A', f'must be square, got {A.shape[0]}x{A.shape[1]}',
                        'A is n x n, one row and one column per state')
    C = parse_matrix(C, 'C', cols=n, sizes=f'C needs one column per state (A is {n}x{n})')
    return A, C


def _player_keys(raw, where):
    """Refuse a player entry that is no mapping, has an unknown key or misses one."""
    if not isinstance(raw, dict):
        raise GameError(where, 'must be a mapping with keys name, B, D, Q, R, discount',
                        TEMPLATE_HINT)
    keys = sorted(PLAYER_KEYS)
    unknown = sorted(set(raw) - PLAYER_KEYS, key=str)
    if unknown:
        raise GameError(f'{where}.{unknown[0]}', 'unknown key',
                        choice_hint(unknown[0], keys, f'allowed keys are {", ".join(keys)}'))
    for key in REQUIRED_PLAYER_KEYS:
        if key not in raw:
            raise GameError(f'{where}.{key}', 'missing', f'add {key}, {KEY_HELP[key]}')


def _player_names(players):
    """Return the players' checked names, each player's keys checked first, in game order."""
    if not isinstance(players, (list, tuple)):
        raise GameError('players', 'must be a list of players',
                        'start each player with "- name: p1" under players:')
    if not players:
        raise GameError('players', 'must list at least one player', TEMPLATE_HINT)
    names = []
    for k, raw in enumerate(players):
        where = f'players[{k}]'
        _player_keys(raw, where)
        nm = _player_name(players, k, f'{where}.name')
        if nm in names:
            others = [r.get('name') for j, r in enumerate(players) if j != k
                      and isinstance(r, dict)]
            free = _unused_name(players, others) or free_name('p1', others)
            raise GameError(f'{where}.name', f'duplicate player name {nm!r}',
                            f'give each player its own name, e.g. {free!r} '
                            f'(players[{names.index(nm)}] is {nm!r})')
        names.append(nm)
    return names


def _player_matrices(raw, where, n, p):
    """Return a player's checked ``B`` (n x m), ``D`` (p x m) and ``Q`` (p x p, PSD)."""
    B = parse_matrix(raw['B'], f'{where}.B', rows=n,
                     sizes=f'B needs one row per state (A is {n}x{n})')
    m = B.shape[1]
    D = parse_matrix(raw['D'], f'{where}.D', rows=p, cols=m,
                     sizes=f'D is p x m with p = {p} (rows of C) and m = {m} '
                           f'(columns of {where}.B)')
    Q = parse_symmetric(raw['Q'], f'{where}.Q', p, 'psd',
                        sizes=f'Q is p x p with p = {p} outputs (rows of C)',
                        hint='an output cost needs every eigenvalue >= 0, '
                             'e.g. a diagonal with entries >= 0')
    return dict(B=B, D=D, Q=Q)


def _control_costs(Rraw, k, names, ms):
    """Return player ``k``'s ``R^{kj}`` for every ``j`` in game order (zero where not given)."""
    where = f'players[{k}]'
    if not isinstance(Rraw, dict):
        raise GameError(f'{where}.R',
                        'must be a mapping from player name to matrix, e.g. {p1: [[0.7]]}',
                        f'here e.g. {{{names[k]}: {identity_literal(ms[k])}}}')
    for key in Rraw:
        if key not in names:
            raise GameError(f'{where}.R[{key}]', 'names no player',
                            choice_hint(key, names, 'the game has ' + ', '.join(names)))
    if names[k] not in Rraw:
        raise GameError(f'{where}.R[{names[k]}]',
                        'missing: R^{ii} must be given (positive definite)',
                        f'add {names[k]}: {identity_literal(ms[k])} (its own control cost) '
                        'under R')
    R = []
    for j, nj in enumerate(names):
        if nj not in Rraw:
            R.append(np.zeros((ms[j], ms[j])))
            continue
        own = j == k
        R.append(parse_symmetric(
            Rraw[nj], f'{where}.R[{nj}]', ms[j], 'pd' if own else 'psd',
            sizes=f'R[{nj}] is m x m with m = {ms[j]}, the controls of {nj} (columns of '
                  f'players[{j}].B)',
            hint=(f"R^ii, {nj}'s cost on its own control, needs every eigenvalue > 0, "
                  f'e.g. {identity_literal(ms[j])}' if own else
                  f'R^ij needs every eigenvalue >= 0 (leave R[{nj}] out for zero)')))
    return tuple(R)


def _discount(disc, where):
    """Return a checked discount in (0, 1] as a float."""
    if isinstance(disc, bool) or not isinstance(disc, Real) or not math.isfinite(disc):
        numeric = False
        if isinstance(disc, str):
            try:
                numeric = math.isfinite(float(disc))
            except ValueError:
                pass
        raise GameError(where, f'must be a number in (0, 1], got {disc!r}',
                        'write the number without quotes' if numeric
                        else 'e.g. 0.9 (1 means no discounting)')
    if not 0.0 < disc <= 1.0:
        raise GameError(where, f'must be in (0, 1], got {disc}',
                        'e.g. 0.9 (1 means no discounting)')
    return float(disc)


def make_game(A, C, players, x0=None, name='game', source=None):
    """
    Validate raw game data and build a :class:`Game`.

    Parameters
    ----------
    A : array_like, shape (n, n)
        The state transition matrix.
    C : array_like, shape (p, n)
        The output matrix.
    players : sequence of mapping
        Each with keys ``name``, ``B`` (n x m_i), ``D`` (p x m_i), ``Q``
        (p x p, symmetric PSD), ``R`` (mapping player name -> R^{ij},
        m_j x m_j; a missing j means 0; R^{ii} must be given and PD),
        ``discount`` in (0, 1], optional ``reference`` (vector of length p or
        ``{'sequence': [...]}``) and optional ``horizon`` (positive int or
        ``'inf'``, default ``'inf'``).
    x0 : array_like, shape (n,), optional
        The initial state (``None``: given later, e.g. by ``--x0``).
    name : str
        The game's name (a non-empty string).
    source : dict, optional
        The raw mapping the game came from (kept for re-serialisation).

    Returns
    -------
    Game

    Raises
    ------
    GameError
        On the first invalid field, naming it and saying what to do (e.g.
        ``players[1].Q: must be symmetric positive semidefinite, but its
        smallest eigenvalue is -1; ...``).

    """
    # the order of the checks is the order of the messages: names and keys of every
    # player, then every player's matrices, then every player's costs and the rest
    _game_name(name)
    A, C = _system(A, C)
    n, p = A.shape[0], C.shape[0]
    names = _player_names(players)
    built = [_player_matrices(raw, f'players[{k}]', n, p) for k, raw in enumerate(players)]
    ms = [b['B'].shape[1] for b in built]
    out = []
    for k, raw in enumerate(players):
        where = f'players[{k}]'
        R = _control_costs(raw['R'], k, names, ms)
        disc = _discount(raw['discount'], f'{where}.discount')
        ref = _reference(raw.get('reference'), f'{where}.reference', p)
        hor = parse_horizon(raw.get('horizon', 'inf'), f'{where}.horizon')
        out.append(Player(name=names[k], R=R, discount=disc, reference=ref,
                          horizon=hor, **built[k]))
    if x0 is not None:
        x0 = parse_sized_vector(x0, 'x0', n, _x0_sizes(n))
    return Game(name=name, A=A, C=C, players=tuple(out), x0=x0, source=source)


def _x0_sizes(n):
    return f'x0 has one entry per state (A is {n}x{n})'

"""Game model and the single input checker.

A :class:`Game` is an immutable, validated description of the N-player LQ
game of the paper (eq. 1-2)::

    x[t+1] = A x[t] + sum_i B^i u^i[t]
    y[t]   = C x[t] + sum_i D^i u^i[t]
    J^i    = 1/2 sum_t [(y-l^i_t)' Q^i (y-l^i_t) + sum_j u^j' R^{ij} u^j] (delta^i)^(t-1)

Everything that enters the core goes through :func:`make_game`, which cleans
arrays, checks shapes, finiteness, symmetry and definiteness with relative
tolerances, and raises :class:`~lqgame_ros.core.errors.GameError` naming the
user-facing field (``players[1].R[p2]``).
"""

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from numbers import Integral, Real

import numpy as np

from .errors import GameError

__all__ = ['Game', 'Player', 'Reference', 'make_game', 'parse_horizon', 'INF']

INF = math.inf

# Relative tolerances for the checker: symmetry ||M - M'|| <= SYM_RTOL ||M||,
# semidefiniteness lambda_min >= -PSD_RTOL * max|lambda|, definiteness
# lambda_min > PD_RTOL * max|lambda|.
SYM_RTOL = 1e-9
PSD_RTOL = 1e-10
PD_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class Reference:
    """Reference output trajectory ``l^i_1, l^i_2, ...`` of one player.

    ``values`` has shape ``(k, p)``: row ``t-1`` is ``l_t``; stages after ``k``
    hold the last row. ``k == 1`` is a constant reference.
    """

    values: np.ndarray

    @property
    def is_constant(self):
        """True if every stage has the same reference."""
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
    """One player's data; ``R`` holds ``R^{ij}`` for every player ``j`` in game order."""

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
                raise GameError('player', f'index {player} out of range 0..{self.N - 1}')
            return int(player)
        try:
            return self.names.index(player)
        except ValueError:
            raise GameError('player', f'unknown player {player!r}; players are '
                            + ', '.join(self.names)) from None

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
            i = self.index(key)
            players[i] = replace(players[i], horizon=parse_horizon(
                value, f'horizon[{players[i].name}]'))
        return replace(self, players=tuple(players))

    def with_x0(self, x0):
        return replace(self, x0=_vector(x0, 'x0', self.n))

    def require_x0(self, x0=None):
        """``x0`` if given, else the game's own; a clear error if neither exists."""
        if x0 is not None:
            return _vector(x0, 'x0', self.n)
        if self.x0 is None:
            raise GameError('x0', 'no initial state: give x0 in the game file or as an argument')
        return self.x0


# ----------------------------------------------------------------------------
# the checker
# ----------------------------------------------------------------------------

def _odd_entry(value):
    """Type name of the first bool/None inside nested lists (numpy would read it as 1.0, 0.0 or NaN)."""
    if isinstance(value, (list, tuple)):
        for v in value:
            odd = _odd_entry(v)
            if odd:
                return odd
        return None
    if value is None or isinstance(value, (bool, np.bool_)):
        return type(value).__name__
    return None


def _array(value, where):
    """Clean ``value`` into a finite float ndarray (bare number -> 1x1)."""
    odd = _odd_entry(value)
    if odd:
        raise GameError(where, f'expected numbers, got {odd}')
    if isinstance(value, (str, bytes, dict)):
        raise GameError(where, f'expected a number or nested list of numbers, got {type(value).__name__}')
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise GameError(where, 'expected a number or a rectangular nested list of numbers') from None
    if arr.dtype == object:
        raise GameError(where, 'expected a rectangular nested list of numbers')
    if not np.all(np.isfinite(arr)):
        raise GameError(where, 'must be finite (no NaN or inf)')
    return arr


def _matrix(value, where, rows=None, cols=None):
    arr = _array(value, where)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise GameError(where, f'must be a matrix (nested list of rows), got {arr.ndim} dimensions')
    r, c = arr.shape
    if r == 0 or c == 0:
        raise GameError(where, 'must not be empty')
    if (rows is not None and r != rows) or (cols is not None and c != cols):
        want = f'{rows if rows is not None else "?"}x{cols if cols is not None else "?"}'
        raise GameError(where, f'must be {want}, got {r}x{c}')
    return arr


def _vector(value, where, size):
    arr = _array(value, where)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise GameError(where, f'must be a vector (flat list) of length {size}')
    if arr.shape[0] != size:
        raise GameError(where, f'must have length {size}, got {arr.shape[0]}')
    return arr


def _symmetric(value, where, size, definite):
    """Square symmetric matrix, ``definite`` in {'psd', 'pd'}; returns its symmetric part."""
    arr = _matrix(value, where, size, size)
    scale = np.linalg.norm(arr)
    if np.linalg.norm(arr - arr.T) > SYM_RTOL * scale:
        raise GameError(where, 'must be symmetric')
    arr = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(arr)
    top = np.max(np.abs(eig))
    if definite == 'pd':
        if eig[0] <= PD_RTOL * top:
            raise GameError(where, 'must be symmetric positive definite')
    elif eig[0] < -PSD_RTOL * top:
        raise GameError(where, 'must be symmetric positive semidefinite')
    return arr


def parse_horizon(value, where='horizon'):
    """A horizon: a positive integer, or ``'inf'``/``math.inf`` for the limiting gain."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ('inf', 'infinity', '.inf'):
            return INF
        try:
            value = int(text)
        except ValueError:
            raise GameError(where, f'must be a positive integer or "inf", got {value!r}') from None
    if isinstance(value, bool) or not isinstance(value, Real):
        raise GameError(where, f'must be a positive integer or "inf", got {value!r}')
    if value == INF:
        return INF
    if isinstance(value, float):
        if not value.is_integer():
            raise GameError(where, f'must be a positive integer or "inf", got {value!r}')
        value = int(value)
    if value < 1:
        raise GameError(where, f'must be a positive integer or "inf", got {value}')
    return int(value)


def _reference(value, where, p):
    if value is None:
        return Reference(np.zeros((1, p)))
    if isinstance(value, dict):
        if set(value) != {'sequence'}:
            raise GameError(where, 'a mapping reference must be {sequence: [[...], ...]}')
        seq = _array(value['sequence'], f'{where}.sequence')
        if seq.ndim != 2 or seq.shape[0] == 0:
            raise GameError(f'{where}.sequence', f'must be a non-empty list of vectors of length {p}')
        if seq.shape[1] != p:
            raise GameError(f'{where}.sequence', f'each entry must have length {p} (outputs), got {seq.shape[1]}')
        return Reference(seq)
    return Reference(_vector(value, where, p).reshape(1, p))


def _name(value, where):
    if not isinstance(value, str) or not value:
        raise GameError(where, 'must be a non-empty string')
    if not value.isascii() or not all(ch.isalnum() or ch == '_' for ch in value) or not value[0].isalpha():
        raise GameError(where, f'{value!r} must start with a letter and use only letters, digits and _ '
                        '(it becomes a ROS topic name)')
    return value


def make_game(A, C, players, x0=None, name='game', source=None):
    """Validate raw game data and build a :class:`Game`.

    Parameters
    ----------
    A : array_like, shape (n, n)
    C : array_like, shape (p, n)
    players : sequence of mapping
        Each with keys ``name``, ``B`` (n x m_i), ``D`` (p x m_i), ``Q``
        (p x p, symmetric PSD), ``R`` (mapping player name -> R^{ij},
        m_j x m_j; a missing j means 0; R^{ii} must be given and PD),
        ``discount`` in (0, 1], optional ``reference`` (vector of length p or
        ``{'sequence': [...]}``) and optional ``horizon`` (positive int or
        ``'inf'``, default ``'inf'``).
    x0 : array_like, shape (n,), optional
    name : str
    source : dict, optional
        The raw mapping the game came from (kept for re-serialisation).

    Returns
    -------
    Game

    Raises
    ------
    GameError
        On the first invalid field, naming it (e.g. ``players[1].Q: must be
        symmetric positive semidefinite``).
    """
    if not isinstance(name, str) or not name:
        raise GameError('name', 'must be a non-empty string')
    A = _matrix(A, 'A')
    n = A.shape[0]
    if A.shape[1] != n:
        raise GameError('A', f'must be square, got {A.shape[0]}x{A.shape[1]}')
    C = _matrix(C, 'C', cols=n)
    p = C.shape[0]
    if not isinstance(players, (list, tuple)):
        raise GameError('players', 'must be a list of players')
    if not players:
        raise GameError('players', 'must list at least one player')
    keys = {'name', 'B', 'D', 'Q', 'R', 'discount', 'reference', 'horizon'}
    required = ('name', 'B', 'D', 'Q', 'R', 'discount')
    names = []
    for k, raw in enumerate(players):
        where = f'players[{k}]'
        if not isinstance(raw, dict):
            raise GameError(where, 'must be a mapping with keys name, B, D, Q, R, discount')
        unknown = sorted(set(raw) - keys, key=str)
        if unknown:
            raise GameError(f'{where}.{unknown[0]}', f'unknown key; allowed keys are {", ".join(sorted(keys))}')
        for key in required:
            if key not in raw:
                raise GameError(f'{where}.{key}', 'missing')
        nm = _name(raw['name'], f'{where}.name')
        if nm in names:
            raise GameError(f'{where}.name', f'duplicate player name {nm!r}')
        names.append(nm)

    built = []
    for k, raw in enumerate(players):
        where = f'players[{k}]'
        B = _matrix(raw['B'], f'{where}.B', rows=n)
        m = B.shape[1]
        D = _matrix(raw['D'], f'{where}.D', rows=p, cols=m)
        Q = _symmetric(raw['Q'], f'{where}.Q', p, 'psd')
        built.append(dict(name=names[k], B=B, D=D, Q=Q))
    ms = [b['B'].shape[1] for b in built]

    out = []
    for k, raw in enumerate(players):
        where = f'players[{k}]'
        Rraw = raw['R']
        if not isinstance(Rraw, dict):
            raise GameError(f'{where}.R', 'must be a mapping from player name to matrix, e.g. {p1: [[0.7]]}')
        for key in Rraw:
            if key not in names:
                raise GameError(f'{where}.R[{key}]', 'names no player; players are ' + ', '.join(names))
        if names[k] not in Rraw:
            raise GameError(f'{where}.R[{names[k]}]', 'missing: R^{ii} must be given (positive definite)')
        R = []
        for j, nj in enumerate(names):
            if nj in Rraw:
                R.append(_symmetric(Rraw[nj], f'{where}.R[{nj}]', ms[j], 'pd' if j == k else 'psd'))
            else:
                R.append(np.zeros((ms[j], ms[j])))
        disc = raw['discount']
        if isinstance(disc, bool) or not isinstance(disc, Real) or not math.isfinite(disc):
            raise GameError(f'{where}.discount', f'must be a number in (0, 1], got {disc!r}')
        if not 0.0 < disc <= 1.0:
            raise GameError(f'{where}.discount', f'must be in (0, 1], got {disc}')
        ref = _reference(raw.get('reference'), f'{where}.reference', p)
        hor = parse_horizon(raw.get('horizon', 'inf'), f'{where}.horizon')
        out.append(Player(name=names[k], R=tuple(R), discount=float(disc), reference=ref,
                          horizon=hor, **{key: built[k][key] for key in ('B', 'D', 'Q')}))
    if x0 is not None:
        x0 = _vector(x0, 'x0', n)
    return Game(name=name, A=A, C=C, players=tuple(out), x0=x0, source=source)

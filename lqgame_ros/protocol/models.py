"""
Comparing game models by content: a player's game file against its run's; their digest.

:func:`game_difference` finds the first field in which two parsed games
differ as models (matrices, references by what they play, discounts,
horizons), ignoring how they are written (comments, key order, number
formats, a reference sequence's repeated last value), the name and ``x0``
(the plant's own). :func:`model_digest` is the content digest a hello carries
(a belief's shape is checked by :func:`lqgame_ros.core.belief.check_belief`).
"""

import hashlib
import json

import numpy as np

from ..core.text import horizon_text

__all__ = ['game_difference', 'difference_text', 'model_digest']


def _value_text(v):
    return horizon_text(v) if isinstance(v, float) and v == float('inf') else f'{v:.12g}'


def _array_difference(field, a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return field, f'shape {a.shape}', f'shape {b.shape}'
    bad = np.argwhere(~((a == b) | (np.isnan(a) & np.isnan(b))))
    if not len(bad):
        return None
    idx = tuple(int(k) for k in bad[0])
    return (
        field + ''.join(f'[{k}]' for k in idx),
        _value_text(float(a[idx])),
        _value_text(float(b[idx])),
    )


def _reference_values(ref):
    return ref.values[: ref.settles_at]


def _fields(game, horizons=True):
    """Yield ``(field, value)`` of a game's model, in the game file's order."""
    yield 'players', tuple(game.names)
    yield 'A', game.A
    yield 'C', game.C
    for i, pl in enumerate(game.players):
        where = f'players[{i}]'
        yield f'{where}.B', pl.B
        yield f'{where}.D', pl.D
        yield f'{where}.Q', pl.Q
        for j, name in enumerate(game.names):
            yield f'{where}.R[{name}]', pl.R[j]
        yield f'{where}.discount', pl.discount
        yield f'{where}.reference', _reference_values(pl.reference)
        if horizons:
            yield f'{where}.horizon', pl.horizon


def game_difference(mine, theirs, horizons=True):
    """
    Return the first model field in which two games differ, or ``None``.

    Parameters
    ----------
    mine, theirs : Game
        The two models compared.
    horizons : bool, optional
        Compare the players' horizons too.

    Returns
    -------
    tuple of (str, str, str) or None
        ``(field, mine's value, theirs)``, values as text.

    """
    for (field, a), (_, b) in zip(_fields(mine, horizons), _fields(theirs, horizons)):
        if field == 'players':
            if a != b:
                return field, ', '.join(a), ', '.join(b)
            continue
        if isinstance(a, float) or isinstance(b, float):
            if not (a == b):
                return field, _value_text(float(a)), _value_text(float(b))
            continue
        found = _array_difference(field, a, b)
        if found is not None:
            return found
    return None


def difference_text(found, mine='this player\'s game file', theirs='the run\'s game'):
    """Return ``<field>: <mine> has X, <theirs> has Y``."""
    field, a, b = found
    return f'{field}: {mine} has {a}, {theirs} has {b}'


def model_digest(game):
    """
    Return the SHA-256 (hex) of a game's model content (not of its text).

    Two files that :func:`game_difference` finds equal (horizons included)
    have one digest.
    """
    h = hashlib.sha256()
    for field, value in _fields(game):
        h.update(field.encode())
        if field == 'players':
            h.update(json.dumps(list(value)).encode())
        elif isinstance(value, float):
            h.update(repr(float(value)).encode())
        else:
            a = np.ascontiguousarray(value, dtype='<f8')
            h.update(repr(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()

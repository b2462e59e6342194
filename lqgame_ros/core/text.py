"""
Readable one-line text of gains and strategies, for scripts and notebooks.

A gain ``K^i`` is an ``m_i x n`` matrix (``u^i = K^i x + L^i``) and stays one:
``print(pl.K)`` shows ``[[-0.5266  0.2172  0.0752]]`` for a single-input
player. These helpers write the ``lqgame limit`` style instead::

    >>> from lqgame_ros.core.text import format_matrix, format_strategy
    >>> print(format_strategy(lim.player('p1')))          # doctest: +SKIP
    K = [-0.5266 +0.2172 +0.0752]  L = [+1.2355]
    >>> format_matrix([[1, 2], [3, 4]])
    '[+1.0000 +2.0000; +3.0000 +4.0000]'

Rows are separated by ``;``, so a two-input player's ``K`` reads
``[k11 k12 k13; k21 k22 k23]``.
"""

import math

from .errors import InputError

__all__ = ['format_matrix', 'format_strategy', 'horizon_text', 'horizon_value', 'horizon_json',
           'read_horizon', 'parse_vector',
           'parse_horizon_pairs', 'short_repr']

REPR_LIMIT = 80


def short_repr(value, limit=REPR_LIMIT):
    """
    Return ``repr(value)`` cut to ``limit`` characters, for error messages.

    Parameters
    ----------
    value : object
        What the user gave.
    limit : int, optional
        The longest text returned.

    Returns
    -------
    str
        The repr, or its first characters and ``...``.

    Examples
    --------
    >>> short_repr('x' * 200, 10)
    "'xxxxxx..."

    """
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def horizon_text(T):
    """Return a horizon as text: ``'inf'`` or the integer (``'20'``)."""
    return 'inf' if T == math.inf else str(int(T))


def horizon_value(T):
    """Return a horizon in JSON / ROS form: an int, or the float ``inf``."""
    return math.inf if T == math.inf else int(T)


def horizon_json(T):
    """Return a horizon as the game files and the JSON messages write it: ``'inf'`` or the int."""
    return 'inf' if T == math.inf else int(T)


def read_horizon(value):
    """
    Return the horizon :func:`horizon_text`, :func:`horizon_value` or :func:`horizon_json` wrote.

    The one inverse of those forms, for values a program wrote (recordings,
    hellos, results); user input goes through
    :func:`lqgame_ros.core.game.parse_horizon`, which explains its refusals.

    Parameters
    ----------
    value : int, float or str
        ``'inf'``, ``'Infinity'``, ``math.inf``, a positive int or its digits.

    Returns
    -------
    int or float
        The horizon: a positive int, or ``math.inf``.

    Raises
    ------
    ValueError
        Anything else (a bool, zero, a negative or fractional number, other text).

    """
    if isinstance(value, str):
        if value in ('inf', 'Infinity'):
            return math.inf
        if value.isdigit():
            value = int(value)
    if isinstance(value, float) and value == math.inf:
        return math.inf
    if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
        return value
    raise ValueError(f'not a horizon: {str(value)[:20]!r}')


def format_matrix(a, digits=4):
    """
    Return a vector or matrix on one line: ``[+1.0000 -0.5000; +0.2500 +0.0000]``.

    Parameters
    ----------
    a : array_like
        Scalar, vector (one row) or matrix (rows separated by ``;``).
    digits : int, optional
        Digits after the decimal point.

    Returns
    -------
    str

    """
    import numpy as np  # here: horizon_text is on the light CLI path
    a = np.atleast_2d(np.asarray(a, dtype=float))
    if a.ndim > 2:
        raise ValueError(f'format_matrix takes a vector or a matrix, got shape {a.shape}')
    return '[' + '; '.join(' '.join(f'{v:+.{digits}f}' for v in row) for row in a) + ']'


def format_strategy(player_fne, digits=4):
    """
    One player's FNE strategy ``u^i = K x + L`` on one line: ``K = [...]  L = [...]``.

    Parameters
    ----------
    player_fne : PlayerFNE
        From ``FNE.player(name)`` or ``LimitFNE.player(name)``; ``L`` may be
        ``None`` (the limit of a game with a time-varying reference).
    digits : int, optional
        Digits after the decimal point.

    Returns
    -------
    str

    """
    text = f'K = {format_matrix(player_fne.K, digits)}'
    if player_fne.L is not None:
        text += f'  L = {format_matrix(player_fne.L, digits)}'
    return text


def parse_vector(value, field='x0', hint='e.g. 1,0,0.5'):
    """
    Return a vector given as text or a sequence: ``'1,2,3'``, ``'[1, 2, 3]'``, ``[1, 2, 3]``.

    The one parser of vectors typed by users: ``lqgame --x0``, the plant's
    ``x0`` parameter, ``run(x0=...)``.

    Parameters
    ----------
    value : str, sequence of numbers or None
        Comma-separated numbers (brackets optional), or numbers.
    field : str, optional
        The name of what is parsed, for the error.
    hint : str, optional
        The fix the error suggests.

    Returns
    -------
    list of float or None
        ``None`` for ``None``, ``''`` and ``[]`` (nothing given).

    Raises
    ------
    InputError
        If an entry is not a number (booleans and strings included).

    Examples
    --------
    >>> parse_vector('1, -0.5,2')
    [1.0, -0.5, 2.0]
    >>> parse_vector('') is None
    True

    """
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    if isinstance(value, str):
        try:
            return [float(v) for v in value.strip().strip('[]').split(',')]
        except ValueError:
            raise InputError(field, f'expected comma-separated numbers, got {short_repr(value)}',
                             hint) from None
    try:
        values = list(value)
    except TypeError:
        raise InputError(field, f'expected a list of numbers, got {short_repr(value)}',
                         hint) from None
    if not values:
        return None
    if any(isinstance(v, (bool, str, bytes)) for v in values):
        raise InputError(field, f'expected a list of numbers, got {short_repr(values)}', hint)
    try:
        return [float(v) for v in values]
    except (TypeError, ValueError):
        raise InputError(field, f'expected a list of numbers, got {short_repr(values)}',
                         hint) from None


def parse_horizon_pairs(items, field='horizon',
                        hint='one NAME=T per player, e.g. p1=5 and p2=inf'):
    """
    Return ``{'p1': '5', 'p2': 'inf'}`` for ``['p1=5', 'p2=inf']``.

    The values are checked against the game later.

    Parameters
    ----------
    items : iterable of str
        ``NAME=T`` texts.
    field, hint : str, optional
        For the error.

    Returns
    -------
    dict

    Raises
    ------
    InputError
        If an item is not of the form ``NAME=T``.

    """
    out = {}
    for item in items or ():
        name, sep, value = str(item).partition('=')
        if not sep or not name or not value:
            raise InputError(field, 'expected NAME=T (e.g. p1=5 or p2=inf), got '
                             f'{short_repr(item)}', hint)
        out[name] = value
    return out

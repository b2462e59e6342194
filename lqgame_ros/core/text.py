"""Readable one-line text of gains and strategies, for scripts and notebooks.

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

__all__ = ['format_matrix', 'format_strategy', 'horizon_text', 'horizon_value']


def horizon_text(T):
    """A horizon as text: ``'inf'`` or the integer (``'20'``)."""
    return 'inf' if T == math.inf else str(int(T))


def horizon_value(T):
    """A horizon in JSON / ROS form: an int, or the float ``inf``."""
    return math.inf if T == math.inf else int(T)


def format_matrix(a, digits=4):
    """A vector or matrix on one line: ``[+1.0000 -0.5000; +0.2500 +0.0000]``.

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
    """One player's FNE strategy ``u^i = K x + L`` on one line: ``K = [...]  L = [...]``.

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

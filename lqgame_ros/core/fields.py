"""
The checks of a game's fields: numbers, matrices, vectors, symmetric matrices, horizons.

Every function takes the raw value and ``where``, the user-facing name of
the field (``players[1].Q``), and returns the cleaned value or raises
:class:`~lqgame_ros.core.errors.GameError` with one line: ``<field>: <fact>;
<what to do>``. The hint of a wrong shape gives the entries in a shape that
fits, when there is one. :func:`~lqgame_ros.core.game.make_game` builds a
game with these checks; the noise model uses them too.
"""

import math
from numbers import Real

import numpy as np

from .errors import GameError, did_you_mean

__all__ = ['INF', 'parse_array', 'parse_matrix', 'parse_sized_vector', 'parse_symmetric',
           'parse_horizon', 'yaml_literal', 'identity_literal']

INF = math.inf

# Relative tolerances for the checker: symmetry ||M - M'|| <= SYM_RTOL ||M||,
# semidefiniteness lambda_min >= -PSD_RTOL * max|lambda|, definiteness
# lambda_min > PD_RTOL * max|lambda|.
SYM_RTOL = 1e-9
PSD_RTOL = 1e-10
PD_RTOL = 1e-12

MATRIX_EXAMPLE = '[[1.0, 0.0], [0.0, 1.0]]'
VECTOR_EXAMPLE = '[1.0, 0.0]'


def _fmt(x):
    return f'{x:.6g}'


def yaml_literal(arr):
    """
    Return the short YAML literal of a small array (``[[1, 0], [0, 1]]``).

    Parameters
    ----------
    arr : array_like
        A number or a (nested) array of numbers.

    Returns
    -------
    str
        Each number as ``%.6g``, lists in brackets.

    """
    arr = np.asarray(arr, dtype=float)
    if arr.ndim == 0:
        return _fmt(float(arr))
    return '[' + ', '.join(yaml_literal(a) for a in arr) + ']'


def identity_literal(m):
    """
    Return the YAML literal of the ``m x m`` identity (``1.0`` for ``m == 1``).

    Parameters
    ----------
    m : int
        The size.

    Returns
    -------
    str
        ``1.0`` or ``[[1, 0], [0, 1]]`` and so on: the example of a cost matrix in hints.

    """
    return '1.0' if m == 1 else yaml_literal(np.eye(m))


def _odd_entry(value):
    """
    Return the type name of the first bool, None or mapping inside nested lists.

    numpy would read a bool or None as 1.0, 0.0 or NaN.
    """
    if isinstance(value, (list, tuple)):
        for v in value:
            odd = _odd_entry(v)
            if odd:
                return odd
        return None
    if value is None or isinstance(value, (bool, np.bool_, dict)):
        return type(value).__name__
    return None


def _first_word(value):
    """Return the first string inside nested lists that is not a number, or ``None``."""
    if isinstance(value, (list, tuple)):
        for v in value:
            word = _first_word(v)
            if word is not None:
                return word
        return None
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return value
    return None


ODD_HINT = {
    'bool': 'write numbers (YAML reads true, false, yes, no, on, off as booleans)',
    'NoneType': 'fill in the empty entry (YAML reads an empty value, ~ or null as None)',
    'dict': 'write plain numbers (YAML reads "key: value" or {...} inside a list as a mapping)',
}


def parse_array(value, where, example=MATRIX_EXAMPLE):
    """Clean ``value`` into a finite float ndarray (bare number -> 1x1)."""
    odd = None if isinstance(value, dict) else _odd_entry(value)  # a mapping as a whole: below
    if odd:
        raise GameError(where, f'expected numbers, got {odd}', ODD_HINT.get(odd))
    if isinstance(value, (str, bytes, dict)):
        raise GameError(where,
                        f'expected a number or nested list of numbers, got {type(value).__name__}',
                        f'write it as a list like {example}')
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        word = _first_word(value)
        if word is not None:
            raise GameError(where, 'expected a number or a rectangular nested list of numbers',
                            f'{word!r} is not a number') from None
        raise GameError(where, 'expected a number or a rectangular nested list of numbers',
                        'every row needs the same number of entries') from None
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0]) if arr.ndim else ()
        at = f' at [{", ".join(map(str, bad))}]' if bad else ''
        raise GameError(where, 'must be finite (no NaN or inf)',
                        f'replace the {_fmt(float(arr[bad]))}{at} with a finite number')
    return arr


def _example(rows, cols, square):
    """
    Return a valid matrix of the wanted shape, as text: ones on the diagonal.

    ``MATRIX_EXAMPLE`` if the shape is unknown.
    """
    if rows is None and cols is None:
        return MATRIX_EXAMPLE
    r = rows if rows is not None else (cols if square else 1)
    c = cols if cols is not None else (rows if square else 1)
    return yaml_literal(np.eye(r, c))


def _fits(shape, rows, cols):
    return (rows is None or shape[0] == rows) and (cols is None or shape[1] == cols)


def _shape_fix(arr, rows, cols, square):
    """
    Return ``(text, what)``: ``arr``'s entries in the wanted shape and what that shape is.

    For example ``('[[0.2], [0.9], [-0.3]]', 'one column')``.

    A flat list becomes a column (rows known), a row (columns known), the
    matrix filled row by row (both known, or square from n*n entries), or
    the diagonal of a square matrix (n entries); a matrix of the transposed
    shape is transposed. ``(None, None)`` when no shape fits, or for arrays
    too large for a one-line hint.
    """
    none = (None, None)
    if arr.size > 16:
        return none
    if arr.ndim == 2:
        if not square and _fits(arr.shape[::-1], rows, cols):
            return yaml_literal(arr.T), 'its transpose'
        return none
    if arr.ndim != 1:
        return none
    k = arr.size
    if square:
        side = rows if rows is not None else math.isqrt(k)
        if side > 1 and k == side * side:
            return yaml_literal(arr.reshape(side, side)), f'{side} rows of {side}'
        if rows is None or k == rows:
            return yaml_literal(
                np.diag(arr)), 'a 1x1 matrix' if k == 1 else 'the diagonal matrix of these entries'
        return none
    if rows is not None:
        shape = (rows, k // rows) if k % rows == 0 else None
    elif cols is not None:
        shape = (k // cols, cols) if k % cols == 0 else None
    else:
        shape = (1, k)
    if shape is None or not _fits(shape, rows, cols) or 0 in shape:
        return none
    what = 'one column' if shape[1] == 1 and k > 1 else 'one row' if shape[0] == 1 else \
        f'{shape[0]} rows of {shape[1]}'
    return yaml_literal(arr.reshape(shape)), what


def parse_matrix(value, where, rows=None, cols=None, sizes=None, square=False):
    """
    Return a 2-d matrix; ``sizes`` explains where the expected shape comes from (for the hint).

    ``square``: the matrix must be square (``rows``/``cols`` may still be
    unknown, as for A). A wrong shape's hint gives the entries in a shape
    that fits, when there is one (:func:`_shape_fix`).

    Parameters
    ----------
    value : object
        The raw value (a number or nested lists); a bare number is 1x1.
    where : str
        The field's name in messages.
    rows, cols : int, optional
        The wanted number of rows and columns (``None``: any).
    sizes : str, optional
        Where the wanted shape comes from, for the hint.
    square : bool
        The matrix must be square.

    Returns
    -------
    numpy.ndarray
        A finite float matrix of the wanted shape.

    Raises
    ------
    GameError
        Naming ``where``, for anything else.

    """
    arr = parse_array(value, where, _example(rows, cols, square))
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        fixed, what = _shape_fix(arr, rows, cols, square)
        squeezed = arr.squeeze()
        if fixed is None and arr.ndim > 2 and squeezed.ndim <= 2:
            if squeezed.ndim == 1:
                fixed, what = _shape_fix(squeezed, rows, cols, square)
            elif _fits(np.atleast_2d(squeezed).shape, rows, cols):
                fixed = yaml_literal(np.atleast_2d(squeezed))
            if fixed is not None:
                what = (f'{what}, without the extra brackets' if squeezed.ndim == 1
                        else 'without the extra brackets')
        if fixed is not None:
            hint = f'write it as a list of rows, e.g. {fixed} ({what})'
        else:
            hint = f'write it as a list of rows, e.g. {_example(rows, cols, square)}' + (
                f' ({sizes})' if sizes else '')
        raise GameError(where,
                        f'must be a matrix (nested list of rows), got {arr.ndim} dimensions', hint)
    r, c = arr.shape
    if r == 0 or c == 0:
        raise GameError(where, 'must not be empty',
                        'give at least one row of numbers, e.g. [[1.0]]')
    if (rows is not None and r != rows) or (cols is not None and c != cols):
        want = f'{rows if rows is not None else "?"}x{cols if cols is not None else "?"}'
        fixed, what = _shape_fix(arr, rows, cols, square)
        if fixed is not None:
            sizes = f'{sizes}; {what} {fixed} fits' if sizes else f'{what} {fixed} fits'
        raise GameError(where, f'must be {want}, got {r}x{c}', sizes)
    return arr


def parse_sized_vector(value, where, size, sizes=None):
    """
    Return a vector of ``size`` finite floats (a bare number is a vector of one).

    Parameters
    ----------
    value : object
        The raw value: a flat list of numbers.
    where : str
        The field's name in messages.
    size : int
        The wanted length.
    sizes : str, optional
        Where that length comes from, the hint of a wrong length.

    Returns
    -------
    numpy.ndarray
        Shape ``(size,)``.

    Raises
    ------
    GameError
        Naming ``where``: not numbers, not flat, or of another length.

    """
    arr = parse_array(value, where, VECTOR_EXAMPLE)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        hint = (f'write it as one flat list, e.g. {yaml_literal(arr.ravel())}' if arr.size == size
                else f'write it as one flat list of {size} numbers')
        raise GameError(where, f'must be a vector (flat list) of length {size}', hint)
    if arr.shape[0] != size:
        raise GameError(where, f'must have length {size}, got {arr.shape[0]}', sizes)
    return arr


def parse_symmetric(value, where, size, definite, sizes=None, hint=None):
    """
    Square symmetric matrix, ``definite`` in {'psd', 'pd'}; returns its symmetric part.

    ``hint`` says what the definiteness means for this field.
    """
    arr = parse_matrix(value, where, size, size, sizes, square=True)
    scale = np.linalg.norm(arr)
    if np.linalg.norm(arr - arr.T) > SYM_RTOL * scale:
        diff = np.abs(arr - arr.T)
        i, j = sorted(np.unravel_index(int(np.argmax(diff)), diff.shape))
        sym = where.rsplit('.', 1)[-1]
        raise GameError(where,
                        f'must be symmetric, but entries ({i}, {j}) = {_fmt(arr[i, j])} and '
                        f'({j}, {i}) = {_fmt(arr[j, i])} differ (the largest asymmetry)',
                        f"use its symmetric part ({sym} + {sym}')/2, here "
                        f"{_fmt((arr[i, j] + arr[j, i]) / 2)} "
                        'for both')
    arr = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(arr)
    top = np.max(np.abs(eig))
    # rounding noise reads as 0
    low = 0.0 if abs(eig[0]) <= 4 * np.finfo(float).eps * top else eig[0]
    if definite == 'pd':
        if eig[0] <= PD_RTOL * top:
            fact = (f'its smallest eigenvalue is {_fmt(low)}' if low <= 0 else
                    f'its smallest eigenvalue {_fmt(low)} is tiny next to the largest {_fmt(top)}')
            raise GameError(where, f'must be symmetric positive definite, but {fact}',
                            hint or 'every eigenvalue must be > 0')
    elif eig[0] < -PSD_RTOL * top:
        raise GameError(where,
                        f'must be symmetric positive semidefinite, but its smallest eigenvalue is '
                        f'{_fmt(low)}', hint or 'every eigenvalue must be >= 0')
    return arr


HORIZON_FORMS = 'e.g. 10, or inf for the limiting FNE gain'


def _fraction_hint(value):
    """Return ``a horizon counts stages, e.g. 2 or 3`` for 2.5 (or '2.5'), else the forms."""
    try:
        x = float(value)
    except ValueError:
        return HORIZON_FORMS
    if not math.isfinite(x) or x < 1 or x.is_integer():
        return HORIZON_FORMS
    return f'a horizon counts stages, e.g. {math.floor(x)} or {math.floor(x) + 1}'


def parse_horizon(value, where='horizon'):
    """Return a horizon: a positive integer, or ``'inf'``/``math.inf`` for the limiting gain."""
    def bad(shown, hint=HORIZON_FORMS):
        return GameError(where, f'must be a positive integer or "inf", got {shown}', hint)

    if isinstance(value, str):
        text = value.strip().lower()
        if text in ('inf', 'infinity', '.inf'):
            return INF
        try:
            value = int(text)
        except ValueError:
            near = did_you_mean(text, ['inf', 'infinity']) if text.isalpha() else None
            raise bad(repr(value), "did you mean 'inf'?" if near
                      else _fraction_hint(text)) from None
    if isinstance(value, bool) or not isinstance(value, Real):
        raise bad(repr(value))
    if value == INF:
        return INF
    if isinstance(value, float):
        if not value.is_integer():
            raise bad(repr(value), _fraction_hint(value))
        value = int(value)
    if value < 1:
        raise bad(value)
    return int(value)

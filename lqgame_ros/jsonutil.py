"""
JSON-ready values: the one conversion every JSON writer of the package uses.

Standard library only (no numpy import: arrays and numpy scalars are
recognised by their ``tolist``), so the CLI and the protocol layer can use it
without loading numpy.
"""

import math

__all__ = ['jsonable']


def jsonable(obj):
    """
    ``obj`` with arrays and numpy scalars as lists / Python numbers, and non-finite floats as text.

    Parameters
    ----------
    obj : object
        Nested dicts, lists, tuples, numpy arrays and scalars, numbers, strings.

    Returns
    -------
    object
        The same structure with dict keys as ``str``, tuples and arrays as
        lists, numpy scalars as ``bool``/``int``/``float``, and ``inf``,
        ``-inf``, ``nan`` as the strings ``'inf'``, ``'-inf'``, ``'nan'``
        (strict JSON has no such numbers).

    Examples
    --------
    >>> jsonable({'cost': float('inf'), 'x': (1, 2.5)})
    {'cost': 'inf', 'x': [1, 2.5]}

    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (str, bytes, bool, int)) or obj is None:
        return obj
    if hasattr(obj, 'tolist'):  # numpy arrays and scalars
        return jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return 'nan' if math.isnan(obj) else ('inf' if obj > 0 else '-inf')
    return obj

"""
How a run option is declared.

:func:`option` (the metadata of a :class:`~.config.RunConfig` field) and :func:`ros_param_text` (a
value as ``-p name:=<text>`` takes it).
"""

import dataclasses
import math
from dataclasses import field

from ..protocol.wire import NODE_KINDS

__all__ = ['option', 'ros_param_text']


def option(
    default=dataclasses.MISSING,
    *,
    help,
    flag=None,
    short=None,
    metavar=None,
    example=None,
    hint=None,
    kind=None,
    choices=None,
    check=None,
    nodes=(),
    param=None,
    cli=True,
    spec=False,
):
    """
    Return a :class:`RunConfig` field with everything the CLI, the validator and the nodes need.

    Parameters
    ----------
    default : object
        The default (none: a required option).
    help : str
        One line for ``lqgame run --help`` and the docs.
    flag, short : str, optional
        The ``lqgame run`` option (default ``--<name>`` with dashes) and a short form.
    metavar, example : str, optional
        The value's name in the help; a value that works, for hints (``60``).
    hint : str, optional
        What the value means, said before the example in a hint
        (``seconds to wait for each control``).
    kind : {'int', 'float', 'str', 'switch', 'invert', 'list', 'positional'}, optional
        How the command line takes it (default from the default's type):
        ``switch`` a store-true flag, ``invert`` a store-true flag that sets
        the field to False, ``list`` a repeatable option.
    choices : tuple, optional
        The allowed values (checked, offered on the command line).
    check : callable, optional
        ``check(cfg, value)``: the value to keep; raises ``cfg.error(...)`` if bad.
    nodes : tuple of str, optional
        The nodes that get the option as a ROS parameter: kinds of
        :data:`~lqgame_ros.protocol.wire.NODE_KINDS` (``'plant'``, ``'player'``,
        ``'recorder'``).
    param : str, optional
        The parameter's name (default: the field's name).
    cli : bool, optional
        False: a Python-only option (no ``lqgame run`` option).
    spec : bool, optional
        True: also a key of ``lqgame experiment`` specs, passed to every run
        as it is (:meth:`RunConfig.spec_options`).

    Raises
    ------
    ValueError
        A node in ``nodes`` that is no node kind (a mistake in the declaration).

    """
    unknown = [n for n in nodes if n not in NODE_KINDS]
    if unknown:
        raise ValueError(f'nodes: {unknown[0]!r} is no node kind ({", ".join(NODE_KINDS)})')
    meta = dict(
        help=help,
        flag=flag,
        short=short,
        metavar=metavar,
        example=example,
        hint=hint,
        kind=kind,
        choices=choices,
        check=check,
        nodes=tuple(nodes),
        param=param,
        cli=cli,
        spec=spec,
    )
    return field(default=default, metadata=meta)


def ros_param_text(value):
    """
    Return a value as ``-p name:=<text>`` needs it (ROS reads the text as YAML).

    ``True`` -> ``'true'``, floats always with a point or exponent (``10.0``:
    a double parameter, never an integer), lists as ``[a,b]``; strings as
    they are.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return '.inf' if value > 0 else '-.inf'
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_param_text(v) for v in value) + ']'
    return str(value)


# --------------------------------------------------------------------------- the options

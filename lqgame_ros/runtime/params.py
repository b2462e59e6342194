"""
Node parameters before any node exists: the :class:`Param` table, the checks, ``--help``.

Every node declares its parameters as a table of :class:`Param` (name,
default, meaning); :meth:`~.common.LqgameNode.declare_all` declares them,
:func:`help_text` answers ``--help`` from the same table and
:func:`check_command_line` refuses arguments given without ``--ros-args``.
The checks of parameter values that several nodes share (:func:`run_id_param`,
:func:`key_param`, :func:`parse_horizon_param`) are here, and
:func:`parameter_error_text`, the one line of a refused parameter. Imports no
rclpy until a refusal is worded.
"""

import math
import sys
from dataclasses import dataclass

from ..core.errors import InputError
from ..core.game import parse_horizon
from ..protocol import wire

__all__ = ['Param', 'ParameterError', 'run_id_param', 'key_param', 'parse_horizon_param',
           'parameter_error_text', 'help_text', 'check_command_line']


class ParameterError(InputError):
    """
    A node parameter that cannot be used.

    Wrong type or value, undeclared, required and missing.
    """


def run_id_param(value, field='run_id'):
    """
    Return the ``run_id`` parameter: ``None`` if empty, else a valid run id.

    Raises
    ------
    ParameterError
        Not 1-64 letters, digits, ``_`` or ``-``.

    """
    from ..protocol.codec import RUN_ID_RE, new_run_id
    if value in ('', None):
        return None
    text = str(value)
    if not RUN_ID_RE.fullmatch(text):
        raise ParameterError(field,
                             f'{text[:40]!r} is not a run id (1-64 letters, digits, _ or -)',
                             f'e.g. -p {field}:={new_run_id()}')
    return text


def key_param(path, field='key_file'):
    """Return the key of the ``key_file`` parameter (``None`` if empty)."""
    from ..protocol.auth import read_key_file
    return read_key_file(path, field) if path else None


@dataclass(frozen=True)
class Param:
    """
    One declared node parameter.

    Attributes
    ----------
    name : str
    default : bool, int, float, str or list
        Its type is the parameter's type; ``kind`` refines it.
    description : str
        One line for ``--help``.
    kind : str, optional
        ``'double'`` (a float that also takes an integer, ``-p timeout_s:=5``),
        ``'any'`` (several types: ``horizon`` is 3 or 'inf'), else the default's type.
    required : bool, optional
        Refused when empty.
    example : str, optional
        A value for the hints (``config/paper_example.yaml``).

    """

    name: str
    default: object
    description: str
    kind: str = ''
    required: bool = False
    example: str = ''

    @property
    def type_name(self):
        if self.kind:
            return self.kind
        return {bool: 'bool', int: 'int', float: 'double', str: 'string',
                list: 'list'}.get(type(self.default), 'any')


def parse_horizon_param(value, where='horizon'):
    """``horizon`` parameter: ``''`` -> ``None`` (the game file's), else int or ``'inf'``."""
    if isinstance(value, str) and not value.strip():
        return None
    if isinstance(value, float) and math.isinf(value) and value > 0:
        return math.inf
    return parse_horizon(value, where)


_TYPE_EXAMPLES = {'DOUBLE': 'write it with a decimal point, e.g. -p {name}:=1.0',
                  'INTEGER': 'e.g. -p {name}:=10',
                  'BOOL': 'e.g. -p {name}:=true',
                  'STRING': "quote a value that would read as a number or a bool, e.g. -p "
                            "{name}:=\"'3'\""}


def parameter_error_text(err):
    """
    One line for a refused node parameter, in the CLI's ``<field>: <fact>; <what to do>`` style.

    rclpy's own type error (``Trying to set parameter 'x' to '3' of type
    'INTEGER', expecting type 'STRING'``) becomes ``x: expected a STRING, got
    3 (INTEGER); quote ...``; other errors are passed through.
    """
    from rclpy.exceptions import InvalidParameterTypeException
    if isinstance(err, InvalidParameterTypeException):
        import re
        found = re.match(r"Trying to set parameter '([^']*)' to '(.*)' of type '(\w+)', expecting "
                         r"type "
                         r"'(?:Type\.)?(\w+)'", str(err.args[0]) if err.args else '')
        if found:
            name, value, given, expected = found.groups()
            hint = _TYPE_EXAMPLES.get(expected,
                                      'see the node\'s parameters in its module docstring')
            return (f'{name}: expected a {expected}, got {value} ({given}); '
                    f'{hint.format(name=name)}')
    return str(err)


def help_text(prog, params, summary):
    """
    ``--help`` of a node: usage, then one line per :class:`Param`.

    Name, type, default, meaning.
    """
    width = max(len(p.name) for p in params)
    lines = [f'usage: {prog} [--help] --ros-args [--params-file FILE] [-p NAME:=VALUE ...]', '',
             summary, '',
             'parameters:']
    for p in params:
        default = 'required' if p.required else f'default {p.default!r}'
        lines.append(f'  {p.name:<{width}}  {p.type_name:<6}  {p.description} ({default})')
    example = ' '.join(f'-p {p.name}:={p.example}' for p in params if p.required and p.example)
    lines += ['', f'example: {prog} --ros-args ' + example]
    return '\n'.join(lines).rstrip() + '\n'


def check_command_line(argv, prog, params, summary):
    """
    ``--help`` (print, exit 0) and arguments meant for ROS given without ``--ros-args`` (exit 2).

    Returns an exit code, or ``None`` to go on.
    """
    args = list(argv[1:])
    ours = args[:args.index('--ros-args')] if '--ros-args' in args else args
    if '-h' in ours or '--help' in ours:
        sys.stdout.write(help_text(prog, params, summary))
        return wire.EXIT_OK
    stray = [a for a in ours if a in ('-p', '--param', '--params-file', '-r', '--remap')
             or ':=' in a]
    if stray:
        fixed = ' '.join(f'-p {a}' if ':=' in a
                         and (k == 0 or ours[k - 1] not in ('-p', '--param', '-r', '--remap'))
                         else a for k, a in enumerate(ours))
        sys.stderr.write(f'{prog}: {" ".join(ours)[:80]!r} outside --ros-args; did you forget '
                         '--ros-args? '
                         f'e.g. {prog} --ros-args {fixed[:120]}\n')
        return wire.EXIT_BAD_INPUT
    if ours:
        sys.stderr.write(f'{prog}: unexpected argument {ours[0]!r}; node parameters go after '
                         '--ros-args '
                         f'(-p NAME:=VALUE); {prog} --help lists them\n')
        return wire.EXIT_BAD_INPUT
    return None

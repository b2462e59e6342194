"""
A container: the plant, the players and the recorder of one run as nodes of ONE process.

``python -m lqgame_ros.runtime.container SPEC.json`` (``lqgame run --compose``
starts it). The spec names each node and its parameters, as the launcher
would give them to a node process (``-p name:=text``)::

    {"nodes": [{"node": "recorder", "name": "lqgame_recorder", "parameters": {"output": "runs/x",
    ...}},
               {"node": "player", "name": "lqgame_player_p1", "parameters": {"player": "p1", ...}},
               {"node": "plant", "name": "lqgame_plant", "parameters": {"game_file": "...", ...}}]}

The nodes are built in that order (the order the launcher starts node
processes in), each with only its own parameters (rclpy
``parameter_overrides``, ``use_global_arguments=False``: a node's strict
parameter check sees no other node's), and spin in one executor
(:func:`~lqgame_ros.runtime.common.run_nodes`) until every one has finished.
They talk over the same topics with the same protocol as node processes do;
each player still solves only its own auxiliary game. The container exits
with the plant's exit code (2 if a node refuses its parameters: one line,
from that node's logger), and the plant's ``result_file`` and progress
lines are the container's.
"""

import importlib
import json
import sys
from functools import partial

from ..core.errors import InputError
from ..protocol import wire

__all__ = ['CONTAINER_NODE', 'ContainerSpecError', 'NODE_KINDS', 'read_spec', 'parameters', 'main']

NODE_KINDS = wire.NODE_KINDS
CONTAINER_NODE = 'lqgame_container'
USAGE = 'usage: python -m lqgame_ros.runtime.container SPEC.json'


class ContainerSpecError(InputError):
    """A container spec that cannot be used."""


def read_spec(path):
    """
    Return the node list of a spec file: ``[(kind, name, {param: text})]``, checked.

    :class:`ContainerSpecError`.
    """
    try:
        with open(path, encoding='utf-8') as fh:
            spec = json.load(fh)
    except OSError as err:
        raise ContainerSpecError('spec', f'cannot read {path}: {err.strerror or err}',
                                 USAGE) from None
    except ValueError as err:
        raise ContainerSpecError('spec', f'{path} is not JSON: {err}', USAGE) from None
    nodes = spec.get('nodes') if isinstance(spec, dict) else None
    if not isinstance(nodes, list) or not nodes:
        raise ContainerSpecError('spec', f'{path} has no "nodes" list',
                                 'give {"nodes": [{"node", "name", '
                                 '"parameters"}, ...]}')
    out = []
    for k, entry in enumerate(nodes):
        kind = entry.get('node') if isinstance(entry, dict) else None
        if kind not in NODE_KINDS:
            raise ContainerSpecError(f'nodes[{k}].node', f'{kind!r} is no node kind',
                                     f'choose from {", ".join(NODE_KINDS)}')
        name = entry.get('name')
        if not isinstance(name, str) or not name:
            raise ContainerSpecError(f'nodes[{k}].name', f'{name!r} is no node name',
                                     'e.g. "lqgame_plant"')
        params = entry.get('parameters', {})
        if not isinstance(params, dict):
            raise ContainerSpecError(f'nodes[{k}].parameters', 'must be an object',
                                     'name -> value text')
        out.append((kind, name, {str(p): str(v) for p, v in params.items()}))
    if [kind for kind, _, _ in out].count('plant') != 1:
        raise ContainerSpecError('nodes', 'a container holds exactly one plant',
                                 'add (or remove) a plant')
    return out


def parameters(texts):
    """
    Return the rclpy Parameters of ``{name: text}``, each read as ``-p name:=text`` is.

    YAML; a string if it is not a scalar or a list of them.
    """
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rclpy.parameter import Parameter, get_parameter_value
    return [Parameter.from_parameter_msg(ParameterMsg(name=name, value=get_parameter_value(text)))
            for name, text in texts.items()]


def _node_class(kind):
    """Return the node class of a node kind (:data:`~lqgame_ros.protocol.wire.NODE_TABLE`)."""
    module, name = wire.NODE_TABLE[kind]
    return getattr(importlib.import_module(module), name)


def factories(spec):
    """
    One factory per node of ``spec``.

    See :func:`read_spec`; in order, and the plant's index.
    """
    names = [name for _, name, _ in spec]
    out = [partial(_node_class(kind), node_name=name, parameter_overrides=parameters(params),
                   use_global_arguments=False, colocated=names)
           for kind, name, params in spec]
    return out, [kind for kind, _, _ in spec].index('plant')


def main(args=None):
    """
    Run the container of a spec file; returns the plant's exit code.

    2: bad spec or parameters.
    """
    from .common import die_with_parent, leave, run_nodes
    argv = list(sys.argv if args is None else args)
    ours = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    if '-h' in ours or '--help' in ours:
        sys.stdout.write(__doc__.strip().split('\n\n')[0] + '\n\n' + USAGE + '\n')
        return wire.EXIT_OK
    if len(ours) != 1:
        sys.stderr.write(f'spec: give one spec file, got {len(ours)} arguments; {USAGE}\n')
        return wire.EXIT_BAD_INPUT
    try:
        spec = read_spec(ours[0])
        built, plant = factories(spec)
    except InputError as err:
        sys.stderr.write(f'{err}\n')
        return wire.EXIT_BAD_INPUT
    die_with_parent()
    return leave(run_nodes(built, argv, CONTAINER_NODE, main=plant))


if __name__ == '__main__':
    sys.exit(main())

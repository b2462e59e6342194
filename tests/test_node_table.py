"""
The node table, ``protocol.wire.NODE_TABLE``: the one statement of the node kinds.

Each kind's module defines its node class and a ``main``; everything that
names the kinds (the container, ``lqgame node``, the launcher's command
lines, the run options' ``nodes``) takes them from the table. No ROS process
is started.
"""

import importlib
import sys

import pytest

from lqgame_ros.protocol import wire


def test_every_kind_names_a_module_with_its_node_class_and_main():
    from lqgame_ros.runtime.common import LqgameNode
    assert wire.NODE_KINDS == ('plant', 'player', 'recorder')
    for kind, (module_name, class_name) in wire.NODE_TABLE.items():
        module = importlib.import_module(module_name)
        assert issubclass(getattr(module, class_name), LqgameNode), kind
        assert callable(module.main), kind
        assert wire.NODE_MODULES[kind] == module_name


def test_the_container_builds_each_kind_from_the_table():
    from lqgame_ros.runtime import container
    assert container.NODE_KINDS == wire.NODE_KINDS
    for kind, (module_name, class_name) in wire.NODE_TABLE.items():
        built, _ = container.factories([(kind, 'n', {}), ('plant', 'p', {})])
        cls = built[0].func
        assert (cls.__module__, cls.__name__) == (module_name, class_name)


def test_lqgame_node_offers_the_kinds_of_the_table():
    from lqgame_ros.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == 'command').choices['node']
    node = next(a for a in sub._actions if a.dest == 'node')
    assert sorted(node.choices) == sorted(wire.NODE_KINDS)
    assert node.help == 'plant, player or recorder'


def test_the_launcher_starts_each_kind_by_its_module():
    from lqgame_ros.launcher.processes import node_command
    for kind, module_name in wire.NODE_MODULES.items():
        args = node_command(kind, f'lqgame_{kind}', {'a': '1'})
        assert args == [sys.executable, '-m', module_name, '--ros-args', '-r',
                        f'__node:=lqgame_{kind}', '-p', 'a:=1']


def test_an_option_for_no_node_kind_is_refused_where_it_is_declared():
    from lqgame_ros.launcher.config import RunConfig
    from lqgame_ros.launcher.options import option
    key_file = next(f for f in RunConfig.__dataclass_fields__.values() if f.name == 'key_file')
    assert key_file.metadata['nodes'] == wire.NODE_KINDS
    with pytest.raises(ValueError, match="'plnat' is no node kind"):
        option(None, help='x', nodes=('plnat',))

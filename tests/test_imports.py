"""The package's import graph, read from the source (no module is imported; no ROS needed).

Arrows point down: no import cycle among the modules of ``lqgame_ros``, and
nothing below the command line (the core, the protocol, the nodes, the
launcher, the file formats) imports a command-line module. Every import
counts, also one inside a function.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'lqgame_ros'
# layers below the command line, and the command-line modules they must not import
BELOW_CLI = ('core', 'protocol', 'runtime', 'live', 'launcher', 'gamefile', 'bag', 'resources', 'jsonutil', 'plots',
             'experiment')


def _module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _modules():
    return {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


def _imports(name, path, known):
    """The package modules ``name`` imports (``from . import x`` counts ``x`` if it is a module)."""
    is_package = path.name == '__init__.py'
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split('.')[0] == 'lqgame_ros')
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split('.') if is_package else name.split('.')[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
            elif node.module and node.module.split('.')[0] == 'lqgame_ros':
                target = node.module
            else:
                continue
            out.add(target)
            out.update(f'{target}.{a.name}' for a in node.names if f'{target}.{a.name}' in known)
    return {m for m in out if m in known and m != name}


@pytest.fixture(scope='module')
def graph():
    mods = _modules()
    assert 'lqgame_ros.core.strategy' in mods and 'lqgame_ros.launcher.config' in mods
    return {name: _imports(name, path, mods) for name, path in mods.items()}


def _is_cli(module):
    return module == 'lqgame_ros.cli' or module.startswith('lqgame_ros.cli.')


def _cycle(graph):
    """One import cycle as a list of modules, or ``None``; a package's ``__init__`` importing its own
    submodules is its job, so the edge from a module up to its own package does not count."""
    def edges(m):
        return {d for d in graph[m] if not m.startswith(d + '.')}
    state, stack = {}, []

    def visit(m):
        state[m] = 'open'
        stack.append(m)
        for d in sorted(edges(m)):
            if state.get(d) == 'open':
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = 'done'
        return None
    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_no_import_cycle(graph):
    assert _cycle(graph) is None, ' -> '.join(_cycle(graph))


def test_the_cycle_finder_finds_one():
    assert _cycle({'a': {'b'}, 'b': {'c'}, 'c': {'a'}}) == ['a', 'b', 'c', 'a']
    assert _cycle({'p': {'p.x'}, 'p.x': {'p'}}) is None  # a package and its own module


@pytest.mark.parametrize('layer', BELOW_CLI)
def test_nothing_below_the_cli_imports_it(graph, layer):
    prefix = f'lqgame_ros.{layer}'
    mods = [m for m in graph if (m == prefix or m.startswith(prefix + '.')) and not _is_cli(m)]
    assert mods, f'no module in {prefix}'
    bad = {m: sorted(d for d in graph[m] if _is_cli(d)) for m in mods}
    assert not {m: d for m, d in bad.items() if d}


def test_the_command_line_is_one_package(graph):
    """Every command module is in lqgame_ros.cli; nothing else registers commands."""
    sources = {m: (PACKAGE.parent / (m.replace('.', '/') + '.py')) for m in graph}
    registering = {m for m, p in sources.items() if p.exists() and 'def add_commands(' in p.read_text()}
    assert registering and all(_is_cli(m) for m in registering), registering


def test_benchmarks_live_outside_the_runtime(graph):
    assert not [m for m in graph if m.startswith('lqgame_ros.runtime.') and ('bench' in m or 'soak' in m)]
    assert 'lqgame_ros.benchmarks.__main__' in graph

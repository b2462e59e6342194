"""
The package's import graph, read from the source, against docs/architecture.md.

The layer table of docs/architecture.md is the one statement of the layers:
this test reads it (the rows, bottom layer first, and the packages and
modules each row names) and holds the code to it. An import points down or
stays in its layer, never up; there is no import cycle; no private name
(``_x``) is imported from another module (a private module, such as
``core/_jit``, is its package's business and may be imported); nothing below
the command line imports it; the page's module list names every module and
nothing else. Every import counts, also one inside a function. No module is
imported and no ROS is needed.
"""

import ast
from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'lqgame_ros'
PAGE = ROOT / 'docs' / 'architecture.md'


def parse_layers(text):
    """
    Return the layer table of the page: ``[(layer, [entry, ...]), ...]``, bottom layer first.

    An entry is a backticked name of the table's second column: ``core/`` (a
    package) or ``gamefile`` (a module of ``lqgame_ros``).
    """
    rows = re.findall(r'^\| *([^|`]+?) *\| *([^|]*`[^|]*) *\|.*\|.*\| *$', text, re.M)
    layers = [(name, re.findall(r'`([A-Za-z_][\w/]*)`', cell)) for name, cell in rows]
    return [(name, [e.rstrip('/') for e in entries]) for name, entries in layers
            if name != 'layer' and entries]


def parse_module_list(text):
    """Return the modules named by the page's module table (``core/riccati``, ``cli/``)."""
    section = text.split('## Every module', 1)[1] if '## Every module' in text else ''
    return re.findall(r'^\| *`([\w/]+)` *\|', section, re.M)


def layer_of(module, layers):
    """Return the index of ``module``'s layer (the longest entry that contains it), or None."""
    best, length = None, -1
    for k, (_, entries) in enumerate(layers):
        for e in entries:
            full = 'lqgame_ros.' + e.replace('/', '.')
            if (module == full or module.startswith(full + '.')) and len(full) > length:
                best, length = k, len(full)
    return best


def _module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _modules():
    return {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


def _page_name(module, path):
    """Return how the module table names a module: ``core/riccati``, a package as ``core/``."""
    rel = module.split('.', 1)[1].replace('.', '/')
    return rel + '/' if path.name == '__init__.py' else rel


def _target(name, node, is_package):
    """Return the module an ``ImportFrom`` in module ``name`` reads from (absolute)."""
    if not node.level:
        return node.module
    base = name.split('.') if is_package else name.split('.')[:-1]
    base = base[:len(base) - (node.level - 1)]
    return '.'.join(base + ([node.module] if node.module else []))


def _imports(name, path, known):
    """Return the package modules ``name`` imports (``from . import x`` counts module ``x``)."""
    is_package = path.name == '__init__.py'
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split('.')[0] == 'lqgame_ros')
        elif isinstance(node, ast.ImportFrom):
            target = _target(name, node, is_package)
            if not target or target.split('.')[0] != 'lqgame_ros':
                continue
            out.add(target)
            out.update(f'{target}.{a.name}' for a in node.names if f'{target}.{a.name}' in known)
    return {m for m in out if m in known and m != name}


def private_imports(name, source, known, is_package=False):
    """
    Return ``(line, 'module.name')`` for each private name ``name`` imports from another module.

    A private module (``from . import _jit``) is not a private name.
    """
    out = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.ImportFrom):
            continue
        target = _target(name, node, is_package)
        if not target or target.split('.')[0] != 'lqgame_ros' or target == name:
            continue
        for a in node.names:
            private = a.name.startswith('_') and not a.name.startswith('__')
            if private and f'{target}.{a.name}' not in known:
                out.append((node.lineno, f'{target}.{a.name}'))
    return out


@pytest.fixture(scope='module')
def modules():
    mods = _modules()
    assert 'lqgame_ros.core.strategy' in mods and 'lqgame_ros.launcher.config' in mods
    return mods


@pytest.fixture(scope='module')
def graph(modules):
    return {name: _imports(name, path, modules) for name, path in modules.items()}


@pytest.fixture(scope='module')
def layers():
    found = parse_layers(PAGE.read_text(encoding='utf-8'))
    assert [name for name, _ in found][:3] == ['numerics', 'files', 'protocol'], found
    return found


def _is_cli(module):
    return module == 'lqgame_ros.cli' or module.startswith('lqgame_ros.cli.')


def _cycle(graph):
    """
    Return one import cycle as a list of modules, or ``None``.

    A package's ``__init__`` importing its own submodules is its job, so the
    edge from a module up to its own package does not count.
    """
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


def upward_imports(graph, layers):
    """Return ``'a (layer) -> b (layer)'`` for each import that points up the table."""
    out = []
    for m in sorted(graph):
        lm = layer_of(m, layers)
        for d in sorted(graph[m]):
            ld = layer_of(d, layers)
            if m.startswith(d + '.') or lm is None or ld is None:
                continue
            if ld > lm:
                out.append(f'{m} ({layers[lm][0]}) -> {d} ({layers[ld][0]})')
    return out


def test_no_import_cycle(graph):
    assert _cycle(graph) is None, ' -> '.join(_cycle(graph))


def test_the_cycle_finder_finds_one():
    assert _cycle({'a': {'b'}, 'b': {'c'}, 'c': {'a'}}) == ['a', 'b', 'c', 'a']
    assert _cycle({'p': {'p.x'}, 'p.x': {'p'}}) is None  # a package and its own module


def test_every_module_is_in_a_layer_of_the_page(modules, layers):
    """The package root aside, every module belongs to a row of the layer table."""
    lost = [m for m in modules if m != 'lqgame_ros' and layer_of(m, layers) is None]
    assert not lost, f'add these to the layer table of docs/architecture.md: {lost}'
    assert not _imports('lqgame_ros', modules['lqgame_ros'], modules)  # the root imports nothing


def test_no_import_points_up(graph, layers):
    assert not upward_imports(graph, layers)


def test_the_layer_checks_catch_what_they_must():
    table = ('| layer | package or module | its job | imports ROS |\n|---|---|---|---|\n'
             '| numerics | `core/` | games | no |\n| files | `gamefile`, `bag` | files | no |\n'
             '| command line | `cli/` | `lqgame` | no |\n')
    layers = parse_layers(table)
    assert layers == [('numerics', ['core']), ('files', ['gamefile', 'bag']),
                      ('command line', ['cli'])]
    assert layer_of('lqgame_ros.core.game', layers) == 0
    assert layer_of('lqgame_ros.bag', layers) == 1 and layer_of('lqgame_ros.x', layers) is None
    up = {'lqgame_ros.core.game': {'lqgame_ros.bag'}, 'lqgame_ros.bag': {'lqgame_ros.core.game'},
          'lqgame_ros.cli': {'lqgame_ros.bag'}}
    assert upward_imports(up, layers) == [
        'lqgame_ros.core.game (numerics) -> lqgame_ros.bag (files)']
    known = {'lqgame_ros.core.game', 'lqgame_ros.core._jit', 'lqgame_ros.core'}
    src = ('from .game import _array, Game\nfrom . import _jit\n'
           'def f():\n    from lqgame_ros.core.game import _x\n')
    assert private_imports('lqgame_ros.core.noise', src, known) == [
        (1, 'lqgame_ros.core.game._array'), (4, 'lqgame_ros.core.game._x')]


def test_no_private_name_is_imported_from_another_module(modules):
    found = {m: private_imports(m, p.read_text(encoding='utf-8'), modules,
                                p.name == '__init__.py') for m, p in modules.items()}
    assert not {m: f for m, f in found.items() if f}


def test_the_page_lists_every_module(modules):
    """The module table of docs/architecture.md names each module once, and only modules."""
    listed = parse_module_list(PAGE.read_text(encoding='utf-8'))
    names = {_page_name(m, p) for m, p in modules.items() if m != 'lqgame_ros'}
    assert len(listed) == len(set(listed)), 'a module is listed twice'
    assert not names - set(listed), f'add to "Every module": {sorted(names - set(listed))}'
    assert not set(listed) - names, f'not modules: {sorted(set(listed) - names)}'


def test_nothing_below_the_cli_imports_it(graph, layers):
    cli = layer_of('lqgame_ros.cli', layers)
    below = [m for m in graph if (layer_of(m, layers) or 0) < cli]
    assert len(below) > 20
    bad = {m: sorted(d for d in graph[m] if _is_cli(d)) for m in below}
    assert not {m: d for m, d in bad.items() if d}


def test_the_command_line_is_one_package(graph):
    """Every command module is in lqgame_ros.cli; nothing else registers commands."""
    sources = {m: (PACKAGE.parent / (m.replace('.', '/') + '.py')) for m in graph}
    registering = {m for m, p in sources.items()
                   if p.exists() and 'def add_commands(' in p.read_text()}
    assert registering and all(_is_cli(m) for m in registering), registering


def test_benchmarks_live_outside_the_runtime(graph):
    assert not [m for m in graph if m.startswith('lqgame_ros.runtime.')
                and ('bench' in m or 'soak' in m)]
    assert 'lqgame_ros.benchmarks.__main__' in graph

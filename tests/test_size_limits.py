"""
The house's size limits (docs/architecture.md): modules, functions, the plant node.

A module of the package is at most 600 lines, a function at most 80 (numba's
compiled kernels excepted: one loop each, split they would lose the compiler's
fusion), and ``PlantNode`` holds at most 35 attributes (its rules live in
``protocol.lockstep``).
"""

import ast

import pytest

from runtime_helpers import ROOT

PACKAGE = ROOT / 'lqgame_ros'
MODULES = sorted(PACKAGE.rglob('*.py'))
MAX_MODULE, MAX_FUNCTION, MAX_PLANT_ATTRIBUTES = 600, 80, 35


def _compiled(node):
    """Whether a function is a numba kernel (decorated ``@numba.njit(...)``)."""
    for dec in node.decorator_list:
        target = dec.func if isinstance(dec, ast.Call) else dec
        if isinstance(target, ast.Attribute) and target.attr in ('njit', 'jit'):
            return True
    return False


@pytest.mark.parametrize('path', MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_and_functions_are_small(path):
    text = path.read_text(encoding='utf-8')
    lines = text.count('\n')
    assert lines <= MAX_MODULE, f'{path.relative_to(ROOT)}: {lines} lines (at most {MAX_MODULE})'
    long = [f'{node.name} ({node.end_lineno - node.lineno + 1} lines)'
            for node in ast.walk(ast.parse(text))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION and not _compiled(node)]
    assert not long, f'{path.relative_to(ROOT)}: over {MAX_FUNCTION} lines: {long}'


def test_the_plant_node_holds_few_attributes():
    tree = ast.parse((PACKAGE / 'runtime' / 'plant.py').read_text(encoding='utf-8'))
    plant = next(n for n in ast.walk(tree)
                 if isinstance(n, ast.ClassDef) and n.name == 'PlantNode')
    names = {t.attr for n in ast.walk(plant)
             for t in (n.targets if isinstance(n, ast.Assign) else [getattr(n, 'target', None)])
             if isinstance(n, (ast.Assign, ast.AugAssign, ast.AnnAssign))
             and isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name)
             and t.value.id == 'self'}
    tuples = {e.attr for n in ast.walk(plant) if isinstance(n, ast.Assign)
              for t in n.targets if isinstance(t, ast.Tuple)
              for e in t.elts if isinstance(e, ast.Attribute) and isinstance(e.value, ast.Name)
              and e.value.id == 'self'}
    attributes = names | tuples
    assert len(attributes) <= MAX_PLANT_ATTRIBUTES, sorted(attributes)

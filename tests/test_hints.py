"""
Every hint is a fix: applying a printed suggestion never produces another error for the same field.

Each case breaks one field of a valid game; the validator's hint is taken
literally (the replacement value is parsed out of the hint text by
:data:`FIXERS`) and the fixed game must load, or fail on another field only.
Hints without a concrete replacement ("write numbers", "every row needs the
same number of entries") are marked, and no fixer may claim them. A last test
checks that the cases reach every ``raise`` of the validator (core/game.py,
core/names.py, gamefile.py), so a new hint needs a case here.
"""

import ast
import copy
import math
import os
import re
from pathlib import Path

import pytest
import yaml

from lqgame_ros import cli
from lqgame_ros.core import GameError
from lqgame_ros.core.bound import with_caveat
from lqgame_ros.gamefile import MAX_GAME_BYTES, load_game, loads_game

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
VALIDATOR = {ROOT / 'lqgame_ros' / 'core' / 'game.py', ROOT / 'lqgame_ros' / 'core' / 'names.py',
             ROOT / 'lqgame_ros' / 'gamefile.py'}

# two states, two players (one and two controls)
BASE = {
    'version': 1, 'name': 'base',
    'A': [[0.5, 0.1], [0.0, 0.4]], 'C': [[1.0, 0.0], [0.0, 1.0]], 'x0': [1.0, -1.0],
    'players': [
        {'name': 'p1', 'B': [[1.0], [0.0]], 'D': [[0.1], [0.0]], 'Q': [[1.0, 0.0], [0.0, 0.0]],
         'R': {'p1': 1.0, 'p2': [[0.1, 0.0], [0.0, 0.1]]}, 'discount': 0.9,
         'reference': [0.5, 0.0], 'horizon': 5},
        {'name': 'p2', 'B': [[0.0, 0.2], [1.0, 0.0]], 'D': [[0.0, 0.0], [0.0, 0.1]],
         'Q': [[0.0, 0.0], [0.0, 1.0]], 'R': {'p2': [[1.0, 0.0], [0.0, 1.0]]}, 'discount': 0.8,
         'horizon': 'inf'},
    ],
}
# three states, one output, two single-input players
THREE = {
    'version': 1, 'name': 'three',
    'A': [[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.0, 0.0, 0.7]], 'C': [[1.0, 0.0, 0.0]],
    'x0': [1.0, 0.0, -1.0],
    'players': [
        {'name': 'p1', 'B': [[0.2], [0.9], [-0.3]], 'D': [[0.0]], 'Q': [[1.0]], 'R': {'p1': 1.0},
         'discount': 0.9, 'horizon': 4},
        {'name': 'p2', 'B': [[0.0], [0.0], [1.0]], 'D': [[0.0]], 'Q': [[2.0]], 'R': {'p2': 1.0},
         'discount': 0.9},
    ],
}


def dump(data):
    return yaml.safe_dump(data, sort_keys=False)


# --------------------------------------------------------------------------- fields and values

def field_path(field):
    """``'players[0].R[p1]'`` -> ``['players', 0, 'R', 'p1']`` (keys of the game file's data)."""
    out = []
    for name, index in re.findall(r'([^.\[\]]+)|\[([^\]]+)\]', field):
        out.append(name if name else int(index) if index.isdigit() else index)
    return out


def get(data, path):
    for key in path:
        data = data[key]
    return data


def put(data, path, value):
    get(data, path[:-1])[path[-1]] = value


def literal_after(text, start):
    """Return the YAML literal at ``text[start]``: a bracketed list/mapping, word or number."""
    if text[start] in '[{':
        depth = 0
        for k in range(start, len(text)):
            depth += text[k] in '[{'
            depth -= text[k] in ']}'
            if depth == 0:
                return yaml.safe_load(text[start:k + 1])
    if text[start] == "'":
        return text[start + 1:text.index("'", start + 1)]
    token = re.match(r'-?(?:\d+(?:\.\d*)?(?:e-?\d+)?|inf)(?![\w.])', text[start:])
    if token:
        return yaml.safe_load(token.group(0)) if token.group(0) != 'inf' else 'inf'
    return None


LITERAL_START = r"(?=[\[{'\d-]|inf\b)"


# --------------------------------------------------------------------------- fixers: hint text ->
# fixed data
#
# Each takes (data, path of the failing field, regex match on the hint, the error) and changes
# data.

def _set_example(data, path, m, err):
    value = literal_after(err.hint, m.end())
    assert value is not None, err.hint
    put(data, path, value)


def _did_you_mean(data, path, m, err):
    """``did you mean 'x'?``: a misspelt key (the field's last part) is renamed, a value set."""
    near = m.group(1)
    if 'unknown key' in err.reason or 'names no player' in err.reason:
        node = get(data, path[:-1])
        node[near] = node.pop(path[-1])
    elif 'mapping reference' in err.reason:  # reference: {seqence: ...}: the mapping's one key
        node = get(data, path)
        (key,) = [k for k in node if k != near]
        node[near] = node.pop(key)
    else:
        put(data, path, near)  # a value: horizon 'infinite' -> 'inf'


def _add_under(data, path, m, err):
    get(data, path[:-1])[m.group(1)] = literal_after(err.hint, m.end())


def _symmetric_part(data, path, m, err):
    i, j = map(int, re.search(r'entries \((\d+), (\d+)\)', err.reason).groups())
    value = float(m.group(1))
    matrix = get(data, path)
    matrix[i][j] = matrix[j][i] = value


def _replace_entry(data, path, m, err):
    index = [int(k) for k in m.group(1).split(', ')] if m.group(1) else []
    node = get(data, path)
    if not index:
        put(data, path, 1.0)
        return
    for k in index[:-1]:
        node = node[k]
    node[index[-1]] = 1.0  # "a finite number": 1.0


def _leave_out(data, path, m, err):
    del get(data, path[:-1])[m.group(1)]


def _unquote(data, path, m, err):
    put(data, path, float(get(data, path)))


def _rename_player(data, path, m, err):
    old = get(data, path)
    put(data, path, m.group(1))
    for pl in data['players']:
        if old in pl['R']:
            pl['R'][m.group(1)] = pl['R'].pop(old)


def _version(data, path, m, err):
    put(data, path, 1)


FIXERS = [
    (re.compile(r"e\.g\. '(\w+)' \(here and as the key in the R mappings\)"), _rename_player),
    (re.compile(r"did you mean '([^']+)'\?"), _did_you_mean),
    (re.compile(r'add (\w+): ' + LITERAL_START), _add_under),
    (re.compile(r'here (-?[\d.e-]+) for both'), _symmetric_part),
    (re.compile(r'replace the \S+(?: at \[([\d, ]+)\])? with a finite number'), _replace_entry),
    (re.compile(r'leave R\[(\w+)\] out for zero'), _leave_out),
    (re.compile(r'write the number without quotes'), _unquote),
    (re.compile(r'write version: 1'), _version),
    (re.compile(r'(?:its transpose|one column|one row|\d+ rows of \d+) ' + LITERAL_START),
     _set_example),
    (re.compile(r'(?:e\.g\.|like) ' + LITERAL_START), _set_example),
]


def fixer_for(hint):
    for pattern, fix in FIXERS:
        m = pattern.search(hint or '')
        if m:
            return m, fix
    return None, None


# --------------------------------------------------------------------------- the cases

def broken(base, path, value=None, delete=False, rename=None):
    data = copy.deepcopy(base)
    if rename is not None:
        node = get(data, path)
        node[rename[1]] = node.pop(rename[0])
    elif delete:
        del get(data, path[:-1])[path[-1]]
    else:
        put(data, path, value)
    return data


def renamed(base, names):
    """Return ``base`` with its players renamed to ``names`` (in their R mappings too)."""
    data = copy.deepcopy(base)
    old = [pl['name'] for pl in data['players']]
    for pl, name in zip(data['players'], names):
        pl['name'] = name
        pl['R'] = {names[old.index(k)]: v for k, v in pl['R'].items()}
    return data


P0, P1 = ['players', 0], ['players', 1]
NO_FIX = False  # the hint names no replacement value (nothing to apply literally)
LOADS = True     # with the hint applied the game loads

# (id, bad data, field named, outcome: LOADS, NO_FIX, or the other field that fails next: the fix
# of this field is right, and the next error is about data that the hint cannot know)
DATA_CASES = [
    # shapes: a flat list, the transposed matrix, extra brackets, a wrong size
    ('B-flat-3-states', broken(THREE, P0 + ['B'], [0.2, 0.9, -0.3]), 'players[0].B', LOADS),
    ('B-row-for-column', broken(THREE, P0 + ['B'], [[0.2, 0.9, -0.3]]), 'players[0].B', LOADS),
    ('B-flat-2-inputs', broken(BASE, P1 + ['B'], [0.0, 0.2, 1.0, 0.0]), 'players[1].B', LOADS),
    ('B-3d', broken(BASE, P0 + ['B'], [[[1.0], [0.0]]]), 'players[0].B', LOADS),
    ('B-3d-no-squeeze', broken(BASE, P0 + ['B'], [[[1, 2], [3, 4]], [[5, 6], [7, 8]]]),
     'players[0].B', LOADS),
    ('B-rows', broken(BASE, P0 + ['B'], [[1.0]]), 'players[0].B', NO_FIX),
    ('C-flat', broken(THREE, ['C'], [1.0, 0.0, 0.0]), 'C', LOADS),
    ('C-column-for-row', broken(THREE, ['C'], [[1.0], [0.0], [0.0]]), 'C', LOADS),
    ('C-cols', broken(BASE, ['C'], [[1.0, 0.0, 0.0]]), 'C', NO_FIX),
    ('D-flat', broken(BASE, P1 + ['D'], [0.0, 0.0, 0.0, 0.1]), 'players[1].D', LOADS),
    ('D-transposed', broken(BASE, P0 + ['D'], [[0.1, 0.0]]), 'players[0].D', LOADS),
    ('A-flat', broken(BASE, ['A'], [0.5, 0.4]), 'A', LOADS),
    ('A-flat-square', broken(BASE, ['A'], [0.5, 0.1, 0.0, 0.4]), 'A', LOADS),
    ('A-3d', broken(BASE, ['A'], [[[0.5, 0.1], [0.0, 0.4]]]), 'A', LOADS),
    ('A-not-square', broken(BASE, ['A'], [[1, 2, 3], [4, 5, 6]]), 'A', NO_FIX),
    ('A-empty', broken(BASE, ['A'], [[]]), 'A', 'C'),  # [[1.0]]: one state, C has two columns
    ('A-ragged', broken(BASE, ['A'], [[1, 2], [3]]), 'A', NO_FIX),
    ('Q-flat', broken(BASE, P0 + ['Q'], [1.0, 0.0]), 'players[0].Q', LOADS),
    ('Q-shape', broken(BASE, P0 + ['Q'], [[1.0]]), 'players[0].Q', NO_FIX),
    ('R-flat-diagonal', broken(BASE, P1 + ['R', 'p2'], [1.0, 1.0]), 'players[1].R[p2]', LOADS),
    ('Rij-wrong-size', broken(BASE, P0 + ['R', 'p2'], 0.1), 'players[0].R[p2]', NO_FIX),
    # values
    ('Q-not-symmetric', broken(BASE, P0 + ['Q'], [[1.0, 0.5], [0.0, 1.0]]), 'players[0].Q', LOADS),
    ('R-not-symmetric', broken(BASE, P1 + ['R', 'p2'], [[1.0, 0.2], [0.0, 1.0]]),
     'players[1].R[p2]', LOADS),
    ('Q-indefinite', broken(BASE, P1 + ['Q'], [[1.0, 0.0], [0.0, -1.0]]), 'players[1].Q', NO_FIX),
    ('Rii-zero', broken(BASE, P0 + ['R', 'p1'], 0.0), 'players[0].R[p1]', LOADS),
    ('Rii-singular', broken(BASE, P1 + ['R', 'p2'], [[1.0, 1.0], [1.0, 1.0]]), 'players[1].R[p2]',
     LOADS),
    ('Rij-negative', broken(BASE, P1 + ['R', 'p1'], -0.1), 'players[1].R[p1]', LOADS),
    ('R-not-mapping', broken(BASE, P1 + ['R'], [[1.0, 0.0], [0.0, 1.0]]), 'players[1].R', LOADS),
    ('R-missing-Rii', broken(BASE, P1 + ['R'], {'p1': 0.1}), 'players[1].R[p2]', LOADS),
    ('R-player-case', broken(BASE, P0 + ['R'], rename=('p2', 'P2')), 'players[0].R[P2]', LOADS),
    ('R-unknown-player', broken(BASE, P0 + ['R', 'p9'], 1.0), 'players[0].R[p9]', NO_FIX),
    ('A-nan', broken(BASE, ['A'], [[math.nan, 0.1], [0.0, 0.4]]), 'A', LOADS),
    ('R-inf', broken(BASE, P0 + ['R', 'p1'], math.inf), 'players[0].R[p1]', LOADS),
    ('x0-nan', broken(BASE, ['x0'], [math.nan, 0.0]), 'x0', LOADS),
    ('A-bool', broken(BASE, ['A'], True), 'A', NO_FIX),
    ('A-null-entry', broken(BASE, ['A'], [[0.5, None], [0.0, 0.4]]), 'A', NO_FIX),
    ('A-mapping-entry', broken(BASE, ['A'], [[0.5, {'a': 1}], [0.0, 0.4]]), 'A', NO_FIX),
    ('A-string', broken(BASE, ['A'], 'identity'), 'A', LOADS),
    ('B-string-3-states', broken(THREE, P1 + ['B'], 'e3'), 'players[1].B', LOADS),
    ('A-words', broken(BASE, ['A'], [['a', 'b'], ['c', 'd']]), 'A', NO_FIX),
    ('discount-zero', broken(BASE, P0 + ['discount'], 0), 'players[0].discount', LOADS),
    ('discount-word', broken(BASE, P0 + ['discount'], 'high'), 'players[0].discount', LOADS),
    ('discount-quoted', broken(BASE, P0 + ['discount'], '0.9'), 'players[0].discount', LOADS),
    # names
    ('name-digit-first', broken(BASE, P0 + ['name'], '1p'), 'players[0].name', LOADS),
    ('name-dash', broken(BASE, P1 + ['name'], 'p-2'), 'players[1].name', LOADS),
    ('name-empty-second', broken(BASE, P1 + ['name'], ''), 'players[1].name', LOADS),
    ('name-number', broken(BASE, P1 + ['name'], 1), 'players[1].name', LOADS),
    ('name-taken-by-fix', renamed(THREE, ['a_b', 'a-b']), 'players[1].name', LOADS),
    ('duplicate-names', broken(BASE, P1 + ['name'], 'p1'), 'players[1].name', LOADS),
    ('game-name-number', broken(BASE, ['name'], 7), 'name', LOADS),
    # keys
    ('player-key-misspelt', broken(BASE, P0, rename=('reference', 'refrence')),
     'players[0].refrence', LOADS),
    ('player-key-case', broken(BASE, P0, rename=('Q', 'q')), 'players[0].q', LOADS),
    ('top-key-misspelt', broken(BASE, [], rename=('players', 'player')), 'player', LOADS),
    ('top-key-unknown', broken(BASE, ['gains'], 1), 'gains', NO_FIX),
    ('missing-key', broken(BASE, P1 + ['B'], delete=True), 'players[1].B', NO_FIX),
    ('missing-top-key', broken(BASE, ['A'], delete=True), 'A', NO_FIX),
    ('players-not-list', broken(BASE, ['players'], 'p1, p2'), 'players', NO_FIX),
    ('players-empty', broken(BASE, ['players'], []), 'players', NO_FIX),
    ('player-not-mapping', broken(BASE, P0, [1, 2]), 'players[0]', NO_FIX),
    # references
    ('reference-matrix', broken(BASE, P0 + ['reference'], [[0.5, 0.0]]), 'players[0].reference',
     LOADS),
    ('reference-length', broken(BASE, P0 + ['reference'], [1.0]), 'players[0].reference', NO_FIX),
    ('sequence-misspelt', broken(BASE, P1 + ['reference'], {'seqence': [[0.0, 1.0]]}),
     'players[1].reference',
     LOADS),
    ('sequence-other-key', broken(BASE, P1 + ['reference'], {'values': [[0.0, 1.0]]}),
     'players[1].reference',
     NO_FIX),
    ('sequence-flat', broken(BASE, P1 + ['reference'], {'sequence': [0.0, 1.0]}),
     'players[1].reference.sequence',
     LOADS),
    ('sequence-width', broken(BASE, P1 + ['reference'], {'sequence': [[0.0, 1.0, 2.0]]}),
     'players[1].reference.sequence', NO_FIX),
    # horizons
    ('horizon-zero', broken(BASE, P0 + ['horizon'], 0), 'players[0].horizon', LOADS),
    ('horizon-fraction', broken(BASE, P0 + ['horizon'], 2.5), 'players[0].horizon', LOADS),
    ('horizon-fraction-text', broken(BASE, P0 + ['horizon'], '2.5'), 'players[0].horizon', LOADS),
    ('horizon-word', broken(BASE, P0 + ['horizon'], 'infinite'), 'players[0].horizon', LOADS),
    ('horizon-bool', broken(BASE, P0 + ['horizon'], True), 'players[0].horizon', LOADS),
    # the file's own keys
    ('version-2', broken(BASE, ['version'], 2), 'version', LOADS),
    ('version-string', broken(BASE, ['version'], '1'), 'version', LOADS),
    ('x0-matrix', broken(BASE, ['x0'], [[1.0, -1.0]]), 'x0', LOADS),
    ('x0-length', broken(BASE, ['x0'], [1.0]), 'x0', NO_FIX),
]


def _error(load):
    with pytest.raises(GameError) as info:
        load()
    return info.value


@pytest.mark.parametrize('data,field,outcome', [c[1:] for c in DATA_CASES],
                         ids=[c[0] for c in DATA_CASES])
def test_applying_the_hint_fixes_the_field(data, field, outcome):
    err = _error(lambda: loads_game(dump(data)))
    assert err.field == field, str(err)
    assert err.hint, str(err)
    m, fix = fixer_for(err.hint)
    if outcome is NO_FIX:
        assert fix is None, f'a hint with a value to apply is marked as having none: {err}'
        return
    assert fix is not None, f'no replacement value found in the hint: {err}'
    fixed = copy.deepcopy(data)
    fix(fixed, field_path(field), m, err)
    if outcome is LOADS:
        loads_game(dump(fixed))
    else:
        again = _error(lambda: loads_game(dump(fixed)))
        assert again.field == outcome != field, f'{err}\n  applied: {again}'


@pytest.mark.parametrize('data,field', [c[1:3] for c in DATA_CASES],
                         ids=[c[0] for c in DATA_CASES])
def test_the_python_api_gives_the_same_hints(data, field):
    """make_game shares the checker: same field, same hint (the file-only keys aside)."""
    from lqgame_ros.core import make_game
    if field in ('version', 'gains') or not all(key in data for key in ('A', 'C', 'players')):
        pytest.skip('a key of the file, not of make_game')
    want = _error(lambda: loads_game(dump(data)))
    got = _error(lambda: make_game(data['A'], data['C'], data['players'], data.get('x0'),
                                   name=data['name']))
    assert str(got) == str(want)


# --------------------------------------------------------------------------- text-level hints

TEXT_CASES = [
    # (id, bad text, how to apply the hint to the text, or None when the hint has no concrete fix)
    ('duplicate-key', dump(BASE) + 'A: [[0.4, 0.0], [0.0, 0.4]]\n',
     lambda text, err: '\n'.join(line for k, line in enumerate(text.splitlines(), 1)
                                 if k != int(re.search(r'line (\d+)', err.reason).group(1))
                                 or not line.startswith('A:')) + '\n'),
    ('tab-indent', dump(BASE).replace('  - ', '\t- ', 1), lambda text,
     err: text.replace('\t', '  ')),
    ('not-utf8', dump(BASE).replace("name: base", "name: caf\u00e9").encode('latin-1'),
     lambda data, err: data.decode('latin-1').encode('utf-8')),
    ('alias', 'A: &m [[0.5]]\nC: *m\nplayers: []\n', None),
    ('tag', 'A: !!python/name:os.system\nC: [[1]]\n', None),
    ('not-a-mapping', '- 1\n', None),
    ('syntax', 'A: [[1, 2]\nC: [[1]]\n', None),
    ('deep', dump({k: v for k, v in BASE.items() if k != 'A'}) + 'A: ' + '[' * 5000 + '0.5' + ']'
     * 5000 + '\n',
     lambda text, err: re.sub(r'(?m)^A: .*$', 'A: ' + err.hint.split('e.g. ', 1)[1], text)),
    ('deep-blocks', dump({k: v for k, v in BASE.items() if k != 'A'}) + 'A:\n' + '- ' * 2000
     + '0.5\n',
     lambda text, err: re.sub(r'(?ms)^A:\n.*$', 'A: ' + err.hint.split('e.g. ', 1)[1], text)),
    ('unhashable-key', '? [1, 2]\n: 3\n', None),
    ('too-large', 'A: [[1]]\n' + '#' * MAX_GAME_BYTES + '\n', None),
]


@pytest.mark.parametrize('text,fix', [c[1:] for c in TEXT_CASES], ids=[c[0] for c in TEXT_CASES])
def test_applying_a_text_hint_fixes_the_file(text, fix):
    err = _error(lambda: loads_game(text))
    assert err.hint, str(err)
    if fix is None:
        assert fixer_for(err.hint)[1] is None, str(err)
        return
    fixed = fix(text, err)
    game = loads_game(fixed)
    assert game.N == 2


# --------------------------------------------------------------------------- files and lqgame init

def test_a_mistyped_file_name_gets_did_you_mean(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    for typed in ('config/paper_exmaple.yaml', 'confg/paper_example.yaml',
                  'config/paper_example.yml',
                  str(CONFIG / 'paper_exampel.yaml')):
        err = _error(lambda: load_game(typed))
        m = re.search(r'did you mean (\S+)\?$', err.hint)
        assert m, str(err)
        assert load_game(m.group(1)).name  # the suggestion is a game that loads


@pytest.mark.parametrize('typed', ['my_game.yaml', 'games/mine.yml', 'notes', 'my-game.yaml'])
def test_a_missing_file_hint_creates_the_file(tmp_path, monkeypatch, capsys, typed):
    """``create a template with `lqgame init ...``` run as printed makes the file asked for."""
    monkeypatch.chdir(tmp_path)
    if os.path.dirname(typed):
        os.makedirs(os.path.dirname(typed))
    err = _error(lambda: load_game(typed))
    command = re.search(r'`lqgame (init [^`]+)`', err.hint).group(1).split()
    assert cli.main(command) == 0, capsys.readouterr().err
    assert load_game(typed).N == 2


@pytest.mark.parametrize('name', ['9lives', 'my-game', 'my game.yaml', 'x/9.yaml'])
def test_init_name_hints_work(tmp_path, monkeypatch, capsys, name):
    monkeypatch.chdir(tmp_path)
    os.makedirs('x')
    assert cli.main(['init', name]) == 2
    err = capsys.readouterr().err
    suggestion = re.search(r"e\.g\. '([^']+)'$", err.strip()).group(1)
    assert cli.main(['init', suggestion]) == 0, capsys.readouterr().err
    path = capsys.readouterr().out.strip()
    assert load_game(path).N == 2


@pytest.mark.parametrize('argv,path,name', [
    (['init', 'my_game.yaml'], 'my_game.yaml', 'my_game'),
    (['init', 'sub/other.yml'], 'sub/other.yml', 'other'),
    (['init', 'g.yaml', '--output', 'elsewhere.yaml'], 'elsewhere.yaml', 'g'),
    (['init', 'plain'], 'plain.yaml', 'plain'),
])
def test_init_takes_a_file_name(tmp_path, monkeypatch, capsys, argv, path, name):
    monkeypatch.chdir(tmp_path)
    os.makedirs('sub')
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.strip() == path
    assert load_game(path).name == name


# --------------------------------------------------------------------------- bounds that do not
# apply

def _bound_lines(text):
    return [line for line in text.splitlines() if 'bound = ' in line]


@pytest.mark.parametrize('game,horizon,caveat', [
    ('paper_example.yaml', 10, 'Theorem 1 covers zero references only'),
    ('paper_example_zero_reference.yaml', 1, 'lambda + b*epsilon < 1 fails at these horizons'),
    ('paper_example_zero_reference.yaml', 10, None),
])
def test_every_printed_bound_says_whether_it_applies(capsys, tmp_path, game, horizon, caveat):
    path = str(CONFIG / game)
    outputs = []
    assert cli.main(['bound', path, '--horizon', f'p1={horizon}', '--horizon',
                     f'p2={horizon}']) == 0
    outputs.append(capsys.readouterr().out)
    assert cli.main(['plot', 'costs', path, '--horizons', f'{horizon}:{horizon}', '--gap',
                     '--output', str(tmp_path / 'c.png')]) == 0
    outputs.append(capsys.readouterr().out)
    for text in outputs:
        lines = _bound_lines(text)
        assert len(lines) == 2, text
        for line in lines:
            if caveat is None:
                assert 'does not apply' not in line, line
            else:
                assert f'(does not apply: {caveat})' in line, line
    assert cli.main(['bound', path, '--json', '--horizon', f'p1={horizon}', '--horizon',
                     f'p2={horizon}']) == 0
    import json
    payload = json.loads(capsys.readouterr().out)
    assert payload['caveat'] == caveat and payload['applicable'] == (caveat is None)


def test_with_caveat():
    assert with_caveat('1.0', None) == '1.0'
    assert with_caveat('1.0', 'why') == '1.0 (does not apply: why)'


# --------------------------------------------------------------------------- every raise has a
# case

# lookups on a built game (not the checker of game data): their hints list the valid choices
NOT_CHECKER = {'index', 'R', 'with_horizons', 'require_x0'}


def _raise_sites():
    sites = set()
    for path in VALIDATOR:
        tree = ast.parse(path.read_text())
        for func in ast.walk(tree):
            if isinstance(func, ast.FunctionDef) and func.name not in NOT_CHECKER:
                for node in ast.walk(func):
                    if isinstance(node, ast.Raise) and node.exc is not None:
                        sites.add((path.name, node.lineno, node.end_lineno))
    return sites


def _raised_at(err):
    tb, where = err.__traceback__, None
    while tb is not None:
        if Path(tb.tb_frame.f_code.co_filename).resolve() in VALIDATOR:
            where = (Path(tb.tb_frame.f_code.co_filename).name, tb.tb_lineno)
        tb = tb.tb_next
    return where


def test_the_cases_reach_every_raise_of_the_validator(tmp_path, monkeypatch):
    hit = set()
    for _, data, _, _ in DATA_CASES:
        hit.add(_raised_at(_error(lambda: loads_game(dump(data)))))
    for _, text, _ in TEXT_CASES:
        hit.add(_raised_at(_error(lambda: loads_game(text))))
    big = tmp_path / 'big.yaml'
    big.write_bytes(b'#' * (MAX_GAME_BYTES + 1))
    for path in (tmp_path / 'missing.yaml', big):
        hit.add(_raised_at(_error(lambda: load_game(path))))
    from lqgame_ros.core import make_game
    hit.add(_raised_at(_error(lambda: make_game(BASE['A'], BASE['C'], BASE['players'], name=''))))
    missing = []
    for name, first, last in sorted(_raise_sites()):
        if not any(h is not None and h[0] == name and first <= h[1] <= last for h in hit):
            missing.append(f'{name}:{first}')
    assert not missing, f'raise sites without a case in this file: {missing}'

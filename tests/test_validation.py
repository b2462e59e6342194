"""Every validation rule of make_game / loads_game, with the exact message naming the field.

Each bad input is a mutation of one valid game (or raw YAML text). The same
cases go through the CLI, which must exit 2 with one line on stderr and no
traceback.
"""

import copy
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from lqgame_ros import cli
from lqgame_ros.core import GameError, make_game
from lqgame_ros.gamefile import MAX_GAME_BYTES, dumps_game, load_game, loads_game

CONFIG = Path(__file__).resolve().parents[1] / 'config'
NAME_RULE = 'must start with a letter and use only letters, digits and _ (it becomes a ROS topic name)'
PLAYER_KEYS = 'B, D, Q, R, discount, horizon, name, reference'
TOP_KEYS = 'version, name, A, C, x0, players'

BASE = {
    'version': 1,
    'name': 'base',
    'A': [[0.5, 0.1], [0.0, 0.4]],
    'C': [[1.0, 0.0], [0.0, 1.0]],
    'x0': [1.0, -1.0],
    'players': [
        {'name': 'p1', 'B': [[1.0], [0.0]], 'D': [[0.1], [0.0]], 'Q': [[1.0, 0.0], [0.0, 0.0]],
         'R': {'p1': 1.0, 'p2': [[0.1, 0.0], [0.0, 0.1]]}, 'discount': 0.9, 'reference': [0.5, 0.0],
         'horizon': 5},
        {'name': 'p2', 'B': [[0.0, 0.2], [1.0, 0.0]], 'D': [[0.0, 0.0], [0.0, 0.1]],
         'Q': [[0.0, 0.0], [0.0, 1.0]], 'R': {'p2': [[1.0, 0.0], [0.0, 1.0]]}, 'discount': 0.8,
         'horizon': 'inf'},
    ],
}


def mutated(path, value=None, delete=False):
    """Copy of BASE with the entry at ``path`` (keys/indices) replaced or deleted."""
    data = copy.deepcopy(BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


def exact(msg):
    return '^' + re.escape(msg) + '$'


def prefix(msg):
    return '^' + re.escape(msg)


P0, P1 = ('players', 0), ('players', 1)

# (id, mutated game data, expected message regex)
MUTATIONS = [
    # shapes
    ('A-not-square', mutated(('A',), [[1, 2, 3], [4, 5, 6]]), exact('A: must be square, got 2x3')),
    ('A-vector', mutated(('A',), [1.0, 2.0]), exact('A: must be a matrix (nested list of rows), got 1 dimensions')),
    ('A-empty', mutated(('A',), [[]]), exact('A: must not be empty')),
    ('A-ragged', mutated(('A',), [[1, 2], [3]]),
     exact('A: expected a number or a rectangular nested list of numbers')),
    ('A-3d', mutated(('A',), [[[1]]]), exact('A: must be a matrix (nested list of rows), got 3 dimensions')),
    ('C-cols', mutated(('C',), [[1.0, 0.0, 0.0]]), exact('C: must be ?x2, got 1x3')),
    ('B-rows', mutated(P0 + ('B',), [[1.0]]), exact('players[0].B: must be 2x?, got 1x1')),
    ('D-rows', mutated(P0 + ('D',), [[0.1]]), exact('players[0].D: must be 2x1, got 1x1')),
    ('D-cols', mutated(P1 + ('D',), [[0.0], [0.1]]), exact('players[1].D: must be 2x2, got 2x1')),
    ('Q-shape', mutated(P0 + ('Q',), [[1.0]]), exact('players[0].Q: must be 2x2, got 1x1')),
    # definiteness and symmetry
    ('Q-not-symmetric', mutated(P0 + ('Q',), [[1.0, 0.5], [0.0, 1.0]]), exact('players[0].Q: must be symmetric')),
    ('Q-indefinite', mutated(P1 + ('Q',), [[1.0, 0.0], [0.0, -1.0]]),
     exact('players[1].Q: must be symmetric positive semidefinite')),
    ('Q-negative', mutated(P0 + ('Q',), [[-1.0, 0.0], [0.0, -1.0]]),
     exact('players[0].Q: must be symmetric positive semidefinite')),
    ('Rii-zero', mutated(P0 + ('R', 'p1'), 0.0), exact('players[0].R[p1]: must be symmetric positive definite')),
    ('Rii-singular', mutated(P1 + ('R', 'p2'), [[1.0, 1.0], [1.0, 1.0]]),
     exact('players[1].R[p2]: must be symmetric positive definite')),
    ('Rii-indefinite', mutated(P1 + ('R', 'p2'), [[1.0, 0.0], [0.0, -1.0]]),
     exact('players[1].R[p2]: must be symmetric positive definite')),
    ('Rii-negative', mutated(P0 + ('R', 'p1'), -1.0), exact('players[0].R[p1]: must be symmetric positive definite')),
    ('Rii-not-symmetric', mutated(P1 + ('R', 'p2'), [[1.0, 0.2], [0.0, 1.0]]),
     exact('players[1].R[p2]: must be symmetric')),
    ('Rij-negative', mutated(P1 + ('R', 'p1'), -0.1),
     exact('players[1].R[p1]: must be symmetric positive semidefinite')),
    ('Rij-indefinite', mutated(P0 + ('R', 'p2'), [[0.1, 0.0], [0.0, -0.1]]),
     exact('players[0].R[p2]: must be symmetric positive semidefinite')),
    ('Rij-wrong-size', mutated(P0 + ('R', 'p2'), 0.1), exact('players[0].R[p2]: must be 2x2, got 1x1')),
    ('Rii-wrong-size', mutated(P1 + ('R', 'p2'), 1.0), exact('players[1].R[p2]: must be 2x2, got 1x1')),
    ('R-not-mapping', mutated(P0 + ('R',), [[1.0]]),
     exact('players[0].R: must be a mapping from player name to matrix, e.g. {p1: [[0.7]]}')),
    ('R-unknown-player', mutated(P0 + ('R', 'p9'), 1.0),
     exact('players[0].R[p9]: names no player; players are p1, p2')),
    ('R-missing-Rii', mutated(P1 + ('R',), {'p1': 0.1}),
     exact('players[1].R[p2]: missing: R^{ii} must be given (positive definite)')),
    # non-finite entries
    ('A-nan', mutated(('A',), [[math.nan, 0.1], [0.0, 0.4]]), exact('A: must be finite (no NaN or inf)')),
    ('B-inf', mutated(P0 + ('B',), [[math.inf], [0.0]]), exact('players[0].B: must be finite (no NaN or inf)')),
    ('C-minus-inf', mutated(('C',), [[-math.inf, 0.0], [0.0, 1.0]]), exact('C: must be finite (no NaN or inf)')),
    ('Q-nan', mutated(P1 + ('Q',), [[math.nan, 0.0], [0.0, 1.0]]),
     exact('players[1].Q: must be finite (no NaN or inf)')),
    ('R-inf', mutated(P0 + ('R', 'p1'), math.inf), exact('players[0].R[p1]: must be finite (no NaN or inf)')),
    ('x0-nan', mutated(('x0',), [math.nan, 0.0]), exact('x0: must be finite (no NaN or inf)')),
    ('reference-inf', mutated(P0 + ('reference',), [math.inf, 0.0]),
     exact('players[0].reference: must be finite (no NaN or inf)')),
    # discount
    ('discount-zero', mutated(P0 + ('discount',), 0), exact('players[0].discount: must be in (0, 1], got 0')),
    ('discount-negative', mutated(P0 + ('discount',), -0.5), exact('players[0].discount: must be in (0, 1], got -0.5')),
    ('discount-above-one', mutated(P1 + ('discount',), 1.5), exact('players[1].discount: must be in (0, 1], got 1.5')),
    ('discount-string', mutated(P0 + ('discount',), 'high'),
     exact("players[0].discount: must be a number in (0, 1], got 'high'")),
    ('discount-bool', mutated(P0 + ('discount',), True),
     exact('players[0].discount: must be a number in (0, 1], got True')),
    ('discount-null', mutated(P0 + ('discount',), None),
     exact('players[0].discount: must be a number in (0, 1], got None')),
    ('discount-nan', mutated(P0 + ('discount',), math.nan),
     exact('players[0].discount: must be a number in (0, 1], got nan')),
    ('discount-list', mutated(P0 + ('discount',), [0.9]),
     exact('players[0].discount: must be a number in (0, 1], got [0.9]')),
    # names
    ('duplicate-names', mutated(P1 + ('name',), 'p1'), exact("players[1].name: duplicate player name 'p1'")),
    ('name-digit-first', mutated(P0 + ('name',), '1p'), exact(f"players[0].name: '1p' {NAME_RULE}")),
    ('name-dash', mutated(P0 + ('name',), 'p-1'), exact(f"players[0].name: 'p-1' {NAME_RULE}")),
    ('name-space', mutated(P0 + ('name',), 'p 1'), exact(f"players[0].name: 'p 1' {NAME_RULE}")),
    ('name-slash', mutated(P0 + ('name',), 'a/b'), exact(f"players[0].name: 'a/b' {NAME_RULE}")),
    ('name-underscore-first', mutated(P0 + ('name',), '_p'), exact(f"players[0].name: '_p' {NAME_RULE}")),
    ('name-non-ascii-letter', mutated(P0 + ('name',), 'pé'), exact(f"players[0].name: 'pé' {NAME_RULE}")),
    ('name-non-ascii-digit', mutated(P1 + ('name',), 'p²'), exact(f"players[1].name: 'p²' {NAME_RULE}")),
    ('name-empty', mutated(P0 + ('name',), ''), exact('players[0].name: must be a non-empty string')),
    ('name-number', mutated(P0 + ('name',), 7), exact('players[0].name: must be a non-empty string')),
    ('game-name-number', mutated(('name',), 7), exact('name: must be a non-empty string')),
    # missing and unknown keys
    ('missing-A', mutated(('A',), delete=True), exact('A: missing')),
    ('missing-C', mutated(('C',), delete=True), exact('C: missing')),
    ('missing-players', mutated(('players',), delete=True), exact('players: missing')),
] + [
    (f'missing-player-{key}', mutated(P1 + (key,), delete=True), exact(f'players[1].{key}: missing'))
    for key in ('name', 'B', 'D', 'Q', 'R', 'discount')
] + [
    ('unknown-top-key', mutated(('gains',), 1), exact(f'gains: unknown key; allowed top-level keys are {TOP_KEYS}')),
    ('unknown-player-key', mutated(P0 + ('gain',), 1),
     exact(f'players[0].gain: unknown key; allowed keys are {PLAYER_KEYS}')),
    ('misspelt-player-key', mutated(P1 + ('refrence',), [0, 0]),
     exact(f'players[1].refrence: unknown key; allowed keys are {PLAYER_KEYS}')),
    # wrong types
    ('A-string', mutated(('A',), 'identity'), exact('A: expected a number or nested list of numbers, got str')),
    ('A-bool', mutated(('A',), True), exact('A: expected numbers, got bool')),
    ('A-dict', mutated(('A',), {'a': 1}), exact('A: expected a number or nested list of numbers, got dict')),
    ('A-null', mutated(('A',), None), exact('A: expected numbers, got NoneType')),
    ('A-words', mutated(('A',), [['a', 'b'], ['c', 'd']]),
     exact('A: expected a number or a rectangular nested list of numbers')),
    ('B-bool-entries', mutated(P0 + ('B',), [[True], [False]]), exact('players[0].B: expected numbers, got bool')),
    ('Q-null-entry', mutated(P0 + ('Q',), [[1.0, None], [None, 0.0]]),
     exact('players[0].Q: expected numbers, got NoneType')),
    ('x0-bool-entry', mutated(('x0',), [True, 0.0]), exact('x0: expected numbers, got bool')),
    ('players-string', mutated(('players',), 'p1, p2'), exact('players: must be a list of players')),
    ('players-mapping', mutated(('players',), {'p1': {}}), exact('players: must be a list of players')),
    ('player-not-mapping', mutated(P0, [1, 2]),
     exact('players[0]: must be a mapping with keys name, B, D, Q, R, discount')),
    ('empty-players', mutated(('players',), []), exact('players: must list at least one player')),
    # references
    ('reference-length', mutated(P0 + ('reference',), [1.0]), exact('players[0].reference: must have length 2, got 1')),
    ('reference-matrix', mutated(P0 + ('reference',), [[1.0, 0.0]]),
     exact('players[0].reference: must be a vector (flat list) of length 2')),
    ('reference-string', mutated(P0 + ('reference',), 'up'),
     exact('players[0].reference: expected a number or nested list of numbers, got str')),
    ('sequence-width', mutated(P1 + ('reference',), {'sequence': [[0.0, 1.0], [1.0, 2.0, 3.0]]}),
     exact('players[1].reference.sequence: expected a number or a rectangular nested list of numbers')),
    ('sequence-wrong-width', mutated(P1 + ('reference',), {'sequence': [[0.0, 1.0, 2.0]]}),
     exact('players[1].reference.sequence: each entry must have length 2 (outputs), got 3')),
    ('sequence-empty', mutated(P1 + ('reference',), {'sequence': []}),
     exact('players[1].reference.sequence: must be a non-empty list of vectors of length 2')),
    ('sequence-flat', mutated(P1 + ('reference',), {'sequence': [0.0, 1.0]}),
     exact('players[1].reference.sequence: must be a non-empty list of vectors of length 2')),
    ('sequence-nan', mutated(P1 + ('reference',), {'sequence': [[0.0, math.nan]]}),
     exact('players[1].reference.sequence: must be finite (no NaN or inf)')),
    ('reference-bad-mapping', mutated(P1 + ('reference',), {'seq': [[0.0, 1.0]]}),
     exact('players[1].reference: a mapping reference must be {sequence: [[...], ...]}')),
    # horizon
    ('horizon-zero', mutated(P0 + ('horizon',), 0),
     exact('players[0].horizon: must be a positive integer or "inf", got 0')),
    ('horizon-negative', mutated(P0 + ('horizon',), -3),
     exact('players[0].horizon: must be a positive integer or "inf", got -3')),
    ('horizon-fraction', mutated(P0 + ('horizon',), 2.5),
     exact('players[0].horizon: must be a positive integer or "inf", got 2.5')),
    ('horizon-word', mutated(P0 + ('horizon',), 'abc'),
     exact("players[0].horizon: must be a positive integer or \"inf\", got 'abc'")),
    ('horizon-bool', mutated(P0 + ('horizon',), True),
     exact('players[0].horizon: must be a positive integer or "inf", got True')),
    ('horizon-null', mutated(P1 + ('horizon',), None),
     exact('players[1].horizon: must be a positive integer or "inf", got None')),
    ('horizon-minus-inf', mutated(P1 + ('horizon',), '-inf'),
     exact("players[1].horizon: must be a positive integer or \"inf\", got '-inf'")),
    ('horizon-nan', mutated(P1 + ('horizon',), math.nan),
     exact('players[1].horizon: must be a positive integer or "inf", got nan')),
    # top level
    ('x0-length', mutated(('x0',), [1.0]), exact('x0: must have length 2, got 1')),
    ('x0-matrix', mutated(('x0',), [[1.0, 0.0]]), exact('x0: must be a vector (flat list) of length 2')),
    ('version-2', mutated(('version',), 2),
     exact('version: unsupported game file version 2 (this reader knows version 1)')),
    ('version-string', mutated(('version',), '1'),
     exact("version: unsupported game file version '1' (this reader knows version 1)")),
    ('version-bool', mutated(('version',), True),
     exact('version: unsupported game file version True (this reader knows version 1)')),
]

BIG = 'A: [[1]]\n' + '#' * MAX_GAME_BYTES + '\n'

# (id, YAML text or bytes, expected message regex)
TEXTS = [
    ('scalar', '42\n', exact('game file: must be a YAML mapping with keys A, C, players (got a int)')),
    ('string', 'just text\n', exact('game file: must be a YAML mapping with keys A, C, players (got a str)')),
    ('list', '- A: [[1]]\n- C: [[1]]\n',
     exact('game file: must be a YAML mapping with keys A, C, players (got a list)')),
    ('empty-file', '', exact('game file: must be a YAML mapping with keys A, C, players (got empty)')),
    ('only-comments', '# nothing here\n',
     exact('game file: must be a YAML mapping with keys A, C, players (got empty)')),
    ('syntax-unclosed', 'A: [[1, 2]\nC: [[1]]\n', prefix('game file: line 2: not valid YAML (')),
    ('syntax-mapping', 'A: b: c\n', exact('game file: line 1: not valid YAML (mapping values are not allowed here)')),
    ('syntax-tab', 'A:\n\t- 1\n', prefix('game file: line 2: not valid YAML (')),
    ('python-tag', '!!python/object/apply:os.system ["echo hi"]\n',
     r"^game file: line 1: could not determine a constructor for the tag "
     r"'tag:yaml\.org,2002:python/object/apply:os\.system' \(only plain YAML data is accepted; "
     r"tags that construct objects are refused\)$"),
    ('python-tag-nested', 'A: !!python/name:os.system\nC: [[1]]\nplayers: []\n',
     r"^game file: line 1: could not determine a constructor for the tag 'tag:yaml\.org,2002:python/name:os\.system'"),
    ('local-tag', 'A: !matrix [[1]]\n', r"^game file: line 1: could not determine a constructor for the tag '!matrix'"),
    ('alias', 'A: &m [[0.5]]\nC: *m\nplayers: []\n',
     exact('game file: line 2: YAML aliases (*m) are not allowed in game files')),
    ('billion-laughs', 'a: &a ["x", "x"]\nb: &b [*a, *a]\nc: [*b, *b]\n',
     exact('game file: line 2: YAML aliases (*a) are not allowed in game files')),
    ('duplicate-top-key', 'A: [[0.5]]\nC: [[1]]\nA: [[0.4]]\n', exact("game file: line 3: duplicate key 'A'")),
    ('duplicate-player-key', 'A: [[0.5]]\nC: [[1]]\nplayers:\n  - name: a\n    B: 1\n    B: 2\n',
     exact("game file: line 6: duplicate key 'B'")),
    ('unhashable-key', '? [1, 2]\n: 3\n', exact('game file: line 1: unhashable mapping key')),
    ('non-string-key', '1: 2\nA: [[1]]\n', exact(f'1: unknown key; allowed top-level keys are {TOP_KEYS}')),
    ('binary', 'A: !!binary aGVsbG8=\n' + yaml.safe_dump({k: BASE[k] for k in ('C', 'players')}),
     exact('A: expected a number or nested list of numbers, got bytes')),
    ('huge', BIG, exact(f'game file: too large ({len(BIG)} bytes; the limit is {MAX_GAME_BYTES})')),
    ('non-utf8', b'A: [[0.5]]\nname: "\xff\xfe"\n', exact('game file: not UTF-8 text')),
    ('latin1', 'name: caf\u00e9\n'.encode('latin-1'), exact('game file: not UTF-8 text')),
    ('deep-nesting', 'A: ' + '[' * 5000 + '1' + ']' * 5000 + '\n',
     exact('game file: nested too deeply to be a game file')),
]


def dump(data):
    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.parametrize('data,expected', [c[1:] for c in MUTATIONS], ids=[c[0] for c in MUTATIONS])
def test_loads_game_refuses_mutation(data, expected):
    with pytest.raises(GameError, match=expected):
        loads_game(dump(data))


# cases that only a file can express (the Python API has no version or top-level mapping)
FILE_ONLY = {'missing-A', 'missing-C', 'missing-players', 'unknown-top-key', 'version-2', 'version-string',
             'version-bool'}
API_CASES = [c for c in MUTATIONS if c[0] not in FILE_ONLY]


@pytest.mark.parametrize('data,expected', [c[1:] for c in API_CASES], ids=[c[0] for c in API_CASES])
def test_make_game_refuses_mutation(data, expected):
    """The same rules hold for the Python API, without a file."""
    with pytest.raises(GameError, match=expected):
        make_game(data['A'], data['C'], data['players'], data.get('x0'), name=data['name'])


@pytest.mark.parametrize('text,expected', [c[1:] for c in TEXTS], ids=[c[0] for c in TEXTS])
def test_loads_game_refuses_text(text, expected):
    with pytest.raises(GameError, match=expected):
        loads_game(text)


def test_error_carries_field_and_reason():
    with pytest.raises(GameError) as info:
        loads_game(dump(mutated(P1 + ('Q',), [[1.0, 0.0], [0.0, -1.0]])))
    assert info.value.field == 'players[1].Q'
    assert info.value.reason == 'must be symmetric positive semidefinite'
    assert str(info.value) == 'players[1].Q: must be symmetric positive semidefinite'
    assert isinstance(info.value, ValueError)


def test_object_constructing_tag_is_not_executed(tmp_path):
    marker = tmp_path / 'pwned'
    for text in (f'!!python/object/apply:os.system ["touch {marker}"]\n',
                 f'A: !!python/object/apply:os.system ["touch {marker}"]\nC: [[1]]\n',
                 f'A: !!python/object/apply:subprocess.call [["touch", "{marker}"]]\n'):
        with pytest.raises(GameError, match='tags that construct objects are refused'):
            loads_game(text)
        path = tmp_path / 'evil.yaml'
        path.write_text(text)
        with pytest.raises(GameError, match='^' + re.escape(str(path)) + ': line 1: could not determine'):
            load_game(path)
    assert not marker.exists()


def test_load_game_names_the_file(tmp_path):
    missing = tmp_path / 'nope.yaml'
    with pytest.raises(GameError, match='^' + re.escape(str(missing)) + r': cannot read game file \('):
        load_game(missing)
    with pytest.raises(GameError, match='^' + re.escape(str(tmp_path)) + r': cannot read game file \('):
        load_game(tmp_path)
    big = tmp_path / 'big.yaml'
    big.write_bytes(b'#' * (MAX_GAME_BYTES + 1))
    with pytest.raises(GameError, match=exact(f'{big}: too large ({MAX_GAME_BYTES + 1} bytes; '
                                              f'the limit is {MAX_GAME_BYTES})')):
        load_game(big)
    bad = tmp_path / 'bad.yaml'
    bad.write_bytes(b'A: [[1]]\n\xff\n')
    with pytest.raises(GameError, match=exact(f'{bad}: not UTF-8 text')):
        load_game(bad)


@pytest.mark.parametrize('path,value,check', [
    (P0 + ('horizon',), 'inf', lambda g: g.players[0].horizon == math.inf),
    (P0 + ('horizon',), 'INF', lambda g: g.players[0].horizon == math.inf),
    (P0 + ('horizon',), math.inf, lambda g: g.players[0].horizon == math.inf),
    (P0 + ('horizon',), 7.0, lambda g: g.players[0].horizon == 7 and isinstance(g.players[0].horizon, int)),
    (P0 + ('horizon',), ' 8 ', lambda g: g.players[0].horizon == 8),
    (P0 + ('discount',), 1, lambda g: g.players[0].discount == 1.0),
    (P0 + ('R', 'p1'), [[2.0]], lambda g: g.players[0].R[0].shape == (1, 1)),
    (P1 + ('R', 'p1'), 0.0, lambda g: not np.any(g.players[1].R[0])),     # R^ij = 0 is PSD
    (P0 + ('Q',), [[0.0, 0.0], [0.0, 0.0]], lambda g: not np.any(g.players[0].Q)),
    (P1 + ('reference',), {'sequence': [[0.0, 1.0], [2.0, 3.0]]},
     lambda g: g.players[1].reference.values.shape == (2, 2)),
    (('x0',), None, lambda g: g.x0 is None),
])
def test_valid_variants_are_accepted(path, value, check):
    game = loads_game(dump(mutated(path, value)))
    assert check(game)


def test_yaml_exponent_without_dot_is_a_number():
    """PyYAML reads ``1e-1`` as a string; inside a matrix it must still be the number."""
    text = dump(BASE).replace('- - 0.5\n', '- - 5e-1\n', 1)
    assert '5e-1' in text
    assert loads_game(text).A[0, 0] == 0.5


def test_missing_reference_and_horizon_defaults():
    data = mutated(P0 + ('reference',), delete=True)
    del data['players'][0]['horizon']
    game = loads_game(dump(data))
    assert game.players[0].reference.is_zero and game.players[0].horizon == math.inf


# ---------------------------------------------------------------------------
# dumps_game / loads_game round trip, bit for bit
# ---------------------------------------------------------------------------

def assert_same_game(a, b):
    def same(x, y):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes()
    assert a.name == b.name and a.names == b.names
    same(a.A, b.A)
    same(a.C, b.C)
    assert (a.x0 is None) == (b.x0 is None)
    if a.x0 is not None:
        same(a.x0, b.x0)
    for pa, pb in zip(a.players, b.players):
        for key in ('B', 'D', 'Q'):
            same(getattr(pa, key), getattr(pb, key))
        assert len(pa.R) == len(pb.R)
        for Ra, Rb in zip(pa.R, pb.R):
            same(Ra, Rb)
        assert pa.discount == pb.discount and pa.horizon == pb.horizon
        same(pa.reference.values, pb.reference.values)


@pytest.mark.parametrize('path', sorted(p for p in CONFIG.glob('*.yaml') if not p.name.endswith('.params.yaml')),
                         ids=lambda p: p.name)
def test_round_trip_config_files(path):
    game = load_game(path)
    text = dumps_game(game)
    again = loads_game(text)
    assert_same_game(game, again)
    assert dumps_game(again) == text


def test_round_trip_awkward_floats():
    rng = np.random.default_rng(3)
    vals = [0.1 + 0.2, 1 / 3, 1e-300, 5e-324, -2.5e300, math.pi, 123456789.123456789]
    A = rng.choice(vals, size=(3, 3)) * 1e-300 + rng.standard_normal((3, 3)) / 7
    W = rng.standard_normal((2, 2)) / 3
    game = make_game(A, [[1 / 3, 0.1 + 0.2, 1e-17]], [
        dict(name='a1', B=rng.standard_normal((3, 2)) / 7, D=[[1e-300, 5e-324]], Q=[[math.pi]],
             R={'a1': W @ W.T + np.eye(2) / 3, 'b_2': [[0.1 + 0.2]]}, discount=1 / 3,
             reference={'sequence': [[1 / 7], [2 / 7], [2 / 7]]}, horizon=3),
        dict(name='b_2', B=rng.standard_normal((3, 1)), D=[[0.0]], Q=[[0.0]], R={'b_2': [[1 / 9]]},
             discount=1.0, horizon='inf'),
    ], x0=rng.standard_normal(3), name='awkward')
    again = loads_game(dumps_game(game))
    assert_same_game(game, again)


# ---------------------------------------------------------------------------
# the CLI: exit 2, one line on stderr, no traceback
# ---------------------------------------------------------------------------

def _write(tmp_path, payload):
    path = tmp_path / 'bad.yaml'
    if isinstance(payload, bytes):
        path.write_bytes(payload)
    else:
        path.write_text(payload, encoding='utf-8')
    return path


CLI_CASES = [(c[0], dump(c[1]), c[2]) for c in MUTATIONS] + [c for c in TEXTS if c[0] != 'huge']


@pytest.mark.parametrize('payload,expected', [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_cli_solve_refuses_bad_game_in_process(tmp_path, capsys, payload, expected):
    path = _write(tmp_path, payload)
    assert cli.main(['solve', str(path), '--horizon', '3']) == 2
    out, err = capsys.readouterr()
    assert out == ''
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('lqgame solve: error: ')
    assert 'Traceback' not in err
    reason = lines[0][len('lqgame solve: error: '):]
    if reason.startswith(str(path) + ': '):
        reason = 'game file: ' + reason[len(str(path)) + 2:]
    assert re.search(expected, reason), (reason, expected)


@pytest.mark.parametrize('argv,expected', [
    (['solve', '{good}', '--horizon', '0'], exact('--horizon: must be a positive integer or "inf", got 0')),
    (['solve', '{good}', '--horizon', 'abc'], exact("--horizon: must be a positive integer or \"inf\", got 'abc'")),
    (['solve', '{good}', '--horizon', 'inf'],
     exact('--horizon: solve takes a finite T; use `lqgame limit` for the infinite horizon')),
    (['solve', '{good}', '--horizon', '3', '--x0', '1'], exact('x0: must have length 3, got 1')),
    (['solve', '{good}', '--horizon', '3', '--x0', '1,a,2'],
     exact("--x0: expected comma-separated numbers, got '1,a,2'")),
    (['sweep', '{good}', '--horizons', '5:1'],
     exact("--horizons: expected FIRST:LAST[:STEP] or a comma list of integers, got '5:1'")),
    (['sweep', '{good}', '--horizons', '0,1'], exact("--horizons: horizons must be positive integers, got '0,1'")),
    (['bound', '{good}', '--horizon', 'p9=3'], prefix("player: unknown player 'p9'; players are p1, p2")),
    (['bound', '{good}', '--horizon', 'p1'], exact("--horizon: expected NAME=T (e.g. p1=5 or p2=inf), got 'p1'")),
    (['bound', '{good}', '--horizon', 'p1=0'], exact('horizon[p1]: must be a positive integer or "inf", got 0')),
    (['limit', '{missing}'], prefix('{missing}: cannot read game file (')),
])
def test_cli_refuses_bad_arguments(tmp_path, capsys, argv, expected):
    missing = str(tmp_path / 'missing.yaml')
    argv = [a.format(good=CONFIG / 'paper_example_zero_reference.yaml', missing=missing) for a in argv]
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 1 and 'Traceback' not in err, err
    assert lines[0].startswith(f'lqgame {argv[0]}: error: ')
    reason = lines[0].split(': error: ', 1)[1]
    assert re.search(expected.replace(re.escape('{missing}'), re.escape(missing)), reason), reason


SUBPROCESS_CASES = ['Q-indefinite', 'python-tag', 'non-utf8', 'deep-nesting', 'missing-A']


@pytest.mark.parametrize('case', SUBPROCESS_CASES)
def test_cli_subprocess_exit_2_one_line_no_traceback(tmp_path, case):
    payload, expected = {c[0]: c[1:] for c in CLI_CASES}[case]
    path = _write(tmp_path, payload)
    marker = tmp_path / 'pwned'
    if case == 'python-tag':
        path.write_text(f'!!python/object/apply:os.system ["touch {marker}"]\n')
    proc = subprocess.run([sys.executable, '-m', 'lqgame_ros.cli', 'solve', str(path), '--horizon', '3'],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == ''
    assert 'Traceback' not in proc.stderr
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith('lqgame solve: error: ')
    assert not marker.exists()

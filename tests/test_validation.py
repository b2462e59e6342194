"""
Every validation rule of make_game / loads_game, with the exact message naming the field.

Each bad input is a mutation of one valid game (or raw YAML text). The same
cases go through the CLI, which must exit 2 with one line on stderr and no
traceback.
"""

import copy
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml

from runtime_helpers import CONFIG

from lqgame_ros import cli
from lqgame_ros.core import GameError, make_game
from lqgame_ros.gamefile import (MAX_FLOW_DEPTH, MAX_GAME_BYTES, dumps_game, load_game,
                                 loads_game)

NAME_RULE = ('must start with a letter and use only letters, digits and _ '
             '(it becomes a ROS topic name)')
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
         'R': {'p1': 1.0, 'p2': [[0.1, 0.0], [0.0, 0.1]]}, 'discount': 0.9,
         'reference': [0.5, 0.0],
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


def fix(fact, hint):
    """Return the whole message: the fact, then after '; ' the suggested fix."""
    return exact(f'{fact}; {hint}')


def hinted(regex, hint):
    """Return a message matching ``regex`` (anchored at the start) that ends with '; <hint>'."""
    return regex + '.*; ' + re.escape(hint) + '$'


P0, P1 = ('players', 0), ('players', 1)

# (id, mutated game data, expected message regex)
MUTATIONS = [
    # shapes
    ('A-not-square', mutated(('A',), [[1, 2, 3], [4, 5, 6]]),
     fix('A: must be square, got 2x3', 'A is n x n, one row and one column per state')),
    ('A-vector', mutated(('A',), [1.0, 2.0]),
     fix('A: must be a matrix (nested list of rows), got 1 dimensions',
         'write it as a list of rows, e.g. [[1, 0], [0, 2]] '
         '(the diagonal matrix of these entries)')),
    ('A-empty', mutated(('A',), [[]]),
     fix('A: must not be empty', 'give at least one row of numbers, e.g. [[1.0]]')),
    ('A-ragged', mutated(('A',), [[1, 2], [3]]),
     fix('A: expected a number or a rectangular nested list of numbers',
         'every row needs the same number of entries')),
    ('A-3d', mutated(('A',), [[[1]]]),
     fix('A: must be a matrix (nested list of rows), got 3 dimensions',
         'write it as a list of rows, e.g. [[1]] (without the extra brackets)')),
    ('A-4d', mutated(('A',), [[[[1, 2]], [[3, 4]]]]),
     fix('A: must be a matrix (nested list of rows), got 4 dimensions',
         'write it as a list of rows, e.g. [[1, 2], [3, 4]] (without the extra brackets)')),
    ('B-3d-mixed', mutated(P0 + ('B',), [[[1, 2], [3, 4]], [[5, 6], [7, 8]]]),
     fix('players[0].B: must be a matrix (nested list of rows), got 3 dimensions',
         'write it as a list of rows, e.g. [[1], [0]] (B needs one row per state (A is 2x2))')),
    ('C-cols', mutated(('C',), [[1.0, 0.0, 0.0]]),
     fix('C: must be ?x2, got 1x3', 'C needs one column per state (A is 2x2)')),
    ('B-rows', mutated(P0 + ('B',), [[1.0]]),
     fix('players[0].B: must be 2x?, got 1x1', 'B needs one row per state (A is 2x2)')),
    ('D-rows', mutated(P0 + ('D',), [[0.1]]),
     fix('players[0].D: must be 2x1, got 1x1',
         'D is p x m with p = 2 (rows of C) and m = 1 (columns of players[0].B)')),
    ('D-cols', mutated(P1 + ('D',), [[0.0], [0.1]]),
     fix('players[1].D: must be 2x2, got 2x1',
         'D is p x m with p = 2 (rows of C) and m = 2 (columns of players[1].B)')),
    ('Q-shape', mutated(P0 + ('Q',), [[1.0]]),
     fix('players[0].Q: must be 2x2, got 1x1', 'Q is p x p with p = 2 outputs (rows of C)')),
    # definiteness and symmetry
    ('Q-not-symmetric', mutated(P0 + ('Q',), [[1.0, 0.5], [0.0, 1.0]]),
     fix('players[0].Q: must be symmetric, but entries (0, 1) = 0.5 and (1, 0) = 0 differ (the '
         'largest asymmetry)',
         "use its symmetric part (Q + Q')/2, here 0.25 for both")),
    ('Q-indefinite', mutated(P1 + ('Q',), [[1.0, 0.0], [0.0, -1.0]]),
     fix('players[1].Q: must be symmetric positive semidefinite, but its smallest eigenvalue is '
         '-1',
         'an output cost needs every eigenvalue >= 0, e.g. a diagonal with entries >= 0')),
    ('Q-negative', mutated(P0 + ('Q',), [[-1.0, 0.0], [0.0, -1.0]]),
     fix('players[0].Q: must be symmetric positive semidefinite, but its smallest eigenvalue is '
         '-1',
         'an output cost needs every eigenvalue >= 0, e.g. a diagonal with entries >= 0')),
    ('Rii-zero', mutated(P0 + ('R', 'p1'), 0.0),
     fix('players[0].R[p1]: must be symmetric positive definite, but its smallest eigenvalue is 0',
         "R^ii, p1's cost on its own control, needs every eigenvalue > 0, e.g. 1.0")),
    ('Rii-singular', mutated(P1 + ('R', 'p2'), [[1.0, 1.0], [1.0, 1.0]]),
     fix('players[1].R[p2]: must be symmetric positive definite, but its smallest eigenvalue is 0',
         "R^ii, p2's cost on its own control, needs every eigenvalue > 0, e.g. [[1, 0], [0, 1]]")),
    ('Rii-indefinite', mutated(P1 + ('R', 'p2'), [[1.0, 0.0], [0.0, -1.0]]),
     fix('players[1].R[p2]: must be symmetric positive definite, but its smallest eigenvalue is '
         '-1',
         "R^ii, p2's cost on its own control, needs every eigenvalue > 0, e.g. [[1, 0], [0, 1]]")),
    ('Rii-negative', mutated(P0 + ('R', 'p1'), -1.0),
     fix('players[0].R[p1]: must be symmetric positive definite, but its smallest eigenvalue is '
         '-1',
         "R^ii, p1's cost on its own control, needs every eigenvalue > 0, e.g. 1.0")),
    ('Rii-not-symmetric', mutated(P1 + ('R', 'p2'), [[1.0, 0.2], [0.0, 1.0]]),
     fix('players[1].R[p2]: must be symmetric, but entries (0, 1) = 0.2 and (1, 0) = 0 differ '
         '(the largest asymmetry)',
         "use its symmetric part (R[p2] + R[p2]')/2, here 0.1 for both")),
    ('Rij-negative', mutated(P1 + ('R', 'p1'), -0.1),
     fix('players[1].R[p1]: must be symmetric positive semidefinite, but its smallest eigenvalue '
         'is -0.1',
         'R^ij needs every eigenvalue >= 0 (leave R[p1] out for zero)')),
    ('Rij-indefinite', mutated(P0 + ('R', 'p2'), [[0.1, 0.0], [0.0, -0.1]]),
     fix('players[0].R[p2]: must be symmetric positive semidefinite, but its smallest eigenvalue '
         'is -0.1',
         'R^ij needs every eigenvalue >= 0 (leave R[p2] out for zero)')),
    ('Rij-wrong-size', mutated(P0 + ('R', 'p2'), 0.1),
     fix('players[0].R[p2]: must be 2x2, got 1x1',
         'R[p2] is m x m with m = 2, the controls of p2 (columns of players[1].B)')),
    ('Rii-wrong-size', mutated(P1 + ('R', 'p2'), 1.0),
     fix('players[1].R[p2]: must be 2x2, got 1x1',
         'R[p2] is m x m with m = 2, the controls of p2 (columns of players[1].B)')),
    ('R-not-mapping', mutated(P0 + ('R',), [[1.0]]),
     fix('players[0].R: must be a mapping from player name to matrix, e.g. {p1: [[0.7]]}',
         'here e.g. {p1: 1.0}')),
    ('R-unknown-player', mutated(P0 + ('R', 'p9'), 1.0),
     fix('players[0].R[p9]: names no player', 'the game has p1, p2')),
    ('R-missing-Rii', mutated(P1 + ('R',), {'p1': 0.1}),
     fix('players[1].R[p2]: missing: R^{ii} must be given (positive definite)',
         'add p2: [[1, 0], [0, 1]] (its own control cost) under R')),
    # non-finite entries
    ('A-nan', mutated(('A',), [[math.nan, 0.1], [0.0, 0.4]]),
     fix('A: must be finite (no NaN or inf)', 'replace the nan at [0, 0] with a finite number')),
    ('B-inf', mutated(P0 + ('B',), [[math.inf], [0.0]]),
     fix('players[0].B: must be finite (no NaN or inf)',
         'replace the inf at [0, 0] with a finite number')),
    ('C-minus-inf', mutated(('C',), [[-math.inf, 0.0], [0.0, 1.0]]),
     fix('C: must be finite (no NaN or inf)', 'replace the -inf at [0, 0] with a finite number')),
    ('Q-nan', mutated(P1 + ('Q',), [[math.nan, 0.0], [0.0, 1.0]]),
     fix('players[1].Q: must be finite (no NaN or inf)',
         'replace the nan at [0, 0] with a finite number')),
    ('R-inf', mutated(P0 + ('R', 'p1'), math.inf),
     fix('players[0].R[p1]: must be finite (no NaN or inf)',
         'replace the inf with a finite number')),
    ('x0-nan', mutated(('x0',), [math.nan, 0.0]),
     fix('x0: must be finite (no NaN or inf)', 'replace the nan at [0] with a finite number')),
    ('reference-inf', mutated(P0 + ('reference',), [math.inf, 0.0]),
     fix('players[0].reference: must be finite (no NaN or inf)',
         'replace the inf at [0] with a finite number')),
    # discount
    ('discount-zero', mutated(P0 + ('discount',), 0),
     fix('players[0].discount: must be in (0, 1], got 0', 'e.g. 0.9 (1 means no discounting)')),
    ('discount-negative', mutated(P0 + ('discount',), -0.5),
     fix('players[0].discount: must be in (0, 1], got -0.5', 'e.g. 0.9 (1 means no discounting)')),
    ('discount-above-one', mutated(P1 + ('discount',), 1.5),
     fix('players[1].discount: must be in (0, 1], got 1.5', 'e.g. 0.9 (1 means no discounting)')),
    ('discount-string', mutated(P0 + ('discount',), 'high'),
     fix("players[0].discount: must be a number in (0, 1], got 'high'",
         'e.g. 0.9 (1 means no discounting)')),
    ('discount-bool', mutated(P0 + ('discount',), True),
     fix('players[0].discount: must be a number in (0, 1], got True',
         'e.g. 0.9 (1 means no discounting)')),
    ('discount-null', mutated(P0 + ('discount',), None),
     fix('players[0].discount: must be a number in (0, 1], got None',
         'e.g. 0.9 (1 means no discounting)')),
    ('discount-nan', mutated(P0 + ('discount',), math.nan),
     fix('players[0].discount: must be a number in (0, 1], got nan',
         'e.g. 0.9 (1 means no discounting)')),
    ('discount-list', mutated(P0 + ('discount',), [0.9]),
     fix('players[0].discount: must be a number in (0, 1], got [0.9]',
         'e.g. 0.9 (1 means no discounting)')),
    # names
    ('duplicate-names', mutated(P1 + ('name',), 'p1'),
     fix("players[1].name: duplicate player name 'p1'",
         "give each player its own name, e.g. 'p2' (players[0] is 'p1')")),
    ('name-digit-first', mutated(P0 + ('name',), '1p'),
     fix(f"players[0].name: '1p' {NAME_RULE}", "e.g. 'p1'")),
    ('name-dash', mutated(P0 + ('name',), 'p-1'),
     fix(f"players[0].name: 'p-1' {NAME_RULE}", "e.g. 'p1'")),
    ('name-space', mutated(P0 + ('name',), 'p 1'),
     fix(f"players[0].name: 'p 1' {NAME_RULE}", "e.g. 'p1'")),
    ('name-slash', mutated(P0 + ('name',), 'a/b'),
     fix(f"players[0].name: 'a/b' {NAME_RULE}", "e.g. 'p1'")),
    ('name-underscore-first', mutated(P0 + ('name',), '_p'),
     fix(f"players[0].name: '_p' {NAME_RULE}", "e.g. 'p1'")),
    ('name-non-ascii-letter', mutated(P0 + ('name',), 'pé'),
     fix(f"players[0].name: 'pé' {NAME_RULE}", "e.g. 'p1'")),
    ('name-non-ascii-digit', mutated(P1 + ('name',), 'p²'),
     fix(f"players[1].name: 'p²' {NAME_RULE}", "e.g. 'p2'")),
    ('name-empty', mutated(P0 + ('name',), ''),
     fix('players[0].name: must be a non-empty string', "e.g. 'p1'")),
    ('name-number', mutated(P0 + ('name',), 7),
     fix('players[0].name: must be a non-empty string, got 7', "e.g. 'p1'")),
    ('game-name-number', mutated(('name',), 7),
     fix('name: must be a non-empty string, got 7', "e.g. 'my_game'")),
    # missing and unknown keys
    ('missing-A', mutated(('A',), delete=True),
     fix('A: missing',
         'add A, the n x n state matrix (`lqgame init NAME` writes a commented template)')),
    ('missing-C', mutated(('C',), delete=True),
     fix('C: missing',
         'add C, the p x n output matrix (`lqgame init NAME` writes a commented template)')),
    ('missing-players', mutated(('players',), delete=True),
     fix('players: missing',
         'add players, the list of players (`lqgame init NAME` writes a commented template)')),
] + [
    (f'missing-player-{key}', mutated(P1 + (key,), delete=True),
     prefix(f'players[1].{key}: missing; add {key}, '))
    for key in ('name', 'B', 'D', 'Q', 'R', 'discount')
] + [
    ('unknown-top-key', mutated(('gains',), 1),
     fix('gains: unknown key', f'allowed top-level keys are {TOP_KEYS}')),
    ('unknown-player-key', mutated(P0 + ('gain',), 1),
     fix('players[0].gain: unknown key', f'allowed keys are {PLAYER_KEYS}')),
    ('misspelt-player-key', mutated(P1 + ('refrence',), [0, 0]),
     fix('players[1].refrence: unknown key',
         f"did you mean 'reference'? (allowed keys are {PLAYER_KEYS})")),
    # wrong types
    ('A-string', mutated(('A',), 'identity'),
     fix('A: expected a number or nested list of numbers, got str',
         'write it as a list like [[1.0, 0.0], [0.0, 1.0]]')),
    ('A-bool', mutated(('A',), True),
     fix('A: expected numbers, got bool',
         'write numbers (YAML reads true, false, yes, no, on, off as booleans)')),
    ('A-dict', mutated(('A',), {'a': 1}),
     fix('A: expected a number or nested list of numbers, got dict',
         'write it as a list like [[1.0, 0.0], [0.0, 1.0]]')),
    ('A-null', mutated(('A',), None),
     fix('A: expected numbers, got NoneType',
         'fill in the empty entry (YAML reads an empty value, ~ or null as None)')),
    ('A-words', mutated(('A',), [['a', 'b'], ['c', 'd']]),
     fix('A: expected a number or a rectangular nested list of numbers', "'a' is not a number")),
    ('B-bool-entries', mutated(P0 + ('B',), [[True], [False]]),
     fix('players[0].B: expected numbers, got bool',
         'write numbers (YAML reads true, false, yes, no, on, off as booleans)')),
    ('Q-null-entry', mutated(P0 + ('Q',), [[1.0, None], [None, 0.0]]),
     fix('players[0].Q: expected numbers, got NoneType',
         'fill in the empty entry (YAML reads an empty value, ~ or null as None)')),
    ('x0-bool-entry', mutated(('x0',), [True, 0.0]),
     fix('x0: expected numbers, got bool',
         'write numbers (YAML reads true, false, yes, no, on, off as booleans)')),
    ('players-string', mutated(('players',), 'p1, p2'),
     fix('players: must be a list of players',
         'start each player with "- name: p1" under players:')),
    ('players-mapping', mutated(('players',), {'p1': {}}),
     fix('players: must be a list of players',
         'start each player with "- name: p1" under players:')),
    ('player-not-mapping', mutated(P0, [1, 2]),
     fix('players[0]: must be a mapping with keys name, B, D, Q, R, discount',
         '`lqgame init NAME` writes a commented template')),
    ('empty-players', mutated(('players',), []),
     fix('players: must list at least one player',
         '`lqgame init NAME` writes a commented template')),
    # references
    ('reference-length', mutated(P0 + ('reference',), [1.0]),
     fix('players[0].reference: must have length 2, got 1',
         'a reference has one entry per output (C has 2 rows)')),
    ('reference-matrix', mutated(P0 + ('reference',), [[1.0, 0.0]]),
     fix('players[0].reference: must be a vector (flat list) of length 2',
         'write it as one flat list, e.g. [1, 0]')),
    ('reference-string', mutated(P0 + ('reference',), 'up'),
     fix('players[0].reference: expected a number or nested list of numbers, got str',
         'write it as a list like [1.0, 0.0]')),
    ('sequence-width', mutated(P1 + ('reference',), {'sequence': [[0.0, 1.0], [1.0, 2.0, 3.0]]}),
     fix('players[1].reference.sequence: expected a number or a rectangular nested list of '
         'numbers',
         'every row needs the same number of entries')),
    ('sequence-wrong-width', mutated(P1 + ('reference',), {'sequence': [[0.0, 1.0, 2.0]]}),
     fix('players[1].reference.sequence: each entry must have length 2 (outputs), got 3',
         'one number per output (C has 2 rows)')),
    ('sequence-empty', mutated(P1 + ('reference',), {'sequence': []}),
     fix('players[1].reference.sequence: must be a non-empty list of vectors of length 2',
         'one row of 2 numbers per stage, e.g. [[0, 0], [1, 1]]')),
    ('sequence-flat', mutated(P1 + ('reference',), {'sequence': [0.0, 1.0]}),
     fix('players[1].reference.sequence: must be a non-empty list of vectors of length 2',
         'one row of 2 numbers per stage, e.g. [[0, 0], [1, 1]]')),
    ('sequence-nan', mutated(P1 + ('reference',), {'sequence': [[0.0, math.nan]]}),
     fix('players[1].reference.sequence: must be finite (no NaN or inf)',
         'replace the nan at [0, 1] with a finite number')),
    ('reference-bad-mapping', mutated(P1 + ('reference',), {'seq': [[0.0, 1.0]]}),
     fix('players[1].reference: a mapping reference must be {sequence: [[...], ...]}',
         'or give a constant vector of length 2 (one entry per output)')),
    # horizon
    ('horizon-zero', mutated(P0 + ('horizon',), 0),
     fix('players[0].horizon: must be a positive integer or "inf", got 0',
         'e.g. 10, or inf for the limiting FNE gain')),
    ('horizon-negative', mutated(P0 + ('horizon',), -3),
     fix('players[0].horizon: must be a positive integer or "inf", got -3',
         'e.g. 10, or inf for the limiting FNE gain')),
    ('horizon-fraction', mutated(P0 + ('horizon',), 2.5),
     fix('players[0].horizon: must be a positive integer or "inf", got 2.5',
         'a horizon counts stages, e.g. 2 or 3')),
    ('horizon-word', mutated(P0 + ('horizon',), 'abc'),
     fix("players[0].horizon: must be a positive integer or \"inf\", got 'abc'",
         'e.g. 10, or inf for the limiting FNE gain')),
    ('horizon-bool', mutated(P0 + ('horizon',), True),
     fix('players[0].horizon: must be a positive integer or "inf", got True',
         'e.g. 10, or inf for the limiting FNE gain')),
    ('horizon-null', mutated(P1 + ('horizon',), None),
     fix('players[1].horizon: must be a positive integer or "inf", got None',
         'e.g. 10, or inf for the limiting FNE gain')),
    ('horizon-minus-inf', mutated(P1 + ('horizon',), '-inf'),
     fix("players[1].horizon: must be a positive integer or \"inf\", got '-inf'",
         'e.g. 10, or inf for the limiting FNE gain')),
    ('horizon-nan', mutated(P1 + ('horizon',), math.nan),
     fix('players[1].horizon: must be a positive integer or "inf", got nan',
         'e.g. 10, or inf for the limiting FNE gain')),
    # top level
    ('x0-length', mutated(('x0',), [1.0]),
     fix('x0: must have length 2, got 1', 'x0 has one entry per state (A is 2x2)')),
    ('x0-matrix', mutated(('x0',), [[1.0, 0.0]]),
     fix('x0: must be a vector (flat list) of length 2',
         'write it as one flat list, e.g. [1, 0]')),
    ('version-2', mutated(('version',), 2),
     fix('version: unsupported game file version 2 (this reader knows version 1)',
         'write version: 1 (unquoted) or leave it out')),
    ('version-string', mutated(('version',), '1'),
     fix("version: unsupported game file version '1' (this reader knows version 1)",
         'write version: 1 (unquoted) or leave it out')),
    ('version-bool', mutated(('version',), True),
     fix('version: unsupported game file version True (this reader knows version 1)',
         'write version: 1 (unquoted) or leave it out')),
]

BIG = 'A: [[1]]\n' + '#' * MAX_GAME_BYTES + '\n'

# (id, YAML text or bytes, expected message regex)
TEXTS = [
    ('scalar', '42\n',
     fix('game file: must be a YAML mapping with keys A, C, players (got a int)',
         '`lqgame init NAME` writes a commented template')),
    ('string', 'just text\n',
     fix('game file: must be a YAML mapping with keys A, C, players (got a str)',
         '`lqgame init NAME` writes a commented template')),
    ('list', '- A: [[1]]\n- C: [[1]]\n',
     fix('game file: must be a YAML mapping with keys A, C, players (got a list)',
         '`lqgame init NAME` writes a commented template')),
    ('empty-file', '',
     fix('game file: must be a YAML mapping with keys A, C, players (got empty)',
         '`lqgame init NAME` writes a commented template')),
    ('only-comments', '# nothing here\n',
     fix('game file: must be a YAML mapping with keys A, C, players (got empty)',
         '`lqgame init NAME` writes a commented template')),
    ('syntax-unclosed', 'A: [[1, 2]\nC: [[1]]\n',
     hinted(prefix('game file: line 2: not valid YAML ('),
            'check the brackets, colons and indentation on that line and the one before')),
    ('syntax-mapping', 'A: b: c\n',
     fix('game file: line 1: not valid YAML (mapping values are not allowed here)',
         'check the brackets, colons and indentation on that line and the one before')),
    ('syntax-tab', 'A:\n\t- 1\n',
     hinted(prefix('game file: line 2: not valid YAML ('), 'indent with spaces, not tabs')),
    ('python-tag', '!!python/object/apply:os.system ["echo hi"]\n',
     hinted(r"^game file: line 1: could not determine a constructor for the tag "
            r"'tag:yaml\.org,2002:python/object/apply:os\.system' \(only plain YAML data is "
            r"accepted; tags that construct objects are refused\)",
            'remove the !tag and write plain numbers and lists')),
    ('python-tag-nested', 'A: !!python/name:os.system\nC: [[1]]\nplayers: []\n',
     hinted(r"^game file: line 1: could not determine a constructor for the tag "
            r"'tag:yaml\.org,2002:python/name:os\.system'",
            'remove the !tag and write plain numbers and lists')),
    ('local-tag', 'A: !matrix [[1]]\n',
     hinted(r"^game file: line 1: could not determine a constructor for the tag '!matrix'",
            'remove the !tag and write plain numbers and lists')),
    ('alias', 'A: &m [[0.5]]\nC: *m\nplayers: []\n',
     fix('game file: line 2: YAML aliases (*m) are not allowed in game files',
         'write the value out in full')),
    ('billion-laughs', 'a: &a ["x", "x"]\nb: &b [*a, *a]\nc: [*b, *b]\n',
     fix('game file: line 2: YAML aliases (*a) are not allowed in game files',
         'write the value out in full')),
    ('duplicate-top-key', 'A: [[0.5]]\nC: [[1]]\nA: [[0.4]]\n',
     fix("game file: line 3: duplicate key 'A'", 'keep only one of them')),
    ('duplicate-player-key', 'A: [[0.5]]\nC: [[1]]\nplayers:\n  - name: a\n    B: 1\n    B: 2\n',
     fix("game file: line 6: duplicate key 'B'", 'keep only one of them')),
    ('unhashable-key', '? [1, 2]\n: 3\n',
     fix('game file: line 1: unhashable mapping key',
         'keys are plain names such as A or discount')),
    ('non-string-key', '1: 2\nA: [[1]]\n',
     fix('1: unknown key', f'allowed top-level keys are {TOP_KEYS}')),
    ('binary', 'A: !!binary aGVsbG8=\n' + yaml.safe_dump({k: BASE[k] for k in ('C', 'players')}),
     fix('A: expected a number or nested list of numbers, got bytes',
         'write it as a list like [[1.0, 0.0], [0.0, 1.0]]')),
    ('huge', BIG,
     fix(f'game file: too large ({len(BIG)} bytes; the limit is {MAX_GAME_BYTES})',
         'is this the game file? games are small YAML files')),
    ('non-utf8', b'A: [[0.5]]\nname: "\xff\xfe"\n',
     fix('game file: not UTF-8 text', 'save the file as UTF-8')),
    ('latin1', 'name: caf\u00e9\n'.encode('latin-1'),
     fix('game file: not UTF-8 text', 'save the file as UTF-8')),
    ('deep-nesting', 'A: ' + '[' * 5000 + '1' + ']' * 5000 + '\n',
     fix('game file: nested too deeply to be a game file',
         'a matrix is a list of rows, e.g. [[1.0, 0.0], [0.0, 1.0]]')),
]


def dump(data):
    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.parametrize('data,expected', [c[1:] for c in MUTATIONS],
                         ids=[c[0] for c in MUTATIONS])
def test_loads_game_refuses_mutation(data, expected):
    with pytest.raises(GameError, match=expected):
        loads_game(dump(data))


# cases that only a file can express (the Python API has no version or top-level mapping)
FILE_ONLY = {'missing-A', 'missing-C', 'missing-players', 'unknown-top-key', 'version-2',
             'version-string',
             'version-bool'}
API_CASES = [c for c in MUTATIONS if c[0] not in FILE_ONLY]


@pytest.mark.parametrize('data,expected', [c[1:] for c in API_CASES],
                         ids=[c[0] for c in API_CASES])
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
    fact = 'must be symmetric positive semidefinite, but its smallest eigenvalue is -1'
    hint = 'an output cost needs every eigenvalue >= 0, e.g. a diagonal with entries >= 0'
    assert info.value.field == 'players[1].Q'
    assert info.value.hint == hint
    assert info.value.reason == f'{fact}; {hint}'
    assert str(info.value) == f'players[1].Q: {fact}; {hint}'
    assert isinstance(info.value, ValueError)


def test_error_without_hint_has_none():
    err = GameError('x', 'bad')
    assert (str(err), err.reason, err.hint) == ('x: bad', 'bad', None)


ALL_REFUSALS = [(c[0], dump(c[1]), c[2]) for c in MUTATIONS] + list(TEXTS)


@pytest.mark.parametrize('text', [c[1] for c in ALL_REFUSALS], ids=[c[0] for c in ALL_REFUSALS])
def test_every_refusal_suggests_a_fix(text):
    """Each message is one line: the field and the fact, then '; ' and what to do (the hint)."""
    with pytest.raises(GameError) as info:
        loads_game(text)
    err = info.value
    assert err.hint, str(err)
    assert str(err).endswith('; ' + err.hint)
    assert err.reason.endswith('; ' + err.hint) and str(err) == f'{err.field}: {err.reason}'
    assert '\n' not in str(err) and len(str(err)) < 400


# near misses of names, keys and words: "did you mean"
DID_YOU_MEAN = [
    ('player-key-discont', mutated(P0 + ('discont',), 0.9),
     "players[0].discont: unknown key; did you mean 'discount'?"),
    ('player-key-case', mutated(P0 + ('q',), 1.0), "players[0].q: unknown key; did you mean 'Q'?"),
    ('top-key-player', mutated(('player',), []), "player: unknown key; did you mean 'players'?"),
    ('top-key-x_0', mutated(('x_0',), [1.0, 0.0]), "x_0: unknown key; did you mean 'x0'?"),
    ('R-player-case', mutated(P0 + ('R', 'P2'), 0.1),
     "players[0].R[P2]: names no player; did you mean 'p2'?"),
    ('reference-seqence', mutated(P1 + ('reference',), {'seqence': [[0.0, 1.0]]}),
     "players[1].reference: a mapping reference must be {sequence: [[...], ...]}; did you mean "
     "'sequence'?"),
    ('horizon-infinite', mutated(P0 + ('horizon',), 'infinite'),
     "players[0].horizon: must be a positive integer or \"inf\", got 'infinite'; did you mean "
     "'inf'?"),
]


@pytest.mark.parametrize('data,expected', [c[1:] for c in DID_YOU_MEAN],
                         ids=[c[0] for c in DID_YOU_MEAN])
def test_near_misses_say_did_you_mean(data, expected):
    with pytest.raises(GameError, match=prefix(expected)):
        loads_game(dump(data))


@pytest.mark.parametrize('data,hint', [
    (mutated(P0 + ('discount',), '0.9'), 'write the number without quotes'),
    (mutated(P0 + ('Q',), [[2.0, 1.0], [0.0, 2.0]]),
     "use its symmetric part (Q + Q')/2, here 0.5 for both"),
    (mutated(P1 + ('R', 'p2'), [[1.0, 0.0], [0.0, 1e-20]]),
     "R^ii, p2's cost on its own control, needs every eigenvalue > 0, e.g. [[1, 0], [0, 1]]"),
    (mutated(P0 + ('name',), 'p-1'), "e.g. 'p1'"),
    (mutated(P0 + ('horizon',), 7.5), 'a horizon counts stages, e.g. 7 or 8'),
    (mutated(P1 + ('R',), {'p1': 0.1}), 'add p2: [[1, 0], [0, 1]] (its own control cost) under R'),
    (mutated(P0 + ('B',), [[1.0], [None]]), 'fill in the empty entry'),
    (mutated(('A',), [[0.5, 'x'], [0.0, 0.4]]), "'x' is not a number"),
    (mutated(('C',), [[1.0, 0.0], [0.0, 1.0, 2.0]]), 'every row needs the same number of entries'),
])
def test_specific_hints(data, hint):
    with pytest.raises(GameError) as info:
        loads_game(dump(data))
    assert info.value.hint.startswith(hint), str(info.value)


@pytest.mark.parametrize('opening', ['[', '{a: '])
def test_nesting_is_refused_past_the_limit_only(opening):
    closing = ']' if opening == '[' else '}'
    depths = (MAX_FLOW_DEPTH, MAX_FLOW_DEPTH + 1)
    at, past = (f'A: {opening * d}1{closing * d}\n' for d in depths)
    with pytest.raises(GameError, match='C: missing'):   # read to the end, then checked
        loads_game(at)
    with pytest.raises(GameError, match='nested too deeply to be a game file'):
        loads_game(past)


def test_tiny_eigenvalue_is_named_relative_to_the_largest():
    with pytest.raises(GameError, match=prefix('players[1].R[p2]: must be symmetric positive '
                                               'definite, but its '
                                               'smallest eigenvalue 1e-13 is tiny next to the '
                                               'largest 1; ')):
        loads_game(dump(mutated(P1 + ('R', 'p2'), [[1.0, 0.0], [0.0, 1e-13]])))


def test_api_unknown_player_lists_the_players():
    game = loads_game(dump(BASE))
    with pytest.raises(GameError, match=exact("player: unknown player 'p3'; the game has p1, p2")):
        game.index('p3')
    with pytest.raises(GameError, match=exact(
            "player: unknown player 'P1'; did you mean 'p1'? (the game has p1, p2)")):
        game.index('P1')
    with pytest.raises(GameError, match=exact(
            'player: index 2 out of range 0..1; use 0..1 or a name (p1, p2)')):
        game.index(2)
    with pytest.raises(GameError,
                       match=exact("horizon[p3]: unknown player 'p3'; the game has p1, p2")):
        game.with_horizons({'p3': 4})
    nox0 = loads_game(dump(mutated(('x0',), delete=True)))
    with pytest.raises(GameError, match=exact('x0: no initial state; add x0 (2 numbers, one per '
                                              'state) to the game '
                                              'file or give --x0')):
        nox0.require_x0()


def test_object_constructing_tag_is_not_executed(tmp_path):
    marker = tmp_path / 'pwned'
    for text in (f'!!python/object/apply:os.system ["touch {marker}"]\n',
                 f'A: !!python/object/apply:os.system ["touch {marker}"]\nC: [[1]]\n',
                 f'A: !!python/object/apply:subprocess.call [["touch", "{marker}"]]\n'):
        with pytest.raises(GameError, match='tags that construct objects are refused'):
            loads_game(text)
        path = tmp_path / 'evil.yaml'
        path.write_text(text)
        with pytest.raises(GameError, match='^' + re.escape(str(path))
                           + ': line 1: could not determine'):
            load_game(path)
    assert not marker.exists()


def test_load_game_names_the_file(tmp_path):
    missing = tmp_path / 'nope.yaml'
    with pytest.raises(GameError, match=fix(f'{missing}: cannot read game file (No such file or '
                                            'directory)',
                                            f'check the path, or create a template with '
                                            f'`lqgame init {missing}`')):
        load_game(missing)
    with pytest.raises(GameError, match=hinted('^' + re.escape(str(tmp_path))
                                               + r': cannot read game file \(',
                                               'give the path of the .yaml file, not of a '
                                               'directory')):
        load_game(tmp_path)
    big = tmp_path / 'big.yaml'
    big.write_bytes(b'#' * (MAX_GAME_BYTES + 1))
    with pytest.raises(GameError, match=fix(f'{big}: too large ({MAX_GAME_BYTES + 1} bytes; '
                                            f'the limit is {MAX_GAME_BYTES})',
                                            'is this the game file? games are small YAML files')):
        load_game(big)
    bad = tmp_path / 'bad.yaml'
    bad.write_bytes(b'A: [[1]]\n\xff\n')
    with pytest.raises(GameError, match=fix(f'{bad}: not UTF-8 text', 'save the file as UTF-8')):
        load_game(bad)


@pytest.mark.parametrize('path,value,check', [
    (P0 + ('horizon',), 'inf', lambda g: g.players[0].horizon == math.inf),
    (P0 + ('horizon',), 'INF', lambda g: g.players[0].horizon == math.inf),
    (P0 + ('horizon',), math.inf, lambda g: g.players[0].horizon == math.inf),
    (P0 + ('horizon',), 7.0, lambda g: g.players[0].horizon == 7
     and isinstance(g.players[0].horizon, int)),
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
    """Read ``1e-1`` as the number inside a matrix (PyYAML reads it as a string)."""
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


@pytest.mark.parametrize('path', sorted(p for p in CONFIG.glob('*.yaml')
                                        if not p.name.endswith('.params.yaml')),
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


CLI_CASES = ([(c[0], dump(c[1]), c[2]) for c in MUTATIONS] + [c for c in TEXTS if c[0] != 'huge']
             + [(c[0], dump(c[1]), prefix(c[2])) for c in DID_YOU_MEAN])


@pytest.mark.parametrize('payload,expected', [c[1:] for c in CLI_CASES],
                         ids=[c[0] for c in CLI_CASES])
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


HORIZON_FORMS = 'e.g. 10, or inf for the limiting FNE gain'
RANGE_FORMS = 'e.g. --horizons 1:20, 1:50:5 or 1,2,10'


@pytest.mark.parametrize('argv,expected', [
    (['solve', '{good}', '--horizon', '0'],
     fix('--horizon: must be a positive integer or "inf", got 0', HORIZON_FORMS)),
    (['solve', '{good}', '--horizon', 'abc'],
     fix("--horizon: must be a positive integer or \"inf\", got 'abc'", HORIZON_FORMS)),
    (['solve', '{good}', '--horizon', 'Inf.'], fix("--horizon: must be a positive integer or "
                                                   "\"inf\", got 'Inf.'",
                                                   HORIZON_FORMS)),
    (['solve', '{good}', '--horizon', 'infinty'],
     fix("--horizon: must be a positive integer or \"inf\", got 'infinty'",
         "did you mean 'inf'?")),
    (['solve', '{good}', '--horizon', '3.5'],
     fix("--horizon: must be a positive integer or \"inf\", got '3.5'",
         'a horizon counts stages, e.g. 3 or 4')),
    (['solve', '{good}', '--horizon', 'inf'],
     exact('--horizon: solve takes a finite T; use `lqgame limit` for the infinite horizon')),
    (['solve', '{good}', '--horizon', '3', '--x0', '1'],
     fix('--x0: must have length 3, got 1', 'x0 has one entry per state (A is 3x3)')),
    (['solve', '{good}', '--horizon', '3', '--x0', '1,a,2'],
     fix("--x0: expected comma-separated numbers, got '1,a,2'",
         'e.g. --x0 1,0,0.5 (write --x0=-1,0,0.5 when it starts with -)')),
    (['sweep', '{good}', '--horizons', '5:1'],
     fix("--horizons: expected FIRST:LAST[:STEP] or a comma list of integers, got '5:1'",
         'LAST must not be below FIRST, e.g. --horizons 1:5')),
    (['sweep', '{good}', '--horizons', '1:9:0'],
     fix("--horizons: expected FIRST:LAST[:STEP] or a comma list of integers, got '1:9:0'",
         'STEP must be at least 1, e.g. --horizons 1:9:1')),
    (['sweep', '{good}', '--horizons', '1-20'],
     fix("--horizons: expected FIRST:LAST[:STEP] or a comma list of integers, got '1-20'",
         RANGE_FORMS)),
    (['sweep', '{good}', '--horizons', '0,1'],
     fix("--horizons: horizons must be positive integers, got '0,1'",
         f'horizons start at 1, {RANGE_FORMS}')),
    (['bound', '{good}', '--horizon', 'p9=3'],
     fix("horizon[p9]: unknown player 'p9'", 'the game has p1, p2')),
    (['bound', '{good}', '--horizon', 'P2=3'],
     fix("horizon[P2]: unknown player 'P2'", "did you mean 'p2'? (the game has p1, p2)")),
    (['bound', '{good}', '--horizon', 'p1'],
     fix("--horizon: expected NAME=T (e.g. p1=5 or p2=inf), got 'p1'",
         'give one --horizon NAME=T per player, e.g. --horizon p1=5 --horizon p2=inf')),
    (['bound', '{good}', '--horizon', 'p1=0'], fix('horizon[p1]: must be a positive integer or '
                                                   '"inf", got 0',
                                                   HORIZON_FORMS)),
    (['limit', '{missing}'], fix('{missing}: cannot read game file (No such file or directory)',
                                 'check the path, or create a template with `lqgame init '
                                 '{missing}`')),
    (['limit', 'missing_game.yaml'], fix('missing_game.yaml: cannot read game file (No such file '
                                         'or directory)',
                                         'check the path, or create a template with `lqgame init '
                                         'missing_game.yaml`')),
    (['limit', '{tmp}'], hinted(prefix('{tmp}: cannot read game file ('),
                                'give the path of the .yaml file, not of a directory')),
    (['init', '9lives'], fix(f"NAME: '9lives' {NAME_RULE}", "e.g. 'game_9lives'")),
])
def test_cli_refuses_bad_arguments(tmp_path, capsys, monkeypatch, argv, expected):
    monkeypatch.chdir(tmp_path)
    missing = str(tmp_path / 'missing.yaml')
    argv = [a.format(good=CONFIG / 'paper_example_zero_reference.yaml', missing=missing,
                     tmp=tmp_path)
            for a in argv]
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 1 and 'Traceback' not in err, err
    assert lines[0].startswith(f'lqgame {argv[0]}: error: ')
    reason = lines[0].split(': error: ', 1)[1]
    for name, value in (('missing', missing), ('tmp', str(tmp_path))):
        expected = expected.replace(re.escape('{' + name + '}'), re.escape(value))
    assert re.search(expected, reason), (reason, expected)


# argparse errors: one line, exit 2, a near choice or option suggested, else a pointer to --help
@pytest.mark.parametrize('argv,expected', [
    (['slove', 'g.yaml'],
     "lqgame: error: argument COMMAND: invalid choice: 'slove' (choose from "),
    (['run', '{good}', '-S', '3', '--on-timeout', 'hld'],
     "lqgame run: error: argument --on-timeout: invalid choice: 'hld' (choose from abort, hold, "
     "zero); "
     "did you mean 'hold'?"),
    (['node', 'plnt'],
     "lqgame node: error: argument NODE: invalid choice: 'plnt' (choose from plant, player, "
     "recorder); did you mean 'plant'?"),
    (['solve', '{good}', '--horizn', '3'],
     'lqgame solve: error: the following arguments are required: --horizon/-T; did you mean '
     '--horizon? '
     '(--horizn is not an option)'),
    (['solve', '{good}', '-T', '3', '--jsn'],
     'lqgame solve: error: unrecognized arguments: --jsn; did you mean --json? (--jsn is not an '
     'option)'),
    (['solve', '{good}', '-T', '3', 'extra'],
     'lqgame solve: error: unrecognized arguments: extra; see `lqgame solve --help`'),
    (['solve', '{good}', '-T', '3', '--x0', '-1,0,0'],
     'lqgame solve: error: argument --x0: expected one argument; a value that starts with - needs '
     'the form '
     '--OPTION=VALUE'),
    (['solve'], 'lqgame solve: error: the following arguments are required: GAME, --horizon/-T; '
                'see `lqgame solve --help`'),
    (['run', '{good}', '--stages', 'ten'],
     "lqgame run: error: argument --stages/-S: invalid int value: 'ten'; see `lqgame run --help`"),
])
def test_cli_argument_errors_one_line_with_hint(capsys, argv, expected):
    argv = [a.format(good=CONFIG / 'paper_example_zero_reference.yaml') for a in argv]
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    out, err = capsys.readouterr()
    assert out == '' and 'Traceback' not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith(expected), err
    if argv[0] == 'slove':
        assert err.rstrip().endswith("; did you mean 'solve'?")


def test_cli_argument_error_subprocess_one_line():
    proc = subprocess.run([sys.executable, '-m', 'lqgame_ros.cli', 'limt', 'x.yaml'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == '' and 'Traceback' not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(
        "lqgame: error: argument COMMAND: invalid choice: 'limt' (choose from solve, limit, ")
    assert lines[0].endswith("; did you mean 'limit'?")


def test_init_unwritable_path_one_line(tmp_path, capsys):
    target = tmp_path / 'no' / 'such' / 'dir' / 'g.yaml'
    assert cli.main(['init', 'g', '--output', str(target)]) == 2
    out, err = capsys.readouterr()
    assert out == '' and err == (f'lqgame init: {target}: cannot write (No such file or '
                                 'directory); check that its '
                                 'directory exists and is writable\n')


SUBPROCESS_CASES = ['Q-indefinite', 'python-tag', 'non-utf8', 'deep-nesting', 'missing-A']


@pytest.mark.parametrize('case', SUBPROCESS_CASES)
def test_cli_subprocess_exit_2_one_line_no_traceback(tmp_path, case):
    payload, expected = {c[0]: c[1:] for c in CLI_CASES}[case]
    path = _write(tmp_path, payload)
    marker = tmp_path / 'pwned'
    if case == 'python-tag':
        path.write_text(f'!!python/object/apply:os.system ["touch {marker}"]\n')
    proc = subprocess.run([sys.executable, '-m', 'lqgame_ros.cli', 'solve', str(path), '--horizon',
                           '3'],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == ''
    assert 'Traceback' not in proc.stderr
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith('lqgame solve: error: ')
    assert not marker.exists()

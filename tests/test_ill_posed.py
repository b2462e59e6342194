"""Ill-posed games warn: an unstable closed loop or a limit that does not exist (A = 3I, B = 0)."""

import json

import numpy as np
import pytest

from runtime_helpers import PAPER

from lqgame_ros import cli
from lqgame_ros.core.analytic import profile_warnings
from lqgame_ros.gamefile import load_game

DIVERGING = """\
version: 1
name: diverging
A: [[3.0, 0.0], [0.0, 3.0]]
C: [[1.0, 0.0], [0.0, 1.0]]
x0: [1.0, -1.0]
players:
  - {name: p1, B: [[0.0], [0.0]], D: [[0.0], [0.0]], Q: [[1.0, 0.0], [0.0, 0.0]], R: {p1: 1.0},
     discount: 0.95, horizon: 3}
  - {name: p2, B: [[0.0], [0.0]], D: [[0.0], [0.0]], Q: [[0.0, 0.0], [0.0, 1.0]], R: {p2: 1.0},
     discount: 0.9, horizon: 5}
"""


@pytest.fixture
def diverging(tmp_path):
    path = tmp_path / 'diverging.yaml'
    path.write_text(DIVERGING)
    return path


def _radius(path):
    """
    Return the spectral radius of A + B K with B = 0: A's own, by numpy.

    Independent of the code.
    """
    return float(np.max(np.abs(np.linalg.eigvals(load_game(path).A))))


def test_profile_warnings_name_the_radius_and_the_assumption(diverging):
    found = profile_warnings(load_game(diverging))
    assert len(found) == 2
    assert (
        f'spectral radius {_radius(diverging):.6g} >= 1' in found[0] and 'p1=3, p2=5' in found[0]
    )
    assert found[1].startswith('Assumption 1(ii) fails')
    assert profile_warnings(load_game(PAPER)) == []


@pytest.mark.parametrize(
    'argv', [['solve', '--horizon', '5'], ['sweep', '--horizons', '1:3'], ['gap']]
)
def test_commands_warn_in_one_line_and_in_json(diverging, capsys, argv):
    command, *rest = argv
    code = cli.main([command, str(diverging), *rest])
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if 'warning' in line]
    assert len(lines) == 1, err
    assert (
        lines[0].startswith(f'lqgame {command}: warning: ')
        and 'spectral radius 3 >= 1' in lines[0]
    )
    assert 'Assumption 1(ii)' in lines[0]
    if (
        command == 'gap'
    ):  # its best response does not exist here: a numerical failure, after the warning
        assert code == 1 and err.index('warning') < err.index('numerical failure')
        return
    assert code == 0
    code = cli.main([command, str(diverging), *rest, '--json'])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and len(data['warnings']) == 2 and 'spectral radius 3' in data['warnings'][0]


def test_the_paper_example_at_t1_is_unstable(capsys):
    """At T = 1 the paper example's closed loop diverges (its discounted cost stays finite)."""
    from lqgame_ros.core import FiniteHorizonStrategy

    game = load_game(PAPER)
    K = FiniteHorizonStrategy(game, {'p1': 1, 'p2': 1}).K
    rho = float(np.max(np.abs(np.linalg.eigvals(game.A + game.B @ K))))
    assert rho > 1
    code = cli.main(['sweep', str(PAPER), '--horizons', '1:3', '--json'])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data['warnings'] == [
        'the closed loop is unstable at T = 1 (1 of 3 horizons; at worst spectral radius '
        f'{rho:.6g} >= 1): the state grows without bound'
    ]


@pytest.mark.parametrize(
    'argv',
    [
        ['solve', '--horizon', '5'],
        ['sweep', '--horizons', '2:4'],
        ['gap', '--horizon', 'p1=3', '--horizon', 'p2=8'],
    ],
)
def test_well_posed_games_do_not_warn(capsys, argv):
    command, *rest = argv
    code = cli.main([command, str(PAPER), *rest, '--json'])
    out, err = capsys.readouterr()
    assert code == 0 and 'warning' not in err and json.loads(out)['warnings'] == []


def test_large_costs_print_g_style():
    from lqgame_ros.cli.util import fmt_cost

    assert fmt_cost(288632576908827200.0) == '2.886326e+17'
    assert fmt_cost(38.7814756) == '38.781476' and fmt_cost(float('inf')) == 'inf'


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_a_diverging_run_completes_with_a_warning(diverging, capsys):
    code = cli.main(['run', str(diverging), '--stages', '20'])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert [line for line in err.splitlines() if 'warning' in line] == [
        line
        for line in err.splitlines()
        if line.startswith('lqgame run: warning: the closed loop')
    ]
    assert 'spectral radius 3 >= 1' in err and 'Assumption 1(ii)' in err
    row = next(line.split() for line in out.splitlines() if line.strip().startswith('p1 '))
    assert 'e+' in row[2] and len(row[2]) <= 14, out  # %g style, not 18 digits
    code = cli.main(['run', str(diverging), '--stages', '5', '--json'])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data['ok'] and len(data['warnings']) == 2

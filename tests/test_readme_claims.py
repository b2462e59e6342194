"""
Every result README.md states is computed here from the program's output (a false claim fails).

Each test reads the claim's numbers out of the README's own text (a regular expression on the
sentence), computes them with the program, and compares them at the precision printed. The
console blocks of ROS-free commands are run and their printed output compared with the program's.
"""

import json
import math
import re

import pytest

from runtime_helpers import PAPER, ROOT, ZERO

from lqgame_ros import cli
from lqgame_ros.core import FiniteHorizonStrategy, closed_loop_costs, limit_fne, simulate
from lqgame_ros.core.gap import nash_gap
from lqgame_ros.gamefile import load_game

README = (ROOT / 'README.md').read_text(encoding='utf-8')
PROSE = ' '.join(README.split())   # sentences without their line breaks
NUMBER = r'([0-9]+(?:\.[0-9]+)?(?:e[-+]?[0-9]+)?)'
ROUNDING = 1e-12   # below this a printed value is rounding noise: it only has to stay below


def claim(pattern):
    """Return the numbers a README sentence states (``NUM`` in ``pattern`` marks each)."""
    found = re.search(pattern.replace('NUM', NUMBER), PROSE)
    assert found, f'README.md no longer says: {pattern}'
    return found.groups()


def printed(text, value):
    """
    Return True if ``value`` printed as ``text`` is.

    Same digits after the point, or significant digits.
    """
    if 'e' in text:
        mantissa = text.split('e')[0]
        digits = len(mantissa.replace('.', '')) - 1
        return f'{value:.{digits}e}' == f'{float(text):.{digits}e}'
    decimals = len(text.split('.')[1]) if '.' in text else 0
    return f'{value:.{decimals}f}' == text


def run_json(capsys, *argv):
    code = cli.main([str(a) for a in argv] + ['--json'])
    out = capsys.readouterr().out
    assert code == 0
    return json.loads(out)


def test_paper_costs():
    j1, j2 = claim(r'with x1 as it prints it \(three decimals, the file\'s `x0`\) the costs are '
                   r'NUM '
                   r'and NUM')
    costs = limit_fne(load_game(PAPER)).costs()
    assert printed(j1, costs[0]) and printed(j2, costs[1])


def test_theorem1_bound_numbers(capsys):
    T, eps, margin, b1, b2, g1, g2 = claim(
        r'At T\^1 = T\^2 = NUM, epsilon = NUM, lambda \+ b epsilon = NUM < 1, and the bounds on '
        r'\|J~\^i - J\^i\| are NUM and NUM for gaps of NUM and NUM')
    data = run_json(capsys, 'bound', ZERO, '--horizon', f'p1={T}', '--horizon', f'p2={T}')
    assert printed(eps, data['epsilon'])
    assert printed(margin, data['lambda'] + data['b'] * data['epsilon'])
    assert float(margin) < 1 and data['condition']
    p1, p2 = data['players']['p1'], data['players']['p2']
    assert printed(b1, p1['bound']) and printed(b2, p2['bound'])
    assert printed(g1, p1['gap']) and printed(g2, p2['gap'])


def test_sweep_sentence(capsys):
    spec, c2, c10, limit, settles, eps_first, eps_last = claim(
        r'`lqgame sweep config/paper_example.yaml --horizons (\S+)` shows J~\^1 at NUM for T = 2, '
        r'NUM for T = 10 and NUM \(the limit\) from T = NUM, with epsilon falling from NUM to NUM')
    data = run_json(capsys, 'sweep', PAPER, '--horizons', spec)
    hs, cost = data['horizons'], data['players']['p1']['cost']
    assert printed(c2, cost[hs.index(2)]) and printed(c10, cost[hs.index(10)])
    limit_cost = data['limit']['p1']['cost']
    assert printed(limit, limit_cost)
    shown = [f'{c:.6f}' for c in cost]
    first = next(
        T
        for T, text in zip(hs, shown)
        if all(s == f'{limit_cost:.6f}' for s in shown[hs.index(T):])
    )
    assert first == int(settles)
    eps = data['epsilon']
    assert printed(eps_first, eps[0])
    assert printed(eps_last, eps[-1]) if float(eps_last) >= ROUNDING else eps[-1] < ROUNDING


def test_choosing_horizons_sentence():
    T2, extra, alone = claim(r'in the demo p2, at T = NUM, pays NUM more than at the limit, '
                             r'almost '
                             r'all of it because p1 looks only 3 stages ahead \(with p1 at the '
                             r'limit '
                             r'it pays NUM\)')
    game = load_game(PAPER)
    demo = closed_loop_costs(game, FiniteHorizonStrategy(game, {'p1': 3, 'p2': int(T2)}))
    limit = limit_fne(game)
    assert printed(extra, demo[1] - limit.costs()[1])
    at_limit = closed_loop_costs(game, FiniteHorizonStrategy(game, {'p1': math.inf,
                                                                    'p2': int(T2)}, limit))
    assert printed(alone, at_limit[1])


def _recorded(game, h1, h2, stages):
    """
    J^1 over the stages played: the recording equals the simulation.

    Tests/test_runtime_run.py.
    """
    played = game.with_horizons({'p1': h1, 'p2': h2})
    return simulate(played, FiniteHorizonStrategy(played), stages).cost


def test_heatmap_sentence():
    stages, j11, j12, lo, hi, low, high, eps_T, eps_below_at, eps_at = claim(
        r'over the NUM stages J\^1 = NUM at T\^1 = T\^2 = 1, NUM at T\^1 = 1 and T\^2 = 2, and '
        r'NUM '
        r'to NUM at T\^1 = 1 and any longer T\^2, against NUM to NUM once both horizons reach 8; '
        r'epsilon falls below 1e-6 once both reach NUM \(NUM at NUM\)')
    game, S = load_game(PAPER), int(stages)
    assert (
        f'{_recorded(game, 1, 1, S)[0]:.0f}' == j11 and f'{_recorded(game, 1, 2, S)[0]:.0f}' == j12
    )
    grid = (1, 2, 3, 5, 8, 13, 20)   # the heatmap's horizons (docs/img/paper_grid.yaml)
    assert all(float(lo) <= _recorded(game, 1, T2, S)[0] <= float(hi) for T2 in grid[2:])
    assert all(float(low) <= _recorded(game, T1, T2, S)[0] <= float(high)
               for T1 in grid[4:] for T2 in grid[4:])
    eps = {T: nash_gap(game.with_horizons({'p1': T, 'p2': T})).epsilon for T in range(1, 31)}
    first = min(T for T in eps if all(eps[k] < 1e-6 for k in range(T, 31)))
    assert first == int(eps_T)
    assert printed(eps_below_at, eps[int(eps_at)])


def _console_blocks():
    """``(command, printed output)`` of README's console blocks of ROS-free commands."""
    out = []
    for block in re.findall(r'```console\n(.*?)```', README, re.S):
        command, _, output = block.partition('\n')
        assert command.startswith('$ lqgame ')
        if command.split()[2] in ('limit', 'gap', 'solve', 'sweep', 'bound'):
            out.append((command[len('$ lqgame '):], output))
    return out


def _tokens(text):
    return re.findall(r'[-+]?[0-9][0-9.]*(?:e[-+]?[0-9]+)?|[^\s0-9+-]+|[+-]', text)


@pytest.mark.parametrize('command,shown', _console_blocks())
def test_console_blocks_print_what_the_program_prints(command, shown, capsys):
    assert cli.main(command.split()) == 0
    actual = capsys.readouterr().out
    a, b = _tokens(shown), _tokens(actual)
    assert len(a) == len(b), f'{command}:\n{actual}'
    for want, got in zip(a, b):
        if re.fullmatch(r'[-+]?[0-9].*', want) and want[-1].isdigit():
            # rounding noise (a residual): only its size is a claim
            if abs(float(want)) < ROUNDING:
                assert abs(float(got)) < ROUNDING, (command, want, got)
            else:
                assert got == want, (command, want, got, actual)
        else:
            assert got == want, (command, want, got, actual)

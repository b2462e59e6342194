"""
`lqgame gap`, the gap columns of `lqgame sweep --json` and `lqgame plot gap`.

Keys, values, exit codes.
"""

import re
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from runtime_helpers import cli_json, cli_main, PAPER, THREE

from lqgame_ros import plots
from lqgame_ros.core import gap_sweep, nash_gap
from lqgame_ros.gamefile import load_game

run, run_json = cli_main, cli_json


def write_game(tmp_path, path, edit):
    raw = yaml.safe_load(Path(path).read_text())
    edit(raw)
    out = tmp_path / 'game.yaml'
    out.write_text(yaml.safe_dump(raw))
    return out


@pytest.mark.parametrize('path,argv,horizons', [
    (PAPER, ['--horizon', 'p1=3', '--horizon', 'p2=8'], [3, 8]),
    (PAPER, ['--horizon', 'p1=inf', '--horizon', 'p2=2'], [math.inf, 2]),
    # the game file's horizons; a time-varying reference
    (THREE, [], [6, 10, 4]),
])
def test_gap_json_matches_the_core(capsys, path, argv, horizons):
    data = run_json(capsys, 'gap', path, *argv)
    game = load_game(path)
    res = nash_gap(game, horizons)
    assert set(data['players']) == set(game.names)
    for i, pg in enumerate(res.players):
        block = data['players'][pg.name]
        assert {'cost', 'best_response_cost', 'gap', 'best_response'} <= set(block)
        assert block['cost'] == pytest.approx(pg.cost, rel=1e-14)
        assert block['best_response_cost'] == pytest.approx(pg.best_response_cost, rel=1e-14)
        assert block['gap'] == pytest.approx(pg.gap, rel=1e-14)
        assert block['gap'] >= 0
        br = block['best_response']
        assert np.asarray(br['K']).shape == (game.m[i], game.n)
        np.testing.assert_allclose(br['K'], pg.best_response.K, rtol=1e-14)
        np.testing.assert_allclose(br['L'], pg.best_response.L, rtol=1e-14)
        assert br['from_stage'] == game.reference_settles_at
        assert len(br['transient']) == br['from_stage'] - 1
        assert block['horizon'] == ('inf' if horizons[i] == math.inf else horizons[i])
    assert data['epsilon'] == pytest.approx(max(b['gap'] for b in data['players'].values()),
                                            rel=1e-15)
    assert data['players'][data['worst']]['gap'] == data['epsilon']


def test_gap_text_is_a_short_table(capsys):
    code, out, err = run(capsys, 'gap', PAPER, '--horizon', 'p1=3', '--horizon', 'p2=8')
    assert code == 0 and err == ''
    lines = out.splitlines()
    assert 'p1=3, p2=8' in lines[0]
    assert lines[1].split() == ['player', 'T', 'J~', '(profile)', 'best', 'response', 'gap']
    res = nash_gap(load_game(PAPER), [3, 8])
    for row, pg in zip(lines[2:4], res.players):
        name, T, cost, br, gap = row.split()
        assert name == pg.name and float(cost) == pytest.approx(pg.cost, abs=1e-6)
        assert float(br) == pytest.approx(pg.best_response_cost, abs=1e-6)
        assert float(gap) == pytest.approx(pg.gap, rel=1e-3)
    assert f'epsilon = {res.epsilon:.3e} (p1)' in out


def test_gap_is_zero_at_the_limit_on_the_command_line(capsys):
    data = run_json(capsys, 'gap', PAPER, '--horizon', 'p1=inf', '--horizon', 'p2=inf')
    assert data['epsilon'] <= 1e-20 * data['players']['p1']['cost']


def test_gap_errors(capsys, tmp_path):
    cases = [
        (['gap', PAPER, '--horizon', 'p9=3'], 2, r"horizon\[p9\]: unknown player 'p9'"),
        (['gap', PAPER, '--horizon', 'p1'], 2, r'--horizon: expected NAME=T'),
        (['gap', PAPER, '--horizon', 'p1=2.5'], 2, r'a horizon counts stages, e\.g\. 2 or 3'),
        (['gap', tmp_path / 'none.yaml'], 2, r'none\.yaml'),
        (['gap', PAPER, '--x0', '1,2'], 2, r'--x0: must have length 3'),
        (['gap', write_game(tmp_path, PAPER, lambda g: g['players'][1].update(discount=1.0))], 2,
         r'players\[1\]\.discount: is 1 .*; give it a discount below 1'),
    ]
    for argv, want, pattern in cases:
        code, out, err = run(capsys, *argv)
        assert code == want, (argv, err)
        assert out == ''
        assert len(err.strip().splitlines()) == 1, err
        assert 'Traceback' not in err
        assert re.search(pattern, err), err


def test_gap_numerical_failure_exits_1(capsys, tmp_path):
    def unseen(g):  # a growing state that no cost sees
        g.update(A=[[0.5, 0.0], [0.0, 1.2]], C=[[1.0, 0.0]], x0=[1.0, 1.0])
        g['players'] = [dict(name='p1', B=[[1.0], [0.0]], D=[[0.0]], Q=[[1.0]], R={'p1': 1.0},
                             discount=0.9,
                             horizon=3),
                        dict(name='p2', B=[[0.0], [1.0]], D=[[0.0]], Q=[[1.0]], R={'p2': 1.0},
                             discount=0.9,
                             horizon=3)]
    code, out, err = run(capsys, 'gap', write_game(tmp_path, PAPER, unseen))
    assert code == 1 and out == ''
    warning, failure = err.strip().splitlines()  # the unseen mode 1.2 is also an unstable loop
    assert warning.startswith('lqgame gap: warning: the closed loop of the profile p1=3, p2=3 is '
                              'unstable: spectral radius 1.2 >= 1')
    assert failure.startswith('lqgame gap: numerical failure: best response of player p1:')


def test_sweep_json_has_the_gap_per_T(capsys):
    data = run_json(capsys, 'sweep', PAPER, '--horizons', '1:12')
    game = load_game(PAPER)
    assert len(data['epsilon']) == 12 and data['gap_failures'] == {}
    for T in (1, 5, 12):
        res = nash_gap(game, [T, T])
        for pg in res.players:
            block = data['players'][pg.name]
            assert len(block['gap']) == 12
            assert block['gap'][T - 1] == pytest.approx(pg.gap, rel=1e-10)
            assert block['best_response_cost'][T - 1] == pytest.approx(pg.best_response_cost,
                                                                       rel=1e-12)
            assert block['cost'][T - 1] == pytest.approx(pg.cost, rel=1e-12)
        assert data['epsilon'][T - 1] == pytest.approx(res.epsilon, rel=1e-10)


def test_sweep_json_gap_time_varying(capsys):
    data = run_json(capsys, 'sweep', THREE, '--horizons', '2,5')
    game = load_game(THREE)
    for j, T in enumerate((2, 5)):
        np.testing.assert_allclose([data['players'][n]['gap'][j] for n in game.names],
                                   nash_gap(game, [T] * 3).gap, rtol=1e-10)


def test_sweep_json_gap_failure_is_null_with_the_reason(capsys, tmp_path):
    path = write_game(tmp_path, PAPER, lambda g: g['players'][0].update(discount=1.0))
    data = run_json(capsys, 'sweep', path, '--horizons', '3,4')
    assert data['epsilon'] == [None, None]
    assert data['players']['p1']['gap'] == [None, None]
    assert set(data['gap_failures']) == {'3', '4'}
    assert data['gap_failures']['3'].startswith('players[0].discount: is 1')


def test_plot_gap_figure_data():
    game = load_game(PAPER)
    fig = plots.plot_gap(game, range(1, 16))
    ax = fig.axes[0]
    assert ax.get_yscale() == 'log'
    gaps = [ln for ln in ax.get_lines() if ln.get_gid() == 'gap']
    bounds = [ln for ln in ax.get_lines() if ln.get_gid() == 'bound']
    assert len(gaps) == len(bounds) == 2
    gs = gap_sweep(game, range(1, 16))
    for i, ln in enumerate(gaps):
        np.testing.assert_array_equal(ln.get_xdata(), np.arange(1, 16))
        np.testing.assert_allclose(ln.get_ydata(), gs.gap[:, i], rtol=1e-12)
    # the bound exists only where lambda + b eps < 1 (from T = 4 in the paper example)
    y = np.asarray(bounds[0].get_ydata(), dtype=float)
    assert np.isnan(y[:3]).all() and np.isfinite(y[3:]).all()


def test_plot_gap_cli(capsys, tmp_path):
    out = tmp_path / 'g.svg'
    data = run_json(capsys, 'plot', 'gap', PAPER, '--horizons', '1:10', '-o', out)
    assert data['output'] == str(out)
    assert out.read_text().lstrip().startswith(('<?xml', '<svg'))
    assert len(data['epsilon']) == 10 and data['bound_holds_from'] == 4
    assert data['players']['p1']['gap'][0] > 1e3


@pytest.mark.parametrize('argv,field', [
    (['plot', 'gap', PAPER, '--horizons', '0:3'], '--horizons'),
    (['plot', 'gap', PAPER, '-o', 'x.jpg'], '--output'),
    (['plot', 'gap', PAPER, '-o', 'missing_dir/x.png'], '--output'),
])
def test_plot_gap_bad_input_exit_2(capsys, tmp_path, monkeypatch, argv, field):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ''
    assert len(err.strip().splitlines()) == 1 and field in err

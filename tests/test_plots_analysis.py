"""`lqgame plot horizons --game` and `lqgame plot mismatch`: the figures draw the core's data."""

import json

import numpy as np
import pytest

from runtime_helpers import PAPER, THREE

from lqgame_ros import plots
from lqgame_ros.cli import main
from lqgame_ros.core.belief import mismatch, scaled_model
from lqgame_ros.core.horizon_game import horizon_game
from lqgame_ros.gamefile import load_game


def lines(ax, gid):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


def test_horizon_game_figure_marks_the_equilibria_and_best_responses():
    game = load_game(PAPER)
    fig, summary = plots.horizon_game_figure(game, range(1, 16), with_inf=True)
    hg = horizon_game(game, range(1, 16), with_inf=True)
    ax = fig.axes[0]
    (eq,) = lines(ax, 'equilibria')
    assert list(zip(eq.get_xdata(), eq.get_ydata())) == hg.equilibria
    (br1,) = lines(ax, 'br1')
    assert list(br1.get_xdata()) == [int(hg.best_response[0][k]) for k in range(16)]
    (so,) = lines(ax, 'social')
    assert (so.get_xdata()[0], so.get_ydata()[0]) == hg.social_optimum
    assert summary['actions'][-1] == 'inf'


def test_mismatch_figure_is_the_mismatch_cost_and_one_is_matched():
    game = load_game(PAPER).with_horizons({'p1': 3, 'p2': 8})
    factors = [0.9, 1.0, 1.1]
    fig, summary = plots.mismatch_figure(game, 'p2', 'A', factors)
    for j, name in enumerate(game.names):
        (cost,) = lines(fig.axes[j], 'cost')
        want = [mismatch(game, {'p2': scaled_model(game, 'A', f)}, gap=False).cost[j]
                for f in factors]
        assert np.allclose(cost.get_ydata(), want, rtol=1e-13)
        (matched,) = lines(fig.axes[j], 'matched')
        assert matched.get_ydata()[0] == pytest.approx(cost.get_ydata()[1], rel=1e-13)
    assert summary['players']['p2']['cost'][1] == pytest.approx(
        summary['players']['p2']['matched_cost'], rel=1e-13)


@pytest.mark.parametrize('what,field', [('B.p1', 'B'), ('Q.p2', 'Q')])
def test_scaled_model_scales_one_players_matrix(what, field):
    game = load_game(PAPER)
    model = scaled_model(game, what, 2.0)
    i = game.index(what.split('.')[1])
    assert np.array_equal(getattr(model.players[i], field), 2.0 * getattr(game.players[i], field))
    assert np.array_equal(model.A, game.A)


def test_cli_plots_and_their_refusals(tmp_path, capsys):
    out = tmp_path / 'g.png'
    assert main(['plot', 'horizons', str(PAPER), '--game', '--range', '1:8', '-o', str(out),
                 '--json']) == 0
    data = json.loads(capsys.readouterr().out)
    assert out.stat().st_size > 0 and data['equilibria']
    out = tmp_path / 'm.svg'
    assert main(['plot', 'mismatch', str(PAPER), '--player', 'p2', '--scale', 'A=0.9:1.1:3',
                 '--horizon', 'p1=3', '--horizon', 'p2=8', '-o', str(out)]) == 0
    capsys.readouterr()
    assert out.stat().st_size > 0
    for argv in (['plot', 'mismatch', str(PAPER), '--scale', 'Z=0.9:1.1:3'],
                 ['plot', 'mismatch', str(PAPER), '--scale', 'A=1.1:0.9:3'],
                 ['plot', 'mismatch', str(PAPER), '--scale', 'B.p9=0.9:1.1:3'],
                 ['plot', 'mismatch', str(PAPER), '--player', 'p7', '--scale', 'A=0.9:1.1:3'],
                 ['plot', 'horizons', str(THREE), '--game']):
        code = main(argv + ['-o', str(tmp_path / 'x.png')])
        _, err = capsys.readouterr()
        assert code == 2 and err.count('\n') == 1 and 'Traceback' not in err, argv
        assert not (tmp_path / 'x.png').exists()

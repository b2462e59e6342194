"""
No legend covers data: every figure of ``lqgame_ros.plots``, drawn, its legends against its data.

Each ``*_figure`` function is drawn on small inputs (the figure laid out as
it is saved); every legend's window extent is compared with the display
coordinates of the data of every panel of the figure: the points of every
line (sampled along its segments, so a line crossing the box counts), the
extent of every image and the cells' numbers of the heatmap.
"""

import numpy as np
import pytest

from runtime_helpers import PAPER, THREE, ZERO

from lqgame_ros import plots
from lqgame_ros.core import FiniteHorizonStrategy
from lqgame_ros.core.noise import Disturbance, simulate_noisy
from lqgame_ros.gamefile import load_game

pytest.importorskip('matplotlib')

SAMPLES = 12   # points per line segment, in display coordinates


def _line_points(line):
    """Return the display coordinates of a line's data, sampled along its segments."""
    xy = np.asarray(line.get_xydata(), dtype=float)
    if not len(xy):
        return np.zeros((0, 2))
    pts = line.get_transform().transform(xy)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if line.get_linestyle() in ('None', 'none', '', ' ') or len(pts) < 2:
        return pts
    s = np.linspace(0.0, 1.0, SAMPLES)[:, None, None]
    return (pts[:-1] * (1 - s) + pts[1:] * s).reshape(-1, 2)


def _data_boxes(ax, renderer):
    """Return the window extents of an axes' images and cell numbers."""
    boxes = [im.get_window_extent(renderer) for im in ax.images]
    boxes += [t.get_window_extent(renderer) for t in ax.texts if t.get_gid() == 'cell']
    return boxes


def _inside(points, box):
    """Return the points strictly inside ``box``, clipped to nothing outside it."""
    return points[(points[:, 0] > box.x0) & (points[:, 0] < box.x1)
                  & (points[:, 1] > box.y0) & (points[:, 1] < box.y1)]


def covered(fig):
    """
    Return ``(legend, what)`` for every legend of ``fig`` that covers data of any of its panels.

    Only the visible part of a line counts: its points inside its own panel.
    """
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    legends += list(fig.legends)
    out = []
    for leg in legends:
        box = leg.get_window_extent(renderer)
        for ax in fig.axes:
            frame = ax.get_window_extent(renderer)
            for line in ax.get_lines():
                if not line.get_visible():
                    continue
                hit = _inside(_inside(_line_points(line), frame), box)
                if len(hit):
                    out.append((leg, f'{ax.get_title()!r}: line {line.get_label()!r} '
                                     f'({len(hit)} points)'))
            for data in _data_boxes(ax, renderer):
                if data.overlaps(box):
                    out.append((leg, f'{ax.get_title()!r}: image or cell {data}'))
    return out


def _run(game, horizons, stages, noise=None, faults=()):
    """Return a :class:`plots.Run` of ``game`` played for ``stages`` stages."""
    strategy = FiniteHorizonStrategy(game, horizons)
    w = (Disturbance(game, noise, seed=2).samples(stages) if noise
         else np.zeros((stages, game.n)))
    tr = simulate_noisy(game, strategy, w)
    info = {'requested': stages, 'horizons': dict(horizons), 'x1': game.x0,
            'noise_covariance': (noise ** 2 * np.eye(game.n)).tolist() if noise else None,
            'seed': 2 if noise else None, 'faults': list(faults),
            'outcome': 'completed_with_faults' if faults else 'completed'}
    return plots.Run(game, tr.x, tr.y, tr.u, info=info)


def _heatmap_grid():
    rng = np.random.default_rng(1)
    T = [1, 2, 3]
    panels = []
    for key, scale in (('p1', 40.0), ('p2', 17.0), ('epsilon', 1e-5)):
        mean = scale * (1 + rng.random((3, 3)))
        panels.append({'key': key, 'mean': mean, 'std': 0.1 * mean, 'n': np.full((3, 3), 3.0)})
    return {'players': ['p1', 'p2'], 'T1': T, 'T2': T, 'panels': panels}


def _faults():
    return [{'player': 'p2', 'stage': t, 'reason': 'late', 'policy': 'hold', 'applied': [0.1]}
            for t in range(4, 9)]


def _paper():
    return load_game(PAPER)


def _three():
    return load_game(THREE)


# name -> (the figure function, a callable returning its arguments)
FIGURES = {
    'gains': (plots.gains_figure, lambda: (_paper(), range(1, 9))),
    'gains_three_players': (plots.gains_figure, lambda: (_three(), range(1, 6))),
    'costs': (plots.costs_figure, lambda: (_paper(), range(2, 10))),
    'costs_gap': (plots.costs_figure, lambda: (load_game(ZERO), range(2, 10), True)),
    'gap': (plots.gap_figure, lambda: (_paper(), range(1, 9))),
    'horizons': (plots.horizons_figure, lambda: (_paper(), 'p1', range(1, 9), 4)),
    'horizon_game': (plots.horizon_game_figure, lambda: (_paper(), range(1, 6))),
    'mismatch': (plots.mismatch_figure,
                 lambda: (_paper(), 'p2', 'A', np.linspace(0.9, 1.1, 5))),
    'run': (plots.run_figure, lambda: (_run(_paper(), {'p1': 3, 'p2': 8}, 15),)),
    'run_noisy_faults_reference': (plots.run_figure, lambda: (
        _run(_paper(), {'p1': 3, 'p2': 8}, 15, noise=0.05, faults=_faults()), True)),
    'run_three_players': (plots.run_figure, lambda: (
        _run(_three(), dict(zip(_three().names, (3, 4, 5))), 10),)),
    'heatmap': (plots.heatmap_figure, lambda: (_heatmap_grid(), 60, 'paper')),
}


def draw(name):
    """Return the figure and summary of ``FIGURES[name]``."""
    function, args = FIGURES[name]
    return function(*args())


def test_every_figure_function_is_checked():
    names = {n for n in plots.__all__ if n.endswith('_figure')}
    assert names == {function.__name__ for function, _args in FIGURES.values()}


@pytest.mark.parametrize('name', sorted(FIGURES))
def test_no_legend_covers_data(name):
    fig, _summary = draw(name)
    assert not [what for _leg, what in covered(fig)]


def test_the_check_sees_a_legend_on_a_line():
    """A legend drawn on purpose over a line's points is found (the check can fail)."""
    fig, _summary = plots.gap_figure(load_game(PAPER), range(1, 9))
    ax = fig.axes[0]
    line = next(ln for ln in ax.get_lines() if ln.get_gid() == 'gap')
    x, y = line.get_xydata()[3]
    ax.legend(loc='center', bbox_to_anchor=(x, y), bbox_transform=ax.transData)
    assert covered(fig)

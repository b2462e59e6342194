"""The experiment heatmap (ROS-free): per-cell means over seeds, readable text, honest labels."""

from pathlib import Path

import numpy as np
import pytest

from lqgame_ros.experiment import cells, parse_spec
from lqgame_ros.experiment.results import heatmap_grid

PAPER = Path(__file__).resolve().parents[1] / 'config' / 'paper_example.yaml'

pytest.importorskip('matplotlib')


def _wcag_luminance(rgb):
    """Relative luminance (WCAG 2.1), written from the definition."""
    out = 0.0
    for c, w in zip(rgb[:3], (0.2126, 0.7152, 0.0722)):
        out += w * (c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4)
    return out


def _contrast(a, b):
    la, lb = sorted((_wcag_luminance(a), _wcag_luminance(b)), reverse=True)
    return (la + 0.05) / (lb + 0.05)


def _rows(tmp_path, seeds=(1, 2, 3)):
    spec = parse_spec({'game': str(PAPER), 'stages': 60, 'output': 'out', 'seeds': list(seeds),
                       'noise': [0.05], 'horizons': {'p1': [1, 2, 3, 8], 'p2': [1, 2, 3, 8]}},
                      base=str(tmp_path))
    rng = np.random.default_rng(3)
    rows = []
    for c in cells(spec):   # costs spread over decades: the colours run the whole colour map
        scale = 10.0 ** rng.integers(0, 4)
        rows.append({**c.describe(), 'ok': True, 'fault': None, 'epsilon': 1e-5 * rng.random(),
                     'costs': {'p1': scale * (1 + rng.random()), 'p2': 17.0 + rng.random()}})
    return spec, rows


def test_every_cell_shows_mean_sd_and_n_with_contrast(tmp_path):
    from matplotlib.colors import to_rgba
    from lqgame_ros.plots import heatmap_figure
    spec, rows = _rows(tmp_path)
    grid = heatmap_grid(rows, spec.horizons)
    fig, summary = heatmap_figure(grid, stages=60, game_name='paper_example')
    fig.canvas.draw()
    data_axes = [ax for ax in fig.axes if ax.images]
    assert len(data_axes) == 3 and summary['panels'][0]['runs'] == len(rows)
    for ax, panel in zip(data_axes, grid['panels']):
        im = ax.images[0]
        texts = [t for t in ax.texts if t.get_gid() == 'cell']
        assert len(texts) == 16
        for t in texts:
            b, a = (int(round(v)) for v in t.get_position())
            mean, sd = panel['mean'][a, b], panel['std'][a, b]
            face = im.cmap(im.norm(mean))
            assert _contrast(to_rgba(t.get_color()), face) >= 4.5, (t.get_text(), face)
            # the mean as the rows give it: 3 seeds averaged, 4 significant digits
            want = np.mean([r['costs'][grid['players'][0]] for r in rows
                            if r['horizons'] == {'p1': grid['T1'][a], 'p2': grid['T2'][b]}])
            first, second = t.get_text().split('\n')
            fmt = '{:.3e}' if panel['key'] == 'epsilon' else '{:.4g}'
            assert first == fmt.format(mean) and second == f'\u00b1{fmt.format(sd)} n=3'
            if panel['key'] == 'cost_p1':
                assert mean == pytest.approx(want, rel=1e-12)
        assert ax.get_xlabel().startswith('$T^{2}$') and ax.get_ylabel().startswith('$T^{1}$')
    assert r'\tilde J^i - BR^i' in data_axes[2].get_title()
    # colour bars beside the data, never over it
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_window_extent(renderer) for ax in data_axes]
    for bar in (ax for ax in fig.axes if not ax.images):
        extent = bar.get_window_extent(renderer)
        assert not any(extent.overlaps(box) for box in boxes)


def test_one_run_per_cell_shows_the_value_alone(tmp_path):
    from lqgame_ros.plots import heatmap_figure
    spec, rows = _rows(tmp_path, seeds=[None])
    grid = heatmap_grid(rows, spec.horizons)
    fig, _summary = heatmap_figure(grid)
    texts = [t.get_text() for t in fig.axes[0].texts if t.get_gid() == 'cell']
    assert texts and all('\n' not in t for t in texts)
    faulty = [dict(r, ok=False) for r in rows[:1]] + rows[1:]
    assert np.isnan(heatmap_grid(faulty, spec.horizons)['panels'][0]['mean'][0, 0])

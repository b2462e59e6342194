"""
The experiment heatmap: each player's recorded cost and epsilon over (T^1, T^2).

The figure of an experiment's results (``lqgame experiment``): every cell's
text chosen for contrast with its colour.
"""

import numpy as np

from ..core.text import horizon_text
from .style import new_figure

__all__ = ['heatmap_figure']


def _luminance(rgb):
    """WCAG relative luminance of an sRGB colour (components in 0..1)."""
    c = np.asarray(rgb[:3], dtype=float)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return float(lin @ [0.2126, 0.7152, 0.0722])


def _text_colour(face):
    """Black or white, whichever contrasts more with ``face`` (WCAG contrast ratio)."""
    lum = _luminance(face)
    return 'black' if (lum + 0.05) / 0.05 >= 1.05 / (lum + 0.05) else 'white'


def _cell_text(mean, std, n, key):
    fmt = '{:.3e}' if key == 'epsilon' else '{:.4g}'
    text = fmt.format(mean)
    if n > 1:
        text += '\n' + ('\u00b1' + fmt.format(std) if np.isfinite(std) else '') + f' n={n:g}'
    return text


def heatmap_figure(grid, stages=None, game_name=None):
    """
    Draw an experiment's (T^1, T^2) heatmaps: each player's recorded cost and epsilon.

    Parameters
    ----------
    grid : dict
        :func:`lqgame_ros.experiment.results.heatmap_grid`: ``players``,
        ``T1``, ``T2`` and ``panels`` (``key``, ``mean``, ``std``, ``n``).
    stages : int, optional
        Stages per run (for the titles).
    game_name : str, optional
        For the title.

    Returns
    -------
    (Figure, dict)
        The figure (a colour bar beside each panel, every cell's text black
        or white for contrast with its colour, the mean to 4 significant
        digits, scientific for epsilon, with its standard deviation and
        number of runs when a cell has several) and its summary.

    """
    from matplotlib.colors import LogNorm
    names, T1, T2 = grid['players'], grid['T1'], grid['T2']
    over = f' over {stages} stages' if stages else ''
    titles = [f'recorded $J^{{{i + 1}}}$ of {n}{over}' for i, n in enumerate(names)]
    titles.append(r'$\epsilon = \max_i\,(\tilde J^i - BR^i)$')
    fig = new_figure(3, height=3.8)
    summary = {'players': list(names), 'panels': []}
    for k, (panel, title) in enumerate(zip(grid['panels'], titles)):
        ax = fig.add_subplot(1, 3, k + 1)
        values = panel['mean']
        finite = values[np.isfinite(values)]
        log = finite.size > 0 and finite.min() > 0 and finite.max() > 10 * finite.min()
        im = ax.imshow(values, origin='lower', aspect='auto', cmap='viridis',
                       norm=LogNorm(finite.min(), finite.max()) if log else None)
        ax.set_xticks(range(len(T2)), [horizon_text(T) for T in T2])
        ax.set_yticks(range(len(T1)), [horizon_text(T) for T in T1])
        ax.set_xlabel(f'$T^{{2}}$ (horizon of {names[1]})')
        ax.set_ylabel(f'$T^{{1}}$ (horizon of {names[0]})')
        ax.set_title(title + (' (log scale)' if log else ''), fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.85)
        texts = len(T1) * len(T2) <= 64
        for a, b in np.ndindex(values.shape):
            if texts and np.isfinite(values[a, b]):
                ax.text(b, a, _cell_text(values[a, b], panel['std'][a, b], panel['n'][a, b],
                                         panel['key']),
                        ha='center', va='center', fontsize=6, gid='cell',
                        color=_text_colour(im.cmap(im.norm(values[a, b]))))
        summary['panels'].append({'key': panel['key'], 'log': bool(log),
                                  'runs': int(np.nansum(panel['n']))})
    runs = max(p['runs'] for p in summary['panels'])
    fig.suptitle(f'{game_name or "experiment"}: {runs} recorded runs through the ROS runtime, '
                 'mean per cell', fontsize=10)
    return fig, summary

"""
The shared parts of every figure: the blank figure, panels, labels and legends, saving.

Every figure is a :class:`matplotlib.figure.Figure` drawn on its own
``FigureCanvasAgg``: no pyplot, no global backend switch. matplotlib is
imported on first use.
"""

import math
from pathlib import Path

import numpy as np

from ..core import GameError

__all__ = ['FORMATS', 'PANEL', 'LIMIT_STYLE', 'HORIZONS_HINT', 'new_figure', 'panels', 'sup',
           'integer_x', 'legend_below', 'finite', 'horizon_list', 'figure_format', 'save']

FORMATS = {'.png': 'png', '.svg': 'svg', '.pdf': 'pdf'}
PANEL = (5.2, 4.2)  # inches per panel
LIMIT_STYLE = {'color': 'k', 'linestyle': '--', 'linewidth': 1.0, 'alpha': 0.75, 'gid': 'limit'}


def new_figure(ncols, nrows=1, height=None):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise ImportError('plotting needs matplotlib: pip install matplotlib',
                          name='matplotlib') from None
    fig = Figure(figsize=(PANEL[0] * ncols, (height or PANEL[1]) * nrows), layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def panels(fig, count):
    """``count`` panels, at most three per row."""
    ncols = min(count, 3)
    nrows = math.ceil(count / ncols)
    return [fig.add_subplot(nrows, ncols, k + 1) for k in range(count)]


def sup(name):
    """Return a player name for mathtext super/subscripts."""
    return r'\mathrm{' + name.replace('_', r'\_') + '}'


def integer_x(ax):
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def legend_below(ax, ncol=3):
    """Legend under the axes, so it never hides a line."""
    ax.legend(fontsize='small', ncol=ncol, loc='upper center', bbox_to_anchor=(0.5, -0.16),
              frameon=False)


def finite(a):
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, np.nan)


HORIZONS_HINT = 'e.g. range(1, 21) or [1, 2, 10]'


def horizon_list(horizons, what='horizons'):
    """
    Sorted distinct stage counts.

    The CLI's ranges arrive here already checked by ``parse_range``.
    """
    values = horizons
    if not isinstance(horizons, (str, range)):
        try:
            values = list(horizons)
        except TypeError:  # e.g. a bare number
            pass
    shown = values if not isinstance(values, list) or len(values) <= 6 else values[:3] + [
        '...'] + values[-2:]
    bad = GameError(what, f'must be positive integers (stage counts), got {shown!r}',
                    HORIZONS_HINT)
    try:
        hs = sorted({_count(T) for T in values})
    except (TypeError, ValueError):
        raise bad from None
    if not hs:
        raise GameError(what, 'is empty', f'give at least one horizon, {HORIZONS_HINT}')
    if hs[0] < 1:
        raise bad
    return hs


def _count(T):
    """
    ``T`` as an int if it is a whole number (3, 3.0 or '3'), else ``ValueError``.

    3.5 is no stage count.
    """
    if isinstance(T, bool):
        raise ValueError(T)
    if isinstance(T, str):
        return int(T)
    if int(T) != T:
        raise ValueError(T)
    return int(T)


def figure_format(path, what='path'):
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        example = (f'e.g. --output {Path(path).stem or "plot"}.png' if what == '--output'
                   else 'e.g. gains.png')
        raise GameError(what, f'{str(path)!r}: unsupported file type {suffix or "(no suffix)"}',
                        f'end the name in .png, .svg or .pdf, {example}')
    return FORMATS[suffix]


def save(fig, path, dpi=150):
    """
    Write ``fig`` as PNG, SVG or PDF, chosen by the suffix of ``path``; returns ``path`` as str.

    Raises
    ------
    GameError
        For a suffix other than ``.png``/``.svg``/``.pdf`` (checked before writing).

    """
    fmt = figure_format(path)
    fig.savefig(path, format=fmt, dpi=dpi)
    return str(path)

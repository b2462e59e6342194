"""
The paper's figures and recorded runs as matplotlib figures, saved as PNG, SVG or PDF.

The figures of ``lqgame plot``. Every figure is a
:class:`matplotlib.figure.Figure` drawn on its own ``FigureCanvasAgg``: no
pyplot, no global backend switch, so importing this package changes nothing
for other modules and works headless. matplotlib is imported on first use, so
the rest of the CLI runs without it.

Python use::

    from lqgame_ros.gamefile import load_game
    from lqgame_ros.plots import plot_gains, save
    save(plot_gains(load_game('config/paper_example.yaml'), range(1, 21)), 'gains.png')

Lines carry a ``gid`` saying what they are (``'K'``, ``'L'``, ``'limit'``,
``'cost'``, ``'gap'``, ``'bound'``, ...), for tests and for post-editing.

The modules: ``style`` (the shared figure, labels, legends and saving),
``games`` (figures of games), ``runs`` (figures of recordings), ``heatmap``
(the experiment heatmap).
"""

from .games import (costs_figure, gains_figure, gap_figure, horizon_game_figure, horizons_figure,
                    mismatch_figure, plot_costs, plot_gains, plot_gap, plot_horizons)
from .heatmap import heatmap_figure
from .runs import Run, load_run, plot_run, run_figure
from .style import FORMATS, figure_format, save

__all__ = ['FORMATS', 'Run', 'plot_gains', 'plot_costs', 'plot_gap', 'plot_horizons', 'plot_run',
           'save', 'figure_format', 'load_run',
           'gains_figure', 'costs_figure', 'gap_figure', 'horizons_figure', 'run_figure',
           'heatmap_figure', 'horizon_game_figure', 'mismatch_figure']

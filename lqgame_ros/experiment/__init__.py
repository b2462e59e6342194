"""
Experiments over the ROS runtime: a grid of recorded runs (``lqgame experiment SPEC.yaml``).

A spec (YAML, :func:`load_spec`) names a game, a number of stages, a list of
horizons per player and an output directory, and optionally seeds, noise
levels, ``on_timeout`` policies and faults (a player paused or killed at a
stage). Every combination is one *cell*; each cell is one recorded run
through :class:`lqgame_ros.launcher.Launch`, on its own leased domain,
``jobs`` cells at a time, or on the workers of a Dask cluster
(``scheduler``). The results (:func:`run_experiment`) go to
``<output>/results.json`` and ``<output>/results.csv``, one row per cell,
with statistics over the seeds of each cell. A rerun skips every cell
whose row is in ``results.json`` and whose recording evaluates.

Modules, one job each: :mod:`.spec` (keys, validation, the grid),
:mod:`.faults` (injecting a fault), :mod:`.cell` (one run and its row),
:mod:`.runner` (the queue, the local workers), :mod:`.results` (the files, the statistics),
:mod:`.cluster` (Dask). ROS-free: the runs go through the launcher.
Users' documentation: ``docs/experiments.md``.

    >>> from lqgame_ros.experiment import load_spec, run_experiment   # doctest: +SKIP
    >>> res = run_experiment(load_spec('grid.yaml'), jobs=2)           # doctest: +SKIP
    >>> res.runs_per_minute, [row['costs'] for row in res.rows]        # doctest: +SKIP
"""

from ..launcher.pool import PlayerPool
from .faults import FAULT_KEYS, Fault
from .results import cell_statistics, finished_rows, write_heatmap, write_results
from .cell import run_cell
from .runner import CellQueue, ExperimentInterrupted, ExperimentResult, run_experiment
from .spec import (DEFAULT_JOBS, SPEC_KEYS, Cell, Spec, SpecError, cells, check_jobs, load_spec,
                   parse_spec)

__all__ = ['Spec', 'Cell', 'Fault', 'SpecError', 'ExperimentResult', 'ExperimentInterrupted',
           'PlayerPool', 'load_spec', 'parse_spec', 'cells', 'run_cell', 'run_experiment',
           'write_heatmap', 'write_results', 'finished_rows', 'cell_statistics', 'CellQueue',
           'check_jobs', 'SPEC_KEYS', 'FAULT_KEYS', 'DEFAULT_JOBS']

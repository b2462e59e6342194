"""
An experiment's results: the rows on disk, the statistics over seeds, the heatmap file.

``<output>/results.json`` and ``<output>/results.csv`` hold one row per
cell (:func:`write_results`, rewritten after every cell, atomically); a
rerun takes the rows whose recording evaluates (:func:`finished_rows`).
:func:`cell_statistics` groups the rows that differ only by their seed and
gives each group's runs, mean cost, standard deviation and 95% confidence
interval beside the closed-form expected cost.
"""

import csv
import functools
import json
import math
import os

from ..jsonutil import jsonable
from .faults import Fault

__all__ = ['RESULTS_JSON', 'RESULTS_CSV', 'HEATMAP_PNG', 'finished_rows', 'write_results',
           'cell_statistics', 'heatmap_grid', 'write_heatmap', 'GROUP_KEYS']

RESULTS_JSON, RESULTS_CSV, HEATMAP_PNG = 'results.json', 'results.csv', 'heatmap.png'
CELL_KEYS = ('horizons', 'seed', 'noise', 'on_timeout', 'fault', 'beliefs')
# a cell of the statistics: no seed
GROUP_KEYS = ('horizons', 'noise', 'on_timeout', 'fault', 'beliefs')


def _key(row, keys=CELL_KEYS):
    picked = {k: row.get(k) for k in keys}
    if not picked.get('beliefs'):   # rows without private models name none (as Cell.describe)
        picked.pop('beliefs', None)
    return json.dumps(jsonable(picked), sort_keys=True)


def finished_rows(output):
    """
    Return the rows of an earlier ``results.json`` whose recording evaluates.

    Parameters
    ----------
    output : str
        The results directory.

    Returns
    -------
    dict
        Cell key (:meth:`Cell.key`) -> row.

    """
    from ..bag import BagError
    from ..protocol.evaluate import evaluate
    try:
        with open(os.path.join(output, RESULTS_JSON), encoding='utf-8') as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return {}
    out = {}
    for row in data.get('runs', []) if isinstance(data, dict) else []:
        if not isinstance(row, dict) or not row.get('record'):
            continue
        try:
            ev = evaluate(row['record'], analytic=False)
        except (BagError, OSError, ValueError):
            continue
        if ev.stages > 0:
            out[_key(row)] = row
    return out


def _atomic(path, write, newline=None):
    tmp = path + '.tmp'
    with open(tmp, 'w', encoding='utf-8', newline=newline) as fh:
        write(fh)
    os.replace(tmp, path)


def write_results(spec, rows, result_info):
    """
    Write ``results.json`` and ``results.csv`` of ``rows`` (each file replaced atomically).

    Parameters
    ----------
    spec : Spec
        The experiment.
    rows : list of dict
        The rows, in grid order.
    result_info : dict
        The study's figures (``date``, ``machine``, ``ran``, ``runs_per_minute``...).

    """
    names = spec.players
    payload = jsonable({'spec': spec.as_dict(), 'runs': rows,
                        'cells': cell_statistics(spec, rows), **result_info})

    def json_file(fh):
        json.dump(payload, fh, indent=2)
        fh.write('\n')
    _atomic(os.path.join(spec.output, RESULTS_JSON), json_file)
    header = (['cell'] + [f'T_{n}' for n in names]
              + ['seed', 'noise', 'on_timeout', 'fault', 'beliefs', 'outcome', 'ok', 'stages',
                 'faults',
                 'fault_ranges']
              + [f'{col}_{n}' for col in ('cost', 'analytic_cost', 'gap') for n in names]
              + ['epsilon'] + [f'expected_cost_{n}' for n in names] + ['wall_s', 'record'])

    def csv_file(fh):
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow(_csv_row(r, names))
    _atomic(os.path.join(spec.output, RESULTS_CSV), csv_file, newline='')


def _csv_row(r, names):
    fault = r.get('fault')
    return ([r['cell']] + [r['horizons'].get(n) for n in names]
            + [r.get('seed'), '' if r.get('noise') is None else json.dumps(r['noise']),
               r['on_timeout'], '' if fault is None else Fault(**fault).label(),
               '; '.join(f'{p}={f}' for p, f in (r.get('beliefs') or {}).items()),
               r.get('outcome'),
               r.get('ok'), r.get('stages'), len(r.get('faults') or []),
               '; '.join(r.get('fault_ranges') or [])]
            + [(r.get(col) or {}).get(n) for col in ('costs', 'analytic_costs', 'gap')
               for n in names]
            + [r.get('epsilon')] + [(r.get('expected_costs') or {}).get(n) for n in names]
            + [r.get('wall_s'), r.get('record')])


def _counts(row, spec):
    """Tell whether a row counts in its cell's statistics (clean, or all stages with a fault)."""
    if not row.get('costs'):
        return False
    if row.get('fault') is None:
        return bool(row.get('ok'))
    return row.get('stages') == spec.stages


def _closed_form(spec, row):
    """Player -> the closed-form expected cost of a fault-free row's cell (None: unknown)."""
    if row.get('expected_costs'):
        return dict(row['expected_costs'])
    if row.get('noise') is not None:
        return None
    if row.get('beliefs'):   # the played (mixed) profile's exact cost, from the evaluation
        return dict(row['analytic_costs']) if row.get('analytic_costs') else None
    return dict(_noise_free_cost(spec.game, json.dumps(row['horizons'], sort_keys=True),
                                 spec.stages))


@functools.lru_cache(maxsize=1024)
def _noise_free_cost(game_file, horizons, stages):
    from ..core import FiniteHorizonStrategy, simulate
    from ..gamefile import load_game
    horizons = json.loads(horizons)
    game = load_game(game_file).with_horizons(horizons)
    cost = simulate(game, FiniteHorizonStrategy(game, horizons), stages).cost
    return tuple(zip(game.names, map(float, cost)))


def _stats(values):
    """``(mean, std, [low, high])`` of a sample: std with n - 1, a Student-t 95% interval."""
    import numpy as np
    from scipy import stats
    x = np.asarray(values, dtype=float)
    mean = float(x.mean())
    if x.size < 2:
        return mean, None, None
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.975, x.size - 1)) * std / math.sqrt(x.size)
    return mean, std, [mean - half, mean + half]


def _inside(value, interval):
    if interval is None or value is None:
        return None
    tol = 1e-9 * max(1.0, abs(value))   # a noise-free cell: every seed the same cost, to rounding
    return bool(interval[0] - tol <= value <= interval[1] + tol)


def cell_statistics(spec, rows):
    """
    Return the statistics over seeds of every cell (horizons x noise x policy x fault).

    Parameters
    ----------
    spec : Spec
        The experiment (its players, stages and game).
    rows : list of dict
        The rows; those that completed (clean without a fault, every stage
        with one) count.

    Returns
    -------
    list of dict
        In grid order: the cell's ``horizons``, ``noise``, ``on_timeout``,
        ``fault``, and ``runs``, ``mean_cost``, ``std_cost``, ``ci95``
        (player -> [low, high]), ``expected_cost`` and ``expected_in_ci``
        (player -> bool; None for fault cells and cells of one run).

    """
    groups = {}
    for r in rows:
        groups.setdefault(_key(r, GROUP_KEYS), []).append(r)
    out = []
    for members in groups.values():
        first = members[0]
        used = [r for r in members if _counts(r, spec)]
        cell = {k: first.get(k) for k in GROUP_KEYS}
        cell.update(runs=len(used), mean_cost={}, std_cost={}, ci95={}, expected_cost=None,
                    expected_in_ci=None)
        if used:
            for n in spec.players:
                mean, std, ci = _stats([r['costs'][n] for r in used])
                cell['mean_cost'][n], cell['std_cost'][n], cell['ci95'][n] = mean, std, ci
            if first.get('fault') is None:
                expected = _closed_form(spec, used[0])
                cell['expected_cost'] = expected
                if expected is not None and len(used) > 1:
                    cell['expected_in_ci'] = {n: _inside(expected.get(n), cell['ci95'][n])
                                              for n in spec.players}
        out.append(cell)
    return jsonable(out)


def write_heatmap(spec, rows, path=None):
    """
    Draw the heatmaps of a two-player grid (:func:`lqgame_ros.plots.heatmap_figure`) to a file.

    Parameters
    ----------
    spec : Spec
        The experiment.
    rows : list of dict
        Its rows.
    path : str, optional
        Default ``<output>/heatmap.png``.

    Returns
    -------
    str or None
        The file written; ``None`` when there is nothing to map (not two
        players, or one horizon profile).

    """
    from ..gamefile import load_game
    from ..plots import heatmap_figure, save
    grid = heatmap_grid(rows, spec.horizons)
    if grid is None:
        return None
    fig, _summary = heatmap_figure(grid, stages=spec.stages, game_name=load_game(spec.game).name)
    path = path or os.path.join(spec.output, HEATMAP_PNG)
    save(fig, path, dpi=110)
    return path


def heatmap_grid(rows, horizons):
    """
    Return the (T^1, T^2) grids of a two-player experiment, averaged per cell over its runs.

    Only rows without a fault that completed cleanly count, and of a grid
    with private models (``beliefs``) only the rows of the true model (or,
    where every row has one, of the first row's models).

    Parameters
    ----------
    rows : list of dict
        The experiment's rows.
    horizons : mapping
        Player -> the spec's horizons (two players).

    Returns
    -------
    dict or None
        ``players``, ``T1``, ``T2`` and ``panels``: for each player's
        recorded cost and for epsilon, ``{'key', 'mean', 'std', 'n'}``
        arrays of shape (len(T1), len(T2)) (NaN: no run; std NaN below two
        runs). ``None`` unless two players and more than one profile.

    """
    import numpy as np
    from ..core.game import parse_horizon
    names = tuple(horizons)
    if len(names) != 2:
        return None
    T1, T2 = list(horizons[names[0]]), list(horizons[names[1]])
    if len(T1) * len(T2) < 2:
        return None
    values = {}
    plain = [r for r in rows if not r.get('beliefs')]
    models = (rows[0].get('beliefs') if rows and not plain else None) or None
    for r in rows:
        if r.get('fault') is not None or not r.get('ok') or (r.get('beliefs') or None) != models:
            continue
        a = T1.index(parse_horizon(r['horizons'][names[0]]))
        b = T2.index(parse_horizon(r['horizons'][names[1]]))
        got = [r['costs'][names[0]], r['costs'][names[1]], r.get('epsilon')]
        for k, v in enumerate(got):
            values.setdefault((k, a, b), []).append(np.nan if v is None else float(v))
    panels = []
    for k, key in enumerate((f'cost_{names[0]}', f'cost_{names[1]}', 'epsilon')):
        mean, std, n = (np.full((len(T1), len(T2)), np.nan) for _ in range(3))
        for a in range(len(T1)):
            for b in range(len(T2)):
                x = np.asarray(values.get((k, a, b), []))
                n[a, b] = x.size
                if x.size:
                    mean[a, b] = x.mean()
                if x.size > 1:
                    std[a, b] = x.std(ddof=1)
        panels.append({'key': key, 'mean': mean, 'std': std, 'n': n})
    return {'players': names, 'T1': T1, 'T2': T2, 'panels': panels}

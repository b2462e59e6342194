"""
The paper's figures and recorded runs as matplotlib figures, saved as PNG or SVG (``lqgame plot``).

Every figure is a :class:`matplotlib.figure.Figure` drawn on its own
``FigureCanvasAgg``: no pyplot, no global backend switch, so importing this
module changes nothing for other modules and works headless. matplotlib is
imported on first use, so the rest of the CLI runs without it.

Python use::

    from lqgame_ros.gamefile import load_game
    from lqgame_ros.plots import plot_gains, save
    save(plot_gains(load_game('config/paper_example.yaml'), range(1, 21)), 'gains.png')

Lines carry a ``gid`` saying what they are (``'K'``, ``'L'``, ``'limit'``,
``'cost'``, ``'gap'``, ``'bound'``, ...), for tests and for post-editing.
"""

import math
from pathlib import Path

import numpy as np

from .core import (INF, FiniteHorizonStrategy, GameError, closed_loop_costs, gap_sweep, limit_fne,
                   output_stage_costs, sweep, theorem1_bound)
from .core.game import parse_horizon
from .core.text import horizon_text

__all__ = ['FORMATS', 'Run', 'plot_gains', 'plot_costs', 'plot_gap', 'plot_horizons', 'plot_run',
           'save',
           'gains_figure', 'costs_figure', 'gap_figure', 'horizons_figure', 'run_figure',
           'heatmap_figure', 'horizon_game_figure', 'mismatch_figure']

FORMATS = {'.png': 'png', '.svg': 'svg', '.pdf': 'pdf'}
PANEL = (5.2, 4.2)  # inches per panel
LIMIT_STYLE = {'color': 'k', 'linestyle': '--', 'linewidth': 1.0, 'alpha': 0.75, 'gid': 'limit'}


# --------------------------------------------------------------------------- helpers


def _figure(ncols, nrows=1, height=None):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise ImportError('plotting needs matplotlib: pip install matplotlib',
                          name='matplotlib') from None
    fig = Figure(figsize=(PANEL[0] * ncols, (height or PANEL[1]) * nrows), layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def _grid(fig, count):
    """``count`` panels, at most three per row."""
    ncols = min(count, 3)
    nrows = math.ceil(count / ncols)
    return [fig.add_subplot(nrows, ncols, k + 1) for k in range(count)]


def _sup(name):
    """Return a player name for mathtext super/subscripts."""
    return r'\mathrm{' + name.replace('_', r'\_') + '}'


def _integer_x(ax):
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _legend_below(ax, ncol=3):
    """Legend under the axes, so it never hides a line."""
    ax.legend(fontsize='small', ncol=ncol, loc='upper center', bbox_to_anchor=(0.5, -0.16),
              frameon=False)


def _finite(a):
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, np.nan)


HORIZONS_HINT = 'e.g. range(1, 21) or [1, 2, 10]'


def _horizon_list(horizons, what='horizons'):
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


def _limit_costs(game, lim, x):
    if not lim.ok:
        return np.full(game.N, np.nan)
    return lim.costs(x)


# --------------------------------------------------------------------------- Figure 1

def gains_figure(game, horizons):
    """:func:`plot_gains`'s figure and its summary (the JSON of ``lqgame plot gains``)."""
    hs = _horizon_list(horizons)
    x = game.x0 if game.x0 is not None else np.zeros(game.n)  # the gains do not depend on x1
    sw = sweep(game, hs, x0=x)
    lim = sw.limit
    has_limit = bool(lim.converged and lim.invertible)
    Lstar = lim.L if has_limit else None
    if Lstar is None and lim.ok:  # time-varying reference: the limiting FNE's offset at stage 1
        Lstar = FiniteHorizonStrategy(game, [INF] * game.N, limit=lim).offsets(1)
    entries = max(m * (game.n + 1) + 1 for m in game.m)  # legend rows below each panel
    fig = _figure(min(game.N, 3), math.ceil(game.N / 3), height=3.3 + 0.3 * math.ceil(entries / 3))
    T = sw.horizons
    summary = {}
    for i, (ax, name) in enumerate(zip(_grid(fig, game.N), game.names)):
        sl, m, s = game.slices[i], game.m[i], _sup(name)
        Ki, Li = sw.K[:, sl, :], sw.L[:, sl]
        colour = 0
        for r in range(m):
            for k in range(game.n):
                idx = f'{k + 1}' if m == 1 else f'{r + 1},{k + 1}'
                ax.plot(T, Ki[:, r, k], marker='o', markersize=3.5, linewidth=1.3,
                        color=f'C{colour}',
                        label=f'$K^{{{s}}}_1(T)[{idx}]$', gid='K')
                colour += 1
        for r in range(m):
            idx = '' if m == 1 else f'[{r + 1}]'
            ax.plot(T, Li[:, r], marker='s', markersize=3.5, linewidth=1.3, color=f'C{colour}',
                    label=f'$L^{{{s}}}_1(T){idx}$', gid='L')
            colour += 1
        limits = []
        if has_limit:
            limits = list(lim.K[sl].ravel())
            if Lstar is not None:
                limits += list(Lstar[sl])
            for j, v in enumerate(limits):
                label = (f'limiting FNE $K^{{{s}*}}$'
                         + (f', $L^{{{s}*}}$' if Lstar is not None else '')
                         if j == 0 else '_nolegend_')
                ax.axhline(v, label=label, **LIMIT_STYLE)
        ax.set_title(f'player {name}')
        ax.set_xlabel('game length $T$')
        ax.set_ylabel(f'$K^{{{s}}}_1(T)[k]$,  $L^{{{s}}}_1(T)$')
        _integer_x(ax)
        ax.grid(True, alpha=0.3)
        _legend_below(ax)
        summary[name] = {
            'K': Ki[-1], 'L': Li[-1],
            'K_limit': lim.K[sl] if has_limit else None,
            'L_limit': Lstar[sl] if Lstar is not None else None,
            'K_error': float(np.linalg.norm(Ki[-1] - lim.K[sl], 2)) if has_limit else None,
        }
    note = '' if has_limit else (
        f' (no limiting FNE: {lim.failure or "the iteration did not converge"})')
    fig.suptitle(f'{game.name}: first-stage FNE strategy $K^{{i}}_1(T)$, $L^{{i}}_1(T)$ of the '
                 '$T$-stage game, '
                 f'$T$ = {T[0]}..{T[-1]}\ndashed: limiting FNE{note}')
    return fig, {'horizons': T, 'limit_converged': has_limit, 'players': summary}


def plot_gains(game, horizons=range(1, 21)):
    """
    Return the paper's Figure 1.

    ``K^i_1(T)`` entries and ``L^i_1(T)`` against ``T``, one panel per player.

    The limiting FNE ``K^{i*}``, ``L^{i*}`` are dashed horizontal lines (gid ``'limit'``).
    """
    return gains_figure(game, horizons)[0]


# --------------------------------------------------------------------------- Figure 2

def costs_figure(game, horizons, gap=False, x0=None):
    """:func:`plot_costs`'s figure and its summary (the JSON of ``lqgame plot costs``)."""
    hs = _horizon_list(horizons)
    x = game.require_x0(x0)
    sw = sweep(game, hs, x0=x)
    T, N = sw.horizons, game.N
    fig = _figure(N, 2 if gap else 1)
    grid = fig.add_gridspec(2 if gap else 1, N)
    axes = [fig.add_subplot(grid[0, i]) for i in range(N)]
    summary = {}
    for i, (ax, name) in enumerate(zip(axes, game.names)):
        s = _sup(name)
        ax.plot(T, _finite(sw.cost[:, i]), marker='o', markersize=3, linewidth=1.3, color=f'C{i}',
                label=rf'$\tilde J^{{{s}}}(T)$, all players at $T$', gid='cost')
        if np.isfinite(sw.limit_cost[i]):
            ax.axhline(sw.limit_cost[i],
                       label=f'limiting FNE $J^{{{s}}}$ = {sw.limit_cost[i]:.3f}',
                       **LIMIT_STYLE)
        ax.set_title(rf'player {name}: closed-loop cost $\tilde J^{{{s}}}(x_1)(T)$')
        ax.set_xlabel(r'prediction horizon $T = T^i$ (every player)')
        ax.set_ylabel(rf'$\tilde J^{{{s}}}(T)$')
        _integer_x(ax)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize='small')
        summary[name] = {'cost_first': sw.cost[0, i], 'cost_last': sw.cost[-1, i],
                         'limit_cost': sw.limit_cost[i],
                         'gap_last': abs(sw.cost[-1, i] - sw.limit_cost[i])}
    out = {'horizons': T, 'zero_reference': game.zero_reference, 'limit_converged': sw.limit.ok}
    if gap:
        lim = sw.limit.require()
        bounds = np.full((T.size, N), np.nan)
        holds = np.zeros(T.size, dtype=bool)
        for j, Th in enumerate(T):
            tb = theorem1_bound(game, [int(Th)] * N, x0=x, limit=lim)
            holds[j] = tb.condition
            if tb.condition:
                bounds[j] = tb.bound
        out['bound_caveat_last'] = tb.caveat  # at the last T shown (None: the bound applies there)
        gaps = np.abs(sw.cost - sw.limit_cost)
        ax = fig.add_subplot(grid[1, :])
        ax.set_yscale('log')
        zero = game.zero_reference
        for i, name in enumerate(game.names):
            s = _sup(name)
            g = np.where(gaps[:, i] > 0, gaps[:, i], np.nan)
            ax.plot(T, _finite(g), marker='o', markersize=3, linewidth=1.3, color=f'C{i}',
                    label=rf'$|\tilde J^{{{s}}}(T) - J^{{{s}}}|$', gid='gap')
            ax.plot(T, _finite(bounds[:, i]), linestyle=':', linewidth=1.8, color=f'C{i}',
                    label=(rf'Theorem 1 bound $\frac{{1}}{{2}}\|x_1\|^2\theta^{{{s}}}(\epsilon)$'
                           + ('' if zero else ' (zero-reference theory: does not apply here)')),
                    gid='bound')
            summary[name]['bound_last'] = bounds[-1, i]
        title = (r'cost gap $|\tilde J^i(T) - J^i|$ and Theorem 1 bound where '
                 r'$\lambda + b\epsilon < 1$')
        if not zero:
            title += ('\nreferences are non-zero: Theorem 1 (zero references) does not cover this '
                      'game; '
                      'its bound is shown for comparison only')
        if not holds.any():
            ax.text(0.5, 0.5, r'$\lambda + b\epsilon < 1$ fails for every $T$ shown: no bound',
                    transform=ax.transAxes, ha='center', va='center')
        ax.set_title(title)
        ax.set_xlabel(r'prediction horizon $T = T^i$ (every player)')
        ax.set_ylabel('cost gap (log scale)')
        _integer_x(ax)
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize='small', ncol=N)
        out['bound_holds_from'] = int(T[np.argmax(holds)]) if holds.any() else None
    fig.suptitle(rf'{game.name}: closed-loop cost $\tilde J^i(T)$ of the finite-horizon strategy '
                 f'($T$ = {T[0]}..{T[-1]}); dashed: limiting FNE $J^i$')
    out['players'] = summary
    return fig, out


def plot_costs(game, horizons=range(2, 51), gap=False, x0=None):
    """
    Return the paper's Figure 2.

    ``J~^i(T)`` against ``T`` (all players at ``T``), limiting cost dashed.

    With ``gap`` a log-scale panel below shows ``|J~^i(T) - J^i|`` and the
    Theorem 1 bound ``1/2 |x1|^2 theta^i(eps)`` at the ``T`` where its
    condition ``lambda + b eps < 1`` holds (the theorem is for zero references).
    """
    return costs_figure(game, horizons, gap, x0)[0]


# --------------------------------------------------------------------------- epsilon-Nash gap

def gap_figure(game, horizons, x0=None):
    """:func:`plot_gap`'s figure and its summary (the JSON of ``lqgame plot gap``)."""
    hs = _horizon_list(horizons)
    x = game.require_x0(x0)
    lim = limit_fne(game)
    gs = gap_sweep(game, hs, x0=x, limit=lim)
    T, N = gs.horizons, game.N
    bounds = np.full((T.size, N), np.nan)
    holds = np.zeros(T.size, dtype=bool)
    if lim.ok:
        for j, Th in enumerate(T):
            tb = theorem1_bound(game, [int(Th)] * N, x0=x, limit=lim)
            holds[j] = tb.condition
            if tb.condition:
                bounds[j] = tb.bound
    fig = _figure(2, height=4.6)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_yscale('log')
    for i, name in enumerate(game.names):
        s = _sup(name)
        g = np.where(gs.gap[:, i] > 0, gs.gap[:, i], np.nan)
        ax.plot(T, _finite(g), marker='o', markersize=3, linewidth=1.3, color=f'C{i}',
                label=rf'gap $\tilde J^{{{s}}} - \mathrm{{BR}}^{{{s}}}$', gid='gap')
        if lim.ok:
            ax.plot(T, _finite(bounds[:, i]), linestyle=':', linewidth=1.8, color=f'C{i}',
                    label=rf'Theorem 1 bound on $|\tilde J^{{{s}}} - J^{{{s}}}|$', gid='bound')
    zero = game.zero_reference
    title = (r'epsilon-Nash gap $\tilde J^i - \mathrm{BR}^i$ of the profile with every $T^i = T$, '
             r'and the Theorem 1 bound where $\lambda + b\epsilon < 1$')
    if not lim.ok:
        title += '\nno limiting FNE (Assumption 1 fails): no Theorem 1 bound'
    elif not zero:
        title += ('\nreferences are non-zero: the Theorem 1 bound (zero-reference theory) is '
                  'shown for comparison only')
    if gs.failures:
        title += (f'\nno gap at T = {", ".join(map(str, gs.failures))}: '
                  f'{next(iter(gs.failures.values()))}')
    ax.set_title(title)
    ax.set_xlabel(r'prediction horizon $T = T^i$ (every player)')
    ax.set_ylabel('gap (log scale)')
    _integer_x(ax)
    ax.grid(True, which='both', alpha=0.3)
    _legend_below(ax, ncol=N)
    fig.suptitle(
        f'{game.name}: how much a player gains by deviating alone ($T$ = {T[0]}..{T[-1]})')
    summary = {'horizons': T, 'epsilon': gs.epsilon, 'failures': gs.failures,
               'bound_holds_from': int(T[np.argmax(holds)]) if holds.any() else None,
               'players': {n: {'gap': gs.gap[:, i], 'bound': bounds[:, i],
                               'gap_last': gs.gap[-1, i]}
                           for i, n in enumerate(game.names)}}
    return fig, summary


def plot_gap(game, horizons=range(1, 31), x0=None):
    """
    Return the epsilon-Nash gap ``J~^i - BR^i`` against ``T`` (every player at ``T``), log scale.

    Beside it, dotted, the Theorem 1 bound ``1/2 |x1|^2 theta^i(eps)`` (on
    ``|J~^i - J^i|``) where its condition holds; lines carry gid ``'gap'`` and
    ``'bound'``.
    """
    return gap_figure(game, horizons, x0)[0]


# --------------------------------------------------------------------------- own horizon

def horizons_figure(game, player, horizons, others=None, x0=None):
    """:func:`plot_horizons`'s figure and its summary (the JSON of ``lqgame plot horizons``)."""
    try:
        p = game.index(player)
    except GameError as err:
        raise GameError('--player', err.reason) from None
    hs = _horizon_list(horizons)
    x = game.require_x0(x0)
    if others is None:
        base = list(game.horizons)
    else:
        base = [parse_horizon(others, '--others')] * game.N
    lim = limit_fne(game)
    if any(T == INF for j, T in enumerate(base) if j != p):
        lim.require()
    costs = np.empty((len(hs), game.N))
    for j, T in enumerate(hs):
        hz = list(base)
        hz[p] = T
        costs[j] = closed_loop_costs(game, FiniteHorizonStrategy(game, hz, limit=lim if lim.ok
                                                                 else None), x)
    limit_cost = _limit_costs(game, lim, x)
    pname = game.names[p]
    fixed = {n: base[j] for j, n in enumerate(game.names) if j != p}
    fixed_text = ', '.join(f'$T^{{{_sup(n)}}}$ = {horizon_text(T)}' for n, T in fixed.items())
    fig = _figure(min(game.N, 3), math.ceil(game.N / 3))
    best = int(np.nanargmin(_finite(costs[:, p]))) if np.isfinite(costs[:, p]).any() else None
    same = set(fixed.values())
    equal_at = same.pop() if len(same) == 1 else INF  # T where every player has the same horizon
    for j, (ax, name) in enumerate(zip(_grid(fig, game.N), game.names)):
        s = _sup(name)
        ax.plot(hs, _finite(costs[:, j]), marker='o', markersize=3, linewidth=1.3, color=f'C{j}',
                label=rf'$\tilde J^{{{s}}}$', gid='cost')
        if np.isfinite(limit_cost[j]):
            ax.axhline(limit_cost[j], label=f'limiting FNE $J^{{{s}}}$ = {limit_cost[j]:.3f}',
                       **LIMIT_STYLE)
        if hs[0] <= equal_at <= hs[-1]:
            ax.axvline(equal_at, color='0.5', linestyle=':', linewidth=1.0, gid='equal',
                       label='all players at the same $T$')
        if j == p and best is not None:
            ax.plot([hs[best]], [costs[best, p]], linestyle='none', marker='*', markersize=12,
                    color='k',
                    label=f'lowest at $T^{{{s}}}$ = {hs[best]}', gid='best')
        role = 'varies its own horizon' if j == p else f'horizon fixed at {horizon_text(base[j])}'
        ax.set_title(f'player {name} ({role})')
        ax.set_xlabel(f'horizon $T^{{{_sup(pname)}}}$ of player {pname}')
        ax.set_ylabel(rf'$\tilde J^{{{s}}}$')
        _integer_x(ax)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize='small')
    fig.suptitle(f'{game.name}: closed-loop costs when {pname} varies its horizon '
                 f'({hs[0]}..{hs[-1]}); others: {fixed_text or "none"}')
    summary = {
        'player': pname, 'horizons': hs, 'others': {n: horizon_text(T) for n, T in fixed.items()},
        'best_horizon': hs[best] if best is not None else None,
        'best_cost': costs[best, p] if best is not None else None,
        'players': {n: {'cost': costs[:, j], 'limit_cost': limit_cost[j]} for j,
                    n in enumerate(game.names)},
    }
    return fig, summary


def plot_horizons(game, player, horizons=range(1, 31), others=None, x0=None):
    """
    Every player's closed-loop cost when ``player`` varies its own horizon over ``horizons``.

    The other players keep ``others`` (an int or ``'inf'``; default: their
    game-file horizons). Limiting-FNE costs dashed; the lowest own cost starred.
    """
    return horizons_figure(game, player, horizons, others, x0)[0]


def horizon_game_figure(game, horizons, with_inf=False, compute_cost=None, x0=None):
    """
    Draw each player's cost over (T^1, T^2) with the best-response curves and the equilibria.

    The figure of ``lqgame plot horizons --game``: one panel per player (its
    payoff of the horizon-selection game, log colour scale), p1's best
    response to each ``T^2`` and p2's to each ``T^1`` drawn on both, every pure
    Nash equilibrium starred and the social optimum circled.

    Parameters
    ----------
    game : Game
        A two-player game.
    horizons : iterable of int
        The horizons each player may pick.
    with_inf, compute_cost, x0
        As :func:`~lqgame_ros.core.horizon_game.horizon_game`.

    Returns
    -------
    (Figure, dict)
        The figure and its summary (equilibria, social optimum).

    """
    from matplotlib.colors import LogNorm
    from .core.horizon_game import horizon_game
    if game.N != 2:
        raise GameError('--game', f'draws two-player games; {game.name} has {game.N} players',
                        f'use `lqgame horizons {game.name} --json` for {game.N} players')
    hg = horizon_game(game, _horizon_list(horizons, '--range'), with_inf=with_inf,
                      compute_cost=compute_cost, x0=x0)
    acts = hg.actions
    pos = np.arange(len(acts))
    labels = [horizon_text(a) for a in acts]
    fig = _figure(2)
    br1 = [int(hg.best_response[0][k]) for k in pos]       # p1's best response to T^2 = acts[k]
    br2 = [int(hg.best_response[1][k]) for k in pos]       # p2's best response to T^1 = acts[k]
    for i, ax in enumerate(_grid(fig, 2)):
        pay = _finite(hg.payoff[..., i])
        pos_vals = pay[np.isfinite(pay) & (pay > 0)]
        norm = LogNorm(pos_vals.min(), pos_vals.max()) if pos_vals.size else None
        im = ax.imshow(pay.T, origin='lower', aspect='auto', cmap='viridis', norm=norm,
                       gid='payoff')
        fig.colorbar(im, ax=ax, label=rf'$\tilde J^{{{_sup(game.names[i])}}}$')
        ax.plot(br1, pos, color='C3', marker='>', markersize=3, linewidth=1.2, gid='br1',
                label=f'{game.names[0]} best response')
        ax.plot(pos, br2, color='C1', marker='^', markersize=3, linewidth=1.2, gid='br2',
                label=f'{game.names[1]} best response')
        if hg.equilibria:
            e = np.array(hg.equilibria)
            ax.plot(e[:, 0], e[:, 1], linestyle='none', marker='*', markersize=11, color='r',
                    markeredgecolor='k', gid='equilibria', label='pure Nash equilibria')
        so = hg.social_optimum
        ax.plot([so[0]], [so[1]], linestyle='none', marker='o', markersize=10, fillstyle='none',
                color='C6', markeredgewidth=1.8, gid='social', label='social optimum')
        step = max(1, len(acts) // 10)
        ax.set_xticks(pos[::step], labels[::step])
        ax.set_yticks(pos[::step], labels[::step])
        ax.set_xlabel(f'$T^{{{_sup(game.names[0])}}}$')
        ax.set_ylabel(f'$T^{{{_sup(game.names[1])}}}$')
        ax.set_title(f'payoff of {game.names[i]}')
        _legend_below(ax, ncol=2)
    fig.suptitle(f'{game.name}: the horizon-selection game')
    summary = {'actions': [horizon_text(a) for a in acts],
               'equilibria': [[horizon_text(acts[k]) for k in e] for e in hg.equilibria],
               'social_optimum': [horizon_text(acts[k]) for k in hg.social_optimum]}
    return fig, summary


def mismatch_figure(game, player, what, factors, horizons=None, x0=None):
    """
    Draw every player's cost as one player's belief of one parameter moves through a range.

    The figure of ``lqgame plot mismatch``: for each factor, ``player`` plans
    with the game whose ``what`` (``A``, ``B.<player>``, ``Q.<player>``) is
    scaled by it; each player's exact cost on the true game against the
    factor, its matched cost (every player on the true model) as a line.

    Parameters
    ----------
    game : Game
        The validated game.
    player : str
        Whose belief moves.
    what : str
        The parameter scaled (:func:`~lqgame_ros.core.belief.scaled_model`).
    factors : sequence of float
        The factors the mismatched entry is scaled by.
    horizons : mapping or sequence, optional
        Default the game file's.
    x0 : array_like, optional
        The initial state (default: the game's x0).

    Returns
    -------
    (Figure, dict)

    """
    from .core.belief import mismatch, scaled_model
    try:
        name = game.names[game.index(player)]
    except GameError as err:
        raise GameError('--player', err.reason) from None
    factors = np.asarray(list(factors), dtype=float)
    costs = np.empty((factors.size, game.N))
    matched = None
    for k, f in enumerate(factors):
        mm = mismatch(game, {name: scaled_model(game, what, float(f))}, horizons, x0=x0, gap=False)
        costs[k] = mm.cost
        matched = mm.matched_cost
    fig = _figure(min(game.N, 3), math.ceil(game.N / 3))
    for j, (ax, n) in enumerate(zip(_grid(fig, game.N), game.names)):
        s = _sup(n)
        ax.plot(factors, _finite(costs[:, j]), marker='o', markersize=3, linewidth=1.3,
                color=f'C{j}', gid='cost', label=rf'$\tilde J^{{{s}}}$, {name} believes the scale')
        ax.axhline(matched[j], color='k', linestyle='--', linewidth=1.0, gid='matched',
                   label=f'matched cost {matched[j]:.4f}')
        ax.axvline(1.0, color='0.5', linestyle=':', linewidth=1.0, gid='true')
        ax.set_xlabel(f"scale of {what} in {name}'s model")
        ax.set_ylabel(rf'$\tilde J^{{{s}}}$')
        ax.set_title(f'player {n}')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize='small')
    hz = ', '.join(f'{n}={horizon_text(T)}' for n, T in zip(game.names, mm.horizons))
    fig.suptitle(f'{game.name}: the price of {name}\'s error in {what} (horizons {hz})')
    summary = {'player': name, 'parameter': what, 'factors': factors,
               'players': {n: {'cost': costs[:, j], 'matched_cost': matched[j]}
                           for j, n in enumerate(game.names)}}
    return fig, summary


# --------------------------------------------------------------------------- recorded run

class Run:
    """
    Stage-indexed arrays of a recording: row ``k`` is stage ``k + 1``.

    ``x`` (Sx, n) states, ``y`` (S, p) outputs, ``u`` (S, M) stacked controls
    over the S stages played (output and every control present), ``cost``
    (S, N) cumulative discounted cost (the ``lqgame evaluate`` formula).
    """

    def __init__(self, game, x, y, u, truncated=False, info=None):
        self.game, self.x, self.y, self.u, self.truncated = game, x, y, u, truncated
        self.info = info or {}   # what the recording says of its run (see _run_info)
        S = len(y)
        self.reference = game.references(1, S) if S else np.zeros((0, game.N, game.p))
        c = output_stage_costs(game, y, u, 1) if S else np.zeros((0, game.N))
        self.cost = np.cumsum(c * game.delta[None, :] ** np.arange(S)[:, None], axis=0)

    @property
    def stages(self):
        return len(self.y)


def _load_run(path):
    """
    Read a recording into a :class:`Run`: the stages ``lqgame evaluate`` takes.

    :func:`lqgame_ros.protocol.recording.select_stages`.
    """
    from .bag import BagError
    from .protocol.recording import read_recording, select_stages
    try:
        rec = read_recording(path)
    except BagError as err:
        raise GameError('', str(err)) from None
    st = select_stages(rec)
    if not st.S:
        raise GameError(str(path),
                        'the recording holds no complete stage (output and every control)',
                        f'the run may have ended before stage 1; `lqgame evaluate {path}` shows '
                        'what it holds')
    x = st.x[~np.isnan(st.x).any(axis=1)]
    return Run(rec.game, x, st.y, st.u, rec.reader.truncated, _run_info(rec))


def _run_info(rec):
    """Read what a recording says of its run: outcome, stages asked, horizons, noise, faults."""
    from .protocol.recording import metadata_horizons
    events = [e for e in rec.events if isinstance(e, dict)]
    start = next((e for e in events if e.get('event') == 'start'), {})
    done = next((e for e in events if e.get('event') == 'done'), {})
    try:
        horizons = metadata_horizons(rec) or {}
    except Exception:   # an old or damaged recording: the figure goes without them
        horizons = {}
    return {'outcome': done.get('outcome') or '', 'requested': start.get('stages'),
            'horizons': horizons, 'noise_covariance': start.get('noise_covariance'),
            'seed': start.get('seed'), 'authenticated': bool(rec.authenticated),
            'faults': [e for e in events if e.get('event') == 'fault']}


def _run_title(run):
    """Return the title and subtitle of a run figure: its outcome, horizons, noise and seed."""
    from .core.text import horizon_text
    info, S = run.info, run.stages
    asked = info.get('requested') or S
    outcome = {'completed': 'completed', 'completed_with_faults': 'completed with faults',
               'aborted': f'aborted at stage {S + 1} of {asked}'}.get(info.get('outcome'))
    if outcome is None:
        outcome = f'interrupted at {S} of {asked}' if S < asked else 'completed'
    head = f'{run.game.name}: recorded run, {S} of {asked} stages, {outcome}'
    if run.truncated:
        head += ' (recording truncated)'
    parts = [', '.join(f'$T^{{{_sup(n)}}}$ = {horizon_text(T)}'
                       for n, T in (info.get('horizons') or {}).items())]
    cov = info.get('noise_covariance')
    if cov is not None:
        sigma = np.sqrt(np.diag(np.asarray(cov, dtype=float)))
        shown = f'{sigma[0]:.3g}' if np.allclose(sigma, sigma[0]) else _fmt_list(sigma)
        parts.append(f'noise $\\sigma$ = {shown}, seed {info.get("seed")}')
    else:
        parts.append('no noise')
    if info.get('authenticated'):
        parts.append('authenticated')
    return head + '\n' + '; '.join(p for p in parts if p)


def _fmt_list(values):
    return '[' + ', '.join(f'{v:.3g}' for v in values) + ']'


def _shade_faults(axes, faults):
    """Shade every range of faulted stages on every panel; the policy in the legend."""
    from .protocol.faults import fault_ranges
    labelled = set()
    for r in fault_ranges(faults):
        label = f'{r.player} missed ({r.policy})'
        for ax in axes:
            ax.axvspan(r.first - 0.5, r.last + 0.5, color='0.85', alpha=0.6, zorder=0,
                       label=None if (ax, label) in labelled else label, gid='fault')
            labelled.add((ax, label))


def run_figure(run):
    """:func:`plot_run`'s figure and its summary (the JSON of ``lqgame plot run``)."""
    if not isinstance(run, Run):
        run = _load_run(run)
    game = run.game
    # top row: states, controls, costs; below: one panel per output (up to three a row);
    # colours: one per player (controls, references, costs)
    pc = min(game.p, 3)
    rows = 1 + math.ceil(game.p / pc)
    fig = _figure(3, rows)
    grid = fig.add_gridspec(rows, 6)
    ax_x, ax_u, ax_c = [fig.add_subplot(grid[0, 2 * k:2 * k + 2]) for k in range(3)]
    w = 6 // pc
    ax_y = [fig.add_subplot(grid[1 + k // pc, (k % pc) * w:(k % pc + 1) * w])
            for k in range(game.p)]
    tx, ty = np.arange(1, len(run.x) + 1), np.arange(1, run.stages + 1)
    for k in range(game.n):
        ax_x.plot(tx, run.x[:, k], marker='.', linewidth=1.2, label=f'$x_{{{k + 1}}}$',
                  gid='state')
    styles = ['-', '--', ':', '-.']
    for i, name in enumerate(game.names):
        sl, s = game.slices[i], _sup(name)
        for r in range(game.m[i]):
            ax_u.plot(ty, run.u[:, sl][:, r], marker='.', linewidth=1.2, color=f'C{i}',
                      linestyle=styles[r % len(styles)],
                      label=f'$u^{{{s}}}' + (f'_{{{r + 1}}}$' if game.m[i] > 1 else '$'),
                      gid='control')
        ax_c.plot(ty, run.cost[:, i], linewidth=1.5, color=f'C{i}', label=f'player {name}',
                  gid='cost')
    d = 4 if game.N <= 3 else 3  # interleaved dashes: players with equal references stay visible
    for k, ax in enumerate(ax_y):
        ax.plot(ty, run.y[:, k], marker='.', linewidth=1.5, color='k', label=f'$y_{{{k + 1}}}$',
                gid='output')
        for i, name in enumerate(game.names):
            dashes = (i * d, (d, d * (game.N - 1))) if game.N > 1 else '--'
            ax.plot(ty, run.reference[:, i, k], color=f'C{i}', linestyle=dashes, linewidth=1.4,
                    label=f'$l^{{{_sup(name)}}}_{{{k + 1}}}$ ({name})', gid='reference')
    _shade_faults([ax_x, ax_u, ax_c, *ax_y], run.info.get('faults') or [])
    panels = [(ax_x, 'state $x_t$', '$x_t$'), (ax_u, 'controls $u^i_t$', '$u^i_t$'),
              (ax_c, 'cumulative discounted cost up to stage $t$', 'cost')]
    panels += [(ax, f'output $y_{{{k + 1}}}$ and references $l^i_{{{k + 1}}}$',
                f'$y_{{{k + 1}}}$, $l^i_{{{k + 1}}}$') for k, ax in enumerate(ax_y)]
    for ax, title, ylabel in panels:
        ax.set_title(title)
        ax.set_xlabel('stage $t$')
        ax.set_ylabel(ylabel)
        _integer_x(ax)
        ax.grid(True, alpha=0.3)
        if len(ax.get_lines()) <= 16:
            ax.legend(fontsize='small', ncol=2 if len(ax.get_lines()) > 4 else 1)
    title = _run_title(run)
    fig.suptitle(title)
    summary = {'stages': run.stages, 'truncated': run.truncated, 'title': title,
               'players': {n: {'cost': run.cost[-1, i]} for i, n in enumerate(game.names)}}
    return fig, summary


def plot_run(run):
    """
    States, outputs with references, controls and cumulative discounted costs of a recording.

    ``run`` is a recording path (directory or ``.mcap``) or a :class:`Run`.
    """
    return run_figure(run)[0]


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
    fig = _figure(3, height=3.8)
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

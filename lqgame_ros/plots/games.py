"""
Figures of games: the paper's Figures 1 and 2, the Nash gap, own horizons, beliefs.

Each ``*_figure`` function returns the figure and its summary (the JSON of
its ``lqgame plot`` command); each ``plot_*`` function the figure alone.
"""

import math

import numpy as np

from ..core import (INF, FiniteHorizonStrategy, GameError, closed_loop_costs, gap_sweep, limit_fne,
                    sweep, theorem1_bound)
from ..core.game import parse_horizon
from ..core.text import horizon_text
from .style import (LIMIT_STYLE, finite, horizon_list, integer_x, legend_below, new_figure,
                    panels, sup)

__all__ = ['plot_gains', 'plot_costs', 'plot_gap', 'plot_horizons', 'gains_figure',
           'costs_figure', 'gap_figure', 'horizons_figure', 'horizon_game_figure',
           'mismatch_figure']


def _limit_costs(game, lim, x):
    if not lim.ok:
        return np.full(game.N, np.nan)
    return lim.costs(x)


# --------------------------------------------------------------------------- Figure 1

def gains_figure(game, horizons):
    """:func:`plot_gains`'s figure and its summary (the JSON of ``lqgame plot gains``)."""
    hs = horizon_list(horizons)
    x = game.x0 if game.x0 is not None else np.zeros(game.n)  # the gains do not depend on x1
    sw = sweep(game, hs, x0=x)
    lim = sw.limit
    has_limit = bool(lim.converged and lim.invertible)
    Lstar = lim.L if has_limit else None
    if Lstar is None and lim.ok:  # time-varying reference: the limiting FNE's offset at stage 1
        Lstar = FiniteHorizonStrategy(game, [INF] * game.N, limit=lim).offsets(1)
    entries = max(m * (game.n + 1) + 1 for m in game.m)  # legend rows below each panel
    fig = new_figure(min(game.N, 3), math.ceil(game.N / 3),
                     height=3.3 + 0.3 * math.ceil(entries / 3))
    T = sw.horizons
    summary = {}
    for i, (ax, name) in enumerate(zip(panels(fig, game.N), game.names)):
        sl, m, s = game.slices[i], game.m[i], sup(name)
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
        integer_x(ax)
        ax.grid(True, alpha=0.3)
        legend_below(ax)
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
    hs = horizon_list(horizons)
    x = game.require_x0(x0)
    sw = sweep(game, hs, x0=x)
    T, N = sw.horizons, game.N
    fig = new_figure(N, 2 if gap else 1)
    grid = fig.add_gridspec(2 if gap else 1, N)
    axes = [fig.add_subplot(grid[0, i]) for i in range(N)]
    summary = {}
    for i, (ax, name) in enumerate(zip(axes, game.names)):
        s = sup(name)
        ax.plot(T, finite(sw.cost[:, i]), marker='o', markersize=3, linewidth=1.3, color=f'C{i}',
                label=rf'$\tilde J^{{{s}}}(T)$, all players at $T$', gid='cost')
        if np.isfinite(sw.limit_cost[i]):
            ax.axhline(sw.limit_cost[i],
                       label=f'limiting FNE $J^{{{s}}}$ = {sw.limit_cost[i]:.3f}',
                       **LIMIT_STYLE)
        ax.set_title(rf'player {name}: closed-loop cost $\tilde J^{{{s}}}(x_1)(T)$')
        ax.set_xlabel(r'prediction horizon $T = T^i$ (every player)')
        ax.set_ylabel(rf'$\tilde J^{{{s}}}(T)$')
        integer_x(ax)
        ax.grid(True, alpha=0.3)
        legend_below(ax, ncol=1)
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
            s = sup(name)
            g = np.where(gaps[:, i] > 0, gaps[:, i], np.nan)
            ax.plot(T, finite(g), marker='o', markersize=3, linewidth=1.3, color=f'C{i}',
                    label=rf'$|\tilde J^{{{s}}}(T) - J^{{{s}}}|$', gid='gap')
            ax.plot(T, finite(bounds[:, i]), linestyle=':', linewidth=1.8, color=f'C{i}',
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
        integer_x(ax)
        ax.grid(True, which='both', alpha=0.3)
        legend_below(ax, ncol=N)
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
    hs = horizon_list(horizons)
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
    fig = new_figure(2, height=4.6)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_yscale('log')
    for i, name in enumerate(game.names):
        s = sup(name)
        g = np.where(gs.gap[:, i] > 0, gs.gap[:, i], np.nan)
        ax.plot(T, finite(g), marker='o', markersize=3, linewidth=1.3, color=f'C{i}',
                label=rf'gap $\tilde J^{{{s}}} - \mathrm{{BR}}^{{{s}}}$', gid='gap')
        if lim.ok:
            ax.plot(T, finite(bounds[:, i]), linestyle=':', linewidth=1.8, color=f'C{i}',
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
    integer_x(ax)
    ax.grid(True, which='both', alpha=0.3)
    legend_below(ax, ncol=N)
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
    hs = horizon_list(horizons)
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
    fixed_text = ', '.join(f'$T^{{{sup(n)}}}$ = {horizon_text(T)}' for n, T in fixed.items())
    fig = new_figure(min(game.N, 3), math.ceil(game.N / 3))
    best = int(np.nanargmin(finite(costs[:, p]))) if np.isfinite(costs[:, p]).any() else None
    same = set(fixed.values())
    equal_at = same.pop() if len(same) == 1 else INF  # T where every player has the same horizon
    for j, (ax, name) in enumerate(zip(panels(fig, game.N), game.names)):
        s = sup(name)
        ax.plot(hs, finite(costs[:, j]), marker='o', markersize=3, linewidth=1.3, color=f'C{j}',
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
        ax.set_xlabel(f'horizon $T^{{{sup(pname)}}}$ of player {pname}')
        ax.set_ylabel(rf'$\tilde J^{{{s}}}$')
        integer_x(ax)
        ax.grid(True, alpha=0.3)
        legend_below(ax, ncol=1)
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
    from ..core.horizon_game import horizon_game
    if game.N != 2:
        raise GameError('--game', f'draws two-player games; {game.name} has {game.N} players',
                        f'use `lqgame horizons {game.name} --json` for {game.N} players')
    hg = horizon_game(game, horizon_list(horizons, '--range'), with_inf=with_inf,
                      compute_cost=compute_cost, x0=x0)
    acts = hg.actions
    pos = np.arange(len(acts))
    labels = [horizon_text(a) for a in acts]
    fig = new_figure(2)
    br1 = [int(hg.best_response[0][k]) for k in pos]       # p1's best response to T^2 = acts[k]
    br2 = [int(hg.best_response[1][k]) for k in pos]       # p2's best response to T^1 = acts[k]
    for i, ax in enumerate(panels(fig, 2)):
        pay = finite(hg.payoff[..., i])
        pos_vals = pay[np.isfinite(pay) & (pay > 0)]
        norm = LogNorm(pos_vals.min(), pos_vals.max()) if pos_vals.size else None
        im = ax.imshow(pay.T, origin='lower', aspect='auto', cmap='viridis', norm=norm,
                       gid='payoff')
        fig.colorbar(im, ax=ax, label=rf'$\tilde J^{{{sup(game.names[i])}}}$')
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
        ax.set_xlabel(f'$T^{{{sup(game.names[0])}}}$')
        ax.set_ylabel(f'$T^{{{sup(game.names[1])}}}$')
        ax.set_title(f'payoff of {game.names[i]}')
        legend_below(ax, ncol=2)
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
    from ..core.belief import mismatch, scaled_model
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
    fig = new_figure(min(game.N, 3), math.ceil(game.N / 3))
    for j, (ax, n) in enumerate(zip(panels(fig, game.N), game.names)):
        s = sup(n)
        ax.plot(factors, finite(costs[:, j]), marker='o', markersize=3, linewidth=1.3,
                color=f'C{j}', gid='cost', label=rf'$\tilde J^{{{s}}}$, {name} believes the scale')
        ax.axhline(matched[j], color='k', linestyle='--', linewidth=1.0, gid='matched',
                   label=f'matched cost {matched[j]:.4f}')
        ax.axvline(1.0, color='0.5', linestyle=':', linewidth=1.0, gid='true')
        ax.set_xlabel(f"scale of {what} in {name}'s model")
        ax.set_ylabel(rf'$\tilde J^{{{s}}}$')
        ax.set_title(f'player {n}')
        ax.grid(True, alpha=0.3)
        legend_below(ax, ncol=1)
    hz = ', '.join(f'{n}={horizon_text(T)}' for n, T in zip(game.names, mm.horizons))
    fig.suptitle(f'{game.name}: the price of {name}\'s error in {what} (horizons {hz})')
    summary = {'player': name, 'parameter': what, 'factors': factors,
               'players': {n: {'cost': costs[:, j], 'matched_cost': matched[j]}
                           for j, n in enumerate(game.names)}}
    return fig, summary

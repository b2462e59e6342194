"""
Figures of recorded runs: states, controls, costs and outputs of a recording (``lqgame plot run``).

A :class:`Run` holds a recording's stages; :func:`run_figure` draws it, its
title saying the outcome, horizons, noise and seed, faulted stages shaded.
"""

import math

import numpy as np

from ..core import GameError, output_stage_costs
from ..core.text import horizon_text
from .style import integer_x, legend_below, new_figure, sup

__all__ = ['Run', 'load_run', 'reference_run', 'run_figure', 'plot_run']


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


def load_run(path):
    """
    Read a recording into a :class:`Run`: the stages ``lqgame evaluate`` takes.

    :func:`lqgame_ros.protocol.recording.select_stages`.
    """
    from ..bag import BagError
    from ..protocol.recording import read_recording, select_stages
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
    from ..protocol.recording import declared_models, first_state, metadata_horizons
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
            'faults': [e for e in events if e.get('event') == 'fault'], 'x1': first_state(rec),
            'models': declared_models(rec)}


def _run_title(run):
    """Return the title and subtitle of a run figure: its outcome, horizons, noise and seed."""
    info, S = run.info, run.stages
    asked = info.get('requested') or S
    outcome = {'completed': 'completed', 'completed_with_faults': 'completed with faults',
               'aborted': f'aborted at stage {S + 1} of {asked}'}.get(info.get('outcome'))
    if outcome is None:
        outcome = f'interrupted at {S} of {asked}' if S < asked else 'completed'
    head = f'{run.game.name}: recorded run, {S} of {asked} stages, {outcome}'
    if run.truncated:
        head += ' (recording truncated)'
    parts = [', '.join(f'$T^{{{sup(n)}}}$ = {horizon_text(T)}'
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
    from ..protocol.faults import fault_ranges
    labelled = set()
    for r in fault_ranges(faults):
        label = f'{r.player} missed ({r.policy})'
        for ax in axes:
            ax.axvspan(r.first - 0.5, r.last + 0.5, color='0.85', alpha=0.6, zorder=0,
                       label=None if (ax, label) in labelled else label, gid='fault')
            labelled.add((ax, label))


def reference_run(run):
    """
    Return the noise-free run of a run's profile: its game, x1, horizons and stages, no noise.

    Each player plays the core's finite-horizon strategy of its recorded
    horizon (the game file's where the recording does not say), on the
    model it declared (``info['models']``, else the game), from the
    recorded x1 (:func:`lqgame_ros.protocol.recording.first_state`).

    Parameters
    ----------
    run : Run
        The recorded run.

    Returns
    -------
    Run

    Raises
    ------
    GameError
        The profile has no strategy (``--reference``).

    """
    from ..core import SolverError, simulate
    from ..protocol.recording import played_profile
    game = run.game
    horizons = dict(zip(game.names, game.horizons))
    horizons.update({n: T for n, T in (run.info.get('horizons') or {}).items() if T is not None})
    x1 = run.info.get('x1')
    if x1 is None:
        x1 = run.x[0] if len(run.x) else game.x0
    try:
        profile = played_profile(game, horizons, run.info.get('models'))
        tr = simulate(game, profile, run.stages, x0=x1)
    except (GameError, SolverError) as err:
        raise GameError('--reference', f'no noise-free run of the recorded profile: {err}',
                        'plot the run without --reference') from None
    return Run(game, tr.x, tr.y, tr.u, info={'horizons': horizons})


def _run_axes(fig, game):
    """Return the state, control and cost panels (top row) and one panel per output below."""
    pc = min(game.p, 3)
    rows = 1 + math.ceil(game.p / pc)
    grid = fig.add_gridspec(rows, 6)
    ax_x, ax_u, ax_c = [fig.add_subplot(grid[0, 2 * k:2 * k + 2]) for k in range(3)]
    w = 6 // pc
    ax_y = [fig.add_subplot(grid[1 + k // pc, (k % pc) * w:(k % pc + 1) * w])
            for k in range(game.p)]
    return ax_x, ax_u, ax_c, ax_y


def _draw_run(run, ax_x, ax_u, ax_c, ax_y):
    """Draw a run's states, controls, costs, outputs and references (one colour per player)."""
    game = run.game
    tx, ty = np.arange(1, len(run.x) + 1), np.arange(1, run.stages + 1)
    for k in range(game.n):
        ax_x.plot(tx, run.x[:, k], marker='.', linewidth=1.2, label=f'$x_{{{k + 1}}}$',
                  gid='state')
    styles = ['-', '--', ':', '-.']
    for i, name in enumerate(game.names):
        sl, s = game.slices[i], sup(name)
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
                    label=f'$l^{{{sup(name)}}}_{{{k + 1}}}$ ({name})', gid='reference')


NOISE_FREE_LABEL = 'noise-free run, same profile'
RUN_PANEL_HEIGHT = 4.8  # inches per row: the legends go below the panels


def _draw_noise_free(ref, ax_x, ax_u, ax_c, ax_y):
    """Draw the noise-free run ``ref`` dotted, in the colours of the recorded lines."""
    game = ref.game
    tx, ty = np.arange(1, len(ref.x) + 1), np.arange(1, ref.stages + 1)
    style = {'linestyle': ':', 'linewidth': 1.6, 'gid': 'noise_free'}

    def label(j):
        return NOISE_FREE_LABEL if j == 0 else '_nolegend_'
    for k in range(game.n):
        ax_x.plot(tx, ref.x[:, k], color=f'C{k}', label=label(k), **style)
    j = 0
    for i in range(game.N):
        for r in range(game.m[i]):
            ax_u.plot(ty, ref.u[:, game.slices[i]][:, r], color=f'C{i}', label=label(j), **style)
            j += 1
        ax_c.plot(ty, ref.cost[:, i], color=f'C{i}', label=label(i), **style)
    for k, ax in enumerate(ax_y):
        ax.plot(ty, ref.y[:, k], color='k', label=NOISE_FREE_LABEL, **style)


def run_figure(run, reference=False):
    """
    Draw :func:`plot_run`'s figure; return it and its summary (the JSON of ``lqgame plot run``).

    Parameters
    ----------
    run : Run or str or os.PathLike
        A run, or a recording directory or ``.mcap`` file.
    reference : bool
        Also draw, dotted, the noise-free run of the same profile
        (:func:`reference_run`); the summary then has its costs.

    Returns
    -------
    (Figure, dict)

    """
    if not isinstance(run, Run):
        run = load_run(run)
    game = run.game
    ref = reference_run(run) if reference else None
    fig = new_figure(3, 1 + math.ceil(game.p / min(game.p, 3)), height=RUN_PANEL_HEIGHT)
    ax_x, ax_u, ax_c, ax_y = _run_axes(fig, game)
    _draw_run(run, ax_x, ax_u, ax_c, ax_y)
    if ref is not None:
        _draw_noise_free(ref, ax_x, ax_u, ax_c, ax_y)
    _shade_faults([ax_x, ax_u, ax_c, *ax_y], run.info.get('faults') or [])
    panels = [(ax_x, 'state $x_t$', '$x_t$'), (ax_u, 'controls $u^i_t$', '$u^i_t$'),
              (ax_c, 'cumulative discounted cost up to stage $t$', 'cost')]
    panels += [(ax, f'output $y_{{{k + 1}}}$ and references $l^i_{{{k + 1}}}$',
                f'$y_{{{k + 1}}}$, $l^i_{{{k + 1}}}$') for k, ax in enumerate(ax_y)]
    for ax, title, ylabel in panels:
        ax.set_title(title)
        ax.set_xlabel('stage $t$')
        ax.set_ylabel(ylabel)
        integer_x(ax)
        ax.grid(True, alpha=0.3)
        if len(ax.get_legend_handles_labels()[1]) <= 16:
            legend_below(ax)
    title = _run_title(run)
    if ref is not None:
        title += f'; dotted: the {NOISE_FREE_LABEL}'
    fig.suptitle(title)
    summary = {'stages': run.stages, 'truncated': run.truncated, 'title': title,
               'players': {n: {'cost': run.cost[-1, i]} for i, n in enumerate(game.names)}}
    if ref is not None:
        summary['reference'] = {'horizons': {n: horizon_text(T)
                                             for n, T in ref.info['horizons'].items()},
                                'players': {n: {'cost': ref.cost[-1, i]}
                                            for i, n in enumerate(game.names)}}
    return fig, summary


def plot_run(run, reference=False):
    """
    Draw the states, outputs with references, controls and cumulative discounted costs of a run.

    ``run`` is a recording path (directory or ``.mcap``) or a :class:`Run`;
    with ``reference`` the noise-free run of the same profile is drawn dotted.
    """
    return run_figure(run, reference)[0]

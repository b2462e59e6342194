"""
An experiment's spec: its keys, their validation, and the grid of cells.

A spec (YAML, :func:`load_spec`) names a game, a number of stages, a list
of horizons per player and an output directory, and optionally seeds, noise
levels, ``on_timeout`` policies, faults and private models (``beliefs``:
player -> list of belief files, ``null`` for the true game). Every
combination is one
:class:`Cell` (:func:`cells`). The keys that are run options
(``timeout_s``, ``rate_hz``...) are :class:`lqgame_ros.launcher.RunConfig`
fields: their help comes from its declarations and every cell's options are
checked by building its ``RunConfig`` (:func:`run_options`).
"""

import itertools
import json
import math
import os
from dataclasses import dataclass, field

from ..core.errors import GameError, InputError, choice_hint
from ..launcher.errors import RunConfigError
from ..core.text import horizon_text, horizon_value
from ..jsonutil import jsonable
from ..launcher.config import RunConfig
from .faults import parse_fault

__all__ = ['Spec', 'Cell', 'SpecError', 'SPEC_KEYS', 'RUN_OPTIONS', 'DEFAULT_JOBS', 'load_spec',
           'parse_spec', 'cells', 'run_options', 'check_jobs', 'flat_noise']

DEFAULT_JOBS = 2
RUN_TIMEOUT_S = 300.0
# spec keys that are run options, passed to every run as they are (declared spec=True in RunConfig)
RUN_OPTIONS = RunConfig.spec_options()


def _run_option_help(name):
    return RunConfig.meta(name)['help']


# key -> (required, what it takes); the order is the documented one
SPEC_KEYS = {
    'game': (True, 'the game file (a path relative to the spec, or a shipped game name)'),
    'stages': (True, 'stages per run, a positive integer'),
    'horizons': (True, 'player -> list of horizons T^i (integers or inf); '
                       'every combination is run'),
    'output': (True, 'the results directory (relative to the spec), created'),
    'seeds': (False, "list of noise seeds (integers >= 0), default [null]: the plant's default"),
    'noise': (False, 'list of noise levels, each a standard deviation, one per state or a '
                     'covariance; default [null]: none'),
    'on_timeout': (False, 'list of policies for a missing control: abort, hold, zero '
                          '(default [abort])'),
    'faults': (False, 'list of faults, each null (none) or {player, stage, action: kill|pause, '
                      'seconds}'),
    'beliefs': (False, 'player -> list of belief files (relative to the spec; null: the true '
                       'game), the models the player plans with; every combination is run'),
    **{name: (False, _run_option_help(name)) for name in RUN_OPTIONS},
    'run_timeout_s': (False, "bound on one run's wall time in seconds (default 300)"),
    'jobs': (False, f'runs at once, each on its own domain (default {DEFAULT_JOBS}; --jobs '
                    'overrides)'),
    'reuse_players': (False, 'keep the players up between the runs of a worker (re-binding to '
                             'the next run) while their horizon stays the same (default false)'),
    'scheduler': (False, 'a Dask scheduler address (tls://HOST:PORT, tcp://HOST:PORT) or local:J: '
                         'run the cells on its workers (--scheduler overrides)'),
}


class SpecError(InputError):
    """An invalid experiment spec: ``<key>: <fact>; <fix>``."""


@dataclass(frozen=True)
class Cell:
    """One run of the grid: a horizon profile, a seed, a noise level, a policy and a fault."""

    horizons: tuple          # ((player, T), ...) in game order
    seed: object = None
    noise: object = None     # as given in the spec (a number, a list, a matrix), None: none
    on_timeout: str = 'abort'
    fault: object = None     # a Fault, or None
    beliefs: tuple = ()      # ((player, belief file), ...): the players with a private model

    @property
    def horizon_map(self):
        """Return player -> T^i."""
        return dict(self.horizons)

    def key(self):
        """Return a canonical text naming the cell (what a rerun matches rows by)."""
        return json.dumps(jsonable(self.describe()), sort_keys=True)

    def describe(self):
        """Return the cell's coordinates as JSON-ready values (``beliefs`` only when any)."""
        out = {'horizons': {n: horizon_value(T) for n, T in self.horizons}, 'seed': self.seed,
               'noise': self.noise, 'on_timeout': self.on_timeout,
               'fault': None if self.fault is None else self.fault.as_dict()}
        if self.beliefs:
            out['beliefs'] = dict(self.beliefs)
        return out

    def slug(self):
        """Return the recording's directory name (``p1-3_p2-8_seed1_noise0.05_hold``)."""
        parts = [f'{n}-{horizon_text(T)}' for n, T in self.horizons]
        if self.seed is not None:
            parts.append(f'seed{self.seed}')
        if self.noise is not None:
            parts.append('noise' + '-'.join(f'{v:g}' for v in flat_noise(self.noise)))
        if self.on_timeout != 'abort':
            parts.append(self.on_timeout)
        if self.fault is not None:
            parts.append(self.fault.label())
        for player, path in self.beliefs:
            parts.append(f'belief-{player}-{os.path.splitext(os.path.basename(path))[0]}')
        return '_'.join(parts)


def flat_noise(value):
    """Return a noise level's numbers, row by row (a number, a list or a matrix)."""
    if isinstance(value, (list, tuple)):
        return [v for item in value for v in flat_noise(item)]
    return [float(value)]


@dataclass(frozen=True)
class Spec:
    """A validated experiment spec (:func:`parse_spec`); paths are absolute."""

    game: str
    stages: int
    horizons: dict           # player -> tuple of T (game order)
    output: str
    seeds: tuple = (None,)
    noise: tuple = (None,)
    on_timeout: tuple = ('abort',)
    faults: tuple = (None,)
    beliefs: dict = field(default_factory=dict)   # player -> tuple of belief files or None
    run_options: dict = field(default_factory=dict)   # RunConfig fields
    run_timeout_s: float = RUN_TIMEOUT_S
    jobs: int = DEFAULT_JOBS
    reuse_players: bool = False
    scheduler: str = None
    source: str = None

    @property
    def players(self):
        """Return the players' names, in game order."""
        return tuple(self.horizons)

    def as_dict(self):
        """Return the spec as JSON-ready values (written into results.json)."""
        return jsonable({
            'game': self.game, 'stages': self.stages,
            'horizons': {n: [horizon_value(T) for T in Ts] for n, Ts in self.horizons.items()},
            'output': self.output, 'seeds': list(self.seeds), 'noise': list(self.noise),
            'on_timeout': list(self.on_timeout),
            'faults': [None if f is None else f.as_dict() for f in self.faults],
            **self.run_options, 'run_timeout_s': self.run_timeout_s, 'jobs': self.jobs,
            'reuse_players': self.reuse_players, 'scheduler': self.scheduler})


def load_spec(path):
    """
    Read and validate a spec file (YAML).

    Parameters
    ----------
    path : str or os.PathLike
        The spec.

    Returns
    -------
    Spec
        The validated spec.

    Raises
    ------
    SpecError
        The file cannot be read or a key is invalid (one line, the key named).

    """
    import yaml
    path = os.fspath(path)
    try:
        with open(path, encoding='utf-8') as fh:
            data = yaml.safe_load(fh)
    except FileNotFoundError:
        raise SpecError(path, 'no such file',
                        'give the path of an experiment spec (YAML)') from None
    except OSError as err:
        raise SpecError(path, f'cannot read it ({err.strerror})',
                        'check its permissions') from None
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise SpecError(path, f'not valid YAML{where} ({getattr(err, "problem", None) or err})',
                        'fix the YAML syntax (see docs/experiments.md for an example)') from None
    return parse_spec(data, base=os.path.dirname(os.path.abspath(path)),
                      source=os.path.abspath(path))


def _list(key, value):
    """Return a spec value that may be a list or one item as a list (``None`` -> ``[None]``)."""
    if isinstance(value, (list, tuple)):
        if not value:
            raise SpecError(key, 'is an empty list',
                            f'give at least one value, or leave {key} out')
        return list(value)
    return [value]


def _check_keys(data):
    if not isinstance(data, dict):
        raise SpecError('spec', f'must be a mapping of keys to values, got {type(data).__name__}',
                        'write it as `game: ...`, `stages: ...`, `horizons: {p1: [..]}`, '
                        '`output: ...`')
    known = list(SPEC_KEYS)
    for key in data:
        if key not in SPEC_KEYS:
            raise SpecError(str(key), 'is no spec key',
                            choice_hint(str(key), known, f'the keys are {", ".join(known)}'))
    for key, (required, what) in SPEC_KEYS.items():
        if required and data.get(key) is None:
            raise SpecError(key, 'is required', f'give {what}')


def parse_spec(data, base='.', source=None):
    """
    Validate a spec given as a mapping (the YAML file's content).

    Parameters
    ----------
    data : mapping
        The spec's keys.
    base : str
        Relative ``game`` and ``output`` paths are taken from here.
    source : str, optional
        Where the spec came from (kept in :attr:`Spec.source`).

    Returns
    -------
    Spec
        The validated spec.

    Raises
    ------
    SpecError
        The first invalid key: unknown keys (with the nearest known one),
        missing required keys, bad values; each with a fix.

    """
    _check_keys(data)
    game_path, game = _game(data['game'], base)
    stages = data['stages']
    if isinstance(stages, bool) or not isinstance(stages, int) or stages < 1:
        raise SpecError('stages', f'must be a positive integer, got {stages!r}', 'e.g. stages: 60')
    output = _output(data['output'], base)
    seeds = _list('seeds', data.get('seeds'))
    for k, s in enumerate(seeds):
        if s is not None and (isinstance(s, bool) or not isinstance(s, int) or s < 0):
            raise SpecError(f'seeds[{k}]', f'must be an integer >= 0, got {s!r}',
                            'e.g. seeds: [1, 2, 3]')
    noise = [_noise(f'noise[{k}]', v, game)
             for k, v in enumerate(_list('noise', data.get('noise')))]
    faults = [parse_fault(f'faults[{k}]', f, game, stages, SpecError)
              for k, f in enumerate(_list('faults', data.get('faults')))]
    beliefs = _beliefs(data.get('beliefs'), game, base)
    run_timeout = data.get('run_timeout_s', RUN_TIMEOUT_S)
    if isinstance(run_timeout, bool) or not isinstance(run_timeout, (int, float)) \
            or not 0 < run_timeout < math.inf:
        raise SpecError('run_timeout_s',
                        f'must be a positive number of seconds, got {run_timeout!r}',
                        'e.g. run_timeout_s: 300')
    jobs = data.get('jobs', DEFAULT_JOBS)
    check_jobs('jobs', jobs)
    reuse = data.get('reuse_players', False)
    if not isinstance(reuse, bool):
        raise SpecError('reuse_players', f'must be true or false, got {reuse!r}',
                        'e.g. reuse_players: false')
    scheduler = data.get('scheduler')
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise SpecError('scheduler', f'must be a scheduler address, got {scheduler!r}',
                        'e.g. scheduler: tls://10.0.0.5:8786 (or leave it out: the local runner)')
    options = {k: data[k] for k in RUN_OPTIONS if data.get(k) is not None}
    if isinstance(options.get('key_file'), (str, os.PathLike)):
        options['key_file'] = os.path.join(base, os.fspath(options['key_file']))
    spec = Spec(game=game_path, stages=stages, horizons=_horizons(data['horizons'], game),
                output=output, seeds=tuple(seeds), noise=tuple(noise),
                on_timeout=tuple(_policies(data)), faults=tuple(faults), beliefs=beliefs,
                run_options=options, run_timeout_s=float(run_timeout), jobs=jobs,
                reuse_players=reuse, scheduler=scheduler, source=source)
    _check_run_options(spec)
    return spec


def _output(value, base):
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise SpecError('output', f'must be a directory path, got {value!r}',
                        'e.g. output: runs/grid')
    output = os.path.abspath(os.path.join(base, os.fspath(value)))
    if os.path.exists(output) and not os.path.isdir(output):
        raise SpecError('output', f'{output} is a file, not a directory', 'choose a directory')
    return output


def _policies(data):
    from ..protocol.wire import ON_TIMEOUT
    policies = _list('on_timeout', data.get('on_timeout', 'abort'))
    for k, p in enumerate(policies):
        if p not in ON_TIMEOUT:
            raise SpecError(f'on_timeout[{k}]',
                            f'must be one of {", ".join(ON_TIMEOUT)}, got {p!r}',
                            choice_hint(str(p), ON_TIMEOUT,
                                        f'choose from {", ".join(ON_TIMEOUT)}'))
    return policies


def check_jobs(key, jobs):
    """Refuse a ``jobs`` that is not a positive integer (``key``: how the user gave it)."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        example = f'{key} 2' if key.startswith('--') else 'jobs: 2'
        raise SpecError(key, f'must be a positive integer, got {jobs!r}',
                        f'e.g. {example} (runs at once; {os.cpu_count()} cores here)')


def _game(value, base):
    from ..gamefile import load_game
    from ..resources import config_path, shipped_games
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise SpecError('game', f'must be the path of a game file, got {value!r}',
                        'e.g. game: config/paper_example.yaml')
    text = os.fspath(value)
    candidates = [os.path.join(base, text), os.path.abspath(text)]
    path = next((p for p in candidates if os.path.isfile(p)), None)
    if path is None and os.sep not in text:
        path = config_path(text if text.endswith('.yaml') else text + '.yaml')
    if path is None:
        listing = ('give a path relative to the spec, or a shipped game name ('
                   + ', '.join(shipped_games()) + ')')
        raise SpecError('game', f'{text}: no such file (next to the spec or in {os.getcwd()})',
                        choice_hint(text, shipped_games(), listing))
    path = os.path.abspath(os.fspath(path))
    try:
        game = load_game(path)
    except GameError as err:
        raise SpecError('game', f'{text}: {err}',
                        'fix the game file (lqgame solve checks it)') from None
    return path, game


def _beliefs(value, game, base):
    """Return player -> tuple of belief files (absolute) or None, each checked against the game."""
    from ..core.belief import check_belief
    from ..gamefile import load_game
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SpecError('beliefs', f'must map players to lists of belief files, got {value!r}',
                        'e.g. beliefs: {p2: [null, p2_belief.yaml]}')
    out = {}
    for player, files in value.items():
        if player not in game.names:
            raise SpecError('beliefs', f'unknown player {player!r}',
                            choice_hint(str(player), game.names,
                                        'players: ' + ', '.join(game.names)))
        paths = []
        for k, item in enumerate(_list(f'beliefs.{player}', files)):
            where = f'beliefs.{player}[{k}]'
            if item is None:
                paths.append(None)
                continue
            if not isinstance(item, (str, os.PathLike)) or not os.fspath(item):
                raise SpecError(where, f'must be a belief file or null, got {item!r}',
                                'e.g. p2_belief.yaml (null: the true game)')
            path = os.path.abspath(os.path.join(base, os.fspath(item)))
            if not os.path.isfile(path):
                raise SpecError(where, f'{os.fspath(item)}: no such file (next to the spec)',
                                'give a game file of the same players and sizes')
            try:
                check_belief(game, load_game(path), player)
            except GameError as err:
                raise SpecError(where, f'{os.fspath(item)}: {err}',
                                'a belief has the same players, names and sizes as the game') \
                    from None
            paths.append(path)
        out[player] = tuple(paths)
    return out


def _horizons(value, game):
    from ..core.game import parse_horizon
    if not isinstance(value, dict) or not value:
        raise SpecError('horizons', f'must map players to lists of horizons, got {value!r}',
                        'e.g. horizons: {p1: [3, 8], p2: [3, 8]}')
    out = {}
    for name, Ts in value.items():
        if name not in game.names:
            raise SpecError(f'horizons.{name}', 'names no player',
                            choice_hint(str(name), game.names,
                                        f'the game has {", ".join(game.names)}'))
        parsed = []
        for k, T in enumerate(_list(f'horizons.{name}', Ts)):
            try:
                parsed.append(parse_horizon(T, f'horizons.{name}[{k}]'))
            except GameError as err:
                raise SpecError(err.field, err.fact, err.hint) from None
        if len(set(parsed)) != len(parsed):
            raise SpecError(f'horizons.{name}',
                            f'repeats a horizon ({", ".join(map(horizon_text, parsed))})',
                            'give each horizon once')
        out[name] = tuple(parsed)
    # players not listed keep the game file's horizon (one value), in game order
    return {n: out.get(n, (game.players[i].horizon,)) for i, n in enumerate(game.names)}


def _noise(key, value, game):
    if value is None:
        return None
    from ..core.noise import parse_noise
    try:
        parse_noise(value, game.n, where=key)
    except InputError as err:
        raise SpecError(key, err.fact, err.hint or 'e.g. noise: [0.05] (one standard deviation '
                                                   'for every state)') from None
    if isinstance(value, str):
        value = [float(v) for v in value.split(',')]
        value = value[0] if len(value) == 1 else value
    return value


def _check_run_options(spec):
    """Build every kind of cell's run options as the launcher will (errors name the spec key)."""
    grid = cells(spec)
    for cell in grid[:1] + [c for c in grid if c.noise is not None][:1]:
        try:
            RunConfig.build(spec.game, spec.stages, **run_options(spec, cell, record=None))
        except RunConfigError as err:
            hint = (err.hint or '').replace(f'{err.field}=', f'{err.field}: ')
            raise SpecError(err.field, err.fact, hint or None) from None
        except GameError as err:
            raise SpecError('game', str(err), 'fix the game file') from None


def cells(spec):
    """
    Return every cell of the grid, in a fixed order (horizons outermost, the first player's first).

    Parameters
    ----------
    spec : Spec
        The experiment.

    Returns
    -------
    list of Cell
        The grid.

    """
    names = spec.players
    believers = [n for n in names if n in spec.beliefs]
    models = [tuple((n, f) for n, f in zip(believers, files) if f is not None)
              for files in itertools.product(*(spec.beliefs[n] for n in believers))]
    out = []
    for Ts in itertools.product(*(spec.horizons[n] for n in names)):
        for seed, noise, policy, fault, beliefs in itertools.product(
                spec.seeds, spec.noise, spec.on_timeout, spec.faults, models):
            out.append(Cell(tuple(zip(names, Ts)), seed, noise, policy, fault, beliefs))
    return out


def run_options(spec, cell, record):
    """
    Return the :class:`~lqgame_ros.launcher.RunConfig` options of one cell's run.

    Parameters
    ----------
    spec : Spec
        The experiment.
    cell : Cell
        The cell.
    record : str or None
        The recording directory.

    Returns
    -------
    dict
        Keyword options for ``RunConfig.build(spec.game, spec.stages, **options)``.

    """
    opts = dict(spec.run_options)
    opts.update(horizons={n: horizon_text(T) for n, T in cell.horizons}, record=record,
                on_timeout=cell.on_timeout, timeout=spec.run_timeout_s)
    if cell.noise is not None:  # as the command line gives it: comma-separated numbers
        opts['noise'] = ','.join(repr(v) for v in flat_noise(cell.noise))
    if cell.seed is not None:
        opts['seed'] = cell.seed
    if cell.beliefs:
        opts['beliefs'] = dict(cell.beliefs)
    return opts

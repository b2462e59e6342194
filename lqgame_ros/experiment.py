"""Experiments over the ROS runtime: a grid of recorded runs (``lqgame experiment SPEC.yaml``).

A spec (YAML, :func:`load_spec`) names a game, a number of stages, a list of
horizons per player and an output directory, and optionally seeds, noise
levels, ``on_timeout`` policies and faults (a player paused or killed at a
stage). Every combination is one *cell*; each cell is one recorded run
through :class:`lqgame_ros.launcher.Launch`, on its own leased domain, ``jobs``
cells at a time. The results (:func:`run_experiment`) go to
``<output>/results.json`` and ``<output>/results.csv``, one row per cell,
and for a two-player grid a heatmap ``<output>/heatmap.png``. A rerun skips
every cell whose row is in ``results.json`` and whose recording evaluates.

This module is ROS-free: the runs go through the launcher, which starts the
node processes. Users' documentation: ``docs/experiments.md``.

    >>> from lqgame_ros.experiment import load_spec, run_experiment   # doctest: +SKIP
    >>> res = run_experiment(load_spec('grid.yaml'), jobs=2)           # doctest: +SKIP
    >>> res.runs_per_minute, [row['costs'] for row in res.rows]        # doctest: +SKIP
"""

import csv
import dataclasses
import datetime
import itertools
import json
import math
import os
import queue as _queue_mod
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field

from .core.errors import GameError, InputError, did_you_mean
from .core.text import horizon_text, horizon_value
from .jsonutil import jsonable
from .machine import machine

__all__ = ['Spec', 'Cell', 'Fault', 'SpecError', 'ExperimentResult', 'PlayerPool', 'load_spec', 'parse_spec', 'cells',
           'run_cell', 'run_experiment', 'write_heatmap', 'SPEC_KEYS', 'FAULT_KEYS', 'DEFAULT_JOBS']

DEFAULT_JOBS = 2
FAULT_ACTIONS = {'kill': signal.SIGKILL, 'pause': signal.SIGSTOP}
RESULTS_JSON, RESULTS_CSV, HEATMAP_PNG = 'results.json', 'results.csv', 'heatmap.png'

# key -> (required, what it takes); the order is the documented one
SPEC_KEYS = {
    'game': (True, 'the game file (a path relative to the spec, or a shipped game name)'),
    'stages': (True, 'stages per run, a positive integer'),
    'horizons': (True, 'player -> list of horizons T^i (integers or inf); every combination is run'),
    'output': (True, 'the results directory (relative to the spec), created'),
    'seeds': (False, 'list of noise seeds (integers >= 0), default [null]: the plant\'s default'),
    'noise': (False, 'list of noise levels, each a standard deviation, one per state or a covariance; '
                     'default [null]: none'),
    'on_timeout': (False, 'list of policies for a missing control: abort, hold, zero (default [abort])'),
    'faults': (False, 'list of faults, each null (none) or {player, stage, action: kill|pause, seconds}'),
    'timeout_s': (False, 'seconds the plant waits for a control (default 10)'),
    'rate_hz': (False, 'stages per second, 0 for lockstep (default 0)'),
    'startup_timeout_s': (False, 'handshake deadline in seconds (default 60)'),
    'run_timeout_s': (False, 'bound on one run\'s wall time in seconds (default 300)'),
    'x0': (False, 'initial state (default: the game file\'s)'),
    'executor': (False, 'the nodes\' rclpy executor: events or single'),
    'authenticate': (False, 'sign every run\'s messages with a new key (true/false)'),
    'compose': (False, 'all nodes of a run in one process (true/false): faster, no process isolation'),
    'jobs': (False, f'runs at once, each on its own domain (default {DEFAULT_JOBS}; --jobs overrides)'),
    'reuse_players': (False, 'keep the players up between the runs of a worker (re-binding to the next run) '
                             'while their horizon stays the same (default false)'),
}
FAULT_KEYS = ('player', 'stage', 'action', 'seconds')
# spec keys passed to the launcher as they are (spec key -> RunConfig field)
RUN_OPTIONS = {'timeout_s': 'timeout_s', 'rate_hz': 'rate_hz', 'startup_timeout_s': 'startup_timeout_s',
               'x0': 'x0', 'executor': 'executor', 'authenticate': 'authenticate', 'compose': 'compose'}
RUN_TIMEOUT_S = 300.0


class SpecError(InputError):
    """An invalid experiment spec: ``<key>: <fact>; <fix>``."""


# --------------------------------------------------------------------------- the spec

@dataclass(frozen=True)
class Fault:
    """A fault injected into a run: ``player`` gets SIGKILL (``kill``) or SIGSTOP for ``seconds`` (``pause``)
    once the plant has reported ``stage``."""

    player: str
    stage: int
    action: str = 'kill'
    seconds: float = 1.0

    def label(self):
        what = self.action if self.action == 'kill' else f'pause{self.seconds:g}s'
        return f'{what}-{self.player}-at-{self.stage}'

    def as_dict(self):
        out = {'player': self.player, 'stage': self.stage, 'action': self.action}
        if self.action == 'pause':
            out['seconds'] = self.seconds
        return out


@dataclass(frozen=True)
class Cell:
    """One run of the grid: a horizon profile, a seed, a noise level, a policy and a fault (or none)."""

    horizons: tuple          # ((player, T), ...) in game order
    seed: object = None
    noise: object = None     # as given in the spec (a number, a list, a matrix), None: none
    on_timeout: str = 'abort'
    fault: Fault = None

    @property
    def horizon_map(self):
        return dict(self.horizons)

    def key(self):
        """A canonical text naming the cell (what a rerun matches rows by)."""
        return json.dumps(jsonable(self.describe()), sort_keys=True)

    def describe(self):
        """The cell's coordinates as JSON-ready values."""
        return {'horizons': {n: horizon_value(T) for n, T in self.horizons}, 'seed': self.seed,
                'noise': self.noise, 'on_timeout': self.on_timeout,
                'fault': None if self.fault is None else self.fault.as_dict()}

    def slug(self):
        """A directory name for the cell's recording: ``p1-3_p2-8_seed1_noise0.05_hold_kill-p2-at-10``."""
        parts = [f'{n}-{horizon_text(T)}' for n, T in self.horizons]
        if self.seed is not None:
            parts.append(f'seed{self.seed}')
        if self.noise is not None:
            parts.append('noise' + '-'.join(f'{v:g}' for v in _flat(self.noise)))
        if self.on_timeout != 'abort':
            parts.append(self.on_timeout)
        if self.fault is not None:
            parts.append(self.fault.label())
        return '_'.join(parts)


def _flat(value):
    if isinstance(value, (list, tuple)):
        return [v for item in value for v in _flat(item)]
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
    run_options: dict = field(default_factory=dict)   # RunConfig fields
    run_timeout_s: float = RUN_TIMEOUT_S
    jobs: int = DEFAULT_JOBS
    reuse_players: bool = False
    source: str = None

    @property
    def players(self):
        return tuple(self.horizons)

    def as_dict(self):
        """The spec as JSON-ready values (written into results.json)."""
        return jsonable({'game': self.game, 'stages': self.stages,
                         'horizons': {n: [horizon_value(T) for T in Ts] for n, Ts in self.horizons.items()},
                         'output': self.output, 'seeds': list(self.seeds), 'noise': list(self.noise),
                         'on_timeout': list(self.on_timeout),
                         'faults': [None if f is None else f.as_dict() for f in self.faults],
                         **self.run_options, 'run_timeout_s': self.run_timeout_s, 'jobs': self.jobs,
                         'reuse_players': self.reuse_players})


def load_spec(path):
    """Read and validate a spec file (YAML).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Spec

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
        raise SpecError(path, 'no such file', 'give the path of an experiment spec (YAML)') from None
    except OSError as err:
        raise SpecError(path, f'cannot read it ({err.strerror})', 'check its permissions') from None
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise SpecError(path, f'not valid YAML{where} ({getattr(err, "problem", None) or err})',
                        'fix the YAML syntax (see docs/experiments.md for an example)') from None
    return parse_spec(data, base=os.path.dirname(os.path.abspath(path)), source=os.path.abspath(path))


def _list(key, value):
    """A spec value that may be a list or one item: always a list (``None`` -> ``[None]``)."""
    if isinstance(value, (list, tuple)):
        if not value:
            raise SpecError(key, 'is an empty list', f'give at least one value, or leave {key} out')
        return list(value)
    return [value]


def parse_spec(data, base='.', source=None):
    """Validate a spec given as a mapping (the YAML file's content).

    Parameters
    ----------
    data : mapping
    base : str
        Relative ``game`` and ``output`` paths are taken from here.
    source : str, optional
        Where the spec came from (kept in :attr:`Spec.source`).

    Returns
    -------
    Spec

    Raises
    ------
    SpecError
        The first invalid key: unknown keys (with the nearest known one),
        missing required keys, bad values; each with a fix.
    """
    if not isinstance(data, dict):
        raise SpecError('spec', f'must be a mapping of keys to values, got {type(data).__name__}',
                        'write it as `game: ...`, `stages: ...`, `horizons: {p1: [..]}`, `output: ...`')
    known = list(SPEC_KEYS)
    for key in data:
        if key not in SPEC_KEYS:
            near = did_you_mean(key, known)
            raise SpecError(str(key), 'is no spec key',
                            f'did you mean {near!r}?' if near else f'the keys are {", ".join(known)}')
    for key, (required, what) in SPEC_KEYS.items():
        if required and data.get(key) is None:
            raise SpecError(key, 'is required', f'give {what}')

    game_path, game = _game(data['game'], base)
    stages = data['stages']
    if isinstance(stages, bool) or not isinstance(stages, int) or stages < 1:
        raise SpecError('stages', f'must be a positive integer, got {stages!r}', 'e.g. stages: 60')
    horizons = _horizons(data['horizons'], game)
    output = data['output']
    if not isinstance(output, (str, os.PathLike)) or not os.fspath(output):
        raise SpecError('output', f'must be a directory path, got {output!r}', 'e.g. output: runs/grid')
    output = os.path.abspath(os.path.join(base, os.fspath(output)))
    if os.path.exists(output) and not os.path.isdir(output):
        raise SpecError('output', f'{output} is a file, not a directory', 'choose a directory')

    seeds = _list('seeds', data.get('seeds'))
    for k, s in enumerate(seeds):
        if s is not None and (isinstance(s, bool) or not isinstance(s, int) or s < 0):
            raise SpecError(f'seeds[{k}]', f'must be an integer >= 0, got {s!r}', 'e.g. seeds: [1, 2, 3]')
    noise = [_noise(f'noise[{k}]', v, game) for k, v in enumerate(_list('noise', data.get('noise')))]
    from .protocol.wire import ON_TIMEOUT
    policies = _list('on_timeout', data.get('on_timeout', 'abort'))
    for k, p in enumerate(policies):
        if p not in ON_TIMEOUT:
            near = did_you_mean(p, ON_TIMEOUT)
            listing = f'choose from {", ".join(ON_TIMEOUT)}'
            raise SpecError(f'on_timeout[{k}]', f'must be one of {", ".join(ON_TIMEOUT)}, got {p!r}',
                            f'did you mean {near!r}? ({listing})' if near else listing)
    faults = [_fault(f'faults[{k}]', f, game, stages) for k, f in enumerate(_list('faults', data.get('faults')))]

    run_options = {}
    for key, name in RUN_OPTIONS.items():
        if data.get(key) is not None:
            run_options[name] = data[key]
    if 'compose' in run_options:
        _require_option('compose')
    run_timeout = data.get('run_timeout_s', RUN_TIMEOUT_S)
    if isinstance(run_timeout, bool) or not isinstance(run_timeout, (int, float)) or not 0 < run_timeout < math.inf:
        raise SpecError('run_timeout_s', f'must be a positive number of seconds, got {run_timeout!r}',
                        'e.g. run_timeout_s: 300')
    jobs = data.get('jobs', DEFAULT_JOBS)
    _check_jobs('jobs', jobs)
    reuse = data.get('reuse_players', False)
    if not isinstance(reuse, bool):
        raise SpecError('reuse_players', f'must be true or false, got {reuse!r}', 'e.g. reuse_players: false')
    spec = Spec(game=game_path, stages=stages, horizons=horizons, output=output, seeds=tuple(seeds),
                noise=tuple(noise), on_timeout=tuple(policies), faults=tuple(faults), run_options=run_options,
                run_timeout_s=float(run_timeout), jobs=jobs, reuse_players=reuse, source=source)
    _check_run_options(spec)
    return spec


def _check_jobs(key, jobs):
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise SpecError(key, f'must be a positive integer, got {jobs!r}',
                        f'e.g. {key} 2 (runs at once; {os.cpu_count()} cores here)' if key.startswith('--')
                        else f'e.g. jobs: 2 (runs at once; {os.cpu_count()} cores here)')


def _game(value, base):
    from .gamefile import load_game
    from .resources import config_path, shipped_games
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise SpecError('game', f'must be the path of a game file, got {value!r}',
                        'e.g. game: config/paper_example.yaml')
    text = os.fspath(value)
    candidates = [os.path.join(base, text), os.path.abspath(text)]
    path = next((p for p in candidates if os.path.isfile(p)), None)
    if path is None and os.sep not in text:
        path = config_path(text if text.endswith('.yaml') else text + '.yaml')
    if path is None:
        near = did_you_mean(text, shipped_games())
        raise SpecError('game', f'{text}: no such file (next to the spec or in {os.getcwd()})',
                        f'did you mean {near!r}?' if near else
                        'give a path relative to the spec, or a shipped game name (' + ', '.join(shipped_games())
                        + ')')
    path = os.path.abspath(os.fspath(path))
    try:
        game = load_game(path)
    except GameError as err:
        raise SpecError('game', f'{text}: {err}', 'fix the game file (lqgame solve checks it)') from None
    return path, game


def _horizons(value, game):
    from .core.game import parse_horizon
    if not isinstance(value, dict) or not value:
        raise SpecError('horizons', f'must map players to lists of horizons, got {value!r}',
                        'e.g. horizons: {p1: [3, 8], p2: [3, 8]}')
    out = {}
    for name, Ts in value.items():
        if name not in game.names:
            near = did_you_mean(name, game.names)
            listing = f'the game has {", ".join(game.names)}'
            raise SpecError(f'horizons.{name}', 'names no player',
                            f'did you mean {near!r}? ({listing})' if near else listing)
        parsed = []
        for k, T in enumerate(_list(f'horizons.{name}', Ts)):
            try:
                parsed.append(parse_horizon(T, f'horizons.{name}[{k}]'))
            except GameError as err:
                raise SpecError(err.field, err.fact, err.hint) from None
        if len(set(parsed)) != len(parsed):
            raise SpecError(f'horizons.{name}', f'repeats a horizon ({", ".join(map(horizon_text, parsed))})',
                            'give each horizon once')
        out[name] = tuple(parsed)
    # players not listed keep the game file's horizon (one value), in game order
    return {n: out.get(n, (game.players[i].horizon,)) for i, n in enumerate(game.names)}


def _noise(key, value, game):
    if value is None:
        return None
    from .core.noise import parse_noise
    try:
        parse_noise(value, game.n, where=key)
    except InputError as err:
        raise SpecError(key, err.fact, err.hint or 'e.g. noise: [0.05] (one standard deviation for every '
                                                   'state)') from None
    if isinstance(value, str):
        value = [float(v) for v in value.split(',')]
        value = value[0] if len(value) == 1 else value
    return value


def _fault(key, value, game, stages):
    if value is None or value in ('none', 'null'):
        return None
    if not isinstance(value, dict):
        raise SpecError(key, f'must be null or a mapping {{player, stage, action}}, got {value!r}',
                        'e.g. faults: [null, {player: p2, stage: 10, action: kill}]')
    for k in value:
        if k not in FAULT_KEYS:
            near = did_you_mean(k, FAULT_KEYS)
            raise SpecError(f'{key}.{k}', 'is no fault key',
                            f'did you mean {near!r}?' if near else f'the keys are {", ".join(FAULT_KEYS)}')
    player = value.get('player')
    if player not in game.names:
        near = did_you_mean(player, game.names)
        listing = f'the game has {", ".join(game.names)}'
        raise SpecError(f'{key}.player', f'must name a player, got {player!r}',
                        f'did you mean {near!r}? ({listing})' if near else listing)
    stage = value.get('stage')
    if isinstance(stage, bool) or not isinstance(stage, int) or not 1 <= stage <= stages:
        raise SpecError(f'{key}.stage', f'must be an integer in 1..{stages} (the stages), got {stage!r}',
                        f'e.g. stage: {max(1, stages // 2)}')
    action = value.get('action', 'kill')
    if action not in FAULT_ACTIONS:
        near = did_you_mean(action, FAULT_ACTIONS)
        listing = 'kill (SIGKILL) or pause (SIGSTOP for `seconds`, then SIGCONT)'
        raise SpecError(f'{key}.action', f'must be kill or pause, got {action!r}',
                        f'did you mean {near!r}? ({listing})' if near else listing)
    seconds = value.get('seconds', 1.0)
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 < seconds < math.inf:
        raise SpecError(f'{key}.seconds', f'must be a positive number of seconds, got {seconds!r}',
                        'how long a paused player stays stopped, e.g. seconds: 2')
    if 'seconds' in value and action != 'pause':
        raise SpecError(f'{key}.seconds', 'is only for action: pause', 'leave it out for a kill')
    return Fault(player, stage, action, float(seconds))


def _require_option(name):
    from .launcher import RunConfig
    if name not in {f.name for f in dataclasses.fields(RunConfig)}:
        raise SpecError(name, 'this launcher has no such run option', f'leave {name} out of the spec')


def _check_run_options(spec):
    """Every cell's run options, built once as the launcher will build them (an error names the spec key)."""
    from .core.errors import RunConfigError
    from .launcher import RunConfig
    spec_key = {v: k for k, v in RUN_OPTIONS.items()}
    for cell in cells(spec)[:1] + [c for c in cells(spec) if c.noise is not None][:1]:
        try:
            RunConfig.build(spec.game, spec.stages, **_run_options(spec, cell, record=None))
        except RunConfigError as err:
            field_ = spec_key.get(err.field, err.field)
            hint = (err.hint or '').replace(f'{err.field}=', f'{field_}: ')
            raise SpecError(field_, err.fact, hint or None) from None
        except GameError as err:
            raise SpecError('game', str(err), 'fix the game file') from None


def cells(spec):
    """Every cell of the grid, in a fixed order (horizons outermost, the first player's slowest).

    Returns
    -------
    list of Cell
    """
    names = spec.players
    out = []
    for Ts in itertools.product(*(spec.horizons[n] for n in names)):
        for seed, noise, policy, fault in itertools.product(spec.seeds, spec.noise, spec.on_timeout, spec.faults):
            out.append(Cell(tuple(zip(names, Ts)), seed, noise, policy, fault))
    return out


# --------------------------------------------------------------------------- one run

def _run_options(spec, cell, record):
    opts = dict(spec.run_options)
    opts.update(horizons={n: horizon_text(T) for n, T in cell.horizons}, record=record,
                on_timeout=cell.on_timeout, timeout=spec.run_timeout_s)
    if cell.noise is not None:  # as the command line gives it: comma-separated numbers (row-major)
        opts['noise'] = ','.join(repr(v) for v in _flat(cell.noise))
    if cell.seed is not None:
        opts['seed'] = cell.seed
    return opts


class _Active:
    """The launches in progress (so that an interrupt stops every one)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.launches = set()
        self.stopping = False

    def add(self, launch):
        with self._lock:
            if self.stopping:
                return False
            self.launches.add(launch)
            return True

    def discard(self, launch):
        with self._lock:
            self.launches.discard(launch)

    def stop_all(self):
        with self._lock:
            self.stopping = True
            launches = list(self.launches)
        for launch in launches:
            launch.stop()


def _inject(launch, fault, stop_event, pool=None):
    """Wait for the fault's stage, then signal the player; returns the stage reached at injection (or None).

    ``pool``: player name -> Popen of players started outside the launcher."""
    from .protocol import wire
    deadline = time.monotonic() + launch.config.startup_timeout_s + launch.config.timeout_s * fault.stage + 60.0
    reached = 0
    while reached < fault.stage and not stop_event.is_set() and time.monotonic() < deadline:
        reached = launch.wait_for_stage(fault.stage, timeout=1.0)
        if launch.procs[wire.PLANT_NODE].poll() is not None:
            break
    if reached < fault.stage or launch.plant_done:
        return None  # the plant ended first (or the run is over: progress comes every 0.2 s)
    proc = (pool or {}).get(fault.player) or launch.procs.get(wire.player_node(fault.player))
    if proc is None or proc.poll() is not None:
        return None
    pid = proc.pid
    os.kill(pid, FAULT_ACTIONS[fault.action])
    if fault.action == 'pause':
        stop_event.wait(fault.seconds)
        if proc.poll() is None:
            os.kill(pid, signal.SIGCONT)
    return reached


def run_cell(spec, cell, record, active=None, players=None, domain_id=None):
    """Run one cell through the launcher (recorded to ``record``) and return its row.

    Parameters
    ----------
    spec : Spec
    cell : Cell
    record : str
        The recording directory (must not exist).
    active : object, optional
        Internal: the registry of launches an interrupt stops.
    players : mapping, optional
        Player name -> ``Popen`` of players started outside the launcher on
        ``domain_id`` (a worker's pool, see :class:`PlayerPool`); the
        launcher then starts none.
    domain_id : int, optional
        The run's domain (default: a free one).

    Returns
    -------
    dict
        The row (see docs/experiments.md, "Outputs").
    """
    from .core import nash_gap
    from .core.errors import SolverError
    from .launcher import Launch, RunConfig

    t0 = time.monotonic()
    opts = _run_options(spec, cell, record)
    if players:
        opts.update(external_players=tuple(players), domain_id=domain_id)
    cfg = RunConfig.build(spec.game, spec.stages, **opts)
    launch = Launch(config=cfg)
    row = {'cell': cell.slug(), **cell.describe()}
    injected, errors = None, []
    stop_event = threading.Event()
    if active is not None and not active.add(launch):
        raise KeyboardInterrupt
    try:
        launch.start()
        if cell.fault is not None:
            injected = _inject(launch, cell.fault, stop_event, players)
            if injected is None:
                errors.append(f'fault not injected: the run was not at stage {cell.fault.stage} while it ran (the '
                              'launcher reports the stage every 0.2 s; pace the run with rate_hz, e.g. rate_hz: 20)')
        res = launch.wait()
    except SolverError as err:
        res = None
        errors.append(f'{err}')
    finally:
        stop_event.set()
        launch.stop()
        if active is not None:
            active.discard(launch)
    wall = time.monotonic() - t0
    game = cfg.game
    gap, epsilon = {}, None
    try:
        ng = nash_gap(game)
        gap = {pg.name: pg.gap for pg in ng.players}
        epsilon = ng.epsilon
    except (SolverError, InputError) as err:
        errors.append(f'no gap: {err}')
    if res is None:
        res_fields = dict(outcome='failed', ok=False, stages=0, faults=[], costs={}, analytic_costs={},
                          expected_costs={}, returncode=1, run_id=launch.run_id, domain_id=launch.domain_id,
                          errors=errors)
    else:
        ev = res.evaluation or {}
        expected = {n: p.get('expected_cost') for n, p in (ev.get('players') or {}).items()
                    if p.get('expected_cost') is not None}
        res_fields = dict(outcome=res.outcome, ok=res.ok, stages=res.stages, faults=res.faults, costs=res.costs,
                          analytic_costs=res.analytic_costs, expected_costs=expected, returncode=res.returncode,
                          run_id=res.run_id, domain_id=res.domain_id, errors=errors + list(res.errors))
    row.update(res_fields)
    row.update(gap=gap, epsilon=epsilon, fault_injected_at=injected, wall_s=wall,
               record=record if os.path.isdir(record) else None, logs=None if res is None else res.logs)
    return jsonable(row)


class PlayerPool:
    """One worker's domain and the players kept up on it between runs (``exit_on_done:=false``).

    A player stays up while the next run wants it at the same horizon (a
    player's horizon is fixed when it starts); it re-binds to the next run
    when the plant announces it. The worker holds the domain's lease
    between its runs and hands it to the launcher for each run.

    Parameters
    ----------
    spec : Spec
    log_dir : str
        The players' logs go here.
    """

    def __init__(self, spec, log_dir):
        from .launcher import allocate_domain
        self.spec = spec
        self.log_dir = log_dir
        os.makedirs(log_dir, exist_ok=True)
        self.lease = allocate_domain()
        self.players = {}     # name -> (T, Popen)
        self.reused = 0
        self.started = 0
        self.kept = []
        self._logs = []

    @property
    def domain_id(self):
        return self.lease.domain_id

    def horizons(self):
        """Player name -> horizon of the players up now."""
        return {n: T for n, (T, p) in self.players.items() if p.poll() is None}

    def _env(self):
        from .launcher import child_env, use_fastdds_profile
        env = child_env(self.domain_id, False, self.log_dir)
        env['LQGAME_PARENT_PID'] = str(os.getpid())
        use_fastdds_profile(env, self.log_dir, False)
        if self.spec.run_options.get('executor'):
            env['LQGAME_EXECUTOR'] = self.spec.run_options['executor']
        return env

    def _spawn(self, name, T):
        import subprocess
        import sys
        from .protocol import wire
        log = open(os.path.join(self.log_dir, f'{wire.player_node(name)}.log'), 'ab')
        self._logs.append(log)
        args = [sys.executable, '-m', 'lqgame_ros.runtime.player', '--ros-args', '-r',
                f'__node:={wire.player_node(name)}', '-p', f'player:={name}', '-p', f'horizon:={horizon_text(T)}',
                '-p', f'game_file:={self.spec.game}', '-p', 'exit_on_done:=false']
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                env=self._env(), start_new_session=True)
        self.players[name] = (T, proc)
        self.started += 1
        return proc

    def ready(self, cell):
        """The players of ``cell``, each up at its horizon (started or kept): name -> Popen."""
        out, self.kept = {}, []
        for name, T in cell.horizons:
            have = self.players.get(name)
            if have is not None and have[0] == T and have[1].poll() is None:
                out[name] = have[1]
                self.kept.append(name)
                self.reused += 1
                continue
            if have is not None:
                _stop([have[1]])
            out[name] = self._spawn(name, T)
        return out

    def retire(self, names):
        """Stop these players (after a fault or a failed run: the next run starts them afresh)."""
        procs = [self.players.pop(n)[1] for n in names if n in self.players]
        _stop(procs)

    def run(self, cell, record, active):
        """Run ``cell`` with this pool's players on its domain; the row (see :func:`run_cell`)."""
        from .launcher import allocate_domain
        players = self.ready(cell)
        kept = list(self.kept)
        domain = self.domain_id
        self.lease.release()  # the launcher leases it for the run, and this pool takes it back after
        try:
            row = run_cell(self.spec, cell, record, active, players=players, domain_id=domain)
        finally:
            self.lease = _retake(domain)
            if self.lease is None:  # another run took the domain in between: move on
                self.retire(list(self.players))
                self.lease = allocate_domain()
        if cell.fault is not None:
            self.retire([cell.fault.player])
        if not row.get('ok') and cell.fault is None:
            self.retire(list(self.players))
        row['players_kept'] = kept
        return row

    def close(self):
        self.retire(list(self.players))
        for log in self._logs:
            log.close()
        self._logs = []
        if self.lease is not None:
            self.lease.release()
            self.lease = None


def _retake(domain_id):
    from .launcher.domain import DomainLease
    return DomainLease.try_acquire(domain_id)


def _stop(procs, grace=5.0):
    """SIGTERM each process group, then SIGKILL what is left after ``grace``; wait for all."""
    import subprocess
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass
    end = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait()


class _Queue:
    """The cells left to run; a worker takes the one that keeps most of its players (then grid order)."""

    def __init__(self, todo):
        self._lock = threading.Lock()
        self.todo = list(todo)
        self.closed = False

    def take(self, horizons):
        with self._lock:
            if self.closed or not self.todo:
                return None
            best = max(range(len(self.todo)),
                       key=lambda k: (sum(horizons.get(n) == T for n, T in self.todo[k].horizons), -k))
            return self.todo.pop(best)

    def close(self):
        with self._lock:
            self.closed = True


# --------------------------------------------------------------------------- the grid

@dataclass(frozen=True)
class ExperimentResult:
    """What :func:`run_experiment` did: every row (finished before and now), in grid order."""

    rows: list
    ran: int                 # cells run by this call
    skipped: int             # cells finished before (skipped)
    seconds: float           # wall time of the runs made by this call
    runs_per_minute: float   # ``ran`` per minute of ``seconds`` (None if nothing ran)
    jobs: int
    output: str
    heatmap: str = None      # the PNG written (two-player grids with more than one cell)

    @property
    def ok(self):
        """Every cell without a fault completed cleanly, and every fault was injected."""
        return all(r.get('ok') if r.get('fault') is None else r.get('fault_injected_at') is not None
                   for r in self.rows)

    def payload(self):
        """The ``lqgame experiment --json`` object."""
        keep = ('cell', 'horizons', 'seed', 'noise', 'on_timeout', 'fault', 'outcome', 'ok', 'stages', 'costs',
                'analytic_costs', 'gap', 'epsilon', 'expected_costs', 'faults', 'fault_injected_at', 'wall_s',
                'record', 'players_kept', 'errors')
        return jsonable({'runs': [{k: r.get(k) for k in keep} for r in self.rows], 'ran': self.ran,
                         'skipped': self.skipped, 'jobs': self.jobs, 'seconds': self.seconds,
                         'runs_per_minute': self.runs_per_minute, 'output': self.output,
                         'heatmap': self.heatmap})


def _finished_rows(output):
    """Rows of an earlier ``results.json`` whose recording evaluates: cell key -> row."""
    from .bag import BagError
    from .protocol.evaluate import evaluate
    path = os.path.join(output, RESULTS_JSON)
    try:
        with open(path, encoding='utf-8') as fh:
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
            key = json.dumps({k: row.get(k) for k in ('horizons', 'seed', 'noise', 'on_timeout', 'fault')},
                             sort_keys=True)
            out[key] = row
    return out


def _write_results(spec, rows, result_info):
    names = spec.players
    payload = jsonable({'spec': spec.as_dict(), 'runs': rows, **result_info})
    tmp = os.path.join(spec.output, RESULTS_JSON + '.tmp')
    with open(tmp, 'w', encoding='utf-8') as fh:
        json.dump(payload, fh, indent=2)
        fh.write('\n')
    os.replace(tmp, os.path.join(spec.output, RESULTS_JSON))
    header = (['cell'] + [f'T_{n}' for n in names] + ['seed', 'noise', 'on_timeout', 'fault', 'outcome', 'ok',
                                                      'stages', 'faults']
              + [f'cost_{n}' for n in names] + [f'analytic_cost_{n}' for n in names] + [f'gap_{n}' for n in names]
              + ['epsilon'] + [f'expected_cost_{n}' for n in names] + ['wall_s', 'record'])
    tmp = os.path.join(spec.output, RESULTS_CSV + '.tmp')
    with open(tmp, 'w', encoding='utf-8', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            fault = r.get('fault')
            w.writerow([r['cell']] + [r['horizons'].get(n) for n in names]
                       + [r.get('seed'), '' if r.get('noise') is None else json.dumps(r['noise']), r['on_timeout'],
                          '' if fault is None else Fault(**fault).label(), r.get('outcome'), r.get('ok'),
                          r.get('stages'), len(r.get('faults') or [])]
                       + [(r.get(col) or {}).get(n) for col in ('costs', 'analytic_costs', 'gap') for n in names]
                       + [r.get('epsilon')] + [(r.get('expected_costs') or {}).get(n) for n in names]
                       + [r.get('wall_s'), r.get('record')])
    os.replace(tmp, os.path.join(spec.output, RESULTS_CSV))


def run_experiment(spec, jobs=None, progress=None, rerun=False):
    """Run every cell of ``spec`` not finished before, ``jobs`` at a time, and write the results.

    Parameters
    ----------
    spec : Spec
    jobs : int, optional
        Runs at once (default: the spec's ``jobs``), each on its own leased domain.
    progress : callable, optional
        ``progress(done, total)`` after each cell (the CLI's bar).
    rerun : bool
        Run every cell again (the earlier recordings are replaced).

    Returns
    -------
    ExperimentResult

    Raises
    ------
    KeyboardInterrupt
        After stopping every run in progress; the rows finished so far are written.
    """
    jobs = spec.jobs if jobs is None else jobs
    _check_jobs('jobs', jobs)
    os.makedirs(os.path.join(spec.output, 'runs'), exist_ok=True)
    grid = cells(spec)
    done = {} if rerun else _finished_rows(spec.output)
    rows = {c: done[c.key()] for c in grid if c.key() in done}
    todo = [c for c in grid if c not in rows]
    skipped = len(rows)
    total = len(grid)
    if progress is not None:
        progress(skipped, total)
    info = {'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
            'machine': machine(), 'jobs': jobs}

    def ordered():
        return [rows[c] for c in grid if c in rows]

    active = _Active()
    queue = _Queue(todo)
    finished = _queue_mod.Queue()
    reuse = spec.reuse_players and not spec.run_options.get('compose') and not spec.run_options.get('authenticate')
    log_root = os.path.join(spec.output, 'logs')

    def worker(k):
        pool = None
        try:
            if reuse:
                pool = PlayerPool(spec, os.path.join(log_root, f'worker{k}'))
            while True:
                cell = queue.take(pool.horizons() if pool is not None else {})
                if cell is None:
                    return
                record = os.path.join(spec.output, 'runs', cell.slug())
                if os.path.isdir(record):  # an unfinished earlier attempt at this cell
                    shutil.rmtree(record)
                if pool is not None:
                    row = pool.run(cell, record, active)
                else:
                    row = run_cell(spec, cell, record, active)
                finished.put((cell, row, None))
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            queue.close()
            finished.put((None, None, err))
        finally:
            if pool is not None:
                pool.close()
            finished.put((None, None, 'exit'))

    t0 = time.monotonic()
    ran = 0
    threads = [threading.Thread(target=worker, args=(k,), name=f'lqgame-experiment-{k}', daemon=True)
               for k in range(min(jobs, max(1, len(todo))))]
    for th in threads:
        th.start()
    alive = len(threads)
    failure = None
    try:
        while alive:
            cell, row, err = finished.get()
            if err == 'exit':
                alive -= 1
                continue
            if err is not None:
                failure = failure or err
                continue
            rows[cell] = row
            ran += 1
            elapsed = time.monotonic() - t0
            info.update(ran=ran, seconds=elapsed, runs_per_minute=60.0 * ran / elapsed if elapsed > 0 else None)
            _write_results(spec, ordered(), info)
            if progress is not None:
                progress(len(rows), total)
    except BaseException:
        queue.close()
        active.stop_all()
        for th in threads:
            th.join(timeout=30)
        _write_results(spec, ordered(), info)
        raise
    for th in threads:
        th.join()
    if failure is not None:
        raise failure
    seconds = time.monotonic() - t0
    rpm = 60.0 * ran / seconds if ran and seconds > 0 else None
    info.update(ran=ran, skipped=skipped, seconds=seconds if ran else 0.0, runs_per_minute=rpm)
    final = ordered()
    heatmap = write_heatmap(spec, final)
    info['heatmap'] = heatmap
    _write_results(spec, final, info)
    return ExperimentResult(rows=final, ran=ran, skipped=skipped, seconds=seconds if ran else 0.0,
                            runs_per_minute=rpm, jobs=jobs, output=spec.output, heatmap=heatmap)


# --------------------------------------------------------------------------- the heatmap

def heatmap_grid(spec, rows):
    """The (T^1, T^2) grids of a two-player experiment: mean recorded cost per player and mean epsilon.

    Only rows without a fault that completed cleanly count; a cell with none is NaN.

    Returns
    -------
    (T1, T2, costs, epsilon) or None
        ``costs`` has shape (2, len(T1), len(T2)); ``None`` unless the grid
        has two players and more than one horizon profile.
    """
    import numpy as np
    names = spec.players
    if len(names) != 2:
        return None
    T1, T2 = spec.horizons[names[0]], spec.horizons[names[1]]
    if len(T1) * len(T2) < 2:
        return None
    sums = np.zeros((3, len(T1), len(T2)))
    counts = np.zeros((len(T1), len(T2)))
    for r in rows:
        if r.get('fault') is not None or not r.get('ok'):
            continue
        a = T1.index(_horizon(r['horizons'][names[0]]))
        b = T2.index(_horizon(r['horizons'][names[1]]))
        sums[0, a, b] += r['costs'][names[0]]
        sums[1, a, b] += r['costs'][names[1]]
        sums[2, a, b] += r['epsilon'] if r.get('epsilon') is not None else np.nan
        counts[a, b] += 1
    with np.errstate(invalid='ignore', divide='ignore'):
        mean = sums / counts
    return T1, T2, mean[:2], mean[2]


def _horizon(value):
    return math.inf if value in ('inf', math.inf) else int(value)


def write_heatmap(spec, rows, path=None):
    """Heatmaps of each player's recorded cost and of epsilon over (T^1, T^2); the PNG's path or ``None``.

    Parameters
    ----------
    spec : Spec
    rows : list of dict
    path : str, optional
        Default ``<output>/heatmap.png``.
    """
    grid = heatmap_grid(spec, rows)
    if grid is None:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    from .gamefile import load_game
    T1, T2, costs, eps = grid
    names = spec.players
    game = load_game(spec.game)
    panels = [(costs[0], f'{names[0]}: recorded J^{names[0]} over {spec.stages} stages'),
              (costs[1], f'{names[1]}: recorded J^{names[1]} over {spec.stages} stages'),
              (eps, 'epsilon-Nash gap (max_i J~^i - BR^i)')]
    fig, axes = plt.subplots(1, 3, figsize=(4.2 * 3, 3.6), constrained_layout=True)
    from matplotlib.colors import LogNorm
    for ax, (values, title) in zip(axes, panels):
        finite = values[np.isfinite(values)]
        log = finite.size > 0 and finite.min() > 0 and finite.max() > 10 * finite.min()
        im = ax.imshow(values, origin='lower', aspect='auto', cmap='viridis',
                       norm=LogNorm(finite.min(), finite.max()) if log else None)
        ax.set_xticks(range(len(T2)), [horizon_text(T) for T in T2])
        ax.set_yticks(range(len(T1)), [horizon_text(T) for T in T1])
        ax.set_xlabel(f'T^{names[1]} (horizon of {names[1]})')
        ax.set_ylabel(f'T^{names[0]} (horizon of {names[0]})')
        ax.set_title(title + (' (log scale)' if log else ''), fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.85)
        if len(T1) * len(T2) <= 64:
            for a in range(len(T1)):
                for b in range(len(T2)):
                    v = values[a, b]
                    if np.isfinite(v):
                        ax.text(b, a, f'{v:.3g}', ha='center', va='center', fontsize=6, color='white')
    fig.suptitle(f'{game.name}: {len(rows)} recorded runs through the ROS runtime', fontsize=10)
    path = path or os.path.join(spec.output, HEATMAP_PNG)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

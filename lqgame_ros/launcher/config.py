"""Every option of a run, declared once: :class:`RunConfig`.

Each option is a field of :class:`RunConfig` whose metadata (:func:`option`)
says everything about it in one place: its default, its ``lqgame run``
option and help, its check, and which node gets it as which ROS parameter.
The command line (:meth:`RunConfig.add_arguments`, :meth:`RunConfig.from_args`),
the Python API (``run(game, stages, **options)``, ``Launch(...)``) and the
node parameters (:meth:`RunConfig.plant_params` and friends) all come from
these declarations, so adding an option is one new field.

    >>> from lqgame_ros.launcher import RunConfig
    >>> cfg = RunConfig('config/paper_example.yaml', 60, horizons={'p2': 8})   # doctest: +SKIP
    >>> cfg.plant_params(result_file='/tmp/r.json', run_id='r1')['timeout_s']  # doctest: +SKIP
    '10.0'

Errors are :class:`~lqgame_ros.launcher.errors.RunConfigError` (``<field>:
<fact>; <fix>``), named by the ``lqgame run`` option when the config was
built from the command line.
"""

import dataclasses
import functools
import math
import os
from dataclasses import InitVar, dataclass, field
from pathlib import Path

from ..core.errors import GameError, InputError, did_you_mean
from .errors import RunConfigError
from ..protocol.wire import ON_TIMEOUT

__all__ = ['RunConfig', 'option', 'ros_param_text', 'EXECUTORS', 'PROGRESS_PERIOD_S']

EXECUTORS = ('single', 'events')
SPAWNS = ('fork', 'plain')
PROGRESS_PERIOD_S = 0.2   # the plant's progress lines on stderr, for the launcher


def option(default=dataclasses.MISSING, *, help, flag=None, short=None, metavar=None, example=None, hint=None,
           kind=None, choices=None, check=None, nodes=(), param=None, cli=True):
    """A :class:`RunConfig` field with everything the CLI, the validator and the nodes need.

    Parameters
    ----------
    default : object
        The default (none: a required option).
    help : str
        One line for ``lqgame run --help`` and the docs.
    flag, short : str, optional
        The ``lqgame run`` option (default ``--<name>`` with dashes) and a short form.
    metavar, example : str, optional
        The value's name in the help; a value that works, for hints (``60``).
    hint : str, optional
        What the value means, said before the example in a hint
        (``seconds to wait for each control``).
    kind : {'int', 'float', 'str', 'switch', 'invert', 'list', 'positional'}, optional
        How the command line takes it (default from the default's type):
        ``switch`` a store-true flag, ``invert`` a store-true flag that sets
        the field to False, ``list`` a repeatable option.
    choices : tuple, optional
        The allowed values (checked, offered on the command line).
    check : callable, optional
        ``check(cfg, value)``: the value to keep; raises ``cfg.error(...)`` if bad.
    nodes : tuple of str, optional
        The nodes that get the option as a ROS parameter: ``'plant'``,
        ``'player'``, ``'recorder'``.
    param : str, optional
        The parameter's name (default: the field's name).
    cli : bool, optional
        False: a Python-only option (no ``lqgame run`` option).
    """
    meta = dict(help=help, flag=flag, short=short, metavar=metavar, example=example, hint=hint, kind=kind,
                choices=choices,
                check=check, nodes=tuple(nodes), param=param, cli=cli)
    return field(default=default, metadata=meta)


def ros_param_text(value):
    """A value as ``-p name:=<text>`` needs it (ROS reads the text as YAML).

    ``True`` -> ``'true'``, floats always with a point or exponent (``10.0``:
    a double parameter, never an integer), lists as ``[a,b]``; strings as
    they are.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return '.inf' if value > 0 else '-.inf'
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_param_text(v) for v in value) + ']'
    return str(value)


# --------------------------------------------------------------------------- checks

def _number(cfg, name, value, what):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise cfg.error(name, f'must be {what}, got {value!r}')
    return float(value)


def _positive_int(cfg, name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise cfg.error(name, f'must be a positive integer, got {value!r}')
    return value


def _seconds(cfg, name, value):
    v = _number(cfg, name, value, 'a positive number of seconds')
    if not 0 < v < math.inf:
        raise cfg.error(name, f'must be a positive number of seconds, got {value!r}')
    return v


def _optional_seconds(cfg, name, value):
    return None if value is None else _seconds(cfg, name, value)


def _rate(cfg, name, value):
    v = _number(cfg, name, value, 'a number >= 0')
    if not 0 <= v < math.inf:
        raise cfg.error(name, f'must be >= 0, got {value!r}')
    return v


def _choice(cfg, name, value):
    choices = cfg.meta(name)['choices']
    if value is None and cfg.default(name) is None:
        return None
    if value not in choices:
        near = did_you_mean(value, choices)
        listing = f"choose from {', '.join(choices)}"
        raise cfg.error(name, f'must be one of {", ".join(choices)}, got {value!r}',
                        f'did you mean {near!r}? ({listing})' if near else listing)
    return value


def _flag(cfg, name, value):
    if not isinstance(value, bool):
        raise cfg.error(name, f'must be True or False, got {value!r}')
    return value


def _domain_id(cfg, name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 232:
        raise cfg.error(name, f'must be an integer in 0..232, got {value!r}',
                        f'or leave {cfg.shown(name)} out to get a free one')
    return value


def _path(cfg, name, value):
    if value is None:
        return None
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise cfg.error(name, f'must be a path, got {value!r}')
    return os.path.abspath(os.fspath(value))


def _log_dir(cfg, name, value):
    path = _path(cfg, name, value)
    if path is not None:
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise cfg.error(name, f'{value}: is a file, not a directory', 'choose a directory')
        if not p.exists():
            _creatable(cfg, name, value, p)
    return path


def _record(cfg, name, value):
    path = _path(cfg, name, value)
    if path is not None:
        p = Path(path)
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            raise cfg.error(name, f'{value}: already exists and is not an empty directory',
                            'choose a new directory (a run never overwrites a recording)')
        _creatable(cfg, name, value, p)
    return path


def _creatable(cfg, name, value, path):
    """The nearest existing ancestor of ``path`` is a directory we may write in."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise cfg.error(name, f'{value}: {parent} is a file, not a directory', 'choose a path in a directory')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise cfg.error(name, f'{value}: cannot create it ({parent} is not writable)',
                        'choose a directory you may write in')


def _names(cfg, name, value):
    if isinstance(value, str):
        value = [value]
    try:
        names = tuple(value or ())
    except TypeError:
        raise cfg.error(name, f'must be a list of player names, got {value!r}') from None
    for item in names:
        if not isinstance(item, str):
            raise cfg.error(name, f'must be a list of player names, got {value!r}')
    return tuple(dict.fromkeys(names))


def _horizons(cfg, name, value):
    if value is None:
        return {}
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):  # ['p1=5', 'p2=inf']
        from ..core.text import parse_horizon_pairs
        try:
            return parse_horizon_pairs(value, name)
        except InputError as err:
            if cfg.shown(name) == name:
                hint = "give a mapping instead, e.g. horizons={'p1': 5, 'p2': 'inf'}"
            else:
                flag = cfg.shown(name)
                hint = f'give one {flag} NAME=T per player, e.g. {flag} p1=5 {flag} p2=inf'
            raise cfg.error(name, err.fact, hint) from None
    if not isinstance(value, dict):
        try:
            value = dict(value)
        except (TypeError, ValueError):
            raise cfg.error(name, f'must map player names to horizons, got {value!r}') from None
    return dict(value)


def _beliefs(cfg, name, value):
    """``{player: belief file}`` from ``['p2=FILE']`` or a mapping; players of the game, files that exist."""
    if not value:
        return {}
    if isinstance(value, (list, tuple)):
        pairs = {}
        for item in value:
            player, sep, path = str(item).partition('=')
            if not sep or not player or not path:
                raise cfg.error(name, f'expected NAME=FILE, got {str(item)[:60]!r}',
                                f'e.g. {cfg.shown(name)} p2=belief.yaml')
            pairs[player] = path
        value = pairs
    if not isinstance(value, dict):
        raise cfg.error(name, f'must map player names to belief files, got {str(value)[:60]}')
    from ..gamefile import load_game
    names = load_game(cfg.game_file).names
    for player, path in value.items():
        if player not in names:
            raise cfg.error(name, f'unknown player {player!r}', _player_listing(player, names))
        if not os.path.isfile(str(path)):
            raise cfg.error(name, f'{player}: no such file {str(path)[:80]}',
                            'give the path of a game file: the player\'s own model')
    return {str(k): os.path.abspath(str(v)) for k, v in value.items()}


def _x0(cfg, name, value):
    from ..core.text import parse_vector
    try:
        x0 = parse_vector(value, name)
    except InputError as err:
        raise cfg.error(name, err.fact) from None
    return None if x0 is None else tuple(x0)


def _key_file(cfg, name, value):
    path = _path(cfg, name, value)
    if path is not None:
        from ..protocol.auth import read_key_file
        try:
            read_key_file(path, cfg.shown(name))
        except InputError as err:
            raise cfg.error(name, err.fact, err.hint or '') from None
    return path


def _noise(cfg, name, value):
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    from ..core.noise import parse_noise
    from ..gamefile import load_game
    try:
        parse_noise(value, load_game(cfg.game_file).n, where=cfg.shown(name))
    except InputError as err:
        raise cfg.error(name, err.fact, err.hint or '') from None
    if isinstance(value, str):
        return value.strip()
    import numpy as np
    try:
        values = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise cfg.error(name, f'must be a number, a list of numbers or a matrix, got {value!r}') from None
    if values.ndim == 0:
        return float(values)  # a standard deviation
    return tuple(float(v) for v in values.ravel())  # per-state deviations, or a covariance row by row


def _seed(cfg, name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise cfg.error(name, f'must be an integer >= 0, got {value!r}')
    return value


def _foxglove(cfg, name, value):
    if value is None:
        return None
    from ..live.address import check_address, parse_address, require_sdk
    try:
        host, port = parse_address(value, cfg.shown(name))
        require_sdk(cfg.shown(name))
        check_address(host, port, cfg.shown(name))
    except InputError as err:
        raise cfg.error(name, err.fact, err.hint or '') from None
    return f'[{host}]:{port}' if ':' in host else f'{host}:{port}'


def _game_file(cfg, name, value):
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise cfg.error(name, f'must be the path of a game file, got {value!r}')
    from ..gamefile import game_path
    return os.path.abspath(game_path(value))


# --------------------------------------------------------------------------- the options

@dataclass(frozen=True)
class RunConfig:
    """The options of one run, validated once (every check before any process starts).

    Parameters
    ----------
    game_file : str or os.PathLike
        The game (YAML).
    stages : int
        Stages to play.
    horizons : mapping, optional
        Player name -> T^i (int or ``'inf'``); missing players keep the game file's.
    record : str or os.PathLike, optional
        Recording directory (must not exist, or be empty); no recorder if ``None``.
    timeout_s, on_timeout, rate_hz, startup_timeout_s
        The plant's waiting rules (see :mod:`lqgame_ros.runtime.plant`).
    x0 : sequence of float or str, optional
        Initial state (default: the game file's).
    network : bool
        Discovery over the subnet (players on other hosts) instead of this host.
    domain_id : int, optional
        Use this ROS_DOMAIN_ID (still leased) instead of a free one; inside
        ``lqgame domain --`` the default is its domain.
    external_players : sequence of str
        Players not started here (``lqgame node player`` elsewhere); the plant
        waits for their hello like for any other.
    players_game_file : bool
        Give the players the game file (default); False: they take the game
        from /lqgame/game, like a player on another host.
    log_dir : str, optional
        Keep the node logs here (default: a temporary directory, removed after
        a successful run, kept and reported otherwise).
    executor : {'single', 'events'}, optional
        The nodes' rclpy executor (default: ``LQGAME_EXECUTOR`` if set, else 'events', see
        :func:`lqgame_ros.runtime.common.default_executor`): 'events' is rclpy's experimental C++
        EventsExecutor (about half the CPU per stage), 'single' the SingleThreadedExecutor.
    compose : bool
        Run every node the launcher starts in one process
        (:mod:`lqgame_ros.runtime.container`) instead of one process each.
    progress : bool
        A progress bar when stdout and stderr are terminals.
    timeout : float, optional
        Bound on the whole run in seconds (Python API; default none).

    Attributes
    ----------
    game : Game
        The game with these horizons and x0 applied (not a field).

    Raises
    ------
    RunConfigError
        An option is invalid (named by its ``lqgame run`` option when built by
        :meth:`from_args`).
    GameError
        The game file is invalid.
    """

    game_file: str = option(help='game file (YAML)', kind='positional', metavar='GAME', check=_game_file,
                            nodes=('plant',))
    stages: int = option(help='number of stages to play', short='-S', kind='int', example='60', check=_positive_int,
                         nodes=('plant',))
    horizons: dict = option(None, flag='--horizon', kind='list', metavar='NAME=T', example='p1=5',
                            help='player horizon T^i, int or inf (repeatable)', check=_horizons)
    beliefs: dict = option(None, flag='--belief', kind='list', metavar='NAME=FILE', example='p2=belief.yaml',
                           help="a player's own model of the game, planned with while the plant plays GAME "
                                '(repeatable)', check=_beliefs)
    record: str = option(None, metavar='DIR', help='record to this rosbag2/MCAP directory (must not exist)',
                         example='runs/new', check=_record)
    timeout_s: float = option(10.0, flag='--timeout', example='10', hint='seconds to wait for each control',
                              check=_seconds, nodes=('plant',),
                              help='seconds to wait for a control (default 10)')
    on_timeout: str = option('abort', choices=ON_TIMEOUT, check=_choice, nodes=('plant',),
                             help='a missing control: abort the run (default), hold the last one, or apply zero')
    rate_hz: float = option(0.0, flag='--rate', example='20', check=_rate, nodes=('plant',),
                            hint='stages per second (0: lockstep, as fast as possible)',
                            help='stages per second (default 0: lockstep, as fast as possible)')
    x0: tuple = option(None, help='initial state, comma separated (overrides the game file)', kind='str',
                       example='1,0,0.5', check=_x0)
    network: bool = option(False, kind='switch', check=_flag,
                           help='discover over the subnet (default: this host only)')
    domain_id: int = option(None, kind='int', example='42', check=_domain_id,
                            help='ROS_DOMAIN_ID (default: the lease of an enclosing `lqgame domain`, else a free one)')
    external_players: tuple = option((), flag='--external-player', kind='list', metavar='NAME', check=_names,
                                     help='do not start this player here: it runs elsewhere, e.g. on another host '
                                          'with --network --domain-id D (repeatable)')
    players_game_file: bool = option(True, flag='--players-from-topic', kind='invert', check=_flag,
                                     help='start the players without the game file (they take it from /lqgame/game)')
    startup_timeout_s: float = option(60.0, flag='--startup-timeout', example='60', check=_seconds,
                                      hint='seconds for the start-up handshake',
                                      nodes=('plant',), help='handshake deadline in seconds (default 60)')
    log_dir: str = option(None, kind='str', check=_log_dir,
                          help='keep the node logs here (default: a temporary directory)')
    executor: str = option(None, choices=EXECUTORS, check=_choice,
                           help="nodes' rclpy executor: events (the default: rclpy's experimental EventsExecutor, "
                                "about half the CPU per stage) or single (the SingleThreadedExecutor); "
                                "LQGAME_EXECUTOR=single|events changes the default")
    authenticate: bool = option(False, kind='switch', check=_flag,
                                help='sign every message with a new per-run key (key.hex in the log directory); '
                                     'see docs/protocol.md, "Authenticated runs"')
    key_file: str = option(None, metavar='KEY', check=_key_file, nodes=('plant', 'player', 'recorder'),
                           help='authenticate with this key file (64 hex digits, mode 0600) instead of a new key: '
                                'remote nodes take the same file')
    noise: str = option(None, metavar='SIGMA', kind='str', example='0.05', check=_noise, nodes=('plant',),
                        hint='a standard deviation, one per state, or an n x n covariance, comma separated',
                        help='process noise w_t ~ N(0, Sigma) added to the state: a standard deviation, one per '
                             'state, or an n x n covariance (comma separated)')
    seed: int = option(None, kind='int', example='1', check=_seed, nodes=('plant',),
                       help='seed of the process noise (default 0): the same seed gives the same run')
    compose: bool = option(False, kind='switch', check=_flag,
                           help='run the plant, the players and the recorder as nodes of one process (a '
                                'container, like ROS 2 composition): same topics, protocol and results, less '
                                'CPU a stage; no process isolation between the nodes')
    spawn: str = option('fork', choices=SPAWNS, check=_choice,
                        help='how node processes start: fork (a fork server that has imported '
                             'the nodes once; plain where fork is not available) or plain (a new '
                             'interpreter each)')
    foxglove: str = option(None, metavar='[HOST:]PORT', kind='str', check=_foxglove,
                           help='serve the run live to the Foxglove app on this address (8765: '
                                '127.0.0.1:8765); see docs/live.md')
    progress: bool = option(False, cli=False, check=_flag, help='a progress bar at a terminal')
    timeout: float = option(None, cli=False, check=_optional_seconds, help='bound on the whole run (seconds)')
    via: InitVar[str] = 'python'

    # ------------------------------------------------------------------ validation
    def __post_init__(self, via):
        object.__setattr__(self, '_via', via)
        for f in dataclasses.fields(self):
            check = f.metadata.get('check')
            if check is not None:
                object.__setattr__(self, f.name, check(self, f.name, getattr(self, f.name)))
        object.__setattr__(self, 'game', self._game())

    def _game(self):
        from ..gamefile import load_game
        game = load_game(self.game_file)
        if self.horizons:
            game = game.with_horizons(self.horizons)
        if self.x0 is not None:
            try:
                game = game.with_x0(list(self.x0))
            except GameError as err:
                raise self.error('x0', err.reason, '') from None
        try:
            game.require_x0()
        except GameError as err:
            raise self.error('x0', err.fact, f'give one ({self.how_to_set("x0")}...), or an x0 in the game file') \
                from None
        for name in self.external_players:
            if name not in game.names:
                raise self.error('external_players', f'unknown player {name!r}',
                                 _player_listing(name, game.names))
        return game

    # ------------------------------------------------------------------ names and errors
    @classmethod
    def meta(cls, name):
        """The :func:`option` metadata of field ``name``."""
        return _fields(cls)[name].metadata

    @classmethod
    def default(cls, name):
        """The default of field ``name``."""
        return _fields(cls)[name].default

    @classmethod
    def flag(cls, name):
        """The ``lqgame run`` option of field ``name`` (``'--timeout'``), ``None`` for Python-only ones."""
        meta = cls.meta(name)
        if not meta['cli'] or meta['kind'] == 'positional':
            return None
        return meta['flag'] or '--' + name.replace('_', '-')

    def how_to_set(self, name):
        """How the user sets field ``name`` where this config came from: ``--timeout `` or ``timeout_s=``."""
        if self._via == 'cli' and self.flag(name):
            return self.flag(name) + ('=' if name == 'x0' else ' ')
        return f'{name}='

    def shown(self, name):
        """Field ``name`` as the user knows it: its option on the command line, else its name."""
        flag = self.flag(name)
        return flag if self._via == 'cli' and flag else name

    def error(self, name, fact, hint=None):
        """A :class:`RunConfigError` for field ``name``: named as the user set it, with a hint that works.

        Without ``hint``, the option's own (its meaning and an example value);
        ``''`` for none.
        """
        meta = self.meta(name)
        if hint is None and meta['example'] is not None:
            hint = f'e.g. {self.how_to_set(name)}{meta["example"]}'
            if meta['hint']:
                hint = f'{meta["hint"]}, {hint}'
        elif hint is None:
            hint = meta['hint']
        return RunConfigError(self.shown(name), fact, hint, flag=self.flag(name))

    # ------------------------------------------------------------------ building
    @classmethod
    def build(cls, game_file, stages, **options):
        """A config from keyword options; an unknown name is refused (with the nearest option's name).

        Parameters
        ----------
        game_file : str or os.PathLike
        stages : int
        **options
            Any other field of :class:`RunConfig`.

        Returns
        -------
        RunConfig
        """
        known = [f.name for f in dataclasses.fields(cls)]
        for name in options:
            if name not in known or name in ('game_file', 'stages'):
                near = did_you_mean(name, known)
                raise RunConfigError(name, 'is no run option',
                                     f'did you mean {near}?' if near else f'the options are {", ".join(known[2:])}')
        return cls(game_file, stages, **options)

    @classmethod
    def add_arguments(cls, parser):
        """Add every command-line option of a run to an ``argparse`` parser (``lqgame run``)."""
        for f in dataclasses.fields(cls):
            meta = f.metadata
            if not meta['cli']:
                continue
            kind = meta['kind'] or ('str' if f.default is None else type(f.default).__name__)
            if kind == 'positional':
                parser.add_argument(f.name, metavar=meta['metavar'], help=meta['help'])
                continue
            names = [cls.flag(f.name)] + ([meta['short']] if meta['short'] else [])
            kw = dict(dest=f.name, help=meta['help'])
            if meta['metavar'] or not meta['choices']:
                kw['metavar'] = meta['metavar'] or names[0].lstrip('-').upper().replace('-', '_')
            if f.default is dataclasses.MISSING:
                kw['required'] = True
            elif kind not in ('list', 'switch', 'invert', 'bool'):
                kw['default'] = f.default
            if kind in ('switch', 'invert', 'bool'):
                kw['action'] = 'store_true'
                kw.pop('metavar', None)
            elif kind == 'list':
                kw['action'] = 'append'
            else:
                if meta['choices']:
                    kw['choices'] = list(meta['choices'])
                kw['type'] = {'int': int, 'float': float}.get(kind, str)
            parser.add_argument(*names, **kw)
        return parser

    @classmethod
    def from_args(cls, args, **extra):
        """The config of parsed ``lqgame run`` arguments (see :meth:`add_arguments`).

        Errors name the option as typed (``--timeout: ...``).
        """
        values = {}
        for f in dataclasses.fields(cls):
            meta = f.metadata
            if not meta['cli'] or not hasattr(args, f.name):
                continue
            value = getattr(args, f.name)
            if meta['kind'] == 'invert':
                value = not value
            if value is None and f.default is not None:
                continue  # not given: the default
            values[f.name] = value
        if values.get('external_players') is None:
            values['external_players'] = ()
        values.update(extra)
        return cls(**values, via='cli')

    # ------------------------------------------------------------------ node parameters
    def _node_params(self, node):
        out = {}
        for f in dataclasses.fields(self):
            if node in f.metadata.get('nodes', ()):
                value = getattr(self, f.name)
                if value is not None:
                    out[f.metadata['param'] or f.name] = ros_param_text(value)
        return out

    @property
    def authenticated(self):
        """The run signs its messages (``authenticate`` or a ``key_file``)."""
        return self.authenticate or self.key_file is not None

    def plant_params(self, result_file, run_id):
        """The plant's ROS parameters (name -> text for ``-p name:=text``)."""
        out = self._node_params('plant')
        if isinstance(self.noise, tuple):
            out['noise'] = ros_param_text(list(self.noise))
        out.update(wait_for_recorder=ros_param_text(self.record is not None), result_file=result_file,
                   run_id=run_id, progress_period_s=ros_param_text(PROGRESS_PERIOD_S),
                   x0=ros_param_text([float(v) for v in self.game.x0]))
        from ..core.text import horizon_text
        asked = [f'{n}={horizon_text(self.horizon_of(n))}' for n in self.external_players
                 if n in (self.horizons or {})]
        if asked:  # what an external player must announce (the plant refuses another horizon)
            out['horizons'] = ','.join(asked)
        if self.foxglove is not None:
            from ..live import WATCH_NODE
            out['wait_for_readers'] = WATCH_NODE
        return out

    def player_params(self, player, run_id):
        """The ROS parameters of player ``player`` (started by the launcher)."""
        from ..core.text import horizon_text
        out = self._node_params('player')
        out.update(player=player, horizon=horizon_text(self.horizon_of(player)), run_id=run_id)
        if self.players_game_file:
            out['game_file'] = self.game_file
        if self.beliefs and player in self.beliefs:
            out['belief_file'] = self.beliefs[player]
        return out

    def recorder_params(self, run_id):
        """The recorder's ROS parameters (``None`` without a recording)."""
        if self.record is None:
            return None
        out = self._node_params('recorder')
        out.update(output=self.record, run_id=run_id)
        return out

    def horizon_of(self, player):
        """``T^i`` of ``player`` in this run."""
        return self.game.horizons[self.game.index(player)]

    @property
    def started_players(self):
        """The players the launcher starts (the game's, without the external ones), in game order."""
        return tuple(n for n in self.game.names if n not in self.external_players)

    def replace(self, **changes):
        """A copy with some options changed (validated again)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values.update(changes)
        return type(self)(**values, via=self._via)


@functools.lru_cache(maxsize=None)
def _fields(cls):
    return {f.name: f for f in dataclasses.fields(cls)}


def _player_listing(name, names):
    listing = f'the game has {", ".join(names)}'
    near = did_you_mean(name, names)
    return f'did you mean {near!r}? ({listing})' if near else listing

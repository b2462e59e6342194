"""
Every option of a run, declared once: :class:`RunConfig`.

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
from dataclasses import InitVar, dataclass

from ..core.errors import GameError, did_you_mean
from ..core.text import short_repr
from . import checks
from .errors import RunConfigError
from .options import option, ros_param_text
from ..protocol.wire import NODE_KINDS, ON_TIMEOUT

__all__ = ['RunConfig', 'option', 'ros_param_text', 'EXECUTORS', 'PROGRESS_PERIOD_S']

EXECUTORS = ('single', 'events')
SPAWNS = ('fork', 'plain')
PROGRESS_PERIOD_S = 0.2  # the plant's progress lines on stderr, for the launcher


@dataclass(frozen=True)
class RunConfig:
    """
    The options of one run, validated once (every check before any process starts).

    Parameters
    ----------
    game_file : str, os.PathLike or Game
        The game: a YAML file, or a :class:`~lqgame_ros.core.game.Game` (the
        launcher writes its text in the log directory for the nodes).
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

    game_file: str = option(
        help="game file (YAML), or a shipped game's name",
        kind='positional',
        metavar='GAME',
        check=checks.check_game_file,
        nodes=('plant',),
    )
    stages: int = option(
        help='number of stages to play',
        short='-S',
        kind='int',
        example='60',
        check=checks.check_positive_int,
        nodes=('plant',),
    )
    horizons: dict = option(
        None,
        flag='--horizon',
        kind='list',
        metavar='NAME=T',
        example='p1=5',
        help='player horizon T^i, int or inf (repeatable)',
        check=checks.check_horizons,
    )
    beliefs: dict = option(
        None,
        flag='--belief',
        kind='list',
        metavar='NAME=FILE',
        example='p2=belief.yaml',
        help="a player's own model of the game, planned with while the plant plays GAME "
        '(repeatable)',
        check=checks.check_beliefs,
    )
    record: str = option(
        None,
        metavar='DIR',
        help='record to this rosbag2/MCAP directory (must not exist)',
        example='runs/new',
        check=checks.check_record,
    )
    timeout_s: float = option(
        10.0,
        spec=True,
        flag='--timeout',
        example='10',
        hint='seconds to wait for each control',
        check=checks.check_seconds,
        nodes=('plant',),
        help='seconds to wait for a control (default 10)',
    )
    on_timeout: str = option(
        'abort',
        choices=ON_TIMEOUT,
        check=checks.check_choice,
        nodes=('plant',),
        help='a missing control: abort the run (default), hold the last one, or apply zero',
    )
    rate_hz: float = option(
        0.0,
        spec=True,
        flag='--rate',
        example='20',
        check=checks.check_rate,
        nodes=('plant',),
        hint='stages per second (0: lockstep, as fast as possible)',
        help='stages per second (default 0: lockstep, as fast as possible)',
    )
    x0: tuple = option(
        None,
        spec=True,
        help='initial state, comma separated (overrides the game file)',
        kind='str',
        example='1,0,0.5',
        check=checks.check_x0,
    )
    network: bool = option(
        False,
        kind='switch',
        check=checks.check_flag,
        help='discover over the subnet (default: this host only)',
    )
    domain_id: int = option(
        None,
        kind='int',
        example='42',
        check=checks.check_domain_id,
        help='ROS_DOMAIN_ID (default: the lease of an enclosing `lqgame domain`, else a free one)',
    )
    external_players: tuple = option(
        (),
        flag='--external-player',
        kind='list',
        metavar='NAME',
        check=checks.check_names,
        help='do not start this player here: it runs elsewhere, e.g. on another host '
        'with --network --domain-id D (repeatable)',
    )
    players_game_file: bool = option(
        True,
        flag='--players-from-topic',
        kind='invert',
        check=checks.check_flag,
        help='start the players without the game file (they take it from /lqgame/game)',
    )
    startup_timeout_s: float = option(
        60.0,
        spec=True,
        flag='--startup-timeout',
        example='60',
        check=checks.check_seconds,
        hint='seconds for the start-up handshake',
        nodes=('plant',),
        help='handshake deadline in seconds (default 60)',
    )
    log_dir: str = option(
        None,
        kind='str',
        check=checks.check_log_dir,
        help='keep the node logs here (default: a temporary directory)',
    )
    executor: str = option(
        None,
        spec=True,
        choices=EXECUTORS,
        check=checks.check_choice,
        help="nodes' rclpy executor: events (the default: rclpy's experimental EventsExecutor, "
        "about half the CPU per stage) or single (the SingleThreadedExecutor); "
        "LQGAME_EXECUTOR=single|events changes the default",
    )
    authenticate: bool = option(
        False,
        spec=True,
        kind='switch',
        check=checks.check_flag,
        help='sign every message with a new per-run key (key.hex in the log directory); '
        'see docs/protocol.md, "Authenticated runs"',
    )
    key_file: str = option(
        None,
        spec=True,
        metavar='KEY',
        check=checks.check_key_file,
        nodes=NODE_KINDS,
        help='authenticate with this key file (64 hex digits, mode 0600) instead of a new key: '
        'remote nodes take the same file',
    )
    noise: str = option(
        None,
        metavar='SIGMA',
        kind='str',
        example='0.05',
        check=checks.check_noise,
        nodes=('plant',),
        hint='a standard deviation, one per state, or an n x n covariance, comma separated',
        help='process noise w_t ~ N(0, Sigma) added to the state: a standard deviation, one per '
        'state, or an n x n covariance (comma separated)',
    )
    seed: int = option(
        None,
        kind='int',
        example='1',
        check=checks.check_seed,
        nodes=('plant',),
        help='seed of the process noise (default 0): the same seed gives the same run',
    )
    compose: bool = option(
        False,
        spec=True,
        kind='switch',
        check=checks.check_flag,
        help='run the plant, the players and the recorder as nodes of one '
        'process (a container, like ROS 2 composition): the same topics, '
        'recordings and costs, several times the stages per second, no '
        'process isolation',
    )
    spawn: str = option(
        'fork',
        spec=True,
        choices=SPAWNS,
        check=checks.check_choice,
        help='how node processes start: fork (the default: one fork server '
        'imports the nodes once and forks each, before any ROS set-up; still '
        'one process and one DDS participant per node) or plain (a new '
        'interpreter each; the fallback where fork is not available)',
    )
    foxglove: str = option(
        None,
        metavar='[HOST:]PORT',
        kind='str',
        check=checks.check_foxglove,
        help='serve the run live to the Foxglove app on this address '
        '(8765: 127.0.0.1:8765): a watcher process, lqgame_watch, which '
        'the plant waits for; see docs/live.md',
    )
    foxglove_wait: float = option(
        10.0,
        metavar='S',
        example='10',
        hint='seconds to wait for a Foxglove client',
        check=checks.check_foxglove_wait,
        help='with --foxglove: seconds the run waits at most for a client before its first '
        'stage (default 10; 0: none)',
    )
    progress: bool = option(
        False, cli=False, check=checks.check_flag, help='a progress bar at a terminal'
    )
    timeout: float = option(
        None,
        cli=False,
        check=checks.check_optional_seconds,
        help='bound on the whole run (seconds)',
    )
    via: InitVar[str] = 'python'

    # ------------------------------------------------------------------ validation
    def __post_init__(self, via):
        object.__setattr__(self, '_via', via)
        for f in dataclasses.fields(self):
            check = f.metadata.get('check')
            if check is not None:
                object.__setattr__(self, f.name, check(self, f.name, getattr(self, f.name)))
        object.__setattr__(self, 'game', self._game())

    @property
    def base_game(self):
        """Return the game as given (a ``Game``, or the game file read), before horizons and x0."""
        from ..core.game import Game

        if isinstance(self.game_file, Game):
            return self.game_file
        from ..gamefile import load_game

        return load_game(self.game_file)

    def _game(self):
        game = self.base_game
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
            raise self.error(
                'x0', err.fact, f'give one ({self.how_to_set("x0")}...), or an x0 in the game file'
            ) from None
        for name in self.external_players:
            if name not in game.names:
                raise self.error(
                    'external_players',
                    f'unknown player {short_repr(name)}',
                    checks.player_listing(name, game.names),
                )
        return game

    # ------------------------------------------------------------------ names and errors
    @classmethod
    def meta(cls, name):
        """Return the :func:`option` metadata of field ``name``."""
        return _fields(cls)[name].metadata

    @classmethod
    def spec_options(cls):
        """
        Return the options that are also experiment spec keys, in declaration order.

        Returns
        -------
        tuple of str
            The fields declared with ``option(..., spec=True)``.

        """
        return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get('spec'))

    @classmethod
    def default(cls, name):
        """Return the default of field ``name``."""
        return _fields(cls)[name].default

    @classmethod
    def flag(cls, name):
        """Return the ``lqgame run`` option of field ``name`` (``None``: Python-only)."""
        meta = cls.meta(name)
        if not meta['cli'] or meta['kind'] == 'positional':
            return None
        return meta['flag'] or '--' + name.replace('_', '-')

    def how_to_set(self, name):
        """Return how the user sets field ``name``: ``--timeout `` or ``timeout_s=``."""
        if self._via == 'cli' and self.flag(name):
            return self.flag(name) + ('=' if name == 'x0' else ' ')
        return f'{name}='

    def shown(self, name):
        """Field ``name`` as the user knows it: its option on the command line, else its name."""
        flag = self.flag(name)
        return flag if self._via == 'cli' and flag else name

    def error(self, name, fact, hint=None):
        """
        Return a :class:`RunConfigError` for field ``name``, named as the user set it.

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
        """
        Return a config from keyword options; an unknown name is refused (did you mean).

        Parameters
        ----------
        game_file : str or os.PathLike
            The game file (or a Game).
        stages : int
            Stages to play.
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
                raise RunConfigError(
                    name,
                    'is no run option',
                    f'did you mean {near}?' if near else f'the options are {", ".join(known[2:])}',
                )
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
        """
        Return the config of parsed ``lqgame run`` arguments (see :meth:`add_arguments`).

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
        """Return the run signs its messages (``authenticate`` or a ``key_file``)."""
        return self.authenticate or self.key_file is not None

    def plant_params(self, result_file, run_id):
        """Return the plant's ROS parameters (name -> text for ``-p name:=text``)."""
        out = self._node_params('plant')
        if isinstance(self.noise, tuple):
            out['noise'] = ros_param_text(list(self.noise))
        out.update(
            wait_for_recorder=ros_param_text(self.record is not None),
            result_file=result_file,
            run_id=run_id,
            progress_period_s=ros_param_text(PROGRESS_PERIOD_S),
            x0=ros_param_text([float(v) for v in self.game.x0]),
        )
        from ..core.text import horizon_text

        asked = [
            f'{n}={horizon_text(self.horizon_of(n))}'
            for n in self.external_players
            if n in (self.horizons or {})
        ]
        if asked:  # what an external player must announce (the plant refuses another horizon)
            out['horizons'] = ','.join(asked)
        if self.foxglove is not None:
            from ..live import WATCH_NODE

            out['wait_for_readers'] = WATCH_NODE
        return out

    def player_params(self, player, run_id):
        """Return the ROS parameters of player ``player`` (started by the launcher)."""
        from ..core.text import horizon_text

        out = self._node_params('player')
        out.update(player=player, horizon=horizon_text(self.horizon_of(player)), run_id=run_id)
        if self.players_game_file:
            out['game_file'] = self.game_file
        if self.beliefs and player in self.beliefs:
            out['belief_file'] = self.beliefs[player]
        return out

    def recorder_params(self, run_id):
        """Return the recorder's ROS parameters (``None`` without a recording)."""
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
        """Return the players the launcher starts (not the external ones), in game order."""
        return tuple(n for n in self.game.names if n not in self.external_players)

    def replace(self, **changes):
        """Return a copy with some options changed (validated again)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values.update(changes)
        return type(self)(**values, via=self._via)


@functools.lru_cache(maxsize=None)
def _fields(cls):
    return {f.name: f for f in dataclasses.fields(cls)}

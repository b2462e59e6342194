"""
The checks of the run options (each option's ``check`` in :class:`~.config.RunConfig`).

``check(cfg, name, value)`` returns the value to keep, or raises
``cfg.error(name, ...)`` (a :class:`~lqgame_ros.launcher.errors.RunConfigError`
naming the option as the user set it).
"""

import math
import os
from pathlib import Path

from ..core.errors import InputError, choice_hint
from ..core.text import short_repr

__all__ = [
    'check_number',
    'check_positive_int',
    'check_seconds',
    'check_wait_seconds',
    'check_foxglove_wait',
    'check_optional_seconds',
    'check_rate',
    'check_choice',
    'check_flag',
    'check_domain_id',
    'check_path',
    'check_log_dir',
    'check_record',
    'check_creatable',
    'check_names',
    'check_horizons',
    'check_beliefs',
    'check_x0',
    'check_key_file',
    'check_noise',
    'check_seed',
    'check_foxglove',
    'check_game_file',
    'player_listing',
]


def check_number(cfg, name, value, what):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise cfg.error(name, f'must be {what}, got {short_repr(value)}')
    return float(value)


def check_positive_int(cfg, name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise cfg.error(name, f'must be a positive integer, got {short_repr(value)}')
    return value


def check_seconds(cfg, name, value):
    v = check_number(cfg, name, value, 'a positive number of seconds')
    if not 0 < v < math.inf:
        raise cfg.error(name, f'must be a positive number of seconds, got {short_repr(value)}')
    return v


def _at_least_zero(cfg, name, value, what, shown):
    v = check_number(cfg, name, value, what)
    if not 0 <= v < math.inf:
        raise cfg.error(name, f'must be {shown}, got {short_repr(value)}')
    return v


def check_wait_seconds(cfg, name, value):
    return _at_least_zero(cfg, name, value, 'a number of seconds >= 0',
                          'a number of seconds >= 0')


def check_foxglove_wait(cfg, name, value):
    v = check_wait_seconds(cfg, name, value)
    if cfg.foxglove is None and v != cfg.default(name):
        raise cfg.error(name, 'is the wait of a watched run',
                        f'give {cfg.shown("foxglove")} too, e.g. {cfg.how_to_set("foxglove")}8765')
    if v >= cfg.startup_timeout_s:   # the plant waits for the watcher within its handshake
        raise cfg.error(
            name,
            f'must be below the start-up handshake\'s {cfg.startup_timeout_s:g} s, got {v:g}',
            f'raise {cfg.shown("startup_timeout_s")} too, e.g. {cfg.how_to_set(name)}{v:g} '
            f'{cfg.how_to_set("startup_timeout_s")}{v + 60:g}',
        )
    return v


def check_optional_seconds(cfg, name, value):
    return None if value is None else check_seconds(cfg, name, value)


def check_rate(cfg, name, value):
    return _at_least_zero(cfg, name, value, 'a number >= 0', '>= 0')


def check_choice(cfg, name, value):
    choices = cfg.meta(name)['choices']
    if value is None and cfg.default(name) is None:
        return None
    if value not in choices:
        raise cfg.error(
            name,
            f'must be one of {", ".join(choices)}, got {short_repr(value)}',
            choice_hint(value, choices, f"choose from {', '.join(choices)}"),
        )
    return value


def check_flag(cfg, name, value):
    if not isinstance(value, bool):
        raise cfg.error(name, f'must be True or False, got {short_repr(value)}')
    return value


def check_domain_id(cfg, name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 232:
        raise cfg.error(
            name,
            f'must be an integer in 0..232, got {short_repr(value)}',
            f'or leave {cfg.shown(name)} out to get a free one',
        )
    return value


def check_path(cfg, name, value):
    if value is None:
        return None
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise cfg.error(name, f'must be a path, got {short_repr(value)}')
    return os.path.abspath(os.fspath(value))


def check_log_dir(cfg, name, value):
    path = check_path(cfg, name, value)
    if path is not None:
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise cfg.error(name, f'{value}: is a file, not a directory', 'choose a directory')
        if not p.exists():
            check_creatable(cfg, name, value, p)
    return path


def check_record(cfg, name, value):
    path = check_path(cfg, name, value)
    if path is not None:
        p = Path(path)
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            raise cfg.error(
                name,
                f'{value}: already exists and is not an empty directory',
                'choose a new directory (a run never overwrites a recording)',
            )
        check_creatable(cfg, name, value, p)
    return path


def check_creatable(cfg, name, value, path):
    """Return the nearest existing ancestor of ``path`` is a directory we may write in."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise cfg.error(
            name, f'{value}: {parent} is a file, not a directory', 'choose a path in a directory'
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise cfg.error(
            name,
            f'{value}: cannot create it ({parent} is not writable)',
            'choose a directory you may write in',
        )


def check_names(cfg, name, value):
    if isinstance(value, str):
        value = [value]
    try:
        names = tuple(value or ())
    except TypeError:
        raise cfg.error(name, f'must be a list of player names, got {short_repr(value)}') from None
    for item in names:
        if not isinstance(item, str):
            raise cfg.error(name, f'must be a list of player names, got {short_repr(value)}')
    return tuple(dict.fromkeys(names))


def check_horizons(cfg, name, value):
    if value is None:
        return {}
    if isinstance(value, (list, tuple)) and all(
        isinstance(v, str) for v in value
    ):  # ['p1=5', 'p2=inf']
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
            raise cfg.error(
                name, 'must map player names to horizons, got ' f'{short_repr(value)}'
            ) from None
    return dict(value)


def check_beliefs(cfg, name, value):
    """Return ``{player: belief file}`` from ``['p2=FILE']`` or a mapping (checked)."""
    if not value:
        return {}
    if isinstance(value, (list, tuple)):
        pairs = {}
        for item in value:
            player, sep, path = str(item).partition('=')
            if not sep or not player or not path:
                raise cfg.error(
                    name,
                    f'expected NAME=FILE, got {str(item)[:60]!r}',
                    f'e.g. {cfg.shown(name)} p2=belief.yaml',
                )
            pairs[player] = path
        value = pairs
    if not isinstance(value, dict):
        raise cfg.error(name, f'must map player names to belief files, got {str(value)[:60]}')
    names = cfg.base_game.names
    for player, path in value.items():
        if player not in names:
            raise cfg.error(name, f'unknown player {player!r}', player_listing(player, names))
        if not os.path.isfile(str(path)):
            raise cfg.error(
                name,
                f'{player}: no such file {str(path)[:80]}',
                'give the path of a game file: the player\'s own model',
            )
    return {str(k): os.path.abspath(str(v)) for k, v in value.items()}


def check_x0(cfg, name, value):
    from ..core.text import parse_vector

    try:
        x0 = parse_vector(value, name)
    except InputError as err:
        raise cfg.error(name, err.fact) from None
    return None if x0 is None else tuple(x0)


def check_key_file(cfg, name, value):
    path = check_path(cfg, name, value)
    if path is not None:
        from ..protocol.auth import read_key_file

        try:
            read_key_file(path, cfg.shown(name))
        except InputError as err:
            raise cfg.error(name, err.fact, err.hint or '') from None
    return path


def check_noise(cfg, name, value):
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    from ..core.noise import parse_noise

    try:
        parse_noise(value, cfg.base_game.n, where=cfg.shown(name))
    except InputError as err:
        raise cfg.error(name, err.fact, err.hint or '') from None
    if isinstance(value, str):
        return value.strip()
    import numpy as np

    try:
        values = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise cfg.error(
            name, 'must be a number, a list of numbers or a matrix, got ' f'{short_repr(value)}'
        ) from None
    if values.ndim == 0:
        return float(values)  # a standard deviation
    return tuple(
        float(v) for v in values.ravel()
    )  # per-state deviations, or a covariance row by row


def check_seed(cfg, name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise cfg.error(name, f'must be an integer >= 0, got {short_repr(value)}')
    return value


def check_foxglove(cfg, name, value):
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


def check_game_file(cfg, name, value):
    from ..core.game import Game

    if isinstance(value, Game):
        return value  # in memory: the launcher writes its text for the nodes (Launch.start)
    if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
        raise cfg.error(
            name, 'must be a Game or the path of a game file, got ' f'{short_repr(value)}'
        )
    from ..gamefile import game_path

    return os.path.abspath(game_path(value))


def player_listing(name, names):
    return choice_hint(name, names, f'the game has {", ".join(names)}')

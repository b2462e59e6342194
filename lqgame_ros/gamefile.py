"""Game files (YAML): safe loading, validation, canonical dump; shipped games by name."""

import os
import re

import numpy as np
import yaml

from . import resources
from .core.errors import GameError, choice_hint, did_you_mean
from .core.game import KEY_HELP, TEMPLATE_HINT, make_game
from .core.text import horizon_json

__all__ = ['load_game', 'loads_game', 'dumps_game', 'game_to_dict', 'game_path', 'MAX_GAME_BYTES']

MAX_GAME_BYTES = 4 * 1024 * 1024
TOP_KEYS = ('version', 'name', 'A', 'C', 'x0', 'players')


# Brackets open at once at most (a game nests about 4: a list of rows in a map of players);
# past it the text is refused while scanned: the scanner's look-ahead over thousands of open
# brackets costs time quadratic in them before Python's recursion limit is reached.
MAX_FLOW_DEPTH = 64


class _StrictSafeLoader(yaml.SafeLoader):
    """SafeLoader that also refuses aliases (exponential expansion), duplicate keys, deep text."""

    where = 'game file'

    def fetch_flow_collection_start(self, TokenClass):
        if self.flow_level >= MAX_FLOW_DEPTH:
            raise _too_deep(self.where)
        super().fetch_flow_collection_start(TokenClass)

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise GameError('game file',
                            f'line {event.start_mark.line + 1}: YAML aliases (*{event.anchor}) '
                            'are not allowed in game files', 'write the value out in full')
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hashable = key in seen
            except TypeError:
                raise GameError('game file',
                                f'line {key_node.start_mark.line + 1}: unhashable mapping key',
                                'keys are plain names such as A or discount') from None
            if hashable:
                raise GameError('game file',
                                f'line {key_node.start_mark.line + 1}: duplicate key {key!r}',
                                'keep only one of them')
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


# YAML 1.1 (PyYAML) reads 1e-3 without a dot as a string; accept it as a float, as YAML 1.2 does.
_StrictSafeLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$'),
    list('-+0123456789'))


def _too_deep(where):
    return GameError(where, 'nested too deeply to be a game file',
                     'a matrix is a list of rows, e.g. [[1.0, 0.0], [0.0, 1.0]]')


def _parse_yaml(text, where):
    loader = _StrictSafeLoader(text)   # what yaml.load does, with the file's name
    loader.where = where
    try:
        return loader.get_single_data()
    except GameError:
        raise
    except RecursionError:   # nested blocks ('- - - ...'), past Python's recursion limit
        raise _too_deep(where) from None
    except yaml.constructor.ConstructorError as err:
        mark = err.problem_mark
        line = f'line {mark.line + 1}: ' if mark else ''
        raise GameError(where, f'{line}{err.problem} (only plain YAML data is accepted; tags that '
                        'construct objects are refused)',
                        'remove the !tag and write plain numbers and lists') from None
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        line = f'line {mark.line + 1}: ' if mark else ''
        problem = getattr(err, 'problem', None) or str(err)
        raise GameError(where, f'{line}not valid YAML ({problem})', _yaml_hint(problem)) from None
    finally:
        loader.dispose()


def loads_game(text, where='game file'):
    """
    Parse and validate a game from YAML text.

    Raises
    ------
    GameError
        For YAML that is not a mapping, unknown or missing keys, refused YAML
        features, and every validation rule of :func:`make_game`.

    """
    if isinstance(text, bytes):
        try:
            text = text.decode('utf-8')
        except UnicodeDecodeError:
            raise GameError(where, 'not UTF-8 text', 'save the file as UTF-8') from None
    if len(text) > MAX_GAME_BYTES:
        raise GameError(where, f'too large ({len(text)} bytes; the limit is {MAX_GAME_BYTES})',
                        'is this the game file? games are small YAML files')
    raw = _parse_yaml(text, where)
    if not isinstance(raw, dict):
        kind = 'empty' if raw is None else f'a {type(raw).__name__}'
        raise GameError(where, f'must be a YAML mapping with keys A, C, players (got {kind})',
                        TEMPLATE_HINT)
    for key in raw:
        if key not in TOP_KEYS:
            raise GameError(str(key), 'unknown key',
                            choice_hint(key, TOP_KEYS,
                                        f'allowed top-level keys are {", ".join(TOP_KEYS)}'))
    version = raw.get('version', 1)
    if version != 1 or isinstance(version, bool):
        raise GameError('version',
                        f'unsupported game file version {version!r} (this reader knows version 1)',
                        'write version: 1 (unquoted) or leave it out')
    for key in ('A', 'C', 'players'):
        if key not in raw:
            raise GameError(key, 'missing', f'add {key}, {KEY_HELP[key]} ({TEMPLATE_HINT})')
    name = raw.get('name', 'game')
    if not isinstance(name, str) or not name:
        raise GameError('name', 'must be a non-empty string'
                        + ('' if isinstance(name, str) else f', got {name!r}'),
                        "e.g. 'my_game'")
    return make_game(raw['A'], raw['C'], raw['players'], raw.get('x0'), name=name, source=raw)


def _yaml_hint(problem):
    if 'cannot start any token' in problem and "'\\t'" in problem:
        return 'indent with spaces, not tabs'
    return 'check the brackets, colons and indentation on that line and the one before'


GAME_SUFFIXES = ('.yaml', '.yml')


def _near_path(path):
    """
    Return an existing path one near miss per component away from ``path``, or ``None``.

    ``config/paper_exmaple.yaml`` -> ``config/paper_example.yaml``.

    Each component that does not exist is matched against the entries of its
    (existing) parent directory; the last one only against game files
    (``.yaml``/``.yml``) and directories.
    """
    head, parts = path, []
    while True:
        head, tail = os.path.split(head)
        if tail:
            parts.append(tail)
        if not head or head == os.sep or not tail:
            break
    parts.reverse()
    if os.path.isabs(path):
        current, shown = os.sep, os.sep
    else:
        current, shown = '.', ''
    changed = False
    for k, part in enumerate(parts):
        candidate = os.path.join(current, part)
        if not os.path.exists(candidate):
            try:
                entries = sorted(os.listdir(current))
            except OSError:
                return None
            last = k == len(parts) - 1
            if last:
                entries = [e for e in entries if e.lower().endswith(GAME_SUFFIXES)
                           or os.path.isdir(os.path.join(current, e))]
            near = did_you_mean(part, entries)
            if near is None:
                return None
            part, changed = near, True
            candidate = os.path.join(current, part)
        current, shown = candidate, os.path.join(shown, part) if shown else part
    return shown if changed and os.path.isfile(current) else None


def _missing_file_hint(path):
    """
    Say what to do about a game file ``path`` that does not exist.

    ``did you mean config/paper_example.yaml?`` for a near miss of an existing
    game file (one near miss per path component), or of a shipped game for a
    bare name; else how to create one: ``lqgame init PATH`` (for a ``.yaml``
    path with a valid game name) or ``lqgame init my_game --output PATH``.
    """
    near = _near_path(path)
    if near is not None:
        return f'did you mean {near}?'
    if _bare_name(path):
        shipped = resources.shipped_games()
        near = did_you_mean(path[:-5] if path.endswith('.yaml') else path, shipped)
        if near:
            return (f"did you mean {near}? (a shipped game; the shipped games are "
                    f"{', '.join(shipped)})")
    stem, suffix = os.path.splitext(os.path.basename(path))
    if suffix.lower() in GAME_SUFFIXES and re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', stem):
        return f'check the path, or create a template with `lqgame init {path}`'
    name = stem if re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', stem) else 'my_game'
    return f'check the path, or create a template with `lqgame init {name} --output {path}`'


def _bare_name(path):
    """Tell whether ``path`` has no directory part (``'paper_example'``, ``'x.yaml'``)."""
    return os.path.basename(path) == path and path not in ('', '.', '..')


def game_path(path):
    """
    Return the file a game argument names: an existing path, else a shipped game given by name.

    ``paper_example`` (or ``paper_example.yaml``) with no such file in the
    working directory is the game shipped with the package (the checkout's
    ``config/``, or ``share/lqgame_ros/config`` of a pip or colcon install).
    A name with a directory part is always a path.

    Parameters
    ----------
    path : str or os.PathLike
        A path, or the name of a shipped game.

    Returns
    -------
    str
        The path to open (unchanged if it is not a shipped game's name).

    """
    path = os.fspath(path)
    if os.path.exists(path) or not _bare_name(path):
        return path
    stem = path[:-5] if path.endswith('.yaml') else path
    if stem in resources.shipped_games():
        return str(resources.config_path(stem + '.yaml'))
    return path


def load_game(path):
    """
    Load and validate a game file (a path, or the name of a shipped game).

    Errors name the file and the field.
    """
    path = game_path(path)
    try:
        size = os.path.getsize(path)
        if size > MAX_GAME_BYTES:
            raise GameError(path, f'too large ({size} bytes; the limit is {MAX_GAME_BYTES})',
                            'is this the game file? games are small YAML files')
        with open(path, 'rb') as fh:
            data = fh.read()
    except OSError as err:
        if isinstance(err, FileNotFoundError):
            hint = _missing_file_hint(path)
        elif isinstance(err, IsADirectoryError):
            hint = 'give the path of the .yaml file, not of a directory'
        elif isinstance(err, PermissionError):
            hint = 'check the file permissions'
        else:
            hint = None
        raise GameError(path, f'cannot read game file ({err.strerror})', hint) from None
    return loads_game(data, where=path)


def _plain(arr):
    return np.asarray(arr, dtype=float).tolist()


def game_to_dict(game):
    """Canonical mapping of a :class:`Game` (the game file format, version 1)."""
    players = []
    for pl in game.players:
        R = {nj: _plain(Rij) for nj, Rij in zip(game.names, pl.R) if np.any(Rij) or nj == pl.name}
        ref = pl.reference.values
        players.append({
            'name': pl.name, 'B': _plain(pl.B), 'D': _plain(pl.D), 'Q': _plain(pl.Q), 'R': R,
            'discount': pl.discount,
            'reference': _plain(ref[0]) if len(ref) == 1 else {'sequence': _plain(ref)},
            'horizon': horizon_json(pl.horizon),
        })
    out = {'version': 1, 'name': game.name, 'A': _plain(game.A), 'C': _plain(game.C)}
    if game.x0 is not None:
        out['x0'] = _plain(game.x0)
    out['players'] = players
    return out


def dumps_game(game):
    """YAML text of :func:`game_to_dict` (round-trips exactly through :func:`loads_game`)."""
    return yaml.safe_dump(game_to_dict(game), sort_keys=False, default_flow_style=None)

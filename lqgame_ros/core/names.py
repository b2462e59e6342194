"""Player and game names (ROS-free and numpy-free: ``lqgame init`` checks its NAME with this)."""

from .errors import GameError

__all__ = ['check_name', 'safe_name', 'free_name']


def safe_name(value, prefix='p', taken=()):
    """Return a valid name close to ``value`` and not in ``taken`` (for the hint)."""
    text = ''.join(ch if ch.isascii() and ch.isalnum() else '_' for ch in str(value))
    return free_name(text if text[:1].isalpha() else prefix + text, taken)


def free_name(name, taken=()):
    """Return ``name``, or ``name`` with the first number appended that is not in ``taken``."""
    if name not in taken:
        return name
    k = 2
    while f'{name}{k}' in taken:
        k += 1
    return f'{name}{k}'


def check_name(value, where, prefix='p', taken=(), example=None):
    """
    ``value`` if it is a valid player or game name, else a :class:`GameError` with a valid example.

    A name starts with an ASCII letter and has only letters, digits and ``_``
    (it becomes part of ROS topic names). The example in the hint avoids
    the names in ``taken`` (the other players'), so that it can be used as is;
    ``example``, if given, is the one to show (e.g. the name the game's other
    data expect), else one derived from ``value``.
    """
    if not isinstance(value, str) or not value:
        shown = '' if isinstance(value, str) else f', got {value!r}'
        if example is None:
            # 7 -> 'p7'
            example = (safe_name(value, prefix, taken) if isinstance(value, (int, float)) and
                       not isinstance(value, bool) else free_name(f'{prefix}1', taken))
        raise GameError(where, f'must be a non-empty string{shown}', f'e.g. {example!r}')
    if not value.isascii() or not all(ch.isalnum() or ch == '_'
                                      for ch in value) or not value[0].isalpha():
        raise GameError(where,
                        f'{value!r} must start with a letter and use only letters, digits and _ '
                        '(it becomes a ROS topic name)',
                        f'e.g. {example or safe_name(value, prefix, taken)!r}')
    return value

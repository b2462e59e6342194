"""Player and game names (ROS-free and numpy-free: ``lqgame init`` checks its NAME with this)."""

from .errors import GameError

__all__ = ['check_name', 'safe_name']


def safe_name(value, prefix='p'):
    """A valid name close to ``value`` (for the hint)."""
    text = ''.join(ch if ch.isascii() and ch.isalnum() else '_' for ch in str(value))
    return text if text[:1].isalpha() else prefix + text


def check_name(value, where, prefix='p'):
    """``value`` if it is a valid player or game name, else a :class:`GameError` with a valid example.

    A name starts with an ASCII letter and has only letters, digits and ``_``
    (it becomes part of ROS topic names).
    """
    if not isinstance(value, str) or not value:
        shown = '' if isinstance(value, str) else f', got {value!r}'
        example = safe_name(value, prefix) if isinstance(value, (int, float)) and not isinstance(value, bool) \
            else f'{prefix}1'
        raise GameError(where, f'must be a non-empty string{shown}', f'e.g. {example!r}')
    if not value.isascii() or not all(ch.isalnum() or ch == '_' for ch in value) or not value[0].isalpha():
        raise GameError(where, f'{value!r} must start with a letter and use only letters, digits and _ '
                        '(it becomes a ROS topic name)', f'e.g. {safe_name(value, prefix)!r}')
    return value

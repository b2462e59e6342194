"""The command line's bad-input error: an invalid argument (one kind of :class:`InputError`)."""

from ..core.errors import InputError

__all__ = ['UsageError']


class UsageError(InputError):
    """An invalid command-line argument; ``field`` is the option as typed (``--horizon``)."""

    def __init__(self, field, reason, hint=None):
        super().__init__(field, reason, hint, flag=field)

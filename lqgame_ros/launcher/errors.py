"""The launcher's bad-input error: an invalid run option (one kind of :class:`InputError`)."""

from ..core.errors import InputError

__all__ = ['RunConfigError']


class RunConfigError(InputError):
    """
    An invalid run option: stages, timeouts, domain ids, executors, recording paths...

    Raised by the launcher (:class:`lqgame_ros.launcher.RunConfig`, the domain
    leases) before any process starts; ``flag`` names the ``lqgame run``
    option of the field.
    """

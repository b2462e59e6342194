"""
The stall watch of a node process: CPython's faulthandler as the watchdog of its executor.

A callback that never returns (a write to a pipe nobody reads, a publish that
blocks in the middleware) or an executor that stops running callbacks would
stop a node without a word: no log line, no event, its peers and its
launcher left waiting. :class:`StallWatch` turns that into an exit with the
evidence. The node re-arms it from a timer (its executor's heartbeat); when
it has not been re-armed for ``timeout_s``, faulthandler's own thread, which
needs no GIL, writes every thread's Python stack on stdout (the node's log
under the launcher, which names the stall from it:
:func:`lqgame_ros.launcher.processes.node_error`) and the process exits
with 1. faulthandler has one such watch per process.
"""

import faulthandler
import math
import sys
import time

__all__ = ['StallWatch', 'REARM_S', 'check_stall_timeout']

# re-armed at most this often (s): each arming starts a thread of faulthandler's
REARM_S = 1.0


def check_stall_timeout(value, field='stall_timeout_s'):
    """Return ``value`` (s), or raise :class:`~.params.ParameterError` unless it is >= 0."""
    from .params import ParameterError
    if not value >= 0 or not math.isfinite(value):
        raise ParameterError(field, f'must be a number >= 0, got {value}',
                             f'e.g. -p {field}:=30.0 (0: never)')
    return value


class StallWatch:
    """
    Exit with every thread's Python stack when :meth:`arm` is not called for ``timeout_s``.

    Parameters
    ----------
    timeout_s : float
        The longest time without a heartbeat (0: no watch).
    clock : callable, optional
        Monotonic seconds.

    """

    def __init__(self, timeout_s, clock=time.monotonic):
        self.timeout_s, self.clock = timeout_s, clock
        self.armed = None  # when it was last armed (None: not armed)

    def arm(self):
        """(Re)start the watch: the executor's heartbeat (cheap; it re-arms once a second)."""
        now = self.clock()
        if not self.timeout_s or (self.armed is not None and now - self.armed < REARM_S):
            return
        for out in (sys.stdout, sys.__stdout__):
            try:
                faulthandler.dump_traceback_later(self.timeout_s, exit=True, file=out)
            except (AttributeError, ValueError, OSError):  # no file descriptor (captured)
                continue
            self.armed = now
            return

    def disarm(self):
        """Stop the watch (the node is finishing)."""
        if self.armed is not None:
            faulthandler.cancel_dump_traceback_later()
            self.armed = None

"""
The life of a node process: its executor, spinning its nodes until they finish, its end.

:func:`run_nodes` is the one place with the rclpy life-cycle boilerplate
(init, build, spin, close, destroy, shutdown); :func:`run_node` runs one node
in its own process and :func:`node_main` is the body of a node's ``main``.
:func:`make_executor` picks the executor (``LQGAME_EXECUTOR``),
:func:`die_with_parent` ties a node process to the launcher and :func:`leave`
ends it.
"""

import ctypes
import faulthandler
import os
import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.task import Future

from ..core.errors import GameError, InputError
from ..protocol import wire
from .params import check_command_line, parameter_error_text

__all__ = ['EXECUTOR_ENV', 'DEFAULT_EXECUTOR', 'default_executor', 'make_executor', 'run_node',
           'run_nodes', 'node_main', 'die_with_parent', 'leave', 'PARENT_ENV',
           'TEARDOWN_TIMEOUT_S']

PARENT_ENV = 'LQGAME_PARENT_PID'
TEARDOWN_TIMEOUT_S = 5.0

EXECUTOR_ENV = 'LQGAME_EXECUTOR'


# The EventsExecutor is the default: the lockstep is CPU-bound on a small machine (every node its
# own process) and it halves the CPU per stage; the runtime and reliability suites pass with
# either. ``LQGAME_EXECUTOR=single`` (or ``lqgame run --executor single``) selects rclpy's
# SingleThreadedExecutor.
DEFAULT_EXECUTOR = 'events'


def default_executor():
    """
    Return the executor kind the nodes use.

    ``LQGAME_EXECUTOR`` if set, else :data:`DEFAULT_EXECUTOR`.
    """
    return os.environ.get(EXECUTOR_ENV) or DEFAULT_EXECUTOR


def make_executor():
    """
    Return the nodes' executor.

    rclpy's C++ ``EventsExecutor`` (default) or, with ``LQGAME_EXECUTOR=single``, the
    ``SingleThreadedExecutor``.

    The lockstep path is a handful of callbacks per stage, so executor
    overhead dominates: the EventsExecutor (rclpy 7.1, ``rclpy.experimental``)
    needs about half the CPU per stage and plays the paper example about 2x
    faster (``python -m lqgame_ros.benchmarks --only lockstep``). It is
    experimental, and two of its quirks are worked around here: its
    ``spin_until_future_complete`` without a timeout never runs timers (both
    executors are driven by ``spin_once`` with a timeout), and its teardown
    can hang (so with it, nodes skip the executor's shutdown and leave with
    ``os._exit`` once everything is saved).
    """
    kind = default_executor()
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind != 'single':
        raise GameError(EXECUTOR_ENV, f"must be 'events' or 'single', got {kind!r}")
    return SingleThreadedExecutor()


def run_node(node_class, args=None, name=None):
    """
    Run ``node_class()`` until it finishes or a signal arrives; return the exit code.

    One node in its own process: :func:`run_nodes` with one factory.
    """
    return run_nodes([node_class], args, name)


def run_nodes(factories, args=None, name=None, main=-1):
    """
    Run the nodes ``factories`` build, in one executor, until every one has finished.

    Return an exit code.

    The one place with the rclpy life-cycle boilerplate (Jazzy has no
    ``with rclpy.init()``): init, build the nodes in order, spin them, and
    for each node once it has finished (or in ``finally`` after a signal)
    its :meth:`~.common.LqgameNode.close` and ``destroy_node``, then ``try_shutdown``.
    With the SingleThreadedExecutor a node leaves the executor as soon as it
    finishes, as its process would exit: the nodes still running see it go
    (the plant waits for the players and the recorder to leave before it
    does). The EventsExecutor keeps every node until the last one finishes
    (destroying a node while it spins is not safe), so those waits end on
    their one-second bounds instead.

    Parameters
    ----------
    factories : sequence of callable
        Each returns one :class:`~.common.LqgameNode` (a node class, or a
        ``functools.partial`` of one with its name and parameters).
    args : list of str, optional
        The process's command line for ``rclpy.init``.
    name : str, optional
        The logger of an error before any node exists.
    main : int, optional
        The node whose exit code is the result (default: the last built).

    Returns
    -------
    int
        The ``main`` node's exit code; 2 (bad input) if a node's parameters
        or game file are refused (:class:`InputError`, ``ValueError`` from a
        constructor: one line in that node's log).

    """
    rclpy.init(args=args)
    nodes, retired, executor = [], [], None
    try:
        executor = make_executor()
        wake = _Wake()
        if not _build_nodes(factories, name, executor, wake, nodes):
            return wire.EXIT_BAD_INPUT
        main_node = nodes[main]
        _spin(nodes, main_node, executor, wake, retired)
        return main_node.exit_code if main_node.exit_code is not None else wire.EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        main_node = nodes[main] if len(nodes) == len(factories) else None
        if main_node is None:
            return wire.EXIT_INTERRUPTED
        if main_node.exit_code is not None:
            return main_node.exit_code
        return main_node.interrupted_exit_code
    finally:
        _tear_down([n for n in nodes if n not in retired], executor)


def _events(executor):
    """Return True for the EventsExecutor (anything but the SingleThreadedExecutor)."""
    return executor is not None and not isinstance(executor, SingleThreadedExecutor)


class _Wake:
    """
    A future any node's end completes: the EventsExecutor's spin returns on it.

    A done callback of every node's ``finished``; :meth:`renew` gives a new
    future once it is done.
    """

    def __init__(self):
        self.future = Future()

    def __call__(self, _future):
        if not self.future.done():
            self.future.set_result(None)

    def renew(self):
        """Replace the future if it is done."""
        if self.future.done():
            self.future = Future()


def _build_nodes(factories, name, executor, wake, nodes):
    """
    Build the nodes in order, each added to ``nodes`` and to the executor.

    Parameters
    ----------
    factories : sequence of callable
        As :func:`run_nodes` takes them.
    name : str or None
        The logger of an error before any node exists.
    executor : rclpy.executors.Executor
        The executor the nodes spin in.
    wake : _Wake
        Completed when a node finishes.
    nodes : list
        Gets each node built (the caller tears them down, also after a refusal).

    Returns
    -------
    bool
        False if a factory refused its parameters or game (logged as one line).

    """
    for factory in factories:
        try:
            node = factory()
        except (InputError, ValueError, ParameterException) as err:
            rclpy.logging.get_logger(_factory_name(factory, name)).error(
                parameter_error_text(err))
            return False
        nodes.append(node)
        node.finished.add_done_callback(wake)
        executor.add_node(node)
    return True


def _spin(nodes, main_node, executor, wake, retired):
    """
    Spin ``nodes`` until every one has finished.

    With the SingleThreadedExecutor a node other than ``main_node`` is
    retired (closed, destroyed, added to ``retired``) once it finishes.

    Raises
    ------
    ExternalShutdownException
        A signal shut rclpy down (rclpy's SIGINT/SIGTERM handler).

    """
    events = _events(executor)
    running = list(nodes)
    while running:
        if not rclpy.ok():  # shut down by a signal (rclpy's SIGINT/SIGTERM handler)
            raise ExternalShutdownException()
        # The EventsExecutor runs callbacks in C++ until a node finishes (or a second has
        # passed) instead of coming back here after each one (a return to Python, rclpy.ok()
        # and a new spin per message). rclpy's executor loops in Python either way: spin_once
        # as before.
        try:
            if events:
                executor.spin_until_future_complete(wake.future, timeout_sec=1.0)
            else:
                executor.spin_once(timeout_sec=1.0)
        except _InvalidHandle:
            # an event of a node retired since (SingleThreadedExecutor only): stale, the others
            # go on
            if not retired:
                raise
        wake.renew()
        for node in [n for n in running if n.finished.done()]:
            running.remove(node)
            if node is not main_node and not events:
                retired.append(node)
                _retire(node, executor)
            # With the EventsExecutor a finished node stays in the executor until the end:
            # destroying it while the executor runs can crash the process (it may still hold
            # events for the node's entities). It has done its work, and the nodes still
            # running wait at most a second for it to leave (the plant's and the recorder's
            # drains).


def _tear_down(left, executor):
    """Close the nodes ``left``, destroy them, shut the executor and rclpy down."""
    events = _events(executor)
    try:
        for node in left:
            node.close()
    finally:
        # Fast DDS 2.14 can deadlock in destroy_participant when peers leave at that moment
        # (a discovery callback and the teardown take the same locks in opposite orders). The
        # nodes' work is done and saved by now, so a C-level watchdog (it needs no GIL) ends
        # the process rather than let it hang.
        faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S, exit=True)
        try:
            for node in left:
                if executor is not None and not events:
                    executor.remove_node(node)
                node.destroy_node()
            if executor is not None and not events:
                executor.shutdown()
            rclpy.try_shutdown()
        finally:
            faulthandler.cancel_dump_traceback_later()


def _invalid_handle():
    from rclpy.impl.implementation_singleton import rclpy_implementation
    return rclpy_implementation.InvalidHandle


_InvalidHandle = _invalid_handle()


def _retire(node, executor):
    """
    Return a node that finished before the others: close it and take it out of the process.

    As if it exited.
    """
    try:
        node.close()
    finally:
        executor.remove_node(node)
        node.destroy_node()


def _factory_name(factory, default):
    """
    Return the node name a factory builds.

    Its ``node_name`` keyword or first argument; for an error line.
    """
    kw = getattr(factory, 'keywords', None) or {}
    fargs = getattr(factory, 'args', None) or ()
    return kw.get('node_name') or (fargs[0] if fargs and isinstance(fargs[0], str)
                                   else None) or default or 'lqgame'


def die_with_parent():
    """Start by the launcher (``LQGAME_PARENT_PID`` set): get SIGTERM when it dies (Linux)."""
    parent = os.environ.get(PARENT_ENV)
    if not parent or not sys.platform.startswith('linux'):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):  # the launcher died before prctl took effect
        sys.exit(wire.EXIT_INTERRUPTED)


def node_main(node_class, args=None, name=None, params=(), summary=''):
    """
    Body of a node's ``main``: run it with ``sys.argv`` by default; returns the exit code.

    ``params`` (the node's :class:`~.params.Param` table) and ``summary`` serve ``--help``.
    """
    argv = sys.argv if args is None else args
    prog = (name or 'lqgame_node').replace('_', '-')  # lqgame-plant, the executable's name
    early = check_command_line(argv, prog, params, summary)
    if early is not None:
        return early
    die_with_parent()
    return leave(run_node(node_class, argv, name))


def leave(code):
    """
    Return the end of a node process.

    ``code``, or with the EventsExecutor ``os._exit(code)`` at once (its own teardown can hang in
    rclpy 7.1: interpreter finalisation is skipped).
    """
    if default_executor() == 'events':
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code

"""
rclpy glue shared by the nodes: QoS profiles, declared parameters, ``run_node``.

Every node declares its parameters as a table of :class:`Param` (name,
default, meaning); :meth:`LqgameNode.declare_all` declares them and refuses
an override the node does not declare (with the closest real name), and
:func:`node_main` answers ``--help`` from the same table and refuses
arguments given without ``--ros-args``.
"""

import ctypes
import faulthandler
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from types import SimpleNamespace

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from ..core.errors import GameError, InputError, did_you_mean
from ..core.game import parse_horizon
from ..protocol import wire

__all__ = ['qos_profile', 'LATCHED_QOS', 'STATUS_QOS', 'STREAM_QOS', 'HELLO_QOS', 'LqgameNode',
           'run_node',
           'run_nodes', 'node_main', 'Param', 'ParameterError', 'parse_horizon_param', 'help_text',
           'run_id_param', 'key_param']


# a node that cannot start waits this long at most for a plant to take its report
FAILED_WAIT_S = 10.0
FAILED_ALONE_S = 5.0  # ... and this long if it sees no other node on its domain


class ParameterError(InputError):
    """
    A node parameter that cannot be used.

    Wrong type or value, undeclared, required and missing.
    """


def run_id_param(value, field='run_id'):
    """
    Return the ``run_id`` parameter: ``None`` if empty, else a valid run id.

    Raises
    ------
    ParameterError
        Not 1-64 letters, digits, ``_`` or ``-``.

    """
    from ..protocol.codec import RUN_ID_RE, new_run_id
    if value in ('', None):
        return None
    text = str(value)
    if not RUN_ID_RE.fullmatch(text):
        raise ParameterError(field,
                             f'{text[:40]!r} is not a run id (1-64 letters, digits, _ or -)',
                             f'e.g. -p {field}:={new_run_id()}')
    return text


def key_param(path, field='key_file'):
    """Return the key of the ``key_file`` parameter (``None`` if empty)."""
    from ..protocol.auth import read_key_file
    return read_key_file(path, field) if path else None


@dataclass(frozen=True)
class Param:
    """
    One declared node parameter.

    Attributes
    ----------
    name : str
    default : bool, int, float, str or list
        Its type is the parameter's type; ``kind`` refines it.
    description : str
        One line for ``--help``.
    kind : str, optional
        ``'double'`` (a float that also takes an integer, ``-p timeout_s:=5``),
        ``'any'`` (several types: ``horizon`` is 3 or 'inf'), else the default's type.
    required : bool, optional
        Refused when empty.
    example : str, optional
        A value for the hints (``config/paper_example.yaml``).

    """

    name: str
    default: object
    description: str
    kind: str = ''
    required: bool = False
    example: str = ''

    @property
    def type_name(self):
        if self.kind:
            return self.kind
        return {bool: 'bool', int: 'int', float: 'double', str: 'string',
                list: 'list'}.get(type(self.default), 'any')


# rclpy declares these itself on every node.
_BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')

_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE,
                'best_effort': ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {'volatile': DurabilityPolicy.VOLATILE,
               'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}
_HISTORY = {'keep_last': HistoryPolicy.KEEP_LAST, 'keep_all': HistoryPolicy.KEEP_ALL}


def qos_profile(spec):
    """Return the rclpy QoSProfile of a QoS dict (history, depth, reliability, durability)."""
    return QoSProfile(history=_HISTORY[spec.get('history', 'keep_last')],
                      depth=int(spec.get('depth', 10)),
                      reliability=_RELIABILITY[spec.get('reliability', 'reliable')],
                      durability=_DURABILITY[spec.get('durability', 'volatile')])


LATCHED_QOS = qos_profile(wire.QOS['latched'])
HELLO_QOS = qos_profile(wire.QOS['hello'])
STATUS_QOS = qos_profile(wire.QOS['status'])
STREAM_QOS = qos_profile(wire.QOS['stream'])


def parse_horizon_param(value, where='horizon'):
    """``horizon`` parameter: ``''`` -> ``None`` (the game file's), else int or ``'inf'``."""
    if isinstance(value, str) and not value.strip():
        return None
    if isinstance(value, float) and math.isinf(value) and value > 0:
        return math.inf
    return parse_horizon(value, where)


class LqgameNode(Node):
    """
    A node that ends itself: ``finish(code)`` completes ``finished`` and sets ``exit_code``.

    Subclasses may override :meth:`close` (called in ``run_node``'s ``finally``
    before ``destroy_node``) and :attr:`interrupted_exit_code`.
    """

    interrupted_exit_code = wire.EXIT_INTERRUPTED

    def __init__(self, name, *, colocated=(), **kwargs):
        # Lean wait sets (every entity of the node is in the wait set of every spin): no parameter
        # services (parameters come from the command line and never change; there is no `ros2
        # param` here) and, in create_publisher/create_subscription, no default QoS event handlers.
        kwargs.setdefault('start_parameter_services', False)
        super().__init__(name, **kwargs)
        self.finished = Future()
        self.exit_code = None
        # the names of the nodes sharing this process (a container)
        self.colocated = frozenset(colocated)

    def readers_elsewhere(self, topic):
        """
        Subscribe of ``topic`` other than this node and the nodes of its own process.

        At the end of a run a node waits for the others to leave before it does, so that
        participants are not all torn down at once; nodes in one container share a participant
        and stay in its executor until the last one is done, so they are not waited for.
        """
        me = self.get_name()
        return sum(1 for info in self.get_subscriptions_info_by_topic(topic)
                   if info.node_name != me and info.node_name not in self.colocated)

    # The default event handlers (incompatible QoS / type warnings, two waitables per publisher and
    # subscription) cost the SingleThreadedExecutor about 7 us per entity on every spin: half its
    # overhead per callback in the plant. Every lqgame stream uses the contract's QoS and type, and
    # a peer that does not is caught by the handshake anyway (it never matches, so the plant's
    # start-up names the missing subscriber). Callbacks the node asks for (``matched``) are kept.
    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        return super().create_publisher(*args, event_callbacks=_lean(event_callbacks,
                                                                     PublisherEventCallbacks),
                                        **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        return super().create_subscription(
            *args, event_callbacks=_lean(event_callbacks, SubscriptionEventCallbacks), **kwargs)

    def declare_all(self, params):
        """
        Declare every :class:`Param` of ``params``; return their values as a namespace.

        Refuses (:class:`ParameterError`) an override of a parameter that is
        not in ``params`` (a typo: ``horizn:=3``), a required parameter left
        empty, and a double given as text.
        """
        values = {}
        for p in params:
            dynamic = p.kind in ('double', 'any')
            default = float(p.default) if p.kind == 'double' else p.default
            desc = ParameterDescriptor(description=p.description, dynamic_typing=dynamic)
            value = self.declare_parameter(p.name, default, desc).value
            if p.kind == 'double':
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ParameterError(p.name, f'must be a number, got {value!r}',
                                         f'e.g. -p {p.name}:={default!r}')
                value = float(value)
            if p.required and value in ('', None):
                raise ParameterError(p.name, f'parameter is required ({p.description})',
                                     f'e.g. --ros-args -p {p.name}:={p.example or "VALUE"}')
            values[p.name] = value
        declared = {p.name for p in params}
        for name in sorted(self._parameter_overrides):
            if name in declared or name in _BUILTIN_PARAMETERS or name.startswith(
                    'qos_overrides.'):
                continue
            near = did_you_mean(name, sorted(declared))
            raise ParameterError(name, f'{self.get_name()} has no such parameter',
                                 (f'did you mean {near!r}? ' if near else '')
                                 + f'(--help lists them: {", ".join(p.name for p in params)})')
        return SimpleNamespace(**values)

    def start_or_report(self, role, init):
        """
        Run ``init()``; if it refuses its input, say so on /lqgame/failed, then raise.

        A node process that cannot start tells its run's plant why before it
        exits (``docs/protocol.md``, "Failures"); nodes of a container do not
        (the container exits with the line at once).
        """
        try:
            init()
        except (InputError, ValueError, ParameterException) as err:
            if not self.colocated:
                reason = 'game' if isinstance(err, GameError) else 'parameter'
                self.report_failure(role, reason, parameter_error_text(err))
            raise

    def report_failure(self, role, reason, detail, wait_s=FAILED_WAIT_S):
        """
        Publish a ``failed`` message and wait (at most ``wait_s``) until a plant has it.

        Parameters
        ----------
        role : str
            ``'plant'``, ``'player'`` or ``'recorder'``.
        reason : str
            One of :data:`lqgame_ros.protocol.handshake.FAILED_REASONS`.
        detail : str
            The node's one line.
        wait_s : float, optional
            The longest wait for a plant to receive the message (s).

        """
        from rclpy.duration import Duration
        from std_msgs.msg import String
        from ..protocol.codec import RUN_ID_RE
        from ..protocol.events import json_text
        run_id = getattr(self, 'run_id', None) or self._override('run_id')
        msg = {'node': self.get_name(), 'role': role}
        player = self._override('player') if role == 'player' else None
        if player:
            msg['player'] = player
        if run_id and RUN_ID_RE.fullmatch(run_id):
            msg['run_id'] = run_id
        msg.update(reason=reason, detail=str(detail)[:500])
        key = getattr(self, 'key', None)
        pub = self.create_publisher(String, wire.FAILED_TOPIC, HELLO_QOS)
        pub.publish(String(data=json_text(msg, wire.FAILED_TOPIC, key)))
        start = time.monotonic()
        while time.monotonic() < start + wait_s and pub.get_subscription_count() < 1:
            # no executor spins here: DDS matches in its own threads. Alone on the domain after
            # FAILED_ALONE_S, nobody will take the report: leave.
            if time.monotonic() > start + FAILED_ALONE_S and not self._others_on_domain():
                break
            time.sleep(0.05)
        if pub.get_subscription_count():
            pub.wait_for_all_acked(Duration(seconds=min(FAILED_ALONE_S, wait_s)))

    def _others_on_domain(self):
        me = self.get_name()
        return any(name != me and name not in self.colocated for name in self.get_node_names())

    def _override(self, name):
        """Return the text of a parameter given on the command line (``None`` if not given)."""
        param = self._parameter_overrides.get(name)
        value = getattr(param, 'value', None)
        return str(value) if value not in (None, '') else None

    def finish(self, code=0):
        if self.exit_code is None:
            self.exit_code = code
        if not self.finished.done():
            self.finished.set_result(code)

    def close(self):
        """Release resources (always called once, also after a signal)."""


def _lean(callbacks, cls):
    """``callbacks`` (or an empty set of them) without rclpy's default handlers."""
    if callbacks is None:
        return cls(use_default_callbacks=False)
    callbacks.use_default_callbacks = False
    return callbacks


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


_TYPE_EXAMPLES = {'DOUBLE': 'write it with a decimal point, e.g. -p {name}:=1.0',
                  'INTEGER': 'e.g. -p {name}:=10',
                  'BOOL': 'e.g. -p {name}:=true',
                  'STRING': "quote a value that would read as a number or a bool, e.g. -p "
                            "{name}:=\"'3'\""}


def parameter_error_text(err):
    """
    One line for a refused node parameter, in the CLI's ``<field>: <fact>; <what to do>`` style.

    rclpy's own type error (``Trying to set parameter 'x' to '3' of type
    'INTEGER', expecting type 'STRING'``) becomes ``x: expected a STRING, got
    3 (INTEGER); quote ...``; other errors are passed through.
    """
    from rclpy.exceptions import InvalidParameterTypeException
    if isinstance(err, InvalidParameterTypeException):
        import re
        found = re.match(r"Trying to set parameter '([^']*)' to '(.*)' of type '(\w+)', expecting "
                         r"type "
                         r"'(?:Type\.)?(\w+)'", str(err.args[0]) if err.args else '')
        if found:
            name, value, given, expected = found.groups()
            hint = _TYPE_EXAMPLES.get(expected,
                                      'see the node\'s parameters in its module docstring')
            return (f'{name}: expected a {expected}, got {value} ({given}); '
                    f'{hint.format(name=name)}')
    return str(err)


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
    its :meth:`~LqgameNode.close` and ``destroy_node``, then ``try_shutdown``.
    With the SingleThreadedExecutor a node leaves the executor as soon as it
    finishes, as its process would exit: the nodes still running see it go
    (the plant waits for the players and the recorder to leave before it
    does). The EventsExecutor keeps every node until the last one finishes
    (destroying a node while it spins is not safe), so those waits end on
    their one-second bounds instead.

    Parameters
    ----------
    factories : sequence of callable
        Each returns one :class:`LqgameNode` (a node class, or a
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
    nodes, executor = [], None
    code = wire.EXIT_OK
    wake = [Future()]
    retired = []

    def woken(_future):
        if not wake[0].done():
            wake[0].set_result(None)
    try:
        executor = make_executor()
        events = not isinstance(executor, SingleThreadedExecutor)
        for factory in factories:
            try:
                node = factory()
            except (InputError, ValueError, ParameterException) as err:
                rclpy.logging.get_logger(_factory_name(factory,
                                                       name)).error(parameter_error_text(err))
                return wire.EXIT_BAD_INPUT
            nodes.append(node)
            node.finished.add_done_callback(woken)
            executor.add_node(node)
        main_node = nodes[main]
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
                    executor.spin_until_future_complete(wake[0], timeout_sec=1.0)
                else:
                    executor.spin_once(timeout_sec=1.0)
            except _InvalidHandle:
                # an event of a node retired since (SingleThreadedExecutor only): stale, the others
                # go on
                if not retired:
                    raise
            if wake[0].done():
                wake[0] = Future()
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
        code = main_node.exit_code if main_node.exit_code is not None else wire.EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        main_node = nodes[main] if len(nodes) == len(factories) else None
        if main_node is None:
            code = wire.EXIT_INTERRUPTED
        elif main_node.exit_code is not None:
            code = main_node.exit_code
        else:
            code = main_node.interrupted_exit_code
    finally:
        events = executor is not None and not isinstance(executor, SingleThreadedExecutor)
        left = [n for n in nodes if n not in retired]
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
    return code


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


PARENT_ENV = 'LQGAME_PARENT_PID'
TEARDOWN_TIMEOUT_S = 5.0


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


def help_text(prog, params, summary):
    """
    ``--help`` of a node: usage, then one line per :class:`Param`.

    Name, type, default, meaning.
    """
    width = max(len(p.name) for p in params)
    lines = [f'usage: {prog} [--help] --ros-args [--params-file FILE] [-p NAME:=VALUE ...]', '',
             summary, '',
             'parameters:']
    for p in params:
        default = 'required' if p.required else f'default {p.default!r}'
        lines.append(f'  {p.name:<{width}}  {p.type_name:<6}  {p.description} ({default})')
    example = ' '.join(f'-p {p.name}:={p.example}' for p in params if p.required and p.example)
    lines += ['', f'example: {prog} --ros-args ' + example]
    return '\n'.join(lines).rstrip() + '\n'


def check_command_line(argv, prog, params, summary):
    """
    ``--help`` (print, exit 0) and arguments meant for ROS given without ``--ros-args`` (exit 2).

    Returns an exit code, or ``None`` to go on.
    """
    args = list(argv[1:])
    ours = args[:args.index('--ros-args')] if '--ros-args' in args else args
    if '-h' in ours or '--help' in ours:
        sys.stdout.write(help_text(prog, params, summary))
        return wire.EXIT_OK
    stray = [a for a in ours if a in ('-p', '--param', '--params-file', '-r', '--remap')
             or ':=' in a]
    if stray:
        fixed = ' '.join(f'-p {a}' if ':=' in a
                         and (k == 0 or ours[k - 1] not in ('-p', '--param', '-r', '--remap'))
                         else a for k, a in enumerate(ours))
        sys.stderr.write(f'{prog}: {" ".join(ours)[:80]!r} outside --ros-args; did you forget '
                         '--ros-args? '
                         f'e.g. {prog} --ros-args {fixed[:120]}\n')
        return wire.EXIT_BAD_INPUT
    if ours:
        sys.stderr.write(f'{prog}: unexpected argument {ours[0]!r}; node parameters go after '
                         '--ros-args '
                         f'(-p NAME:=VALUE); {prog} --help lists them\n')
        return wire.EXIT_BAD_INPUT
    return None


def node_main(node_class, args=None, name=None, params=(), summary=''):
    """
    Body of a node's ``main``: run it with ``sys.argv`` by default; returns the exit code.

    ``params`` (the node's :class:`Param` table) and ``summary`` serve ``--help``.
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

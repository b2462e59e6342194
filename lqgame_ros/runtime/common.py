"""rclpy glue shared by the nodes: QoS profiles, parameters, messages, ``run_node``."""

import ctypes
import faulthandler
import math
import os
import signal
import struct
import sys

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import JointState

from ..core.errors import GameError
from ..core.game import parse_horizon
from ..protocol import wire

__all__ = ['qos_profile', 'LATCHED_QOS', 'STATUS_QOS', 'STREAM_QOS', 'LqgameNode', 'run_node',
           'vector_msg', 'VectorCodec', 'parse_x0_param', 'parse_horizon_param']

_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {'volatile': DurabilityPolicy.VOLATILE, 'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}
_HISTORY = {'keep_last': HistoryPolicy.KEEP_LAST, 'keep_all': HistoryPolicy.KEEP_ALL}


def qos_profile(spec):
    """rclpy QoSProfile of a QoS dict (history, depth, reliability, durability)."""
    return QoSProfile(history=_HISTORY[spec.get('history', 'keep_last')], depth=int(spec.get('depth', 10)),
                      reliability=_RELIABILITY[spec.get('reliability', 'reliable')],
                      durability=_DURABILITY[spec.get('durability', 'volatile')])


LATCHED_QOS = qos_profile(wire.QOS['latched'])
STATUS_QOS = qos_profile(wire.QOS['status'])
STREAM_QOS = qos_profile(wire.QOS['stream'])


def vector_msg(frame_id, names):
    """A JointState to reuse for one stream: frame and component names set once."""
    msg = JointState()
    msg.header.frame_id = frame_id
    msg.name = list(names)
    return msg


class VectorCodec:
    """One stream's JointState as CDR bytes: the lockstep path publishes and takes raw messages.

    A stream's ``frame_id``, labels (``name``) and size never change, so its
    messages are one template in which only the stage (``header.stamp.sec``)
    and the values differ. :meth:`encode` fills the template (about 0.4 us;
    rclpy's message conversion and serialization take about 6 us, and 11 us
    the other way); the bytes are plain little-endian CDR of
    sensor_msgs/JointState (``velocity`` and ``effort`` empty, zero padding),
    which ``Publisher.publish`` sends as they are. :meth:`match` is the
    receiving side's shortcut: the stage and the values of a message that is
    byte for byte such a message with ``nanosec`` 0, else ``None`` (the caller
    then deserializes it and applies its full checks).
    """

    _HEAD = b'\x00\x01\x00\x00'  # CDR, little endian
    _STAMP = struct.Struct('<iI')

    def __init__(self, frame_id, names, size):
        body = bytearray(8)  # header.stamp

        def align(n):
            body.extend(bytes(-len(body) % n))

        def string(text):
            raw = text.encode('utf-8') + b'\0'
            align(4)
            body.extend(struct.pack('<I', len(raw)) + raw)

        string(frame_id)
        align(4)
        body.extend(struct.pack('<I', len(names)))
        for name in names:
            string(name)
        align(4)
        body.extend(struct.pack('<I', size))
        if size:
            align(8)
        at = len(self._HEAD) + len(body)
        body.extend(bytes(8 * size))
        body.extend(bytes(8))  # velocity and effort: empty
        self._buf = bytearray(self._HEAD + body)
        self._values = np.frombuffer(self._buf, dtype='<f8', count=size, offset=at)
        self._fixed = bytes(self._buf[12:at])  # frame_id, names, size: what must match
        self._at, self._size, self._len = at, size, len(self._buf)

    def encode(self, t, values):
        """The CDR bytes of this stream's message for stage ``t`` with ``values`` (length ``size``)."""
        self._STAMP.pack_into(self._buf, 4, t, 0)
        self._values[:] = values
        return bytes(self._buf)

    def match(self, data):
        """``(t, values)`` if ``data`` is exactly this stream's message with ``nanosec`` 0, else ``None``.

        ``values`` is a read-only float array over ``data``.
        """
        if (len(data) != self._len or data[12:self._at] != self._fixed or data[:4] != self._HEAD
                or data[-8:] != b'\0\0\0\0\0\0\0\0'):
            return None
        t, nanosec = self._STAMP.unpack_from(data, 4)
        if nanosec:
            return None
        return t, np.frombuffer(data, dtype='<f8', count=self._size, offset=self._at)


def parse_x0_param(value, where='x0'):
    """``x0`` parameter: empty (``''`` or ``[]``) -> ``None``; a list of numbers or ``'1,2,3'``."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    if isinstance(value, str):
        try:
            return [float(v) for v in value.strip().strip('[]').split(',')]
        except ValueError:
            raise GameError(where, f'expected a list of numbers, got {value!r}') from None
    values = list(value)
    if not values:
        return None
    if any(isinstance(v, (bool, str)) for v in values):
        raise GameError(where, f'expected a list of numbers, got {values!r}')
    return [float(v) for v in values]


def parse_horizon_param(value, where='horizon'):
    """``horizon`` parameter: ``''`` -> ``None`` (the game file's), else int or ``'inf'``."""
    if isinstance(value, str) and not value.strip():
        return None
    if isinstance(value, float) and math.isinf(value) and value > 0:
        return math.inf
    return parse_horizon(value, where)


class LqgameNode(Node):
    """A node that ends itself: ``finish(code)`` completes ``finished`` and sets ``exit_code``.

    Subclasses may override :meth:`close` (called in ``run_node``'s ``finally``
    before ``destroy_node``) and :attr:`interrupted_exit_code`.
    """

    interrupted_exit_code = wire.EXIT_INTERRUPTED

    def __init__(self, name, **kwargs):
        # Lean wait sets (every entity of the node is in the wait set of every spin): no parameter
        # services (parameters come from the command line and never change; there is no `ros2
        # param` here) and, in create_publisher/create_subscription, no default QoS event handlers.
        kwargs.setdefault('start_parameter_services', False)
        super().__init__(name, **kwargs)
        self.finished = Future()
        self.exit_code = None

    # The default event handlers (incompatible QoS / type warnings, two waitables per publisher and
    # subscription) cost the SingleThreadedExecutor about 7 us per entity on every spin: half its
    # overhead per callback in the plant. Every lqgame stream uses the contract's QoS and type, and
    # a peer that does not is caught by the handshake anyway (it never matches, so the plant's
    # start-up names the missing subscriber). Callbacks the node asks for (``matched``) are kept.
    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        return super().create_publisher(*args, event_callbacks=_lean(event_callbacks, PublisherEventCallbacks),
                                        **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        return super().create_subscription(
            *args, event_callbacks=_lean(event_callbacks, SubscriptionEventCallbacks), **kwargs)

    def param(self, name, default, description, dynamic=False):
        desc = ParameterDescriptor(description=description, dynamic_typing=dynamic)
        return self.declare_parameter(name, default, desc).value

    def param_float(self, name, default, description):
        """A double parameter that also accepts an integer (``-p timeout_s:=5``)."""
        value = self.param(name, float(default), description, dynamic=True)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise GameError(name, f'must be a number, got {value!r}')
        return float(value)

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


# The EventsExecutor is the default since issue 5: the lockstep is CPU-bound on a small machine
# (every node its own process) and it halves the CPU per stage; the runtime and reliability suites
# pass with either (the same results, run several times). ``LQGAME_EXECUTOR=single`` (or ``lqgame
# run --executor single``) selects rclpy's SingleThreadedExecutor.
DEFAULT_EXECUTOR = 'events'


def default_executor():
    """The executor kind the nodes use: ``LQGAME_EXECUTOR`` if set, else :data:`DEFAULT_EXECUTOR`."""
    return os.environ.get(EXECUTOR_ENV) or DEFAULT_EXECUTOR


def make_executor():
    """The nodes' executor: rclpy's C++ ``EventsExecutor`` (default) or, with
    ``LQGAME_EXECUTOR=single``, the ``SingleThreadedExecutor``.

    The lockstep path is a handful of callbacks per stage, so executor
    overhead dominates: the EventsExecutor (rclpy 7.1, ``rclpy.experimental``)
    needs about half the CPU per stage and plays the paper example about 2x
    faster (``python -m lqgame_ros.bench --only lockstep``). It is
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
                  'STRING': "quote a value that would read as a number or a bool, e.g. -p {name}:=\"'3'\""}


def parameter_error_text(err):
    """One line for a refused node parameter, in the CLI's ``<field>: <fact>; <what to do>`` style.

    rclpy's own type error (``Trying to set parameter 'x' to '3' of type
    'INTEGER', expecting type 'STRING'``) becomes ``x: expected a STRING, got
    3 (INTEGER); quote ...``; other errors are passed through.
    """
    from rclpy.exceptions import InvalidParameterTypeException
    if isinstance(err, InvalidParameterTypeException):
        import re
        found = re.match(r"Trying to set parameter '([^']*)' to '(.*)' of type '(\w+)', expecting type "
                         r"'(?:Type\.)?(\w+)'", str(err.args[0]) if err.args else '')
        if found:
            name, value, given, expected = found.groups()
            hint = _TYPE_EXAMPLES.get(expected, 'see the node\'s parameters in its module docstring')
            return f'{name}: expected a {expected}, got {value} ({given}); {hint.format(name=name)}'
    return str(err)


def run_node(node_class, args=None, name=None):
    """Run ``node_class()`` until it finishes or a signal arrives; return the exit code.

    The one place with the rclpy life-cycle boilerplate (Jazzy has no
    ``with rclpy.init()``): init, spin, and in ``finally`` the node's
    :meth:`~LqgameNode.close`, ``destroy_node`` and ``try_shutdown``.
    Invalid parameters or game files (``GameError``/``ValueError`` from the
    constructor) log one line and return 2.
    """
    rclpy.init(args=args)
    node = executor = None
    code = wire.EXIT_OK
    try:
        try:
            executor = make_executor()
            node = node_class()
        except (GameError, ValueError, ParameterException) as err:
            rclpy.logging.get_logger(name or 'lqgame').error(parameter_error_text(err))
            return wire.EXIT_BAD_INPUT
        executor.add_node(node)
        # The EventsExecutor runs callbacks in C++ until the node finishes (or a second has passed)
        # instead of coming back here after each one (a return to Python, rclpy.ok() and a new
        # spin per message). rclpy's executor loops in Python either way: spin_once as before.
        events = not isinstance(executor, SingleThreadedExecutor)
        while not node.finished.done():
            if not rclpy.ok():  # shut down by a signal (rclpy's SIGINT/SIGTERM handler)
                raise ExternalShutdownException()
            if events:
                executor.spin_until_future_complete(node.finished, timeout_sec=1.0)
            else:
                executor.spin_once(timeout_sec=1.0)
        code = node.exit_code if node.exit_code is not None else wire.EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        code = node.exit_code if node is not None and node.exit_code is not None else (
            node.interrupted_exit_code if node is not None else wire.EXIT_INTERRUPTED)
    finally:
        try:
            if node is not None:
                node.close()
        finally:
            # Fast DDS 2.14 can deadlock in destroy_participant when peers leave at that moment
            # (a discovery callback and the teardown take the same locks in opposite orders). The
            # node's work is done and saved by now, so a C-level watchdog (it needs no GIL) ends
            # the process rather than let it hang.
            faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S, exit=True)
            try:
                events = executor is not None and not isinstance(executor, SingleThreadedExecutor)
                if node is not None:
                    if executor is not None and not events:
                        executor.remove_node(node)
                    node.destroy_node()
                if executor is not None and not events:
                    executor.shutdown()
                rclpy.try_shutdown()
            finally:
                faulthandler.cancel_dump_traceback_later()
    return code


PARENT_ENV = 'LQGAME_PARENT_PID'
TEARDOWN_TIMEOUT_S = 5.0


def _die_with_parent():
    """Started by the launcher (``LQGAME_PARENT_PID`` set): get SIGTERM when it dies (Linux)."""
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


def node_main(node_class, args=None, name=None):
    """Body of a node's ``main``: run it with ``sys.argv`` by default; returns the exit code."""
    _die_with_parent()
    code = run_node(node_class, sys.argv if args is None else args, name)
    if default_executor() == 'events':
        # the EventsExecutor's own teardown can hang (rclpy 7.1): skip interpreter finalisation
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def as_vector(position):
    """A JointState ``position`` (array.array) as a float ndarray (copy)."""
    return np.array(position, dtype=float)

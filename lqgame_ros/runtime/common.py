"""
rclpy glue shared by the nodes: QoS profiles, the node base class, ``run_node``.

Every node is an :class:`LqgameNode`: it declares its parameters as a table
of :class:`~.params.Param` (name, default, meaning);
:meth:`LqgameNode.declare_all` declares them and refuses an override the
node does not declare (with the closest real name), and
:func:`~.spin.node_main` answers ``--help`` from the same table and refuses
arguments given without ``--ros-args``. The parameter table and its checks
are in :mod:`.params`, the process's life (executor, spin, end) in
:mod:`.spin`; both are exported here too.
"""

import time
from types import SimpleNamespace

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from ..core.errors import GameError, InputError, did_you_mean
from ..protocol import wire
from .params import (Param, ParameterError, check_command_line, help_text, key_param,
                     parameter_error_text, parse_horizon_param, run_id_param)
from .spin import (DEFAULT_EXECUTOR, EXECUTOR_ENV, PARENT_ENV, default_executor, die_with_parent,
                   leave, make_executor, node_main, run_node, run_nodes)

__all__ = ['qos_profile', 'LATCHED_QOS', 'STATUS_QOS', 'STREAM_QOS', 'HELLO_QOS', 'LqgameNode',
           'run_node',
           'run_nodes', 'node_main', 'Param', 'ParameterError', 'parse_horizon_param', 'help_text',
           'run_id_param', 'key_param', 'parameter_error_text', 'check_command_line',
           'DEFAULT_EXECUTOR', 'EXECUTOR_ENV', 'PARENT_ENV', 'default_executor', 'make_executor',
           'die_with_parent', 'leave']


# a node that cannot start waits this long at most for a plant to take its report
FAILED_WAIT_S = 10.0
FAILED_ALONE_S = 5.0  # ... and this long if it sees no other node on its domain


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


class LqgameNode(Node):
    """
    A node that ends itself: ``finish(code)`` completes ``finished`` and sets ``exit_code``.

    Subclasses may override :meth:`close` (called in ``run_node``'s ``finally``
    before ``destroy_node``) and :attr:`interrupted_exit_code`.
    """

    interrupted_exit_code = wire.EXIT_INTERRUPTED
    stall = None  # a StallWatch (runtime/stall.py) of the node's process, disarmed by finish()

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

    def readers_elsewhere(self, topic, staying=()):
        """
        Subscribe of ``topic`` other than this node, the nodes of its process and ``staying``.

        At the end of a run a node waits for the others to leave before it does, so that
        participants are not all torn down at once; nodes in one container share a participant
        and stay in its executor until the last one is done, and players that said they stay
        after the run (``staying``, node names: ``protocol.handshake.staying_node``) never
        leave, so neither is waited for.
        """
        me = self.get_name()
        return sum(1 for info in self.get_subscriptions_info_by_topic(topic)
                   if info.node_name != me and info.node_name not in self.colocated
                   and info.node_name not in staying)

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
        if self.stall is not None:
            self.stall.disarm()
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

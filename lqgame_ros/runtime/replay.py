"""
Republish a recording on its topics (``lqgame replay``).

Every recorded message is published as recorded (the CDR bytes, no
re-encoding) on its topic, with its type and the QoS the recording lists in
``offered_qos_profiles`` (else the wire contract's), spaced like the recorded
log times divided by ``rate`` (``rate=0``: as fast as possible). Before the
first message it waits until each replayed topic has ``wait_for_subscribers``
matched subscriptions (up to ``wait_timeout`` seconds), and before it exits
until every reliable message is acknowledged, so that nothing is lost.

Flow control (``window``): every ``window`` messages (all topics together)
the replay waits (``Publisher.wait_for_all_acked``) until the subscribers
have acknowledged everything published, then goes on. Fast DDS acknowledges
on the writer's heartbeat, every 3 s by default (a window then took 3.0 s):
the replay gives its own writers a 10 ms heartbeat (a Fast DDS XML default
profile, unless the user has one). Measured with a reliable keep_last-1000
subscriber (the wire contract's stream QoS) in another process, ``--rate 0``:
without flow control a 1200-stage recording lost messages in 2 of 6 tries (up
to 132 of 1200 on a topic) and a 5000-stage one lost about half in 4 of 4;
with it nothing was lost (10 of 10, 6 of 6). An acknowledgement says that the
subscriber's DDS reader holds the message, not that its callback has run: a
subscriber that stops taking messages can still overflow its own history.
A subscriber that stops acknowledging (gone, stopped) costs ``ack_timeout``
seconds once, with a warning; its topic is then published without waiting.
"""

import importlib
import time

import yaml

from ..bag import BagError, open_bag
from ..protocol import wire

__all__ = ['replay', 'recorded_qos']


HEARTBEAT_PERIOD_NS = 10_000_000

_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="lqgame_replay_writer" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>{HEARTBEAT_PERIOD_NS}</nanosec></heartbeatPeriod></times>
  </data_writer>
</profiles>
"""
_PROFILE_ENV = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def _heartbeat_profile():
    """
    Fast DDS acknowledges on a writer's heartbeat, every 3 s by default.

    Each window would wait that long. Give this process's writers a 10 ms heartbeat (a Fast DDS XML
    default profile, read when rclpy initialises), unless another RMW or the user's own profile
    file is in use. Returns a callable that removes the temporary file and the variable, or
    ``None``.
    """
    import os
    import tempfile
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return None
    if any(os.environ.get(name) for name in _PROFILE_ENV):
        return None
    fd, name = tempfile.mkstemp(prefix='lqgame-replay-', suffix='.xml')
    with os.fdopen(fd, 'w') as fh:
        fh.write(_PROFILE)
    os.environ[_PROFILE_ENV[1]] = name

    def undo():
        os.environ.pop(_PROFILE_ENV[1], None)
        os.unlink(name)
    return undo


def _wait_for_acks(pubs, topics, timeout, unwaited, say):
    """
    Wait until the subscribers of ``topics`` acknowledged everything published.

    a topic whose subscribers do not within ``timeout`` s joins ``unwaited`` (and is named once).
    """
    from rclpy.duration import Duration
    end = time.monotonic() + timeout
    for topic in sorted(topics):
        left = max(0.0, end - time.monotonic())
        if not pubs[topic].wait_for_all_acked(Duration(seconds=left)):
            unwaited.add(topic)
            say(f'warning: {topic}: the subscribers did not acknowledge within {timeout:g} s; no '
                'longer '
                'waiting for them (a slow subscriber may lose messages)')


def _msg_class(msgtype):
    try:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise BagError(f'message type {msgtype!r} is not installed') from None


def recorded_qos(path):
    """Topic -> QoS dict from the recording's ``offered_qos_profiles`` (MCAP channel metadata)."""
    from mcap.reader import make_reader
    out = {}
    reader = open_bag(path)
    try:
        with open(reader.path, 'rb') as fh:
            summary = make_reader(fh).get_summary()
        channels = summary.channels.values() if summary is not None else ()
    except Exception:  # noqa: BLE001 - an unfinished file has no summary; fall back below
        channels = ()
    for ch in channels:
        text = ch.metadata.get('offered_qos_profiles')
        try:
            profiles = yaml.safe_load(text) if text else None
        except yaml.YAMLError:
            profiles = None
        if isinstance(profiles, list) and profiles and isinstance(profiles[0], dict):
            p = profiles[0]
            out[ch.topic] = {k: p[k] for k in ('history', 'depth', 'reliability', 'durability')
                             if k in p}
    return out


DEFAULT_WINDOW = 100
DEFAULT_ACK_TIMEOUT = 10.0
# subscribers on this host are usually matched well within this; after it the replay says it waits
WAIT_NOTICE_S = 0.5


def _waiting_notice(short, count, timeout):
    """
    Return ``waiting for 1 subscriber on /a, /b (up to 10 s, then replaying anyway); ...``.

    The text ends with how to skip the wait.
    """
    who = f'{count} subscriber{"" if count == 1 else "s"}'
    until = f'up to {timeout:g} s, then replaying anyway' if timeout > 0 else 'with no time limit'
    return (f'waiting for {who} on {", ".join(short)} ({until}); start the subscribers now, or '
            '--wait-for-subscribers 0 replays without waiting (--wait-timeout S waits at most S '
            'seconds)')


def replay(path, rate=1.0, topics=None, wait_for_subscribers=1, wait_timeout=10.0, log=None,
           context_args=None,
           window=DEFAULT_WINDOW, ack_timeout=DEFAULT_ACK_TIMEOUT, progress=None):
    """
    Replay ``path``; returns ``{topic: messages published}``.

    Parameters
    ----------
    path : str or os.PathLike
        Recording directory or ``.mcap`` file.
    rate : float
        Speed factor on the recorded spacing; 0 publishes as fast as possible.
    topics : iterable of str, optional
        Only these topics (default: all recorded ones).
    wait_for_subscribers : int
        Subscriptions each topic must have matched before the first message.
        A wait longer than :data:`WAIT_NOTICE_S` is announced through ``log``
        (which topics, how long at most, how to skip it).
    wait_timeout : float
        Give up waiting after this many seconds (0: wait forever) and replay
        anyway, with a warning naming the topics that are short of subscribers.
    log : callable, optional
        Called with progress/warning lines.
    window : int
        Flow control: wait for the subscribers' acknowledgements every this
        many messages (0: never, only before exiting). Keep it well below the
        subscribers' history depth (1000 on the contract's streams).
    ack_timeout : float
        Longest wait for one window's acknowledgements; after a timeout that
        topic is no longer waited for (a warning says so).
    context_args : list of str, optional
        Arguments for ``rclpy.init`` (ROS arguments of the command line).
    progress : callable, optional
        Called as ``progress(published, total)`` while replaying (every
        message at most; not at all if ``None``).

    """
    import rclpy

    bag = _open_checked(path, rate, window, topics)
    wanted = list(bag.topics) if not topics else [t for t in topics if t in bag.topics]
    qos = recorded_qos(path)
    say = log or (lambda line: None)
    undo_profile = _heartbeat_profile() if window else None
    try:
        rclpy.init(args=context_args)
    except BaseException:
        if undo_profile is not None:
            undo_profile()
        raise
    node = None
    counts = {t: 0 for t in wanted}
    try:
        node = rclpy.create_node('lqgame_replay')
        pubs = _publishers(node, bag, wanted, qos)
        if wait_for_subscribers > 0:
            _wait_for_subscribers(node, pubs, wait_for_subscribers, wait_timeout, say)
        _publish_all(bag, wanted, pubs, counts, _Pacer(rate),
                     _FlowControl(pubs, window, ack_timeout, say), progress)
        _wait_before_exit(pubs, say)
        say(f'replayed {sum(counts.values())} messages on {len(counts)} topics')
        return counts
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if undo_profile is not None:
            undo_profile()


def _open_checked(path, rate, window, topics):
    """Check the replay's arguments and open the recording; a bad one is a ``BagError``."""
    if rate < 0:
        raise BagError(f'rate must be >= 0, got {rate}')
    if isinstance(window, bool) or not isinstance(window, int) or window < 0:
        raise BagError(f'window must be a non-negative integer, got {window!r}')
    bag = open_bag(path)
    if topics:
        unknown = sorted(set(topics) - set(bag.topics))
        if unknown:
            raise BagError(f'{path}: no topic {", ".join(unknown)} in the recording '
                           f'(it has {", ".join(sorted(bag.topics))})')
    return bag


def _publishers(node, bag, wanted, qos):
    """Return topic -> a publisher of its recorded type, with its recorded (else contract) QoS."""
    from .common import qos_profile
    pubs = {}
    for topic in wanted:
        spec = qos.get(topic) or wire.qos_for_topic(topic) or {}
        pubs[topic] = node.create_publisher(_msg_class(bag.topics[topic]), topic,
                                            qos_profile(spec))
    return pubs


def _wait_for_subscribers(node, pubs, count, timeout, say):
    """
    Wait until every topic has ``count`` matched subscriptions, at most ``timeout`` s.

    A ``timeout`` of 0 waits with no limit. A wait longer than
    :data:`WAIT_NOTICE_S` is announced; a timeout is a warning naming the
    topics short of subscribers, and the replay goes on.
    """
    import rclpy
    began = time.monotonic()
    end = None if timeout <= 0 else began + timeout
    said = False
    while True:
        short = [t for t, p in pubs.items() if p.get_subscription_count() < count]
        if not short:
            return
        now = time.monotonic()
        if not said and now - began >= WAIT_NOTICE_S:
            said = True
            say(_waiting_notice(short, count, timeout))
        if end is not None and now > end:
            say(f'warning: fewer than {count} subscribers on '
                f'{", ".join(short)} '
                f'after {timeout:g} s; replaying anyway')
            return
        rclpy.spin_once(node, timeout_sec=0.05)


class _Pacer:
    """Space the messages like their recorded log times divided by ``rate`` (0: no spacing)."""

    def __init__(self, rate):
        self.rate = rate
        self.t0_log = self.t0_wall = None

    def wait(self, log_time_ns):
        """Sleep until the message logged at ``log_time_ns`` is due."""
        if self.rate <= 0:
            return
        if self.t0_log is None:
            self.t0_log, self.t0_wall = log_time_ns, time.monotonic()
        due = self.t0_wall + (log_time_ns - self.t0_log) / 1e9 / self.rate
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class _FlowControl:
    """Wait for the subscribers' acknowledgements every ``window`` messages (0: never)."""

    def __init__(self, pubs, window, ack_timeout, say):
        self.pubs, self.window, self.ack_timeout, self.say = pubs, window, ack_timeout, say
        self.since_ack = 0      # messages published since the last acknowledged window
        self.dirty = set()      # topics published on since then
        self.unwaited = set()   # topics whose subscribers stopped acknowledging
        self.slow_said = False

    def published(self, topic):
        """Count one message published on ``topic``; at a full window, wait for the acks."""
        if not self.window:
            return
        self.since_ack += 1
        self.dirty.add(topic)
        if self.since_ack < self.window:
            return
        began = time.monotonic()
        _wait_for_acks(self.pubs, self.dirty - self.unwaited, self.ack_timeout, self.unwaited,
                       self.say)
        if time.monotonic() - began > 1.0 and not self.slow_said:
            # e.g. a profile of the user's own with the default 3 s heartbeat
            self.slow_said = True
            self.say(f'warning: acknowledging {self.window} messages took '
                     f'{time.monotonic() - began:.1f} s '
                     '(the writers\' heartbeat period?): the flow control slows the '
                     'replay; '
                     '--window 0 turns it off')
        self.since_ack = 0
        self.dirty.clear()


def _publish_all(bag, wanted, pubs, counts, pacer, flow, progress):
    """Publish every message of the ``wanted`` topics as recorded, counting them in ``counts``."""
    total = sum(bag.message_counts.get(t, 0) for t in wanted)
    published = 0
    for msg in bag.messages(wanted):
        pacer.wait(msg.log_time_ns)
        topic = msg.topic
        pubs[topic].publish(bytes(msg.data))
        counts[topic] += 1
        published += 1
        flow.published(topic)
        if progress is not None:
            progress(published, total)


def _wait_before_exit(pubs, say):
    """Wait for every topic's reliable messages to be acknowledged (5 s at most each)."""
    from rclpy.duration import Duration
    for topic, pub in pubs.items():
        if not pub.wait_for_all_acked(Duration(seconds=5.0)):
            say(f'warning: {topic}: not every message was acknowledged before exiting')

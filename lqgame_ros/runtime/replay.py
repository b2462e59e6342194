"""Republish a recording on its topics (``lqgame replay``).

Every recorded message is published as recorded (the CDR bytes, no
re-encoding) on its topic, with its type and the QoS the recording lists in
``offered_qos_profiles`` (else the wire contract's), spaced like the recorded
log times divided by ``rate`` (``rate=0``: as fast as possible). Before the
first message it waits until each replayed topic has ``wait_for_subscribers``
matched subscriptions (up to ``wait_timeout`` seconds), and before it exits
until every reliable message is acknowledged, so that nothing is lost.
"""

import importlib
import time

import yaml

from ..bag import BagError, open_bag
from . import wire

__all__ = ['replay', 'recorded_qos']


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
            out[ch.topic] = {k: p[k] for k in ('history', 'depth', 'reliability', 'durability') if k in p}
    return out


def replay(path, rate=1.0, topics=None, wait_for_subscribers=1, wait_timeout=10.0, log=None, context_args=None):
    """Replay ``path``; returns ``{topic: messages published}``.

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
    wait_timeout : float
        Give up waiting after this many seconds (0: wait forever) and replay
        anyway, with a warning naming the topics that are short of subscribers.
    log : callable, optional
        Called with progress/warning lines.
    """
    import rclpy
    from rclpy.duration import Duration

    from .common import qos_profile

    if rate < 0:
        raise BagError(f'rate must be >= 0, got {rate}')
    bag = open_bag(path)
    wanted = list(bag.topics) if not topics else [t for t in topics if t in bag.topics]
    if topics:
        unknown = sorted(set(topics) - set(bag.topics))
        if unknown:
            raise BagError(f'{path}: no topic {", ".join(unknown)} in the recording '
                           f'(it has {", ".join(sorted(bag.topics))})')
    qos = recorded_qos(path)
    say = log or (lambda line: None)
    rclpy.init(args=context_args)
    node = None
    counts = {t: 0 for t in wanted}
    try:
        node = rclpy.create_node('lqgame_replay')
        pubs = {}
        for topic in wanted:
            spec = qos.get(topic) or wire.qos_for_topic(topic) or {}
            pubs[topic] = node.create_publisher(_msg_class(bag.topics[topic]), topic, qos_profile(spec))
        if wait_for_subscribers > 0:
            end = None if wait_timeout <= 0 else time.monotonic() + wait_timeout
            while True:
                short = [t for t, p in pubs.items() if p.get_subscription_count() < wait_for_subscribers]
                if not short:
                    break
                if end is not None and time.monotonic() > end:
                    say(f'warning: fewer than {wait_for_subscribers} subscribers on {", ".join(short)} '
                        f'after {wait_timeout:g} s; replaying anyway')
                    break
                rclpy.spin_once(node, timeout_sec=0.05)
        t0_log = t0_wall = None
        for msg in bag.messages(wanted):
            if rate > 0:
                if t0_log is None:
                    t0_log, t0_wall = msg.log_time_ns, time.monotonic()
                due = t0_wall + (msg.log_time_ns - t0_log) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pubs[msg.topic].publish(bytes(msg.data))
            counts[msg.topic] += 1
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=5.0))
        say(f'replayed {sum(counts.values())} messages on {len(counts)} topics')
        return counts
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()

"""
The one vector check, and counting what is refused.

Plant, players, recorder and ``lqgame evaluate`` all decide with
:func:`check_vector` whether a received vector is the one its stream must
carry; each adds only its own stage bookkeeping (stale, duplicate, not the
current stage). :class:`Rejections` counts refusals by key and reason and
says when one is worth a log line (the first of each kind at once, then at
most one a period), so a flood never becomes a line per message.
"""

import hmac
import math
import time
from dataclasses import dataclass
from typing import Optional, Tuple

from .auth import vector_mac
from .codec import VectorCodec, parse_frame

__all__ = ['Stream', 'check_vector', 'StreamBytes', 'REASONS', 'Rejections']

# Every reason a vector can be refused for, in the order they are checked (docs/protocol.md).
REASONS = ('malformed', 'untagged', 'run', 'sender', 'auth', 'stage', 'size', 'names',
           'non-finite')


@dataclass(frozen=True)
class Stream:
    """
    What one stream's vectors must be.

    Attributes
    ----------
    topic : str
    sender : str
        ``'plant'`` for state, output and disturbance; the player's name for its control.
    run_id : str
    labels : tuple of str
        The ``name`` entries (their count is the vector's size).
    stages : int or None
        S: stamps 1..S are stages of the run (``None``: any positive stage).
    key : bytes or None
        The run's key: the ``frame_id`` must carry a valid MAC.

    """

    topic: str
    sender: str
    run_id: str
    labels: tuple
    stages: Optional[int] = None
    key: Optional[bytes] = None

    @property
    def size(self):
        return len(self.labels)


def check_vector(stream, stage, nanosec, frame, names, position,
                 extra=(0, 0)) -> Optional[Tuple[str, str]]:
    """
    ``None`` if a decoded vector is a well-formed message of ``stream``, else ``(reason, detail)``.

    Checked in the order of :data:`REASONS` (after ``malformed``, which is the
    decoder's): the run id in ``frame_id`` (none: ``untagged``; another
    run's: ``run``), the sender, the MAC (``auth``: missing or wrong, in an
    authenticated run), the stamp (an integer second in 1..S and nanosec 0:
    ``stage``), the number of values (``size``), the labels (``names``) and
    the values' finiteness (``non-finite``). Whether the stage is the one due is the
    caller's business.

    Parameters
    ----------
    stream : Stream
        The stream the vector arrived on.
    stage, nanosec : int
        ``header.stamp``.
    frame : str
        ``header.frame_id``.
    names : sequence of str
        The message's labels.
    position : sequence of float
        The message's values.
    extra : tuple of int, optional
        The lengths of ``velocity`` and ``effort``: both must be 0 (``size``).

    Returns
    -------
    tuple of (str, str) or None

    """
    sender, run, mac = parse_frame(frame)
    if run is None:
        return 'untagged', (f'frame_id {frame[:60]!r} has no @<run id> '
                            f'(run {stream.run_id} tags every vector)')
    if run != stream.run_id:
        return 'run', f'run id {run[:40]!r}, this run is {stream.run_id!r}'
    if sender != stream.sender:
        return 'sender', f'sender {sender[:40]!r} on the topic of {stream.sender}'
    if stream.key is not None:
        if mac is None:
            return 'auth', 'no MAC in frame_id (this run is authenticated)'
        try:
            good = hmac.compare_digest(mac, vector_mac(stream.key, stream.topic, run, sender,
                                                       stage,
                                                       [float(v) for v in position]))
        except (TypeError, ValueError, OverflowError):
            good = False
        if not good:
            return 'auth', 'wrong MAC (a message not signed with this run\'s key)'
    if nanosec or stage < 1 or (stream.stages is not None and stage > stream.stages):
        return 'stage', (f'stamp {stage}.{nanosec:09d} s is not a stage of this run '
                         f'(1..{stream.stages or "S"})')
    if len(position) != stream.size:
        return 'size', f'{len(position)} values, expected {stream.size}'
    if any(extra):
        return 'size', (f'{extra[0]} velocity and {extra[1]} effort values, expected none '
                        '(velocity and effort are empty)')
    if list(names) != list(stream.labels):
        shown = ', '.join(str(n)[:20] for n in list(names)[:stream.size + 1])
        more = ', ...' if stream.size > 3 else ''
        return 'names', f'labels [{shown}], expected {", ".join(stream.labels[:3])}{more}'
    if not all(map(math.isfinite, position)):
        return 'non-finite', 'NaN or inf in the values'
    return None


class StreamBytes:
    """
    A stream's messages accepted from their CDR bytes, when they are exactly its sender's encoding.

    :meth:`accept` returns ``(t, values)`` of a message that is byte for byte what
    :class:`~lqgame_ros.protocol.codec.VectorCodec` encodes for the stream
    (frame id, labels, a valid MAC in an authenticated run, zero padding),
    stamped with a stage 1..S and carrying finite values: a message that
    :func:`check_vector` passes. Anything else gives ``None``; the caller then
    decodes it and calls :func:`check_vector`, which names the reason (a
    third party's encoder may pad differently and still be right).

    Parameters
    ----------
    stream : Stream

    """

    __slots__ = ('stream', 'codec')

    def __init__(self, stream):
        self.stream = stream
        self.codec = VectorCodec(stream.topic, stream.sender, stream.run_id, stream.labels,
                                 stream.key)

    def accept(self, data):
        """
        ``(t, values)`` if ``data`` is a good message of the stream in the sender's encoding.

        Else ``None``.

        ``values`` is a read-only float array over ``data``.
        """
        hit = self.codec.match(data)
        if hit is None:
            return None
        t, values = hit
        S = self.stream.stages
        if t < 1 or (S is not None and t > S) or not all(map(math.isfinite, values.tolist())):
            return None
        return hit


class Rejections:
    """
    Counts of refused messages by key (a topic or a player) and reason, with a log rate limit.

    Parameters
    ----------
    period_s : float, optional
        The first refusal of each (key, reason) is reported at once; after
        that, at most one report per ``period_s`` seconds: for each (key,
        reason) with ``per_kind=True``, else for all of them together.
    per_kind : bool, optional
    clock : callable, optional
        Seconds, monotonic (for tests).

    """

    def __init__(self, period_s=5.0, per_kind=False, clock=time.monotonic):
        self.counts = {}
        self.total = 0
        self._period = period_s
        self._per_kind = per_kind
        self._clock = clock
        self._next = {}

    def add(self, key, reason):
        """Count one refusal; return its count if a report is due now, else ``None``."""
        by = self.counts.setdefault(key, {})
        n = by[reason] = by.get(reason, 0) + 1
        self.total += 1
        now = self._clock()
        slot = (key, reason) if self._per_kind else None
        if n == 1 or now >= self._next.get(slot, -math.inf):
            self._next[slot] = now + self._period
            return n
        return None

    def of(self, key):
        """``{reason: count}`` of one key (empty if none)."""
        return dict(self.counts.get(key, {}))

    def text(self, key=None):
        """
        ``'reason n, ...'`` of one key, or of every key summed.

        ``'none'`` if nothing was refused.
        """
        if key is not None:
            items = self.counts.get(key, {})
        else:
            items = {}
            for by in self.counts.values():
                for reason, n in by.items():
                    items[reason] = items.get(reason, 0) + n
        return ', '.join(f'{reason} {n}' for reason, n in sorted(items.items())) or 'none'

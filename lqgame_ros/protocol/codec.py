"""
The lockstep vectors on the wire: ``frame_id`` layout, labels, CDR templates.

Every vector (state x_t, output y_t, control u^i_t, disturbance w_t) is a
``sensor_msgs/msg/JointState`` with

* ``header.stamp`` = ``(t, 0)``: the stage t in seconds, nanoseconds 0;
* ``header.frame_id`` = ``<sender>@<run_id>``, or
  ``<sender>@<run_id>#<mac>`` in an authenticated run (64 hex digits,
  :func:`lqgame_ros.protocol.auth.vector_mac`);
* ``name`` = one label per value (:func:`labels`), ``position`` = the values,
  ``velocity`` and ``effort`` empty.

:class:`VectorCodec` is one stream's message as a CDR template: the node
fills in the stage, the values and the MAC (about 1 us) instead of building
and serializing an rclpy message (about 6 us), and takes a received message
that is byte for byte its stream's shape without deserializing it.
"""

import hashlib
import hmac
import re
import struct
from typing import NamedTuple, Optional

import numpy as np

from .auth import MAC_HEX, vector_mac_input

__all__ = ['Frame', 'frame_id', 'parse_frame', 'labels', 'RUN_ID_RE', 'VectorCodec', 'new_run_id']

RUN_ID_RE = re.compile(r'[A-Za-z0-9_-]{1,64}')


def new_run_id():
    """
    Return a fresh run id: ``r`` and 11 hex digits.

    It starts with a letter so that ``-p run_id:=...`` stays a string.
    """
    import uuid
    return 'r' + uuid.uuid4().hex[:11]


class Frame(NamedTuple):
    """
    A parsed ``frame_id``: sender, run id (``None`` if untagged), MAC hex.

    ``None`` if unsigned.
    """

    sender: str
    run_id: Optional[str]
    mac: Optional[str]


def frame_id(sender, run_id, mac=None):
    """``<sender>@<run_id>`` (``#<mac>`` appended when given)."""
    return f'{sender}@{run_id}' + (f'#{mac}' if mac is not None else '')


def parse_frame(text):
    """Split a ``frame_id`` into :class:`Frame`; a text without ``@`` is an untagged sender."""
    body, sep, mac = text.rpartition('#')
    if not sep:
        body, mac = text, None
    sender, at, run = body.partition('@')
    return Frame(sender, run if at else None, mac)


def labels(kind, size, player=None):
    """
    Return the ``name`` entries of a stream.

    ``x1..xn``, ``y1..yp``, ``w1..wn`` or ``<player>.u1..``.

    Parameters
    ----------
    kind : {'state', 'output', 'disturbance', 'control'}
        The kind of vector.
    size : int
        Its number of entries.
    player : str, optional
        Required for ``'control'``.

    Returns
    -------
    list of str

    """
    if kind == 'control':
        return [f'{player}.u{k + 1}' for k in range(size)]
    prefix = {'state': 'x', 'output': 'y', 'disturbance': 'w'}[kind]
    return [f'{prefix}{k + 1}' for k in range(size)]


class VectorCodec:
    """
    One stream's JointState as CDR bytes (plain little-endian CDR, zero padding).

    Parameters
    ----------
    topic : str
        The stream's topic (part of the MAC input).
    sender, run_id : str
        ``frame_id`` is ``<sender>@<run_id>`` (``#<mac>`` with a key).
    names : sequence of str
        The labels; one per value.
    key : bytes, optional
        The run's key: every message is signed, and :meth:`match` takes only
        correctly signed ones.

    Notes
    -----
    A stream's ``frame_id`` length, labels and size never change, so its
    messages are one template in which only the stage, the values and the
    MAC differ. :meth:`encode` fills it; :meth:`match` is the receiving
    side's shortcut: the stage and values of a message that is exactly such
    a message (``nanosec`` 0, a valid MAC where a key is set), else ``None``
    (the caller then deserializes it and applies the full checks of
    :func:`lqgame_ros.protocol.checks.check_vector`).

    """

    _HEAD = b'\x00\x01\x00\x00'  # CDR, little endian
    _STAMP = struct.Struct('<iI')
    _STAGE = struct.Struct('<q')

    def __init__(self, topic, sender, run_id, names, key=None):
        size = len(names)
        self.frame = frame_id(sender, run_id, '0' * MAC_HEX if key is not None else None)
        body = bytearray(8)  # header.stamp

        def align(n):
            body.extend(bytes(-len(body) % n))

        def string(text):
            raw = text.encode('utf-8') + b'\0'
            align(4)
            body.extend(struct.pack('<I', len(raw)) + raw)

        string(self.frame)
        frame_end = len(self._HEAD) + len(body) - 1  # the NUL after frame_id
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
        self._key = key
        self._mac_at = frame_end - MAC_HEX if key is not None else frame_end
        # the HMAC state after the fixed part of the MAC input (domain, topic, run id, sender):
        # each message only adds its stage and values to a copy of it
        self._hmac = (hmac.new(key, vector_mac_input(topic, run_id, sender, 0, b'')[:-8],
                               hashlib.sha256)
                      if key is not None else None)
        self._fixed = bytes(self._buf[12:self._mac_at])       # frame_id up to the MAC
        self._fixed2 = bytes(self._buf[frame_end:at])         # labels, size
        self._at, self._end, self._size, self._len = at, at + 8 * size, size, len(self._buf)

    @property
    def size(self):
        return self._size

    def _mac(self, data, t):
        h = self._hmac.copy()
        h.update(self._STAGE.pack(t))
        h.update(memoryview(data)[self._at:self._end])
        return h.hexdigest().encode('ascii')

    def encode(self, t, values):
        """
        Return the CDR bytes of this stream's message for stage ``t`` with ``values``.

        Length ``size``.
        """
        self._STAMP.pack_into(self._buf, 4, t, 0)
        self._values[:] = values
        if self._key is not None:
            self._buf[self._mac_at:self._mac_at + MAC_HEX] = self._mac(self._buf, t)
        return bytes(self._buf)

    def match(self, data):
        """
        ``(t, values)`` if ``data`` is exactly this stream's message.

        ``nanosec`` 0, MAC valid; else ``None``.

        ``values`` is a read-only float array over ``data``.
        """
        if (len(data) != self._len or data[:4] != self._HEAD or data[12:self._mac_at]
            != self._fixed
                or data[self._mac_at + (MAC_HEX if self._key is not None else 0):self._at]
            != self._fixed2
                or data[-8:] != b'\0\0\0\0\0\0\0\0'):
            return None
        t, nanosec = self._STAMP.unpack_from(data, 4)
        if nanosec:
            return None
        if self._key is not None and not hmac.compare_digest(
                bytes(data[self._mac_at:self._mac_at + MAC_HEX]), self._mac(data, t)):
            return None
        return t, np.frombuffer(data, dtype='<f8', count=self._size, offset=self._at)

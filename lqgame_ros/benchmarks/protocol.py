"""
What the protocol layer costs per message.

The CDR templates, unsigned and signed, and the full check.

Each row is the best of several timings of one operation on one message, in microseconds:

* ``encode``: the sender fills its stream's template (stage, values, and in an authenticated
  run the HMAC-SHA256 of :func:`lqgame_ros.protocol.auth.vector_mac_input`);
* ``match``: the receiver's shortcut takes a message that is byte for byte its stream's
  (and, signed, recomputes and compares the MAC);
* ``check``: the slow path, :func:`lqgame_ros.protocol.checks.check_vector` on a decoded message.

The reference column of a signed row is the same operation unsigned, measured in the same run:
the ratio is what authentication multiplies that step by. A lockstep stage moves N + 2 such
messages for N players (state, N controls, output), each encoded once and matched by each reader.
"""

import numpy as np

from ..protocol import wire
from ..protocol.checks import Stream, check_vector
from ..protocol.codec import VectorCodec, labels
from .core import best_time

__all__ = ['bench_protocol']

KEY = bytes(range(32))


def per_call(fn, number):
    return best_time(fn, repeat=5, number=number)


def bench_protocol(rows, sizes=(3, 100), number=20000):
    """Append the per-message rows for vectors of each size in ``sizes`` to ``rows``."""
    for n in sizes:
        names = labels('state', n)
        x = np.linspace(-1.0, 1.0, n)
        timings = {}
        for signed, key in (('unsigned', None), ('signed', KEY)):
            codec = VectorCodec(wire.STATE_TOPIC, 'plant', 'rbench01234', names, key)
            data = codec.encode(7, x)
            stream = Stream(wire.STATE_TOPIC, 'plant', 'rbench01234', tuple(names), 1000, key)
            vec = wire.decode_vector(data)
            assert codec.match(data) is not None and check_vector(stream, *vec) is None
            timings[signed] = {
                'encode': per_call(lambda: codec.encode(7, x), number),
                'match': per_call(lambda: codec.match(data), number),
                'check': per_call(lambda: check_vector(stream, *vec), max(1000, number // 10)),
            }
        for op in ('encode', 'match', 'check'):
            plain, signed = timings['unsigned'][op] * 1e6, timings['signed'][op] * 1e6
            rows.append(dict(section='protocol: per message',
                             case=f'{op}, n = {n}, signed vs unsigned',
                             ours_us=signed, reference_us=plain, ratio=signed / plain,
                             note=f'HMAC-SHA256 adds {signed - plain:.2f} us to one {op}'))
    return rows

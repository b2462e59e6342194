"""
Authenticated runs: a per-run secret key and HMAC-SHA256 message authentication codes.

A run started with ``lqgame run --authenticate`` has a 32-byte secret key,
kept in a file (64 hex digits, mode 0600) that every node of the run reads
(``-p key_file:=PATH``) and that never goes over the wire. Each lockstep
vector carries the MAC of :func:`vector_mac_input` in its ``frame_id``; each
JSON message (hello, status events, recorder messages) carries a ``mac``
key over its own text (:func:`sign_json`). ``docs/protocol.md`` ("Authenticated
runs") is the contract, with the threat model.

Only the standard library (:mod:`hmac`, :mod:`hashlib`, :mod:`secrets`).
"""

import hashlib
import hmac
import os
import re
import secrets
import stat
import struct

from ..core.errors import InputError

__all__ = ['KEY_BYTES', 'MAC_HEX', 'KeyFileError', 'new_key', 'write_key_file', 'read_key_file',
           'vector_mac',
           'vector_mac_input', 'sign_json', 'verify_json', 'split_json_mac']

KEY_BYTES = 32
MAC_HEX = 64  # hex digits of an HMAC-SHA256
VECTOR_DOMAIN = b'lqgame-vector-v1\n'
JSON_DOMAIN = b'lqgame-json-v1\n'
_STAGE = struct.Struct('<q')
_SIGNED = re.compile(r'(?s)(.*),"mac":"([0-9a-f]{64})"\}\Z')


class KeyFileError(InputError):
    """A key file that cannot be used; the message names the file and the fix."""


def new_key():
    """Return a fresh random key (:data:`KEY_BYTES` bytes from :mod:`secrets`)."""
    return secrets.token_bytes(KEY_BYTES)


def write_key_file(path, key=None):
    """
    Write ``key`` (default: a new one) to a new file ``path`` with mode 0600; return the key.

    Parameters
    ----------
    path : str or os.PathLike
        Must not exist yet.
    key : bytes, optional
        :data:`KEY_BYTES` bytes.

    Returns
    -------
    bytes

    """
    key = new_key() if key is None else key
    if len(key) != KEY_BYTES:
        raise ValueError(f'a key has {KEY_BYTES} bytes, got {len(key)}')
    fd = os.open(os.fspath(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'w', encoding='ascii') as fh:
        fh.write(key.hex() + '\n')
    return key


def read_key_file(path, field='key_file'):
    """
    Return the key in ``path``.

    :class:`KeyFileError` (naming ``field``) if it is missing, open to others or malformed.

    Parameters
    ----------
    path : str or os.PathLike
        A file written by :func:`write_key_file` (or by hand: 64 hex digits).
    field : str, optional
        The parameter or option the path came from, for the message.

    Returns
    -------
    bytes

    """
    path = os.fspath(path)
    try:
        st = os.stat(path)
        with open(path, encoding='ascii') as fh:
            text = fh.read(4 * KEY_BYTES).strip()
    except FileNotFoundError:
        raise KeyFileError(field, f'{path}: no such file',
                           'give the key file of the run (lqgame run --authenticate writes '
                           'key.hex in its log '
                           'directory), or write one with `lqgame key PATH`') from None
    except (OSError, UnicodeDecodeError) as err:
        raise KeyFileError(field,
                           f'{path}: cannot read it ({getattr(err, "strerror", None) or err})',
                           'check the path and its permissions') from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(field,
                           f'{path}: readable by other users '
                           f'(mode {stat.S_IMODE(st.st_mode):04o})',
                           f'chmod 600 {path}')
    if not re.fullmatch(r'[0-9a-fA-F]{%d}' % (2 * KEY_BYTES), text):
        raise KeyFileError(field, f'{path}: not a key (expected {2 * KEY_BYTES} hex digits)',
                           'use the file lqgame run --authenticate or `lqgame key PATH` wrote')
    return bytes.fromhex(text)


def vector_mac_input(topic, run_id, sender, stage, values):
    """
    Return the bytes a vector's MAC covers.

    Domain, topic, run id, sender, stage (int64 LE), values (float64 LE).

    Parameters
    ----------
    topic : str
        ``/lqgame/state``, ``/lqgame/output``, ``/lqgame/control/<player>``...
    run_id, sender : str
        The run's id and the sending node's name.
    stage : int
        The stage of the vector.
    values : bytes or sequence of float
        The ``position`` values; bytes are taken as their little-endian float64 image.

    Returns
    -------
    bytes

    """
    if not isinstance(values, (bytes, bytearray, memoryview)):
        values = struct.pack(f'<{len(values)}d', *values)
    head = b'\n'.join(s.encode('utf-8') for s in (topic, run_id, sender)) + b'\n'
    return VECTOR_DOMAIN + head + _STAGE.pack(stage) + bytes(values)


def vector_mac(key, topic, run_id, sender, stage, values):
    """HMAC-SHA256 (64 lowercase hex digits) of :func:`vector_mac_input`."""
    return hmac.new(key, vector_mac_input(topic, run_id, sender, stage, values),
                    hashlib.sha256).hexdigest()


def _json_mac(key, topic, text):
    return hmac.new(key, JSON_DOMAIN + topic.encode('utf-8') + b'\n' + text.encode('utf-8'),
                    hashlib.sha256).hexdigest()


def sign_json(text, topic, key):
    """
    ``text`` (a JSON object) with ``,"mac":"<hex>"`` appended before its closing brace.

    The MAC covers the domain, the topic and ``text`` exactly as given, so a
    verifier needs no canonical JSON: it cuts the ``mac`` entry off the end
    (:func:`split_json_mac`) and recomputes it over what is left.
    """
    if not text.endswith('}') or text.replace(' ', '') == '{}':
        raise ValueError('not a non-empty JSON object text')
    return f'{text[:-1]},"mac":"{_json_mac(key, topic, text)}"}}'


def split_json_mac(text):
    """
    ``(unsigned text, mac)`` of a signed JSON text.

    ``(text, None)`` if it carries no trailing ``mac``.
    """
    found = _SIGNED.match(text)
    if found is None:
        return text, None
    return found.group(1) + '}', found.group(2)


def verify_json(text, topic, key):
    """Return True if ``text`` carries the right trailing ``mac`` for ``topic`` under ``key``."""
    body, mac = split_json_mac(text)
    return mac is not None and hmac.compare_digest(mac, _json_mac(key, topic, body))

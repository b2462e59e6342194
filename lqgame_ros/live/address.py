"""
The ``--foxglove [HOST:]PORT`` option: read it, check it, before anything starts.

ROS-free and without the SDK's server: :func:`parse_address` reads the text,
:func:`check_address` binds a plain socket to it once (a port in use, an
address that is not this host's), :func:`require_sdk` imports the Foxglove
SDK. Each refusal is an :class:`~lqgame_ros.core.errors.InputError` naming
the option (one line, exit 2 on the command line).
"""

import errno
import ipaddress
import socket

from ..core.errors import InputError

__all__ = [
    'DEFAULT_HOST',
    'DEFAULT_PORT',
    'parse_address',
    'check_address',
    'require_sdk',
    'is_loopback',
    'exposure_warning',
    'SDK_VERSION',
]

DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8765  # the Foxglove app's default connection
SDK_VERSION = '0.30.3'


def parse_address(text, field='--foxglove'):
    """
    Return ``(host, port)`` of ``[HOST:]PORT`` (``[::1]:8765`` for an IPv6 address).

    Parameters
    ----------
    text : str or int
        ``8765``, ``127.0.0.1:8765``, ``0.0.0.0:8765`` or ``[::1]:8765``.
    field : str, optional
        The option's name, for the error.

    Returns
    -------
    tuple of (str, int)

    Raises
    ------
    InputError
        Not ``[HOST:]PORT``, or a port outside 1..65535.

    """
    raw = str(text).strip()
    example = f'e.g. {field} {DEFAULT_HOST}:{DEFAULT_PORT} (or just {field} {DEFAULT_PORT})'
    host, port = DEFAULT_HOST, raw
    if raw.startswith('['):
        end = raw.find(']')
        if end < 0 or not raw[end + 1:].startswith(':'):
            raise InputError(field, f'{raw!r} is not [HOST:]PORT', example)
        host, port = raw[1:end], raw[end + 2:]
    elif ':' in raw:
        host, _, port = raw.rpartition(':')
        if ':' in host:
            raise InputError(
                field, f'{raw!r}: write an IPv6 address in brackets, [{host}]:{port}', example
            )
    if not host:
        raise InputError(field, f'{raw!r} has an empty host', example)
    try:
        number = int(port)
    except ValueError:
        raise InputError(field, f'{raw!r}: the port {port!r} is not a number', example) from None
    if not 1 <= number <= 65535:
        raise InputError(field, f'{raw!r}: the port must be in 1..65535, got {number}', example)
    return host, number


def is_loopback(host):
    """Return True if ``host`` is this host's loopback (``localhost``, 127.0.0.0/8, ``::1``)."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host, port):
    """Return the warning printed when the server binds an address other than the loopback."""
    return (
        f'warning: serving on {host}:{port}: the Foxglove WebSocket protocol has no '
        'authentication, '
        'so anyone who reaches this port sees the run; to watch from another machine, keep the '
        f'default 127.0.0.1 and tunnel: ssh -L {port}:127.0.0.1:{port} THIS_HOST (docs/live.md)'
    )


def check_address(host, port, field='--foxglove'):
    """
    Bind ``host:port`` once, as the server will, and release it; refuse what cannot be served.

    Parameters
    ----------
    host : str
        The address (or host name) to serve on.
    port : int
        The port.
    field : str, optional
        The option's name, for the error.

    Raises
    ------
    InputError
        The port is in use, or ``host`` is not an address of this host (or no address at all).

    """
    fix = f'choose another port, e.g. {field} {host}:{port + 1 if port < 65535 else port - 1}'
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror:
        raise InputError(
            field,
            f'{host!r} is not a host name or address',
            f'give an address of this host, e.g. {field} {DEFAULT_HOST}:{port}',
        ) from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds
        sock.bind(addr)
    except OSError as err:
        if err.errno == errno.EADDRINUSE:
            raise InputError(field, f'port {port} on {host} is in use', fix) from None
        if err.errno == errno.EADDRNOTAVAIL:
            raise InputError(
                field,
                f'{host} is not an address of this host',
                f'give one of its addresses, e.g. {field} {DEFAULT_HOST}:{port} '
                '(0.0.0.0 serves every interface)',
            ) from None
        if err.errno == errno.EACCES:
            raise InputError(
                field,
                f'port {port} needs privileges',
                'choose a port above 1023, e.g. ' f'{field} {host}:{DEFAULT_PORT}',
            ) from None
        raise InputError(field, f'cannot serve on {host}:{port} ({err.strerror})', fix) from None
    finally:
        sock.close()


def require_sdk(field='--foxglove'):
    """
    Import the Foxglove SDK, or refuse the option.

    Returns
    -------
    module
        ``foxglove``.

    Raises
    ------
    InputError
        The SDK is not installed (or does not import).

    """
    try:
        import foxglove
    except ImportError:
        raise InputError(
            field,
            'the Foxglove SDK for Python is not installed',
            f'pip install foxglove-sdk=={SDK_VERSION} (it is in requirements.txt)',
        ) from None
    return foxglove

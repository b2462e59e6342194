"""
ROS domain leases: one ROS_DOMAIN_ID to one lqgame run on this machine.

Isolation: every run holds an ``fcntl`` lock on a per-domain lock file under
the temp directory for its whole life, so two runs on one machine never share
a ROS_DOMAIN_ID (starting from a random id), and a domain with participants
lqgame did not start (:mod:`.ports`) is not given out. A process started
inside a lease (``LQGAME_LEASED_DOMAIN_ID`` set to its ``ROS_DOMAIN_ID``)
uses that lease instead of taking another (:func:`lease_domain`).
"""

import contextlib
import errno
import fcntl
import os
import random
import tempfile
import threading

from .errors import RunConfigError
from .ports import domain_port_in_use
from ..core.text import short_repr

__all__ = ['DomainLease', 'allocate_domain', 'lease_domain', 'lend_domain', 'inherited_domain',
           'check_domain_id', 'LEASE_ENV', 'MIN_DOMAIN_ID', 'MAX_DOMAIN_ID']

# Linux: domain ids above 101 collide with the ephemeral port range (ROS 2 docs).
MIN_DOMAIN_ID, MAX_DOMAIN_ID = 1, 101


class DomainLease:
    """
    An exclusive hold on one ROS_DOMAIN_ID among lqgame runs on this machine.

    The lock is an ``fcntl.flock`` on ``<tmp>/lqgame_ros-domain-<id>.lock``; the
    OS drops it when the holder exits, so a crashed run never blocks an id.
    Use as a context manager or call :meth:`release`.
    """

    def __init__(self, domain_id, fd):
        self.domain_id = domain_id
        self._fd = fd

    @staticmethod
    def lock_path(domain_id):
        return os.path.join(tempfile.gettempdir(), f'lqgame_ros-domain-{domain_id}.lock')

    @classmethod
    def try_acquire(cls, domain_id):
        try:
            fd = os.open(cls.lock_path(domain_id), os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:
            return None  # e.g. another user's lock file we may not open
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return None
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f'{os.getpid()}\n'.encode())
        return cls(domain_id, fd)

    def release(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def allocate_domain(domain_id=None):
    """
    Lease a ROS_DOMAIN_ID among lqgame runs on this machine.

    Parameters
    ----------
    domain_id : int, optional
        Lease exactly this id (0..232); default: a free id in 1..101,
        trying them in turn from a random one.

    Returns
    -------
    DomainLease
        Held until :meth:`DomainLease.release` (or the end of its ``with``
        block, or the process).

    Raises
    ------
    RunConfigError
        If the requested id is invalid or held by another run, or every id is taken.

    See Also
    --------
    isolated_domain : lease a domain and set it in ``os.environ`` for a block.

    """
    if domain_id is not None:
        check_domain_id(domain_id)
        lease = DomainLease.try_acquire(domain_id)
        if lease is None:
            raise _error(f'ROS_DOMAIN_ID {domain_id} is in use by another lqgame run',
                         'pick another domain id, or leave it out to get a free one')
        port = domain_port_in_use(domain_id)
        if port is not None:
            lease.release()
            raise _error(f'ROS_DOMAIN_ID {domain_id} is in use by ROS participants on this host '
                         f'that lqgame did not start (UDP port {port} of its RTPS ports is bound)',
                         'pick another domain id, or leave it out to get a free one')
        return lease
    ids = list(range(MIN_DOMAIN_ID, MAX_DOMAIN_ID + 1))
    k = random.randrange(len(ids))
    for d in ids[k:] + ids[:k]:
        lease = DomainLease.try_acquire(d)
        if lease is None:
            continue
        if domain_port_in_use(d) is None:
            return lease
        lease.release()  # participants lqgame did not lease (nodes started by hand): not for a run
    raise _error(f'every ROS_DOMAIN_ID in {MIN_DOMAIN_ID}..{MAX_DOMAIN_ID} is in use by lqgame '
                 'runs or other ROS participants on this host',
                 'wait for other runs to end, or give a domain id outside that range')


def _error(fact, hint=None):
    return RunConfigError('domain_id', fact, hint, flag='--domain-id')


def check_domain_id(domain_id):
    """
    Refuse a ROS_DOMAIN_ID that is not an integer in 0..232.

    Parameters
    ----------
    domain_id : object
        The id given.

    Raises
    ------
    RunConfigError
        Field ``domain_id`` (``--domain-id``).

    """
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise _error(f'must be an integer in 0..232, got {short_repr(domain_id)}',
                     'or leave it out to get a free one')


# Set (to the domain id) by the holder of a lease for the processes it starts, so that
# ``isolated_domain()`` and ``lqgame run`` in such a process use that domain instead of leasing
# another.
LEASE_ENV = 'LQGAME_LEASED_DOMAIN_ID'


def inherited_domain(domain_id=None, env=None):
    """
    Return the domain a parent process holds the lease of for this one, or ``None``.

    A parent (``lqgame domain -- CMD``, an :func:`isolated_domain` block)
    says so with ``LQGAME_LEASED_DOMAIN_ID`` equal to ``ROS_DOMAIN_ID``. A
    ``ROS_DOMAIN_ID`` merely set in the environment is not trusted to be free.

    Parameters
    ----------
    domain_id : int, optional
        The id wanted; the inherited one counts only if it is this one.
    env : mapping, optional
        The environment to read (default ``os.environ``).

    Returns
    -------
    int or None

    """
    env = os.environ if env is None else env
    inherited = env.get(LEASE_ENV)
    if inherited is None or inherited != env.get('ROS_DOMAIN_ID') or not inherited.isdigit():
        return None
    if domain_id is not None and str(domain_id) != inherited:
        return None
    return int(inherited)


class _InheritedLease:
    """A domain leased by a parent process: nothing to release here."""

    def __init__(self, domain_id):
        self.domain_id = domain_id

    def release(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass


def lease_domain(domain_id=None):
    """
    Return the domain a run uses.

    Its parent's lease (see :func:`inherited_domain`), else a new one.

    Parameters
    ----------
    domain_id : int, optional
        The id wanted (default: the inherited one, else a free one).

    Returns
    -------
    DomainLease or object with ``domain_id`` and ``release()``
        Held until released.

    Raises
    ------
    RunConfigError
        As :func:`allocate_domain`.

    """
    with _LENT_LOCK:
        lent = domain_id is not None and domain_id in _LENT
    if lent:
        return _InheritedLease(domain_id)
    inherited = inherited_domain(domain_id)
    if inherited is not None:
        return _InheritedLease(inherited)
    return allocate_domain(domain_id)


_LENT = set()   # domains this process holds and lends to its own runs (lend_domain)
_LENT_LOCK = threading.Lock()


@contextlib.contextmanager
def lend_domain(lease):
    """
    Let this process's runs use a domain it holds, with its own participants on it.

    Inside the block, :func:`lease_domain` of ``lease.domain_id`` (a run's
    ``domain_id``) takes it as held, like an inherited one: a worker's kept
    players (:class:`~.pool.PlayerPool`) are on it and its lease stays taken.

    Parameters
    ----------
    lease : DomainLease
        Held by this process.

    Yields
    ------
    int
        The domain id.

    """
    with _LENT_LOCK:
        _LENT.add(lease.domain_id)
    try:
        yield lease.domain_id
    finally:
        with _LENT_LOCK:
            _LENT.discard(lease.domain_id)

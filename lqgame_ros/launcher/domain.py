"""
ROS domains for lqgame runs and scripts: leases, environments, ``lqgame domain``.

Isolation: every run holds an ``fcntl`` lock on a per-domain lock file under
the temp directory for its whole life, so two runs on one machine never share
a ROS_DOMAIN_ID (starting from a random id), and uses LOCALHOST discovery
unless ``network=True``. Scripts that start ROS 2 themselves get the same
isolation from :func:`isolated_domain` (``with isolated_domain() as domain:``
leases a free id and sets it in ``os.environ`` for the block), shell scripts
from ``lqgame domain -- CMD`` (:func:`run_in_domain`). A process started
inside either (``LQGAME_LEASED_DOMAIN_ID`` set to its ``ROS_DOMAIN_ID``)
uses that lease instead of taking another (:func:`lease_domain`).
"""

import contextlib
import errno
import fcntl
import os
import random
import shutil
import signal
import subprocess
import tempfile
import threading
from dataclasses import dataclass

from .errors import RunConfigError
from ..core.text import short_repr

__all__ = ['DomainLease', 'allocate_domain', 'lease_domain', 'lend_domain', 'inherited_domain',
           'isolated_domain', 'ros_env',
           'RosEnv', 'run_in_domain', 'hold_domain', 'child_env', 'LEASE_ENV', 'MIN_DOMAIN_ID',
           'MAX_DOMAIN_ID', 'domain_ports', 'domain_port_in_use']

# Linux: domain ids above 101 collide with the ephemeral port range (ROS 2 docs).
MIN_DOMAIN_ID, MAX_DOMAIN_ID = 1, 101
RTPS_PORT_BASE, RTPS_DOMAIN_GAIN = 7400, 250   # DDSI-RTPS well-known ports: PB + DG * domain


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
        _check_id(domain_id)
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


def domain_ports(domain_id):
    """
    Return the UDP ports of a domain's RTPS participants (the well-known ports of DDSI-RTPS).

    Port ``7400 + 250 d`` is the domain's discovery (multicast) port; its
    participants' unicast ports follow it (``+10 + 2 i``, ``+11 + 2 i`` for
    participant ``i``), all below the next domain's.

    Parameters
    ----------
    domain_id : int
        The domain.

    Returns
    -------
    range
        The ports ``7400 + 250 d`` up to the next domain's first.

    """
    first = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id
    return range(first, first + RTPS_DOMAIN_GAIN)


def domain_port_in_use(domain_id, tables=('/proc/net/udp', '/proc/net/udp6')):
    """
    Return a bound UDP port of ``domain_id``'s RTPS ports on this host, or ``None``.

    A participant of the domain (a node started by hand, another program's)
    binds its discovery or unicast ports; lqgame's own leases are the lock
    files, these are everyone's. Read from the kernel's socket tables
    (``/proc/net/udp``); where they cannot be read, ``None``.

    Parameters
    ----------
    domain_id : int
        The domain.
    tables : tuple of str, optional
        The socket tables to read.

    Returns
    -------
    int or None
        The first bound port found.

    """
    ports = domain_ports(domain_id)
    for table in tables:
        try:
            with open(table, encoding='ascii', errors='replace') as fh:
                rows = fh.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            try:
                port = int(fields[1].rsplit(':', 1)[1], 16)
            except (IndexError, ValueError):
                continue
            if port in ports:
                return port
    return None


def _error(fact, hint=None):
    return RunConfigError('domain_id', fact, hint, flag='--domain-id')


def _check_id(domain_id):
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


@dataclass(frozen=True)
class RosEnv:
    """
    The environment changes that put a process on one ROS domain (see :func:`ros_env`).

    Attributes
    ----------
    set : dict
        Variable name -> value to set.
    unset : tuple of str
        Variables to remove.

    """

    set: dict
    unset: tuple

    def apply(self, env=None):
        """
        Return a copy of ``env`` (default ``os.environ``) with these changes made.

        Parameters
        ----------
        env : mapping, optional
            The environment to start from.

        Returns
        -------
        dict

        """
        out = dict(os.environ if env is None else env)
        for name in self.unset:
            out.pop(name, None)
        out.update(self.set)
        return out


def ros_env(domain_id, network=False):
    """
    Return what to set and unset in an environment to use ROS domain ``domain_id``.

    ``ROS_DOMAIN_ID``, and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` = ``LOCALHOST``
    (this host only) or ``SUBNET`` (``network=True``, players on other
    hosts); ``ROS_LOCALHOST_ONLY`` is removed (deprecated since Jazzy, it
    would override the range with a warning). Nothing else is touched. This
    does not lease the domain: use :func:`isolated_domain`, or
    :func:`allocate_domain` and keep the lease while the domain is in use.

    Parameters
    ----------
    domain_id : int
        The ROS_DOMAIN_ID, 0..232.
    network : bool, optional
        Discover peers over the subnet instead of this host only.

    Returns
    -------
    RosEnv
        ``.set`` (a dict) and ``.unset`` (a tuple of names); ``.apply(env)``
        returns a changed copy of ``env``.

    Raises
    ------
    RunConfigError
        If ``domain_id`` is not an integer in 0..232.

    Examples
    --------
    >>> change = ros_env(42)
    >>> change.set
    {'ROS_DOMAIN_ID': '42', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    >>> change.unset
    ('ROS_LOCALHOST_ONLY',)
    >>> proc = subprocess.Popen(cmd, env=change.apply())    # doctest: +SKIP

    """
    _check_id(domain_id)
    return RosEnv(set={'ROS_DOMAIN_ID': str(domain_id),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET' if network else 'LOCALHOST'},
                  unset=('ROS_LOCALHOST_ONLY',))


@contextlib.contextmanager
def isolated_domain(domain_id=None, network=False):
    """
    Lease a ROS domain and set it in ``os.environ`` for the ``with`` block.

    The obvious way for a script to use ROS 2 on its own domain: call
    ``rclpy.init()`` inside the block (rclpy reads the environment then) and
    ``rclpy.shutdown()`` before it ends. Subprocesses started inside the block
    inherit the domain. On exit ``os.environ`` is restored and the lease
    released. Inside ``lqgame domain -- CMD`` or another ``isolated_domain``
    block (which hold a lease and say so in ``LQGAME_LEASED_DOMAIN_ID``) it
    uses that domain and its discovery range as they are and leases nothing,
    so a script and the processes around it meet. A ``ROS_DOMAIN_ID`` merely
    set in the environment (e.g. in ``~/.bashrc``) is not trusted to be free.

    Parameters
    ----------
    domain_id : int, optional
        Lease this id (0..232) instead of a free one in 1..101.
    network : bool, optional
        Discover over the subnet (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``)
        instead of this host only.

    Yields
    ------
    int
        The ROS_DOMAIN_ID in use.

    Raises
    ------
    RunConfigError
        If ``domain_id`` is invalid or held by another run, or every id is taken.

    Examples
    --------
    >>> from lqgame_ros.launcher import isolated_domain
    >>> with isolated_domain() as domain:                  # doctest: +SKIP
    ...     rclpy.init()
    ...     ...                                            # nodes, subprocess.run([...]) on
    `domain` ...     rclpy.shutdown()

    """
    inherited = inherited_domain(domain_id)
    if inherited is not None:
        yield inherited  # the parent's lease and environment
        return
    lease = allocate_domain(domain_id)
    try:
        change = ros_env(lease.domain_id, network)
        change = RosEnv(set={**change.set, LEASE_ENV: str(lease.domain_id)}, unset=change.unset)
        saved = {name: os.environ.get(name) for name in (*change.set, *change.unset)}
        for name in change.unset:
            os.environ.pop(name, None)
        os.environ.update(change.set)
        try:
            yield lease.domain_id
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
    finally:
        lease.release()


def child_env(domain_id, network=False, log_dir=None, base=None):
    """
    Return the whole environment of a node process started by the launcher.

    :func:`ros_env` applied to ``base``, plus what a node process needs:
    ``RMW_IMPLEMENTATION`` (``rmw_fastrtps_cpp`` unless set), unbuffered
    Python output, uncoloured ROS logs and ``ROS_LOG_DIR``. Scripts should
    rather use :func:`isolated_domain` (in-process) or :func:`ros_env`.

    Parameters
    ----------
    domain_id : int
        The ROS_DOMAIN_ID (the caller holds its lease).
    network : bool, optional
        Discovery over the subnet instead of this host only.
    log_dir : str or os.PathLike, optional
        ``ROS_LOG_DIR`` of the node.
    base : mapping, optional
        The environment to start from (default ``os.environ``).

    Returns
    -------
    dict
        A new environment; ``base`` is not changed.

    """
    env = ros_env(domain_id, network).apply(base)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    if log_dir is not None:
        env['ROS_LOG_DIR'] = str(log_dir)
    return env


# Fast DDS settings the launcher gives its nodes (lockstep throughput). A reliable writer
# restarts a "NACK suppression" timer for each sample it sends; with Fast DDS's default duration
# (0 s) the timer fires at once, so every publication also wakes the participant's event thread
# (about 25-35 us of CPU a stage in each of the plant and the players). A running timer is not
# restarted, so with 10 ms it fires at most 100 times a second. The only other effect: a NACK
# that arrives within 10 ms of the sample it asks for is ignored (the sample is still in flight)
# and answered at the next heartbeat. QoS (history, depth, reliability, durability) still comes
# from the nodes; nothing here changes what is delivered. Applied only to rmw_fastrtps_cpp, only
# to runs on this machine (not --network: on a lossy link a suppressed NACK waits for the next

# signals `lqgame domain` passes on to its command
FORWARDED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


def _terminal_foreground():
    r"""
    Return True if this process's group is its terminal's foreground group.

    Then a Ctrl-C (SIGINT) or Ctrl-\ (SIGQUIT) typed at the terminal reaches
    every process of the group, the command included, and must not be sent
    to it a second time.
    """
    for fd in (0, 1, 2):
        try:
            if os.isatty(fd) and os.tcgetpgrp(fd) == os.getpgrp():
                return True
        except OSError:
            continue
    return False


def run_in_domain(command, domain_id=None, network=False, announce=None):
    """
    Run ``command`` on a leased ROS domain and return its exit code (``lqgame domain -- CMD``).

    The command runs in this process group (so it can use the terminal) with
    :func:`ros_env` applied to this environment and ``LQGAME_LEASED_DOMAIN_ID``
    set (:func:`isolated_domain` inside it then uses the same domain). The
    lease is held until the command ends. SIGTERM, SIGHUP, and SIGINT/SIGQUIT
    not typed at the terminal (which reach the command directly) are passed
    on to it; this function returns when it has exited. Call it from the main
    thread (it installs signal handlers, and restores them at the end).

    Parameters
    ----------
    command : sequence of str
        Program and arguments, e.g. ``['bash', 'examples/players_by_hand.sh', 'runs/x']``.
    domain_id : int, optional
        Lease this id instead of a free one.
    network : bool, optional
        ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` instead of ``LOCALHOST``.
    announce : callable, optional
        Called with the domain id once leased, before the command starts.

    Returns
    -------
    int
        The command's exit code; ``128 + N`` if signal N ended it.

    Raises
    ------
    RunConfigError
        If the domain cannot be leased (``field`` ``'domain_id'``).
    FileNotFoundError, PermissionError
        If the command cannot be started.

    """
    command = [os.fspath(c) for c in command]
    if not command:
        raise RunConfigError('command', 'nothing to run', 'give a command, e.g. bash script.sh')
    if shutil.which(command[0]) is None:  # refuse before leasing (Popen would say the same, later)
        if os.sep in command[0] and os.path.exists(command[0]):
            raise PermissionError(errno.EACCES, 'not executable', command[0])
        raise FileNotFoundError(errno.ENOENT, 'command not found', command[0])
    with allocate_domain(domain_id) as lease:
        env = ros_env(lease.domain_id, network).apply()
        env[LEASE_ENV] = str(lease.domain_id)
        if announce is not None:
            announce(lease.domain_id)
        proc, pending = None, []

        def forward(signum, frame):
            if signum in (signal.SIGINT, signal.SIGQUIT) and _terminal_foreground():
                return  # typed at the terminal: the command has it already
            if proc is None:
                pending.append(signum)
                return
            try:
                proc.send_signal(signum)
            except ProcessLookupError:
                pass
        previous = {sig: signal.signal(sig, forward) for sig in FORWARDED_SIGNALS}
        try:
            proc = subprocess.Popen(command, env=env)
            for signum in pending:
                proc.send_signal(signum)
            code = proc.wait()
        finally:
            if proc is not None and proc.returncode is None:  # an exception while waiting
                proc.terminate()
                proc.wait()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return 128 - code if code < 0 else code


def hold_domain(domain_id=None, network=False, announce=None):
    """
    Lease a domain and hold it until SIGINT, SIGTERM or SIGHUP.

    ``lqgame domain`` without a command.

    For processes started by hand in other terminals with ``export
    ROS_DOMAIN_ID=<id>``: no other lqgame run takes the id meanwhile.

    Parameters
    ----------
    domain_id : int, optional
        Lease this id instead of a free one.
    network : bool, optional
        Passed to ``announce``'s :func:`ros_env` (the range the others should use).
    announce : callable, optional
        Called with the :class:`RosEnv` of the leased domain once held.

    Returns
    -------
    int
        The signal that ended the hold.

    Raises
    ------
    RunConfigError
        If the domain cannot be leased.

    """
    sigs = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        with allocate_domain(domain_id) as lease:
            if announce is not None:
                announce(ros_env(lease.domain_id, network))
            return signal.sigwait(sigs)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)

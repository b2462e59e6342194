"""
ROS domains for lqgame runs and scripts: leases, environments, ``lqgame domain``.

Isolation: every run holds a lease on its ROS_DOMAIN_ID (:mod:`.lease`: an
``fcntl`` lock per domain, never a domain whose RTPS ports, :mod:`.ports`,
are bound by participants lqgame did not start) and uses LOCALHOST
discovery unless ``network=True``. Scripts that start ROS 2 themselves get
the same isolation from :func:`isolated_domain` (``with isolated_domain() as
domain:`` leases a free id and sets it in ``os.environ`` for the block),
shell scripts from ``lqgame domain -- CMD`` (:func:`run_in_domain`). A
process started inside either (``LQGAME_LEASED_DOMAIN_ID`` set to its
``ROS_DOMAIN_ID``) uses that lease instead of taking another
(:func:`lease_domain`).
"""

import contextlib
import errno
import os
import shutil
import signal
import subprocess
from dataclasses import dataclass

from .errors import RunConfigError
from .lease import (LEASE_ENV, MAX_DOMAIN_ID, MIN_DOMAIN_ID, DomainLease, allocate_domain,
                    check_domain_id, inherited_domain, lease_domain, lend_domain)
from .ports import domain_port_in_use, domain_ports

__all__ = ['DomainLease', 'allocate_domain', 'lease_domain', 'lend_domain', 'inherited_domain',
           'isolated_domain', 'ros_env',
           'RosEnv', 'run_in_domain', 'hold_domain', 'child_env', 'LEASE_ENV', 'MIN_DOMAIN_ID',
           'MAX_DOMAIN_ID', 'domain_ports', 'domain_port_in_use']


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
    check_domain_id(domain_id)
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
    ...     ...                                   # nodes, subprocess.run([...]) on domain
    ...     rclpy.shutdown()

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

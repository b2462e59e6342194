"""Start a whole run (recorder, players, plant: one OS process each) from Python.

    >>> from lqgame_ros.runtime.launch import run
    >>> res = run('config/paper_example.yaml', 60, horizons={'p1': 3, 'p2': 8}, record='runs/demo')
    >>> res.ok, res.costs, res.stages_per_second

:func:`run` blocks until the run is over; :class:`Launch` gives a handle on a
run in progress (its processes, the stage reached) for scripts and tests.

Isolation: every run holds an ``fcntl`` lock on a per-domain lock file under
the temp directory for its whole life, so two runs on one machine never share
a ROS_DOMAIN_ID (starting from a random id), and uses LOCALHOST discovery
unless ``network=True``. Scripts that start ROS 2 themselves get the same
isolation from :func:`isolated_domain` (``with isolated_domain() as domain:``
leases a free id and sets it in ``os.environ`` for the block), shell scripts
from ``lqgame domain -- CMD`` (:func:`run_in_domain`). Each node runs in
its own process group and session, and gets SIGTERM if the launcher dies
(Linux ``PR_SET_PDEATHSIG``); the launcher stops every group at the end, on
Ctrl-C and on SIGTERM (SIGTERM, then SIGKILL after a grace period).

How the launcher learns the result: it waits on the plant's process; the
plant writes a JSON summary (``result_file``, atomically) before it exits,
and its exit code says completed / completed with faults / aborted. Progress
comes from ``lqgame-progress`` lines the plant writes on stderr from a timer
(never from the lockstep path). With a recording, the costs are then
evaluated from the bag (:func:`lqgame_ros.runtime.evaluate.evaluate`).
"""

import contextlib
import errno
import fcntl
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from ..core import FiniteHorizonStrategy, closed_loop_costs, limit_fne
from ..core.errors import GameError, SolverError
from ..gamefile import load_game
from ..protocol import wire

__all__ = ['run', 'Launch', 'RunResult', 'DomainLease', 'allocate_domain', 'isolated_domain', 'ros_env', 'RosEnv',
           'run_in_domain', 'hold_domain', 'child_env', 'MAX_DOMAIN_ID']

# Linux: domain ids above 101 collide with the ephemeral port range (ROS 2 docs).
MIN_DOMAIN_ID, MAX_DOMAIN_ID = 1, 101
GRACE_S = 5.0


# --------------------------------------------------------------------------- domain ids

class DomainLease:
    """An exclusive hold on one ROS_DOMAIN_ID among lqgame runs on this machine.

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
    """Lease a ROS_DOMAIN_ID among lqgame runs on this machine.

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
    GameError
        If the requested id is invalid or held by another run, or every id is taken.

    See Also
    --------
    isolated_domain : lease a domain and set it in ``os.environ`` for a block.
    """
    if domain_id is not None:
        if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
            raise GameError('domain_id', f'must be an integer in 0..232, got {domain_id!r}')
        lease = DomainLease.try_acquire(domain_id)
        if lease is None:
            raise GameError('domain_id', f'ROS_DOMAIN_ID {domain_id} is in use by another lqgame run')
        return lease
    ids = list(range(MIN_DOMAIN_ID, MAX_DOMAIN_ID + 1))
    k = random.randrange(len(ids))
    for d in ids[k:] + ids[:k]:
        lease = DomainLease.try_acquire(d)
        if lease is not None:
            return lease
    raise GameError('domain_id', f'every ROS_DOMAIN_ID in {MIN_DOMAIN_ID}..{MAX_DOMAIN_ID} is in use by lqgame runs')


# Set (to the domain id) by the holder of a lease for the processes it starts, so that
# ``isolated_domain()`` in such a process uses that domain instead of leasing another.
LEASE_ENV = 'LQGAME_LEASED_DOMAIN_ID'


@dataclass(frozen=True)
class RosEnv:
    """The environment changes that put a process on one ROS domain (see :func:`ros_env`).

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
        """A copy of ``env`` (default ``os.environ``) with these changes made.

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
    """What to set and unset in an environment to use ROS domain ``domain_id``.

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
    GameError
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
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise GameError('domain_id', f'must be an integer in 0..232, got {domain_id!r}')
    return RosEnv(set={'ROS_DOMAIN_ID': str(domain_id),
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET' if network else 'LOCALHOST'},
                  unset=('ROS_LOCALHOST_ONLY',))


@contextlib.contextmanager
def isolated_domain(domain_id=None, network=False):
    """Lease a ROS domain and set it in ``os.environ`` for the ``with`` block.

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
    GameError
        If ``domain_id`` is invalid or held by another run, or every id is taken.

    Examples
    --------
    >>> from lqgame_ros.runtime.launch import isolated_domain
    >>> with isolated_domain() as domain:                  # doctest: +SKIP
    ...     rclpy.init()
    ...     ...                                            # nodes, subprocess.run([...]) on `domain`
    ...     rclpy.shutdown()
    """
    inherited = os.environ.get(LEASE_ENV)
    if inherited is not None and inherited == os.environ.get('ROS_DOMAIN_ID') and (
            domain_id is None or str(domain_id) == inherited):
        yield int(inherited)  # the parent's lease and environment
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
    """The whole environment of a node process started by the launcher.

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


# Fast DDS settings the launcher gives its nodes (issue 5, lockstep throughput). A reliable writer
# restarts a "NACK suppression" timer for each sample it sends; with Fast DDS's default duration
# (0 s) the timer fires at once, so every publication also wakes the participant's event thread
# (about 25-35 us of CPU a stage in each of the plant and the players). A running timer is not
# restarted, so with 10 ms it fires at most 100 times a second. The only other effect: a NACK
# that arrives within 10 ms of the sample it asks for is ignored (the sample is still in flight)
# and answered at the next heartbeat. QoS (history, depth, reliability, durability) still comes
# from the nodes; nothing here changes what is delivered. Applied only to rmw_fastrtps_cpp, only
# to runs on this machine (not --network: on a lossy link a suppressed NACK waits for the next
# periodic heartbeat, 3 s by default, and the lockstep with it), and not when the user gives a
# profiles file (FASTRTPS_DEFAULT_PROFILES_FILE).
FASTDDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'  # Fast DDS 2.x (Jazzy) reads this name
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by lqgame_ros.runtime.launch for the nodes of one run -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="lqgame_writer" is_default_profile="true">
    <times>
      <nackSupressionDuration><sec>0</sec><nanosec>10000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
</profiles>
"""


def use_fastdds_profile(env, directory, network=False):
    """Point ``env`` (a node environment) at the launcher's Fast DDS profile, written to ``directory``.

    Does nothing (returns ``None``) for a run across the network, for another
    RMW or when ``env`` names a profiles file already; else returns the
    profile's path.
    """
    if network or env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return None
    if env.get(FASTDDS_PROFILE_ENV) or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return None
    path = os.path.join(directory, 'fastdds_profile.xml')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(FASTDDS_PROFILE)
    env[FASTDDS_PROFILE_ENV] = path
    return path


# signals `lqgame domain` passes on to its command
FORWARDED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


def _terminal_foreground():
    """True if this process's group is its terminal's foreground group.

    Then a Ctrl-C (SIGINT) or Ctrl-\\ (SIGQUIT) typed at the terminal reaches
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
    """Run ``command`` on a leased ROS domain and return its exit code (``lqgame domain -- CMD``).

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
    GameError
        If the domain cannot be leased (``field`` ``'domain_id'``).
    FileNotFoundError, PermissionError
        If the command cannot be started.
    """
    command = [os.fspath(c) for c in command]
    if not command:
        raise GameError('command', 'nothing to run', 'give a command, e.g. bash script.sh')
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
    """Lease a domain and hold it until SIGINT, SIGTERM or SIGHUP (``lqgame domain`` without a command).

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
    GameError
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


# --------------------------------------------------------------------------- result

@dataclass(frozen=True)
class RunResult:
    """The outcome of :func:`run`.

    ``costs`` is the discounted cost realised over the ``stages`` stages
    played (from the recording when there is one, else the plant's own sum;
    both are the formula of DESIGN.md section 4); ``analytic_costs`` the
    closed-loop infinite-horizon cost of the finite-horizon strategy at these
    horizons; ``limit_costs`` that of the limiting FNE.
    """

    stages: int
    requested_stages: int
    outcome: str
    record: str
    stages_per_second: float
    nodes: dict
    costs: dict
    analytic_costs: dict
    limit_costs: dict
    horizons: dict
    faults: list
    rejected: dict
    exit_codes: dict
    returncode: int
    ok: bool
    run_id: str
    domain_id: int
    x0: list
    final_state: list
    cost_source: str
    errors: list = field(default_factory=list)
    logs: str = None
    evaluation: dict = None
    plant_costs: dict = None     # the plant's own running sum (equals ``costs`` when all is well)

    def payload(self):
        """The ``lqgame run --json`` object (DESIGN.md section 4 keys first)."""
        return {
            'stages': self.stages, 'record': self.record, 'stages_per_second': self.stages_per_second,
            'nodes': {name: {'pid': pid, 'exit_code': self.exit_codes.get(name)} for name, pid in self.nodes.items()},
            'players': {name: {'cost': self.costs.get(name), 'analytic_cost': self.analytic_costs.get(name),
                               'limit_cost': self.limit_costs.get(name),
                               'horizon': wire.horizon_value(self.horizons[name]),
                               'rejected': self.rejected.get(name, {})}
                        for name in self.horizons},
            'faults': self.faults,
            'ok': self.ok, 'outcome': self.outcome, 'requested_stages': self.requested_stages,
            'returncode': self.returncode, 'cost_source': self.cost_source, 'run_id': self.run_id,
            'domain_id': self.domain_id, 'x0': self.x0, 'final_state': self.final_state,
            'errors': self.errors, 'logs': self.logs,
        }


class _Terminated(Exception):
    """SIGTERM arrived while :func:`run` was waiting."""


# --------------------------------------------------------------------------- the launch

class Launch:
    """A run in progress. Validates everything before it starts a process.

    Parameters
    ----------
    game_file : str or os.PathLike
    stages : int
    horizons : mapping, optional
        Player name -> T^i (int or 'inf'); missing players take the game file's.
    record : str or os.PathLike, optional
        Recording directory (must not exist or be empty); no recorder if ``None``.
    timeout_s, on_timeout, rate_hz, x0
        Plant parameters (see :mod:`.plant`).
    network : bool
        Discovery over the subnet (players on other hosts) instead of LOCALHOST.
    domain_id : int, optional
        Use this ROS_DOMAIN_ID (still leased) instead of a free random one.
    progress : bool
        Show a tqdm progress bar when stdout and stderr are terminals.
    players_game_file : bool
        Give the players the game file (default); ``False``: they take the
        game from the /lqgame/game topic, like a player on another host.
    startup_timeout_s : float
        The plant gives up if the handshake is not complete by then.
    log_dir : str, optional
        Where the node logs go (default: a temporary directory, removed after
        a successful run and kept, and reported, otherwise).
    external_players : iterable of str
        Players not started here: they run elsewhere (``lqgame node player``
        on another host, with ``network=True`` and the same ``domain_id``);
        the plant waits for their hello like for any other player.
    executor : {'single', 'events'}, optional
        The nodes' rclpy executor (default: ``LQGAME_EXECUTOR`` if set, else
        'events', see :func:`.common.default_executor`): 'events' is rclpy's
        experimental C++ EventsExecutor (about half the CPU per stage),
        'single' the SingleThreadedExecutor.
    """

    def __init__(self, game_file, stages, horizons=None, record=None, timeout_s=10.0, on_timeout='abort',
                 rate_hz=0.0, x0=None, network=False, domain_id=None, progress=False, players_game_file=True,
                 startup_timeout_s=60.0, log_dir=None, executor=None, external_players=()):
        self.game_file = os.path.abspath(os.fspath(game_file))
        game = load_game(self.game_file)
        if isinstance(stages, bool) or not isinstance(stages, int) or stages < 1:
            raise GameError('stages', f'must be a positive integer, got {stages!r}')
        if on_timeout not in wire.ON_TIMEOUT:
            raise GameError('on_timeout', f"must be one of {', '.join(wire.ON_TIMEOUT)}, got {on_timeout!r}")
        for name, v in (('timeout_s', timeout_s), ('startup_timeout_s', startup_timeout_s)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < math.inf):
                raise GameError(name, f'must be a positive number of seconds, got {v!r}')
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not 0 <= rate_hz < math.inf:
            raise GameError('rate_hz', f'must be >= 0, got {rate_hz!r}')
        if horizons:
            game = game.with_horizons(horizons)
        if x0 is not None:
            game = game.with_x0(x0)
        game.require_x0()
        self.game = game
        self.stages = stages
        self.record = None
        if record is not None:
            path = Path(record)
            if path.exists() and (not path.is_dir() or any(path.iterdir())):
                raise GameError('record', f'{path}: already exists and is not an empty directory')
            self.record = str(path.resolve())
        self.timeout_s, self.on_timeout, self.rate_hz = float(timeout_s), on_timeout, float(rate_hz)
        self.startup_timeout_s = float(startup_timeout_s)
        self.network, self.requested_domain = network, domain_id
        self.progress = progress and sys.stdout.isatty() and sys.stderr.isatty()
        self.players_game_file = players_game_file
        self.user_log_dir = log_dir
        if executor not in (None, 'single', 'events'):
            raise GameError('executor', f"must be 'single' or 'events', got {executor!r}")
        self.executor = executor
        self.external = set(external_players or ())
        for name in sorted(self.external):
            game.index(name)  # GameError for an unknown player
        self.run_id = 'r' + uuid.uuid4().hex[:11]  # a letter first: `-p run_id:=...` must stay a string
        self.procs = {}          # node name -> Popen, in start order
        self.stage = 0           # last stage the plant reported
        self.started = False     # the plant reported the start of stage 1
        self.plant_done = False  # the plant reported its end
        self._cond = threading.Condition()
        self._threads = []
        self._lease = None
        self._domain_id = None
        self._log_files = []
        self._started = False
        self._bar = None

    # ------------------------------------------------------------------ processes
    @property
    def nodes(self):
        return {name: p.pid for name, p in self.procs.items()}

    @property
    def domain_id(self):
        return self._domain_id

    def _spawn(self, name, module, params, pipe_stderr=False):
        log = open(os.path.join(self.log_dir, f'{name}.log'), 'ab')  # O_APPEND: shared with _read_plant
        self._log_files.append(log)
        args = [sys.executable, '-m', module, '--ros-args', '-r', f'__node:={name}']
        for key, value in params.items():
            args += ['-p', f'{key}:={value}']
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.PIPE if pipe_stderr else subprocess.STDOUT,
                                env=self.env, start_new_session=True, cwd=os.getcwd())
        self.procs[name] = proc
        return proc

    def start(self):
        """Lease a domain id and start the recorder, the players and the plant."""
        if self._started:
            raise RuntimeError('already started')
        self._started = True
        try:
            self._lease = allocate_domain(self.requested_domain)
            self._domain_id = self._lease.domain_id
            if self.user_log_dir:
                os.makedirs(self.user_log_dir, exist_ok=True)
                self.log_dir = os.path.abspath(self.user_log_dir)
            else:
                self.log_dir = tempfile.mkdtemp(prefix='lqgame-run-')
            self.result_file = os.path.join(self.log_dir, 'result.json')
            self.env = child_env(self.domain_id, self.network, self.log_dir)
            self.env['LQGAME_PARENT_PID'] = str(os.getpid())
            use_fastdds_profile(self.env, self.log_dir, self.network)
            if self.executor:
                self.env['LQGAME_EXECUTOR'] = self.executor
            game = self.game
            if self.record:
                self._spawn(wire.RECORDER_NODE, 'lqgame_ros.runtime.recorder',
                            {'output': self.record, 'run_id': self.run_id})
            for name, T in zip(game.names, game.horizons):
                if name in self.external:
                    continue  # started elsewhere (another host: network=True and the same domain_id)
                params = {'player': name, 'horizon': wire.horizon_text(T), 'run_id': self.run_id}
                if self.players_game_file:
                    params['game_file'] = self.game_file
                self._spawn(wire.player_node(name), 'lqgame_ros.runtime.player', params)
            plant = {'game_file': self.game_file, 'stages': self.stages, 'timeout_s': repr(self.timeout_s),
                     'on_timeout': self.on_timeout, 'rate_hz': repr(self.rate_hz),
                     'wait_for_recorder': 'true' if self.record else 'false',
                     'startup_timeout_s': repr(self.startup_timeout_s), 'result_file': self.result_file,
                     'run_id': self.run_id, 'progress_period_s': '0.2',
                     'x0': '[' + ','.join(repr(float(v)) for v in game.x0) + ']'}
            proc = self._spawn(wire.PLANT_NODE, 'lqgame_ros.runtime.plant', plant, pipe_stderr=True)
            if self.progress:
                from tqdm import tqdm
                self._bar = tqdm(total=self.stages, unit='stage', desc=game.name, leave=False)
            reader = threading.Thread(target=self._read_plant, args=(proc,), daemon=True)
            reader.start()
            self._threads.append(reader)
        except BaseException:
            self.stop()
            raise
        return self

    def _read_plant(self, proc):
        """Copy the plant's stderr to its log, taking out the progress lines."""
        log = open(os.path.join(self.log_dir, f'{wire.PLANT_NODE}.log'), 'ab')
        prefix = wire.PROGRESS_PREFIX.encode()
        try:
            for line in proc.stderr:
                if line.startswith(prefix):
                    try:
                        fields = line.split()
                        stage = int(fields[1])
                    except (IndexError, ValueError):
                        continue
                    with self._cond:
                        self.stage = stage
                        self.started = True
                        self.plant_done |= fields[-1] == b'done'
                        self._cond.notify_all()
                    if self._bar is not None:
                        self._bar.update(stage - self._bar.n)
                else:
                    log.write(line)
                    log.flush()
        finally:
            log.close()
            with self._cond:
                self._cond.notify_all()

    def wait_for_stage(self, stage, timeout=None):
        """Block until the plant reports ``stage`` (or it exits / ``timeout``); returns the stage reached."""
        end = None if timeout is None else time.monotonic() + timeout
        plant = self.procs[wire.PLANT_NODE]
        with self._cond:
            while self.stage < stage and plant.poll() is None:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._cond.wait(0.5 if left is None else min(left, 0.5))
            return self.stage

    def _early_failure(self):
        """A recorder or player that ended before the plant did (before or at start-up)."""
        for name, proc in self.procs.items():
            if name == wire.PLANT_NODE or proc.poll() is None:
                continue
            # a recorder that fails loses the recording; anyone gone during the handshake blocks it.
            # (Players and recorder exit 0 on the plant's 'done' event, possibly before the plant.)
            if (name == wire.RECORDER_NODE and proc.returncode != 0) or not (self.started or self.plant_done):
                return name, proc.returncode
        return None

    def wait(self, timeout=None):
        """Wait for the plant to finish, stop every node, evaluate; return the :class:`RunResult`."""
        plant = self.procs[wire.PLANT_NODE]
        end = None if timeout is None else time.monotonic() + timeout
        errors = []
        try:
            while True:
                try:
                    plant.wait(timeout=0.2)
                    break
                except subprocess.TimeoutExpired:
                    pass
                failed = self._early_failure()
                if failed:
                    try:  # the plant may be finishing already (nodes exit on its 'done' event)
                        plant.wait(timeout=2.0)
                        break
                    except subprocess.TimeoutExpired:
                        pass
                    errors.append(f'{failed[0]} exited with code {failed[1]} before the plant finished'
                                  + ('' if self.started else ' (during the start-up handshake)'))
                    break
                if end is not None and time.monotonic() > end:
                    errors.append(f'the run did not finish within {timeout} s')
                    break
            self._wind_down(plant.returncode is not None)
        finally:
            self.stop()
        return self._result(errors)

    def _wind_down(self, plant_done):
        """After the plant: the recorder finalises and players exit on 'done'; stop what remains."""
        rec = self.procs.get(wire.RECORDER_NODE)
        if rec is not None and plant_done:
            try:
                rec.wait(timeout=GRACE_S + 10.0)
            except subprocess.TimeoutExpired:
                pass
        for name, proc in self.procs.items():
            if name in (wire.PLANT_NODE, wire.RECORDER_NODE) or not plant_done:
                continue
            try:
                proc.wait(timeout=GRACE_S)
            except subprocess.TimeoutExpired:
                pass

    def stop(self, grace=GRACE_S):
        """Terminate every node's process group (SIGTERM, then SIGKILL after ``grace``); idempotent."""
        alive = [p for p in self.procs.values() if p.poll() is None]
        for proc in alive:
            _signal_group(proc, signal.SIGTERM)
        end = time.monotonic() + grace
        for proc in alive:
            try:
                proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait()
        for thread in self._threads:
            thread.join(timeout=grace)
        self._threads = []
        for proc in self.procs.values():
            if proc.stderr is not None:
                proc.stderr.close()
        for log in self._log_files:
            log.close()
        self._log_files = []
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._lease is not None:
            self._lease.release()
            self._lease = None

    def __enter__(self):
        if not self._started:
            self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------------ the result
    def _result(self, errors):
        game = self.game
        codes = {name: p.returncode for name, p in self.procs.items()}
        summary = {}
        try:
            with open(self.result_file, encoding='utf-8') as fh:
                summary = json.load(fh)
        except (OSError, ValueError, AttributeError):
            errors.append('the plant wrote no result (it crashed or was killed); see its log')
        faults = list(summary.get('faults', []))
        plant_code = codes.get(wire.PLANT_NODE)
        stages = int(summary.get('stages', 0))
        costs = {name: p.get('cost') for name, p in summary.get('players', {}).items()}
        plant_costs = dict(costs)
        rejected = {name: p.get('rejected', {}) for name, p in summary.get('players', {}).items()}
        source = 'plant' if costs else 'none'
        evaluation = None
        if self.record:
            from ..bag import BagError
            from .evaluate import evaluate
            try:
                ev = evaluate(self.record, analytic=False)
                evaluation = ev.payload()
                if summary and ev.stages != stages:
                    errors.append(f'the recording holds {ev.stages} complete stages, the plant played {stages}')
                costs, source = ev.costs, 'recording'
                if ev.truncated:
                    errors.append(f'the recording {self.record} is truncated')
            except BagError as err:
                errors.append(f'cannot evaluate the recording: {err}')
        for name, code in codes.items():
            if name == wire.PLANT_NODE:
                continue
            if code not in (0, None):
                errors.append(f'{name} exited with code {code}')
        horizons = dict(zip(game.names, game.horizons))
        for name, p in summary.get('players', {}).items():  # what each player said in its hello
            if p.get('horizon') is not None and name in horizons:
                horizons[name] = math.inf if p['horizon'] in ('inf', math.inf) else int(p['horizon'])
        analytic, limit = self._analytic(horizons)
        outcome = summary.get('outcome') or ('failed' if plant_code else 'unknown')
        ok = (plant_code == 0 and outcome == 'completed' and not faults and not errors)
        returncode = 0 if ok else (plant_code if plant_code not in (0, None) and plant_code > 0 else 1)
        logs = self.log_dir
        if ok and not self.user_log_dir:
            shutil.rmtree(self.log_dir, ignore_errors=True)
            logs = None
        return RunResult(
            stages=stages, requested_stages=self.stages, outcome=outcome, record=self.record,
            stages_per_second=float(summary.get('stages_per_second', 0.0)), nodes=self.nodes, costs=costs,
            analytic_costs=analytic, limit_costs=limit, horizons=horizons,
            faults=faults, rejected=rejected, exit_codes=codes, returncode=returncode, ok=ok,
            run_id=self.run_id, domain_id=self.domain_id, x0=game.x0.tolist(),
            final_state=summary.get('final_state'), cost_source=source, errors=errors, logs=logs,
            evaluation=evaluation, plant_costs=plant_costs)

    def _analytic(self, horizons):
        game = self.game
        analytic, limit = {}, {}
        try:
            strat = FiniteHorizonStrategy(game, horizons)
            analytic = dict(zip(game.names, map(float, closed_loop_costs(game, strat))))
        except (SolverError, GameError):
            pass
        try:
            lim = limit_fne(game)
            if lim.ok:
                limit = dict(zip(game.names, map(float, lim.costs())))
        except (SolverError, GameError):
            pass
        return analytic, limit


def _signal_group(proc, sig):
    """Signal ``proc``'s process group (it is the group leader), if it is still ours."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def run(game_file, stages, horizons=None, record=None, timeout_s=10.0, on_timeout='abort', rate_hz=0.0,
        x0=None, network=False, domain_id=None, progress=False, players_game_file=True, startup_timeout_s=60.0,
        log_dir=None, timeout=None, executor=None, external_players=()):
    """Run the game as ROS 2 processes and return a :class:`RunResult` (see :class:`Launch`).

    ``timeout`` bounds the whole run (seconds; default none). Ctrl-C and
    SIGTERM (when called from the main thread) stop every process and then
    raise ``KeyboardInterrupt``.
    """
    launch = Launch(game_file, stages, horizons=horizons, record=record, timeout_s=timeout_s,
                    on_timeout=on_timeout, rate_hz=rate_hz, x0=x0, network=network, domain_id=domain_id,
                    progress=progress, players_game_file=players_game_file, startup_timeout_s=startup_timeout_s,
                    log_dir=log_dir, executor=executor, external_players=external_players)
    previous = None
    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread:
        def on_term(signum, frame):
            raise _Terminated()
        previous = signal.signal(signal.SIGTERM, on_term)
    try:
        launch.start()
        return launch.wait(timeout=timeout)
    except _Terminated:
        raise KeyboardInterrupt('SIGTERM') from None
    finally:
        try:
            launch.stop()
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, previous)

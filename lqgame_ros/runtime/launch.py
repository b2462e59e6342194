"""Start a whole run (recorder, players, plant: one OS process each) from Python.

    >>> from lqgame_ros.runtime.launch import run
    >>> res = run('config/paper_example.yaml', 60, horizons={'p1': 3, 'p2': 8}, record='runs/demo')
    >>> res.ok, res.costs, res.stages_per_second

:func:`run` blocks until the run is over; :class:`Launch` gives a handle on a
run in progress (its processes, the stage reached) for scripts and tests.

Isolation: every run holds an ``fcntl`` lock on a per-domain lock file under
the temp directory for its whole life, so two runs on one machine never share
a ROS_DOMAIN_ID (starting from a random id), and uses LOCALHOST discovery
unless ``network=True``. Each node runs in its own process group and session,
and gets SIGTERM if the launcher dies (Linux ``PR_SET_PDEATHSIG``); the
launcher stops every group at the end, on Ctrl-C and on SIGTERM (SIGTERM,
then SIGKILL after a grace period).

How the launcher learns the result: it waits on the plant's process; the
plant writes a JSON summary (``result_file``, atomically) before it exits,
and its exit code says completed / completed with faults / aborted. Progress
comes from ``lqgame-progress`` lines the plant writes on stderr from a timer
(never from the lockstep path). With a recording, the costs are then
evaluated from the bag (:func:`lqgame_ros.runtime.evaluate.evaluate`).
"""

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
from . import wire

__all__ = ['run', 'Launch', 'RunResult', 'DomainLease', 'allocate_domain', 'child_env', 'MAX_DOMAIN_ID']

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
    """Lease ``domain_id``, or a free id in 1..101 starting from a random one.

    Raises
    ------
    GameError
        If the requested id is invalid or held by another run, or every id is taken.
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


def child_env(domain_id, network=False, log_dir=None, base=None):
    """Environment of a node process: domain, discovery range, logs, unbuffered output."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET' if network else 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated; would override the range with a warning
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    if log_dir is not None:
        env['ROS_LOG_DIR'] = str(log_dir)
    return env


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
        The nodes' rclpy executor (default: ``LQGAME_EXECUTOR`` or 'single');
        'events' is rclpy's experimental C++ EventsExecutor, about 1.7x faster.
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

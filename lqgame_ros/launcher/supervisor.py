"""
The node processes of one run: start them, watch them, stop them (:class:`Launch`, :func:`run`).

Each node runs in its own process group and session, and gets SIGTERM if the
launcher dies (Linux ``PR_SET_PDEATHSIG``, set by the node); the launcher
stops every group at the end, on Ctrl-C and on SIGTERM (SIGTERM, then
SIGKILL after a grace period).

How the launcher learns the result: it waits on the plant's process; the
plant writes a JSON summary (``result_file``) before it exits, and its exit
code says completed / completed with faults / aborted. Progress comes from
``lqgame-progress`` lines the plant writes on stderr from a timer. A node
that exits before the run has started ends the run at once, with that node's
own error line (from its log).

A composed run (``compose``) starts one process instead, the container
(:mod:`lqgame_ros.runtime.container`), with every node the launcher would
start; it stands in for the plant's process (the plant's exit code, result
file and progress lines are its own), and its log is ``lqgame_container.log``.
"""

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

from .errors import RunConfigError
from ..protocol import wire
from .config import RunConfig
from .domain import lease_domain
from .processes import (CONTAINER_NAME, NODE_MODULES, WARM_MODULES, external_player_command,
                        node_command, node_env, node_error, node_error_line, node_specs,
                        signal_group, spawn_nodes, write_container_spec, write_run_files)
from .result import assemble_result, read_summary

__all__ = ['Launch', 'run', 'RunInterrupted', 'GRACE_S', 'node_command', 'node_error',
           'node_error_line', 'NODE_MODULES', 'WARM_MODULES']

GRACE_S = 5.0


class RunInterrupted(KeyboardInterrupt):
    """
    SIGINT or SIGTERM ended :func:`run`.

    ``result`` is the :class:`~.result.RunResult` of what was played.
    """

    def __init__(self, result, signal_name='SIGINT'):
        super().__init__(signal_name)
        self.result = result


class _Terminated(Exception):
    """SIGTERM arrived while :func:`run` was waiting."""


class Launch:
    """
    A run in progress.

    Everything is validated (a :class:`~.config.RunConfig`) before it starts a process.

    Parameters
    ----------
    game_file : str or os.PathLike, optional
        The game (or give ``config``).
    stages : int, optional
        Stages to play.
    config : RunConfig, optional
        The run's options, instead of ``game_file``, ``stages`` and ``**options``.
    announce : callable, optional
        Called with this launch once its domain is leased, before any node
        starts (``lqgame run`` prints the domain and how to start external players).
    **options
        Any other :class:`~.config.RunConfig` field (``horizons``, ``record``, ``timeout_s``...).

    Raises
    ------
    RunConfigError, GameError
        An invalid option or game, before anything starts.

    """

    def __init__(self, game_file=None, stages=None, *, config=None, announce=None, **options):
        if config is None:
            config = RunConfig.build(game_file, stages, **options)
        elif game_file is not None or stages is not None or options:
            raise RunConfigError('config', 'given together with other options',
                                 'give either config or the options')
        self.config = config
        self.announce = announce
        from ..protocol.codec import new_run_id  # numpy: not at import (lqgame --help)
        self.run_id = new_run_id()
        self.procs = {}          # node name -> Popen, in start order
        # nodes the launcher had to signal (they had not exited by themselves)
        self.stopped = set()
        self.stage = 0           # last stage the plant reported
        self.started = False     # the plant reported the start of stage 1
        self.plant_done = False  # the plant reported its end
        # (node, exit code for the run, its error line): a node that failed at start-up
        self.failure = None
        self.interrupted_at = None  # the last stage reported when a signal ended the run
        self.log_dir = None
        self.result_file = None
        self.env = None
        self._strategy = None
        self._analytic = None    # (horizons, AnalyticCosts), computed while the nodes start
        self._cond = threading.Condition()
        self._threads = []
        self._lease = None
        self._domain_id = None
        self._log_files = []
        self._begun = False
        self._bar = None

    # ------------------------------------------------------------------ a view of the run
    @property
    def game(self):
        return self.config.game

    @property
    def stages(self):
        return self.config.stages

    @property
    def record(self):
        return self.config.record

    @property
    def nodes(self):
        """Node name -> pid of every process started."""
        return {name: p.pid for name, p in self.procs.items()}

    @property
    def domain_id(self):
        return self._domain_id

    def external_player_command(self, player):
        """
        Return the command that starts external player ``player`` on this run's domain.

        After :meth:`start`.
        """
        return external_player_command(self.config, self.domain_id, self.run_id, player)

    # ------------------------------------------------------------------ processes
    def _log_path(self, name):
        """
        Return the log of process ``name``.

        In a composed run, the plant's process is the container.
        """
        if name == wire.PLANT_NODE and self.config.compose:
            name = CONTAINER_NAME
        return os.path.join(self.log_dir, f'{name}.log')

    def _spawn_all(self, jobs):
        """Start the nodes ``(name, kind, params, pipe_stderr)`` in order; their processes."""
        logs = [open(self._log_path(job[0]), 'ab') for job in jobs]  # O_APPEND (_read_plant)
        self._log_files += logs

        def register(procs):   # also those started when a signal interrupts: all are stopped
            self.procs.update((job[0], p) for job, p in zip(jobs, procs) if p is not None)
        return spawn_nodes([(node_command(kind, name, params), log, pipe) for
                            (name, kind, params, pipe), log in zip(jobs, logs)], self.env,
                           fork=self.config.spawn == 'fork', started=register)

    def _check(self):
        """
        Solve here first what the players will solve.

        a failure is reported before any process starts.
        """
        from ..core.analytic import check_horizons
        cfg = self.config
        game = cfg.game
        horizons = {n: (cfg.horizon_of(n) if n in cfg.started_players else 1) for n in game.names}
        strategy = check_horizons(game, horizons)
        self._strategy = None if cfg.external_players else strategy

    def _lease_domain(self):
        cfg = self.config
        try:
            return lease_domain(cfg.domain_id)
        except RunConfigError as err:
            hint = err.hint
            if 'in use by another' in err.fact:
                hint = f'pick another {cfg.shown("domain_id")}, or leave it out to get a free one'
            raise cfg.error('domain_id', err.fact, hint or '') from None

    def start(self):
        """
        Check the players' horizons, lease a domain, start the recorder, the players and the plant.

        Raises
        ------
        SolverError
            A player could not solve its game (no limiting FNE for a player
            at ``inf``, a singular ``H``); no process was started.
        RunConfigError
            The domain cannot be leased.

        """
        if self._begun:
            raise RuntimeError('already started')
        self._begun = True
        cfg = self.config
        self._check()
        if cfg.spawn == 'fork':  # the fork server's imports overlap the set-up (none if refused)
            from .warm import prestart
            if prestart(WARM_MODULES):
                self._prepare_result()  # while the server imports, on the other core
        try:
            self._lease = self._lease_domain()
            self._domain_id = self._lease.domain_id
            if cfg.log_dir:
                os.makedirs(cfg.log_dir, exist_ok=True)
                self.log_dir = cfg.log_dir
            else:
                self.log_dir = tempfile.mkdtemp(prefix='lqgame-run-')
            self.result_file = os.path.join(self.log_dir, 'result.json')
            cfg = self.config = write_run_files(cfg, self.log_dir)
            self.env = node_env(self.domain_id, cfg, self.log_dir)
            if self.announce is not None:
                self.announce(self)
            if cfg.foxglove is not None:
                self._start_watcher(cfg)
            nodes = node_specs(cfg, self.run_id, self.result_file)
            if cfg.compose:
                proc = self._spawn_all([(wire.PLANT_NODE, 'container',
                                         self._container_spec(nodes), True)])[-1]
            else:
                proc = self._spawn_all([(name, kind, params, kind == 'plant')
                                        for kind, name, params in nodes])[-1]
            if cfg.progress and sys.stdout.isatty() and sys.stderr.isatty():
                from tqdm import tqdm
                self._bar = tqdm(total=cfg.stages, unit='stage', desc=cfg.game.name, leave=False)
            reader = threading.Thread(target=self._read_plant, args=(proc,), daemon=True)
            reader.start()
            self._threads.append(reader)
        except BaseException:
            self.stop()
            raise
        return self

    def _start_watcher(self, cfg):
        """Start the watcher of ``--foxglove`` in its own process (the plant waits for it)."""
        from ..live.address import exposure_warning, is_loopback, parse_address
        from ..live import WATCH_NODE
        host, port = parse_address(cfg.foxglove)
        if not is_loopback(host):
            print(f'lqgame run: {exposure_warning(host, port)}', file=sys.stderr, flush=True)
        shown = f'[{host}]' if ':' in host else host
        print(f'lqgame run: serving the run on ws://{shown}:{port} (Foxglove); it starts once a '
              f'client subscribes to /lqgame/state, or after {cfg.foxglove_wait:g} s',
              file=sys.stderr, flush=True)
        params = {'host': host, 'port': str(port), 'run_id': self.run_id,
                  'players': ','.join(cfg.game.names), 'client_wait_s': repr(cfg.foxglove_wait)}
        params.update({'key_file': cfg.key_file} if cfg.key_file else {})
        self._spawn_all([(WATCH_NODE, 'watch', params, False)])

    def _container_spec(self, nodes):
        """
        Write the container's spec (every node and its parameters) in the log directory.

        Its path.
        """
        return write_container_spec(os.path.join(self.log_dir, f'{CONTAINER_NAME}.json'), nodes)

    def _read_plant(self, proc):
        """Copy the plant's stderr to its log, taking out the progress lines."""
        log = open(self._log_path(wire.PLANT_NODE), 'ab')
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
        """
        Block until the plant reports ``stage`` (or it exits / ``timeout``).

        Returns the stage reached.
        """
        end = None if timeout is None else time.monotonic() + timeout
        plant = self.procs[wire.PLANT_NODE]
        with self._cond:
            while self.stage < stage and plant.poll() is None:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._cond.wait(0.5 if left is None else min(left, 0.5))
            return self.stage

    def _failed_node(self):
        """
        Return a node that failed before the plant finished.

        ``(name, exit code)``, or ``None``.
        """
        for name, proc in self.procs.items():
            if proc.poll() is None:
                continue
            if name == wire.PLANT_NODE:  # bad input, or a crash (no result written)
                if proc.returncode == wire.EXIT_BAD_INPUT or (
                        proc.returncode and not os.path.exists(self.result_file)):
                    return name, proc.returncode
                continue
            # a recorder that fails loses the recording; anyone gone during the handshake blocks
            # it. (Players and recorder exit 0 on the plant's 'done' event, possibly before the
            # plant; a recorder that closed the recording after 'done' with a stream short of its
            # last stage, as when a killed player's last control never reached it, exits 3: the
            # result says so.)
            if name == wire.RECORDER_NODE and proc.returncode != 0:
                if not (self.plant_done and proc.returncode == wire.EXIT_FAULTS):
                    return name, proc.returncode
            elif not (self.started or self.plant_done):
                return name, proc.returncode
        return None

    def _named_at_start_up(self, grace=15.0):
        """
        Return the node the plant's start-up fault names, once it has exited, or ``None``.

        The plant ends the handshake as soon as a node's ``failed`` message arrives, often
        before that node has exited: its own exit code (2: bad input) is the run's.
        """
        failure = (read_summary(self.result_file) or {}).get('startup_failure') or {}
        proc = self.procs.get(failure.get('node'))
        if proc is None:
            return None
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            return None
        return (failure['node'], proc.returncode) if proc.returncode else None

    def _note_failure(self, name, code, errors, at_start_up=False):
        """
        Record the node's own error line as the run's first error.

        The run's exit code follows the node's.
        """
        if name == wire.PLANT_NODE:  # its stderr reaches its log through _read_plant: let it
            for thread in self._threads:   # finish (at the pipe's end) before the log is read
                thread.join(timeout=GRACE_S)
        logger, line = node_error(self._log_path(name)) if code > 0 else (None, None)
        when = ' at start-up' if at_start_up or not self.started else ''
        what = f'was killed by signal {-code}' if code < 0 else f'exited with code {code}'
        shown = logname = name
        # the container: name the node that failed in it
        if self.config.compose and name == wire.PLANT_NODE:
            logname = CONTAINER_NAME
            shown = CONTAINER_NAME + (f' ({logger})' if logger and logger != CONTAINER_NAME
                                      else '')
        text = f'{shown} {what}{when}' + (f': {line}' if line
                                          else f'; see {logname}.log in the node logs')
        run_code = wire.EXIT_BAD_INPUT if code == wire.EXIT_BAD_INPUT else wire.EXIT_ABORTED
        self.failure = (name, run_code, text)
        errors.insert(0, text)

    def wait(self, timeout=None):
        """
        Wait for the plant to finish, stop every node, evaluate.

        Return the :class:`~.result.RunResult`.

        Parameters
        ----------
        timeout : float, optional
            Bound on the wait (default: the config's ``timeout``, else none).

        """
        timeout = self.config.timeout if timeout is None else timeout
        plant = self.procs[wire.PLANT_NODE]
        self._prepare_result()
        end = None if timeout is None else time.monotonic() + timeout
        errors = []
        try:
            while True:
                try:
                    plant.wait(timeout=0.2)
                except subprocess.TimeoutExpired:
                    pass
                failed = self._failed_node()
                if failed and failed[0] != wire.PLANT_NODE and self.started:
                    try:  # the plant may be finishing already (nodes exit on its 'done' event)
                        plant.wait(timeout=2.0)
                        failed = self._failed_node()
                    except subprocess.TimeoutExpired:
                        pass
                if failed:
                    self._note_failure(*failed, errors)
                    break
                if plant.returncode is not None:
                    failed = self._named_at_start_up()
                    if failed:
                        self._note_failure(*failed, errors, at_start_up=True)
                    break
                if end is not None and time.monotonic() > end:
                    errors.append(f'the run did not finish within {timeout} s')
                    break
            self._wind_down(plant.returncode is not None and self.failure is None)
        finally:
            self.stop()
        return assemble_result(self, errors)

    def _wind_down(self, plant_done):
        """
        After the plant: the recorder finalises and players exit on 'done'.

        Stop what remains.
        """
        if not plant_done:
            return
        rec = self.procs.get(wire.RECORDER_NODE)
        if rec is not None:
            try:
                rec.wait(timeout=GRACE_S + 10.0)
            except subprocess.TimeoutExpired:
                pass
        for name, proc in self.procs.items():
            if name in (wire.PLANT_NODE, wire.RECORDER_NODE):
                continue
            try:
                proc.wait(timeout=GRACE_S)
            except subprocess.TimeoutExpired:
                pass

    def stop(self, grace=GRACE_S):
        """
        Terminate every node's process group (SIGTERM, then SIGKILL after ``grace``).

        idempotent.
        """
        alive = [p for p in self.procs.values() if p.poll() is None]
        self.stopped |= {name for name, p in self.procs.items() if p in alive}
        for proc in alive:
            signal_group(proc, signal.SIGTERM)
        end = time.monotonic() + grace
        for proc in alive:
            try:
                proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                signal_group(proc, signal.SIGKILL)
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

    def interrupted_result(self):
        """Stop every node and return the :class:`~.result.RunResult` of an interrupted run."""
        # faults after it may be the signal's (a player it stopped)
        self.interrupted_at = self.stage
        self.stop()
        return assemble_result(self, [], interrupted=True)

    def analytic(self, horizons):
        """
        Exact costs at ``horizons`` (name -> T^i).

        :class:`~lqgame_ros.core.analytic.AnalyticCosts`.
        """
        if self._analytic is not None and self._analytic[0] == horizons:
            return self._analytic[1]
        from ..core.analytic import analytic_costs
        game = self.config.game
        same = self._strategy is not None and dict(zip(game.names,
                                                       self._strategy.horizons)) == horizons
        return analytic_costs(game, horizons, strategy=self._strategy if same else None)

    def _prepare_result(self):
        """
        Compute ahead what the result needs: the checked profile's exact costs, the imports.

        Done while the nodes (or the fork server) start, so that the end of the run waits
        for neither; the result uses them if the players played the profile checked.
        """
        if self._strategy is not None and self._analytic is None:
            horizons = dict(zip(self.config.game.names, self._strategy.horizons))
            self._analytic = (horizons, self.analytic(horizons))
        if self.config.record:
            from ..protocol import evaluate  # noqa: F401 (imported now, used at the end)

    def __enter__(self):
        if not self._begun:
            self.start()
        return self

    def __exit__(self, *exc):
        self.stop()


def run(game_file=None, stages=None, *, config=None, announce=None, **options):
    """
    Run the game as ROS 2 processes.

    Recorder, players, plant; and return a :class:`~.result.RunResult`.

    Parameters
    ----------
    game_file : str, os.PathLike or Game
        The game (a YAML file, or a ``Game`` object).
    stages : int
        Stages to play.
    config : RunConfig, optional
        All the options at once, instead of ``game_file``, ``stages`` and ``**options``.
    announce : callable, optional
        See :class:`Launch`.
    **options
        Any :class:`~.config.RunConfig` field: ``horizons``, ``record``,
        ``timeout_s``, ``on_timeout``, ``rate_hz``, ``x0``, ``network``,
        ``domain_id``, ``external_players``, ``players_game_file``,
        ``startup_timeout_s``, ``log_dir``, ``executor``, ``compose``, ``progress``,
        ``timeout`` (bound on the whole run, seconds).

    Returns
    -------
    RunResult

    Raises
    ------
    RunConfigError, GameError
        Invalid options, before anything starts.
    SolverError
        A player could not solve its game; nothing was started.
    RunInterrupted
        SIGINT (Ctrl-C) or SIGTERM (when called from the main thread): every
        process is stopped first; ``.result`` holds what was played.

    Examples
    --------
    >>> from lqgame_ros.launcher import run
    >>> res = run('config/paper_example.yaml', 60, horizons={'p1': 3, 'p2': 8}, record='runs/demo')
    # doctest: +SKIP
    >>> res.ok, res.costs, res.stages_per_second
    # doctest: +SKIP

    """
    launch = Launch(game_file, stages, config=config, announce=announce, **options)
    previous = None
    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread:
        terminated = []

        def on_term(signum, frame):
            if not terminated:  # once: a second SIGTERM must not break off the stop
                terminated.append(signum)
                raise _Terminated()
        previous = signal.signal(signal.SIGTERM, on_term)
    try:
        try:
            launch.start()
            return launch.wait()
        except _Terminated:
            raise RunInterrupted(launch.interrupted_result(), 'SIGTERM') from None
        except RunInterrupted:
            raise
        except KeyboardInterrupt:
            raise RunInterrupted(launch.interrupted_result(), 'SIGINT') from None
    finally:
        try:
            launch.stop()
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, previous)

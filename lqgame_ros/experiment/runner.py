"""
Running an experiment: the queue of cells, the local workers, the results as they come.

Each cell is one recorded run (:func:`.cell.run_cell`) on its own leased
domain, ``jobs`` cells at a time (threads; the work is in the node
processes), or a task of a Dask cluster (:mod:`.cluster`). After every
cell the results are written
(:mod:`.results`); a rerun skips every cell whose row is in
``results.json`` and whose recording evaluates.
"""

import os
import queue as _queue_mod
import shutil
import threading
import time
from dataclasses import dataclass

from ..jsonutil import jsonable
from .cell import ActiveRuns, own_domains, run_cell
from .results import finished_rows, write_results
from .spec import cells, check_jobs

__all__ = ['ExperimentResult', 'ExperimentInterrupted', 'run_experiment', 'CellQueue']


class ExperimentInterrupted(KeyboardInterrupt):
    """Ctrl-C ended :func:`run_experiment`: ``finished`` of ``total`` cells are in ``output``."""

    def __init__(self, finished, total, output):
        super().__init__(f'{finished} of {total} cells finished; results in {output}')
        self.finished, self.total, self.output = finished, total, output


class CellQueue:
    """The cells left to run; a worker takes the one that keeps most of its players."""

    def __init__(self, todo):
        self._lock = threading.Lock()
        self.todo = list(todo)
        self.closed = False

    def take(self, horizons):
        """Return the next cell for a worker whose players are up at ``horizons`` (or None)."""
        with self._lock:
            if self.closed or not self.todo:
                return None
            best = max(range(len(self.todo)),
                       key=lambda k: (sum(horizons.get(n) == T for n, T in self.todo[k].horizons),
                                      -k))
            return self.todo.pop(best)

    def close(self):
        """Hand out no more cells."""
        with self._lock:
            self.closed = True


@dataclass(frozen=True)
class ExperimentResult:
    """What :func:`run_experiment` did: every row (finished before and now), in grid order."""

    rows: list
    ran: int                 # cells run by this call
    skipped: int             # cells finished before (skipped)
    seconds: float           # wall time of the runs made by this call
    runs_per_minute: float   # ``ran`` per minute of ``seconds`` (None if nothing ran)
    jobs: int
    output: str
    heatmap: str = None      # the PNG written (by the command line)
    cells: list = None       # statistics per cell over its seeds (results.cell_statistics)
    workers: int = None      # the cluster's workers (None: the local runner)
    scheduler: str = None    # the scheduler's address (None: the local runner)

    @property
    def ok(self):
        """Return whether every clean cell completed and every fault was injected."""
        return all(r.get('ok') if r.get('fault') is None
                   else r.get('fault_injected_at') is not None for r in self.rows)

    def payload(self):
        """Return the ``lqgame experiment --json`` object."""
        keep = ('cell', 'horizons', 'seed', 'noise', 'on_timeout', 'fault', 'beliefs', 'outcome',
                'ok', 'stages', 'costs', 'analytic_costs', 'gap', 'epsilon', 'expected_costs',
                'faults',
                'fault_ranges', 'fault_injected_at', 'wall_s', 'record', 'players_kept', 'errors',
                'worker')
        return jsonable({'runs': [{k: r.get(k) for k in keep} for r in self.rows],
                         'cells': self.cells or [], 'ran': self.ran, 'skipped': self.skipped,
                         'jobs': self.jobs, 'seconds': self.seconds,
                         'runs_per_minute': self.runs_per_minute, 'workers': self.workers,
                         'scheduler': self.scheduler, 'output': self.output,
                         'heatmap': self.heatmap})


class _Study:
    """The rows of one :func:`run_experiment`: done before, done now, written as they come."""

    def __init__(self, spec, rerun, progress, info):
        self.spec, self.progress, self.info = spec, progress, info
        os.makedirs(os.path.join(spec.output, 'runs'), exist_ok=True)
        self.grid = cells(spec)
        done = {} if rerun else finished_rows(spec.output)
        self.rows = {c: done[c.key()] for c in self.grid if c.key() in done}
        self.todo = [c for c in self.grid if c not in self.rows]
        self.skipped = len(self.rows)
        self.ran = 0
        self.t0 = time.monotonic()
        self.report()

    def ordered(self):
        """Return the rows so far, in grid order."""
        return [self.rows[c] for c in self.grid if c in self.rows]

    def report(self):
        """Tell the progress callback (cells done of the grid, runs per minute)."""
        if self.progress is not None:
            self.progress(len(self.rows), len(self.grid), self.info.get('runs_per_minute'))

    def add(self, cell, row):
        """Keep a finished cell's row; write the results."""
        self.rows[cell] = row
        self.ran += 1
        elapsed = time.monotonic() - self.t0
        self.info.update(ran=self.ran, seconds=elapsed,
                         runs_per_minute=60.0 * self.ran / elapsed if elapsed > 0 else None)
        self.write()
        self.report()

    def write(self):
        """Write results.json and results.csv of the rows so far."""
        write_results(self.spec, self.ordered(), self.info)

    def result(self, jobs, **extra):
        """Write the final results; the :class:`ExperimentResult`."""
        from .results import cell_statistics
        seconds = time.monotonic() - self.t0 if self.ran else 0.0
        rpm = 60.0 * self.ran / seconds if self.ran and seconds > 0 else None
        self.info.update(ran=self.ran, skipped=self.skipped, seconds=seconds, runs_per_minute=rpm,
                         **extra)
        final = self.ordered()
        self.write()
        return ExperimentResult(rows=final, ran=self.ran, skipped=self.skipped, seconds=seconds,
                                runs_per_minute=rpm, jobs=jobs, output=self.spec.output,
                                cells=cell_statistics(self.spec, final), **extra)


def fresh_record(spec, cell):
    """Return the recording directory of ``cell``, an unfinished earlier attempt removed."""
    record = os.path.join(spec.output, 'runs', cell.slug())
    if os.path.isdir(record):
        shutil.rmtree(record)
    return record


def _worker(spec, queue, active, finished, k):
    from ..launcher.pool import PlayerPool
    pool = None
    try:
        if spec.reuse_players and not spec.run_options.get('compose'):
            pool = PlayerPool(os.path.join(spec.output, 'logs', f'worker{k}'))
        while True:
            cell = queue.take(pool.horizons() if pool is not None else {})
            if cell is None:
                return
            row = run_cell(spec, cell, fresh_record(spec, cell), active, pool=pool)
            finished.put((cell, row, None))
    except BaseException as err:  # noqa: B036 - handed to the main thread
        queue.close()
        finished.put((None, None, err))
    finally:
        if pool is not None:
            pool.close()
        finished.put((None, None, 'exit'))


def _run_local(study, jobs):
    active = ActiveRuns()
    queue = CellQueue(study.todo)
    finished = _queue_mod.Queue()
    threads = [threading.Thread(target=_worker, args=(study.spec, queue, active, finished, k),
                                name=f'lqgame-experiment-{k}', daemon=True)
               for k in range(min(jobs, max(1, len(study.todo))))]
    for th in threads:
        th.start()
    alive, failure = len(threads), None
    try:
        while alive:
            cell, row, err = finished.get()
            if err == 'exit':
                alive -= 1
            elif err is not None:
                failure = failure or err
            else:
                study.add(cell, row)
    except BaseException:
        queue.close()
        active.stop_all()
        for th in threads:
            th.join(timeout=30)
        study.write()
        raise
    for th in threads:
        th.join()
    if failure is not None:
        raise failure


def run_experiment(spec, jobs=None, progress=None, rerun=False, scheduler=None, security=None):
    """
    Run every cell of ``spec`` not finished before, and write the results.

    Parameters
    ----------
    spec : Spec
        The experiment.
    jobs : int, optional
        Runs at once (default: the spec's ``jobs``), each on its own leased
        domain (the local runner).
    progress : callable, optional
        ``progress(done, total, runs_per_minute)`` after each cell (the CLI's bar).
    rerun : bool
        Run every cell again (the earlier recordings are replaced).
    scheduler : str, optional
        A Dask scheduler's address (or ``local:J``): run the cells on its
        workers (:mod:`.cluster`); default the spec's ``scheduler``, else
        the local runner.
    security : distributed.security.Security, optional
        TLS for a ``tls://`` scheduler (default: Dask's configuration).

    Returns
    -------
    ExperimentResult
        Every row, in grid order.

    Raises
    ------
    KeyboardInterrupt
        After stopping every run in progress; the rows finished so far are written.

    """
    import datetime
    from ..machine import machine
    jobs = spec.jobs if jobs is None else jobs
    check_jobs('jobs', jobs)
    scheduler = scheduler or spec.scheduler
    info = {'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
            'machine': machine(), 'jobs': jobs}
    study = _Study(spec, rerun, progress, info)
    try:
        if scheduler is None:
            if jobs > 1:
                with own_domains():
                    _run_local(study, jobs)
            else:
                _run_local(study, jobs)
            return study.result(jobs)
        from .cluster import SchedulerLost, run_on_cluster
        try:
            workers = run_on_cluster(study, scheduler, security)
        except SchedulerLost as err:
            err.finished, err.total = len(study.rows), len(study.grid)
            raise
        return study.result(jobs, workers=workers, scheduler=scheduler)
    except KeyboardInterrupt:
        raise ExperimentInterrupted(len(study.rows), len(study.grid), spec.output) from None

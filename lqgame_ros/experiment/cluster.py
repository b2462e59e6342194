"""
Running an experiment's cells on a Dask distributed cluster (``--scheduler ADDRESS``).

Every cell is one task (:func:`remote_cell`), submitted with the Dask
worker resources it occupies (``cpu``: N + 2 processes for a run of
separate processes, 1 composed). A worker runs its cells with the same
runtime as the local runner: it leases ROS domains on its own host, writes
the task's game file (and key file, mode 0600) into a private temporary
directory, runs the cell through the launcher and sends back the row and the
recording as a tar archive with its SHA-256; the client checks the digest
and unpacks it into ``<output>/runs/<cell>`` (through a temporary name, so
a half recording never appears there). A task whose worker dies runs again
on another worker; its row is written once.

``local:J`` starts an in-process ``LocalCluster`` of J workers (the same
code path on one machine, for tests). Workers run whatever their scheduler
sends: see docs/experiments.md, "Security".
"""

import contextlib
import dataclasses
import glob
import hashlib
import io
import os
import re
import shutil
import socket
import tarfile
import tempfile
import time
import uuid
import warnings

from .cell import run_cell
from .spec import SpecError

__all__ = ['run_on_cluster', 'remote_cell', 'cell_resources', 'connect', 'SchedulerLost',
           'CONNECT_TIMEOUT_S']

CONNECT_TIMEOUT_S = 5.0
WORKER_WAIT_S = 60.0         # for a worker that holds a cell's resources
LOST_AFTER_S = 3.0          # the client stops when the scheduler has been gone this long
POLL_S = 0.5
_TMP_PREFIX = 'lqgame-cell-'


class SchedulerLost(Exception):
    """The connection to the scheduler is gone; the rows finished so far are written."""


def cell_resources(spec):
    """Return the Dask resources one cell occupies: ``{'cpu': N + 2}``, composed ``{'cpu': 1}``."""
    if spec.run_options.get('compose'):
        return {'cpu': 1}
    return {'cpu': len(spec.players) + 2}


def _security(address, security):
    if security is not None or not address.startswith('tls://'):
        return security
    from distributed.security import Security
    return Security()   # from Dask's configuration (distributed.comm.tls.*)


@contextlib.contextmanager
def _quiet():
    """Turn Dask's own log lines off (its reconnect attempts are no news), unless debugging."""
    import logging
    import distributed  # noqa: F401 - its loggers exist once it is imported
    if logging.getLogger().getEffectiveLevel() <= logging.DEBUG:
        yield
        return
    names = ['distributed'] + [n for n in logging.root.manager.loggerDict
                               if n.startswith('distributed.')]
    loggers = [logging.getLogger(n) for n in names]
    before = [log.disabled for log in loggers]
    for log in loggers:
        log.disabled = True
    drop = logging.Filter()
    drop.filter = lambda record: not record.name.startswith('distributed')
    handlers = logging.getLogger().handlers + logging.getLogger('distributed').handlers
    for handler in handlers:   # loggers Dask creates later propagate to these
        handler.addFilter(drop)
    try:
        yield
    finally:
        for log, was in zip(loggers, before):
            log.disabled = was
        for handler in handlers:
            handler.removeFilter(drop)


@contextlib.contextmanager
def connect(address, spec, security=None, key='--scheduler'):
    """
    Yield a ``distributed.Client`` of ``address`` (``local:J``: J workers in this process).

    Raises
    ------
    SpecError
        The address is malformed or no scheduler answers within
        :data:`CONNECT_TIMEOUT_S` (one line naming the address).

    """
    from distributed import Client, LocalCluster
    found = re.fullmatch(r'local:(\d+)', address)
    if found:
        jobs = int(found.group(1))
        if jobs < 1:
            raise SpecError(key, f'{address}: needs at least one worker', 'e.g. local:2')
        with warnings.catch_warnings():   # its HTTP server tries 8787 first: no news
            warnings.filterwarnings('ignore', message='Port .* is already in use')
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=False,
                                   dashboard_address=None, resources=cell_resources(spec))
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    if '://' not in address:
        raise SpecError(key, f'{address!r} is no scheduler address',
                        'give PROTOCOL://HOST:PORT, e.g. tls://10.0.0.5:8786 or '
                        'tcp://127.0.0.1:8786 (or local:2)')
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, security=_security(address, security),
                        set_as_default=False)
    except Exception as err:  # noqa: B902 - Dask raises OSError, TimeoutError, ValueError, ...
        why = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise SpecError(key, f'{address}: no scheduler answered within {CONNECT_TIMEOUT_S:g} s '
                             f'({why[:120]})',
                        'start one (docs/experiments.md, "On a Dask cluster") or fix the address'
                        ) from None
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=2)


def _check_workers(client, spec, address):
    """Wait (up to :data:`WORKER_WAIT_S`) for a worker that fits a cell; the number of workers."""
    need = cell_resources(spec)['cpu']
    end = time.monotonic() + WORKER_WAIT_S
    while True:
        workers = client.scheduler_info(n_workers=-1).get('workers', {})
        fits = [w for w in workers.values() if w.get('resources', {}).get('cpu', 0) >= need]
        if fits:
            return len(workers)
        if time.monotonic() > end:
            have = sorted({w.get('resources', {}).get('cpu', 0) for w in workers.values()})
            fact = (f'{address}: no worker has the resources of a cell (cpu={need}; workers: '
                    + (', '.join(f'cpu={c}' for c in have) if workers else 'none') + ')')
            raise SpecError('--scheduler', fact,
                            f'start workers with --resources "cpu=R", R at least {need} '
                            '(docs/experiments.md, "Resources")')
        time.sleep(POLL_S)


def _task(spec, cell):
    """Return what travels to the worker: the spec, the cell, the game's text and the key's."""
    with open(spec.game, encoding='utf-8') as fh:
        game_text = fh.read()
    key_text = None
    if spec.run_options.get('key_file'):
        with open(spec.run_options['key_file'], encoding='utf-8') as fh:
            key_text = fh.read()
    beliefs = {}
    for player, path in cell.beliefs:
        with open(path, encoding='utf-8') as fh:
            beliefs[player] = fh.read()
    return {'spec': spec, 'cell': cell, 'game_text': game_text, 'key_text': key_text,
            'belief_texts': beliefs}


def _clean_stale(root):
    """Remove task directories of worker processes that are gone (a killed worker's)."""
    for path in glob.glob(os.path.join(root, _TMP_PREFIX + '*')):
        found = re.match(_TMP_PREFIX + r'(\d+)-', os.path.basename(path))
        if found and not os.path.exists(f'/proc/{found.group(1)}'):
            shutil.rmtree(path, ignore_errors=True)


def remote_cell(task):
    """
    Run one cell on this worker (the Dask task); the row and the recording.

    Parameters
    ----------
    task : dict
        ``spec``, ``cell``, ``game_text``, ``key_text``, ``belief_texts`` (see
        :func:`_task`).

    Returns
    -------
    dict
        ``row`` (as :func:`~.cell.run_cell` gives it), ``archive`` (the
        recording as an uncompressed tar, or None), ``sha256`` (of the
        archive) and ``worker`` (this host).

    """
    from ..launcher import LEASE_ENV
    os.environ.pop(LEASE_ENV, None)   # a domain leased for each run, never the worker's parent's
    root = tempfile.gettempdir()
    _clean_stale(root)
    work = tempfile.mkdtemp(prefix=f'{_TMP_PREFIX}{os.getpid()}-', dir=root)
    try:
        game = os.path.join(work, 'game.yaml')
        with open(game, 'w', encoding='utf-8') as fh:
            fh.write(task['game_text'])
        options = dict(task['spec'].run_options)
        if task['key_text'] is not None:
            options['key_file'] = os.path.join(work, 'key.hex')
            fd = os.open(options['key_file'], os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, 'w', encoding='utf-8') as fh:
                fh.write(task['key_text'])
        spec = dataclasses.replace(task['spec'], game=game, output=work, run_options=options)
        cell = task['cell']
        record = os.path.join(work, 'runs', cell.slug())
        local = []
        for player, path in cell.beliefs:   # the worker's copy of each belief, same file name
            local.append((player, os.path.join(work, f'belief-{player}', os.path.basename(path))))
            os.makedirs(os.path.dirname(local[-1][1]))
            with open(local[-1][1], 'w', encoding='utf-8') as fh:
                fh.write(task['belief_texts'][player])
        row = run_cell(spec, dataclasses.replace(cell, beliefs=tuple(local)), record)
        if cell.beliefs:   # the row names the client's files, as a local run's does
            row['beliefs'] = dict(cell.beliefs)
        archive = None
        if row.get('record'):
            buf = io.BytesIO()
            with tarfile.open(fileobj=buf, mode='w') as tar:
                tar.add(record, arcname=os.path.basename(record))
            archive = buf.getvalue()
        return {'row': row, 'archive': archive, 'worker': socket.gethostname(),
                'sha256': None if archive is None else hashlib.sha256(archive).hexdigest()}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _receive(study, cell, out):
    """Check and unpack a task's recording into ``<output>/runs/<cell>``; the row as local."""
    row = dict(out['row'])
    record = os.path.join(study.spec.output, 'runs', cell.slug())
    if os.path.isdir(record):
        shutil.rmtree(record)
    row['record'], row['worker'] = None, out['worker']
    if out['archive'] is not None:
        digest = hashlib.sha256(out['archive']).hexdigest()
        if digest != out['sha256']:
            row['errors'] = list(row.get('errors') or []) + [
                f'recording from {out["worker"]} refused: SHA-256 {digest} != {out["sha256"]}']
            row['ok'] = False
            return row
        part = os.path.join(study.spec.output, 'runs', f'.{cell.slug()}.{uuid.uuid4().hex[:8]}')
        os.makedirs(part)
        with tarfile.open(fileobj=io.BytesIO(out['archive']), mode='r') as tar:
            tar.extractall(part, filter='data')
        os.replace(os.path.join(part, cell.slug()), record)
        os.rmdir(part)
        row['record'] = record
    if row.get('logs'):
        row['logs'] = f'{out["worker"]}:{row["logs"]}'
    return row


def _failed_row(cell, exc):
    """Return the row of a cell whose task failed on the cluster (a rerun runs it again)."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return {'cell': cell.slug(), **cell.describe(), 'outcome': 'failed', 'ok': False,
            'stages': 0, 'faults': [], 'costs': {}, 'analytic_costs': {}, 'expected_costs': {},
            'gap': {}, 'epsilon': None, 'fault_injected_at': None, 'wall_s': None,
            'record': None, 'logs': None,
            'errors': [f'the task failed on the cluster: {type(exc).__name__}: {text[:200]}']}


def _collect(client, study, futures, address):
    """Take the results as they come; raise :class:`SchedulerLost` once the scheduler is gone."""
    pending = list(futures)
    gone_since = None
    while pending:
        done = [fut for fut in pending if fut.done()]
        if not done:
            time.sleep(POLL_S)
        for fut in done:
            if fut.status == 'cancelled':   # by the client, on losing the scheduler
                raise SchedulerLost(f'lost the scheduler at {address}')
            pending.remove(fut)
            cell = futures[fut]
            if fut.status == 'error':   # the task raised, or killed a worker each time it ran
                study.add(cell, _failed_row(cell, fut.exception()))
            else:
                study.add(cell, _receive(study, cell, fut.result(timeout=60)))
        if client.status == 'running':
            gone_since = None
            continue
        gone_since = gone_since or time.monotonic()
        if time.monotonic() - gone_since >= LOST_AFTER_S:
            raise SchedulerLost(f'lost the scheduler at {address}')


def run_on_cluster(study, address, security=None):
    """
    Run the study's cells left to do on the cluster of ``address``; the number of workers.

    Raises
    ------
    SpecError
        A bad or unreachable address, or no worker that fits a cell.
    SchedulerLost
        The scheduler went away; the rows finished so far are written.
    KeyboardInterrupt
        The cluster's tasks are cancelled; the rows finished so far are written.

    """
    spec = study.spec
    with _quiet(), connect(address, spec, security) as client:
        workers = _check_workers(client, spec, address)
        resources = cell_resources(spec)
        futures = {}
        for cell in study.todo:
            fut = client.submit(remote_cell, _task(spec, cell), resources=resources, pure=False,
                                key=f'lqgame-cell-{cell.slug()}-{uuid.uuid4().hex[:8]}')
            futures[fut] = cell
        try:
            _collect(client, study, futures, address)
        except BaseException:
            with contextlib.suppress(Exception):
                client.cancel(list(futures), force=True)
            study.write()
            raise
        with contextlib.suppress(Exception):
            workers = max(workers, len(client.scheduler_info(n_workers=-1).get('workers', {})))
    return workers

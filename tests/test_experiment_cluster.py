"""
``lqgame experiment --scheduler``.

The cells on a real Dask cluster (a ``dask scheduler`` and ``dask worker`` processes started
here: each on a host of its own, network namespaces over TLS as docs/experiments.md advises
between hosts, where this machine allows them; else on 127.0.0.1), against the local runner of
the same spec; a worker killed mid-cell, the scheduler killed mid-study, TLS, bad addresses.
"""

import json
import os
import signal
import socket
import subprocess
import threading
import time

import pytest
import yaml

from runtime_helpers import Namespaces, netns_available, PAPER, PY, rel_close, stop_processes

from lqgame_ros import cli
from lqgame_ros.experiment import load_spec, run_experiment

pytest.importorskip('distributed')
pytestmark = pytest.mark.ros

# the 2 x 2 horizon grid, 3 seeds, noise; composed runs keep it short
GRID = {'game': str(PAPER), 'stages': 20, 'horizons': {'p1': [3, 8], 'p2': [2, 8]},
        'seeds': [1, 2, 3], 'noise': [0.05], 'compose': True}
SAME = ('cell', 'horizons', 'seed', 'noise', 'on_timeout', 'fault', 'outcome', 'ok', 'stages',
        'faults', 'costs', 'analytic_costs', 'gap', 'epsilon', 'expected_costs')


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _spawn(*args):
    return subprocess.Popen([PY, '-m', 'dask', *map(str, args)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def _workers(address, count):
    """Wait until the scheduler at ``address`` has ``count`` workers; their info."""
    from distributed import Client
    with Client(address, timeout=60, set_as_default=False) as client:
        client.wait_for_workers(count, timeout=120)
        return client.scheduler_info(n_workers=-1)['workers']


class Cluster:
    """A scheduler on 127.0.0.1 and workers, as docs/experiments.md starts them."""

    def __init__(self, workers=2, port=None):
        self.port = port or _free_port()
        self.address = f'tcp://127.0.0.1:{self.port}'
        self.procs = []
        self.scheduler = self.start_scheduler()
        for _ in range(workers):
            self.start_worker()
        _workers(self.address, workers)

    def start_scheduler(self):
        proc = _spawn('scheduler', '--host', '127.0.0.1', '--port', self.port, '--no-dashboard')
        self.procs.append(proc)
        return proc

    def start_worker(self):
        self.procs.append(_spawn('worker', self.address, '--host', '127.0.0.1', '--nthreads', 1,
                                 '--resources', 'cpu=4', '--no-dashboard'))

    def close(self):
        stop_processes(self.procs, orphans=True)


@pytest.fixture(scope='module')
def cluster():
    c = Cluster(workers=2)
    yield c
    c.close()


def _spec(tmp_path, name, **changes):
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump({**GRID, 'output': name, **changes}))
    return path


def _run_cli(*argv):
    proc = subprocess.run([PY, '-m', 'lqgame_ros.cli', 'experiment', *map(str, argv), '--json'],
                          capture_output=True, text=True, timeout=600)
    return proc.returncode, json.loads(proc.stdout) if proc.stdout.strip() else None, proc.stderr


NETNS = netns_available()
# the hosts of the cluster across network namespaces: addresses that exist only inside them
HOSTS = {'sched': '10.79.0.1', 'w1': '10.79.0.2', 'w2': '10.79.0.3', 'client': '10.79.0.4'}


def _tls_config(where):
    """
    Write throw-away TLS certificates and the Dask configuration docs/experiments.md shows.

    Returns the environment that makes every process read it (``DASK_CONFIG``).
    """
    from distributed.security import Security
    sec = Security.temporary()
    where.mkdir()
    files = {'ca.pem': sec.tls_ca_file, 'node.pem': sec.tls_scheduler_cert,
             'node.key': sec.tls_scheduler_key}
    for name, pem in files.items():
        (where / name).write_text(pem)
        (where / name).chmod(0o600)
    node = {'cert': str(where / 'node.pem'), 'key': str(where / 'node.key')}
    (where / 'distributed.yaml').write_text(yaml.safe_dump({'distributed': {'comm': {
        'require-encryption': True,
        'tls': {'ca-file': str(where / 'ca.pem'), 'scheduler': node, 'worker': node,
                'client': node}}}}))
    return dict(os.environ, DASK_CONFIG=str(where))


@pytest.mark.skipif(NETNS is not None, reason=f'{NETNS}: the hosts are on 127.0.0.1 instead')
@pytest.mark.timeout(600)
def test_workers_on_other_hosts_over_tls_give_the_local_rows(tmp_path):
    """
    Scheduler, two workers and the client each in a network namespace of its own, over TLS.

    The recordings travel back to the client's output; every row equals the local run's.
    """
    pytest.importorskip('cryptography')
    env = _tls_config(tmp_path / 'dask')
    nets = Namespaces(HOSTS)
    procs = []
    address = f"tls://{HOSTS['sched']}:8786"
    try:
        nets.setup()

        def spawn(host, *args):
            procs.append(subprocess.Popen(nets.command(host, [PY, '-m', 'dask', *args]), env=env,
                                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, start_new_session=True))
        spawn('sched', 'scheduler', '--protocol', 'tls', '--host', HOSTS['sched'], '--port',
              '8786', '--no-dashboard')
        for host in ('w1', 'w2'):
            spawn(host, 'worker', address, '--host', HOSTS[host], '--nthreads', '1',
                  '--resources', 'cpu=4', '--no-dashboard')
        # the client on its own host: cells queue until the workers have joined
        proc = subprocess.run(nets.command('client', [
            PY, '-m', 'lqgame_ros.cli', 'experiment', _spec(tmp_path, 'remote'), '--scheduler',
            address, '--json']), env=env, capture_output=True, text=True, timeout=540)
    finally:
        stop_processes(procs, orphans=True)
        nets.close()
    assert proc.returncode == 0, proc.stderr
    remote = json.loads(proc.stdout)
    local = run_experiment(load_spec(_spec(tmp_path, 'local')), jobs=2).rows
    assert len(remote['runs']) == len(local) == 12
    for r, l in zip(remote['runs'], local):
        assert {k: r[k] for k in SAME} == {k: l[k] for k in SAME}   # every cost, bit for bit
        assert os.path.isdir(r['record']) and r['worker']   # the worker's host name
    assert remote['workers'] == 2
    assert sorted(os.listdir(tmp_path / 'remote' / 'runs')) == sorted(r['cell'] for r in local)


@pytest.mark.skipif(NETNS is None, reason='the hosts are network namespaces here')
@pytest.mark.timeout(600)
def test_two_workers_give_the_local_rows(cluster, tmp_path):
    code, remote, err = _run_cli(_spec(tmp_path, 'remote'), '--scheduler', cluster.address)
    assert code == 0, err
    local = run_experiment(load_spec(_spec(tmp_path, 'local')), jobs=2).rows
    assert len(remote['runs']) == len(local) == 12
    for r, l in zip(remote['runs'], local):
        assert {k: r[k] for k in SAME} == {k: l[k] for k in SAME}   # every cost, bit for bit
        assert r['record'] == str(tmp_path / 'remote' / 'runs' / r['cell'])
        assert r['worker'] and os.path.isdir(r['record'])
    from lqgame_ros.protocol.evaluate import evaluate
    for r in remote['runs'][:2]:
        ev = evaluate(r['record'])
        assert ev.stages == 20
        for n in ('p1', 'p2'):
            assert rel_close(ev.costs[n], r['costs'][n], 1e-12)
    assert remote['workers'] == 2 and remote['runs_per_minute'] > 0
    cells = remote['cells']
    assert len(cells) == 4 and all(c['runs'] == 3 for c in cells)
    assert set(cells[0]) >= {'horizons', 'runs', 'mean_cost', 'std_cost', 'ci95',
                             'expected_cost', 'expected_in_ci'}
    # no partial recordings: every entry of runs/ is a cell's recording
    assert sorted(os.listdir(tmp_path / 'remote' / 'runs')) == sorted(r['cell'] for r in local)


@pytest.mark.timeout(600)
def test_a_killed_worker_loses_no_cell(cluster, tmp_path):
    """SIGKILL the worker running a cell: the cell runs again elsewhere, once."""
    from distributed import Client
    # 1 s a run; hold: a player late on a loaded machine is held, not the cell's end
    spec = load_spec(_spec(tmp_path, 'kill', seeds=[1, 2], rate_hz=20, on_timeout=['hold']))
    result = {}
    thread = threading.Thread(target=lambda: result.update(
        res=run_experiment(spec, scheduler=cluster.address)), daemon=True)
    thread.start()
    with Client(cluster.address, timeout=60, set_as_default=False) as client:
        busy = {}
        while not busy and thread.is_alive():
            busy = {w: keys for w, keys in client.processing().items() if keys}
            time.sleep(0.2)
        assert busy, 'no cell ever ran'
        victim = sorted(busy)[0]
        pid = client.run(os.getpid, workers=[victim])[victim]
        os.kill(pid, signal.SIGKILL)
    thread.join(timeout=500)
    res = result['res']
    assert res.ran == 8 and len(res.rows) == 8 and all(r['stages'] == 20 for r in res.rows)
    assert all(f['reason'] == 'late' for r in res.rows for f in r['faults']), res.rows
    assert len({r['cell'] for r in res.rows}) == 8
    assert sorted(os.listdir(tmp_path / 'kill' / 'runs')) == sorted(r['cell'] for r in res.rows)
    _workers(cluster.address, 2)   # its nanny brought the worker back


@pytest.mark.timeout(600)
def test_scheduler_lost_mid_study_then_resumed(tmp_path):
    c = Cluster(workers=1)
    try:
        # 4 cells, one at a time, paced (10 stages at 5 Hz, 2 s each): the study still plays
        # when the first row is written, however fast the machine (results may come in a batch:
        # with 2 cells both came in one and the study had ended)
        spec = _spec(tmp_path, 'lost', seeds=[1], rate_hz=5, stages=10)
        proc = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'experiment', str(spec),
                                 '--scheduler', c.address], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        results = tmp_path / 'lost' / 'results.json'
        while proc.poll() is None and not (results.exists()
                                           and json.loads(results.read_text())['runs']):
            time.sleep(0.2)
        c.scheduler.kill()
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 1, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and c.address in lines[0] and 'resumes' in lines[0], err
        done = json.loads(results.read_text())['runs']
        assert 1 <= len(done) < 4
        c.start_scheduler()
        c.start_worker()
        _workers(c.address, 1)
        code, payload, err = _run_cli(spec, '--scheduler', c.address)
        assert code == 0, err
        assert payload['skipped'] == len(done) and payload['ran'] == 4 - len(done)
        assert len({r['cell'] for r in payload['runs']}) == 4
    finally:
        c.close()


@pytest.mark.timeout(300)
def test_tls_with_temporary_certificates(tmp_path):
    pytest.importorskip('cryptography')
    from distributed import LocalCluster
    from distributed.security import Security
    sec = Security.temporary()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol='tls://',
                      security=sec, dashboard_address=None, resources={'cpu': 1}) as lc:
        address = lc.scheduler_address
        assert address.startswith('tls://')
        spec = load_spec(_spec(tmp_path, 'tls', seeds=[1], horizons={'p1': [3], 'p2': [2, 8]}))
        res = run_experiment(spec, scheduler=address, security=sec)
        assert res.ran == 2 and all(r['ok'] for r in res.rows) and res.workers == 1
        # without the certificates the scheduler does not talk: one line, exit 2
        assert cli.main(['experiment', str(_spec(tmp_path, 'plain')), '--scheduler',
                         address.replace('tls://', 'tcp://')]) == 2


@pytest.mark.parametrize('address, message', [
    ('127.0.0.1:1', "--scheduler: '127.0.0.1:1' is no scheduler address; give PROTOCOL://"),
    ('tcp://127.0.0.1:1', '--scheduler: tcp://127.0.0.1:1: no scheduler answered within 5 s'),
])
def test_a_bad_address_is_one_line_and_exit_2(tmp_path, capsys, address, message):
    code = cli.main(['experiment', str(_spec(tmp_path, 'bad')), '--scheduler', address])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f'lqgame experiment: error: {message}'), err
    assert err.count('\n') == 1 and 'Traceback' not in err


@pytest.mark.timeout(300)
def test_ctrl_c_cancels_and_says_what_finished(tmp_path):
    """SIGINT mid-study on local:1: one line (cells finished, where), exit 130, rows kept."""
    spec = _spec(tmp_path, 'int', seeds=[1, 2])   # 8 cells, one at a time
    proc = subprocess.Popen([PY, '-m', 'lqgame_ros.cli', 'experiment', str(spec),
                             '--scheduler', 'local:1'], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        results = tmp_path / 'int' / 'results.json'
        while proc.poll() is None and not (results.exists()
                                           and json.loads(results.read_text())['runs']):
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=120)
    finally:
        stop_processes([proc])
    done = json.loads(results.read_text())['runs']
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [
        f'lqgame experiment: interrupted: {len(done)} of 8 cells finished; '
        f'results in {tmp_path / "int"}'], err

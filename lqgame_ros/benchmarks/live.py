"""
Section 14: the live view does not slow the run (``python -m lqgame_ros.benchmarks --only live``).

The same lockstep run (the paper example, every node its own process) is played alternately
without ``--foxglove`` and with it and a Foxglove client connected, subscribed to every channel
and decoding every message (the Node client of ``tests/js``, Foxglove's
``@foxglove/ws-protocol`` and CDR reader, ``--count``; a checkout with node and npm is needed),
the client at normal priority and at nice 10. The figure is the ratio of the best stages per
second of each to those without; the floor is 0.9 (docs/live.md). On a machine with fewer free
cores than the run has processes, the client's own CPU is taken from the run.
"""

import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import numpy as np

__all__ = ['bench_live', 'FLOOR']

FLOOR = 0.9
_JS = Path(__file__).resolve().parents[2] / 'tests' / 'js'


def _client(port, out, nice):
    """Start the Node client of ws://127.0.0.1:PORT (installing tests/js once), or return None."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None or not (_JS / 'client.js').is_file():
        return None
    if not (_JS / 'node_modules').is_dir():
        subprocess.run(
            [npm, 'ci', '--no-audit', '--no-fund', '--loglevel=error'],
            cwd=_JS,
            check=True,
            capture_output=True,
            timeout=600,
        )
    return subprocess.Popen(
        ['nice', '-n', str(nice), node, str(_JS / 'client.js'), f'ws://127.0.0.1:{port}',
         '--retry-s',
         '120', '--count'],
        stdout=open(out, 'w'),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _free_port():
    sock = socket.socket()
    sock.bind(('127.0.0.1', 0))
    port = sock.getsockname()[1]
    sock.close()
    return port


def _one(game_file, stages, nice, tmp):
    """
    Return ``(stages per second, messages the client decoded, CPU us a stage)`` of one run.

    ``nice``: ``None`` for a run without ``--foxglove``, else the client's nice value. The
    CPU (user + system, all threads) of the run's processes, the watcher among them, and the
    client's, ``{'run': .., 'watcher': .., 'client': ..}``, over the stages S/5 to 4S/5.
    """
    import json

    from ..launcher import Launch
    from ..live import WATCH_NODE
    from .runs import cpu_per_stage

    client = None
    options = {}
    if nice is not None:
        port = _free_port()
        out = os.path.join(tmp, f'client-{port}.jsonl')
        client = _client(port, out, nice)
        if client is None:
            return None, 0, {}
        options['foxglove'] = f'127.0.0.1:{port}'
    launch = Launch(game_file, stages, log_dir=os.path.join(tmp, f'logs-{len(os.listdir(tmp))}'),
                    **options)
    try:
        launch.start()
        cpu, _ = cpu_per_stage(launch, stages // 5, stages * 4 // 5, 300.0,
                               extra=None if client is None else {'client': client.pid})
        res = launch.wait(timeout=300.0)
        received = 0
        if client is not None:
            client.wait(timeout=120)
            with open(out) as fh:
                for line in fh:
                    if line.startswith('{"kind":"counts"'):
                        received = sum(json.loads(line)['counts'].values())
    finally:
        launch.stop()
        if client is not None and client.poll() is None:
            client.kill()
            client.wait()
    by = {'run': sum(v for k, v in cpu.items() if k not in (WATCH_NODE, 'client')),
          'watcher': cpu.get(WATCH_NODE, 0.0), 'client': cpu.get('client', 0.0)}
    return (res.stages_per_second if res.ok else np.nan), received, by if cpu else {}


def cpu_bound(wall_without_us, cpu_with_us, cores):
    """
    Return the best ratio a machine of ``cores`` allows: ``min(1, cores * wall / cpu)``.

    A stage that needs ``cpu_with_us`` of CPU in all (the run, the watcher and the
    client) takes at least ``cpu_with_us / cores``: no faster a stage than the run
    without (``wall_without_us``) unless that CPU fits in what the run leaves idle.
    """
    return min(1.0, cores * wall_without_us / cpu_with_us)


def bench_live(rows, stages=3000, repeat=3, nices=(0, 10)):
    """Append the rows: lockstep with ``--foxglove`` and a decoding client, against without."""
    from ..resources import config_path

    game = str(config_path('paper_example.yaml'))
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-live-')
    without, served, received = [], {n: [] for n in nices}, {n: [] for n in nices}
    cpu = {None: [], **{n: [] for n in nices}}
    try:
        for _ in range(repeat):  # alternated: a busy moment of the machine hits every case alike
            sps, _, c = _one(game, stages, None, tmp)
            without.append(sps)
            cpu[None].append(c)
            for nice in nices:
                sps, n, c = _one(game, stages, nice, tmp)
                if sps is None:
                    rows.append(dict(section='14 live view', case='lockstep with a client',
                                     ours_us=np.nan, reference_us=np.nan, ratio=np.nan,
                                     note='not measured: needs node, npm and tests/js '
                                          '(a checkout)'))
                    return
                served[nice].append(sps)
                received[nice].append(n)
                cpu[nice].append(c)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    b = np.nanmax(without)
    every = ', '.join(f'{v:.0f}' for v in without)
    alone = _median(cpu[None], 'run')
    cores = os.cpu_count() or 1
    for nice in nices:
        a = np.nanmax(served[nice])
        run_cpu, watcher, client = (_median(cpu[nice], k) for k in ('run', 'watcher', 'client'))
        bound = cpu_bound(1e6 / b, run_cpu + watcher + client, cores)
        rows.append(dict(
            section='14 live view',
            case=f'N=2 lockstep, --foxglove + client (nice {nice}) vs none',
            ours_us=1e6 / a, reference_us=1e6 / b, ratio=a / b, per_second=a,
            reference_per_second=b, cpu_bound=bound,
            cpu_us_per_stage={'run alone': alone, 'run beside the watcher': run_cpu,
                              'watcher': watcher, 'client': client},
            note=f'{a:.0f} stages/s with --foxglove and a client decoding every channel at nice '
                 f'{nice} vs {b:.0f} without (best of {repeat} each, alternated: '
                 f'{", ".join(f"{v:.0f}" for v in served[nice])} vs {every}; {stages} stages, '
                 'no recording, the watcher at nice 10); floor '
                 f'{FLOOR}; the client decoded {min(received[nice])} to {max(received[nice])} '
                 f'of the {5 * stages} stage messages (state, output, 2 controls, cost) and the '
                 f'JSON ones. CPU a stage (median): the run alone {alone:.0f} us (the plant and '
                 f'the players); beside the watcher {run_cpu:.0f} us, the watcher {watcher:.0f} '
                 f'us, the client {client:.0f} us: on {cores} cores a stage needing '
                 f'{run_cpu + watcher + client:.0f} us of CPU allows at most {bound:.2f} of the '
                 'run without'))


def _median(figures, key):
    values = [f[key] for f in figures if f]
    return float(np.median(values)) if values else np.nan

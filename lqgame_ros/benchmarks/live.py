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
    Return ``(stages per second, messages the client decoded)`` of one lockstep run.

    ``nice``: ``None`` for a run without ``--foxglove``, else the client's nice value.
    """
    import json

    from ..launcher import run

    client = None
    options = {}
    if nice is not None:
        port = _free_port()
        out = os.path.join(tmp, f'client-{port}.jsonl')
        client = _client(port, out, nice)
        if client is None:
            return None, 0
        options['foxglove'] = f'127.0.0.1:{port}'
    try:
        res = run(game_file, stages, **options)
        received = 0
        if client is not None:
            client.wait(timeout=120)
            with open(out) as fh:
                for line in fh:
                    if line.startswith('{"kind":"counts"'):
                        received = sum(json.loads(line)['counts'].values())
    finally:
        if client is not None and client.poll() is None:
            client.kill()
            client.wait()
    return (res.stages_per_second if res.ok else np.nan), received


def bench_live(rows, stages=3000, repeat=3, nices=(0, 10)):
    """Append the rows: lockstep with ``--foxglove`` and a decoding client, against without."""
    from ..resources import config_path

    game = str(config_path('paper_example.yaml'))
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-live-')
    without, served, received = [], {n: [] for n in nices}, {n: [] for n in nices}
    try:
        for _ in range(repeat):  # alternated: a busy moment of the machine hits every case alike
            without.append(_one(game, stages, None, tmp)[0])
            for nice in nices:
                sps, n = _one(game, stages, nice, tmp)
                if sps is None:
                    rows.append(dict(section='14 live view', case='lockstep with a client',
                                     ours_us=np.nan, reference_us=np.nan, ratio=np.nan,
                                     note='not measured: needs node, npm and tests/js '
                                          '(a checkout)'))
                    return
                served[nice].append(sps)
                received[nice].append(n)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    b = np.nanmax(without)
    every = ', '.join(f'{v:.0f}' for v in without)
    for nice in nices:
        a = np.nanmax(served[nice])
        rows.append(dict(
            section='14 live view',
            case=f'N=2 lockstep, --foxglove + client (nice {nice}) vs none',
            ours_us=1e6 / a, reference_us=1e6 / b, ratio=a / b, per_second=a,
            reference_per_second=b,
            note=f'{a:.0f} stages/s with --foxglove and a client decoding every channel at nice '
                 f'{nice} vs {b:.0f} without (best of {repeat} each, alternated: '
                 f'{", ".join(f"{v:.0f}" for v in served[nice])} vs {every}; {stages} stages, '
                 'no recording, the watcher at nice 10); floor '
                 f'{FLOOR}; the client decoded {min(received[nice])} to {max(received[nice])} '
                 f'of the {5 * stages} stage messages (state, output, 2 controls, cost) and the '
                 'JSON ones'))

"""
Soak benchmark (not a test): a long recorded run, its throughput and every process's peak memory.

    python -m lqgame_ros.benchmarks.soak                      # 100000 stages,
    config/three_players.yaml python -m lqgame_ros.benchmarks.soak --stages 20000 --game
    config/paper_example.yaml --json

Reports the plant's stages per second, the wall time of the whole run
(start-up and shutdown included), the peak RSS of each node process (VmHWM
from /proc/<pid>/status, sampled until the process exits, so the last sample
is at most ``--sample`` seconds before its end), the recording's size on disk
and the time ``lqgame evaluate`` takes to read it.
"""

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from ..cli.util import progress_bar
from ..launcher import Launch
from .games import shipped
from .proc import vm_hwm_kib

__all__ = ['soak', 'main']


def _dir_size(path):
    return sum(f.stat().st_size for f in Path(path).rglob('*') if f.is_file())


def soak(game_file, stages, record_dir, sample_s=0.5, executor=None, timeout_s=10.0,
         progress=None):
    """
    Run ``stages`` recorded stages; return a dict of figures.

    ``progress``, if given, is called with the stage the plant last reported
    (after every RSS sample).
    """
    launch = Launch(game_file, stages, record=record_dir, timeout_s=timeout_s, executor=executor,
                    startup_timeout_s=60.0)
    peak = {}
    t0 = time.monotonic()
    with launch:
        pids = launch.nodes
        plant = launch.procs['lqgame_plant']
        while plant.poll() is None:
            for name, pid in pids.items():
                kib = vm_hwm_kib(pid)
                if kib is not None:
                    peak[name] = max(peak.get(name, 0), kib)
            if progress is not None:
                progress(launch.stage)
            try:
                plant.wait(timeout=sample_s)
            except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: sample again
                pass
        if progress is not None:
            progress(launch.stage)
        res = launch.wait(timeout=120)
    wall = time.monotonic() - t0
    t1 = time.monotonic()
    from ..protocol.evaluate import evaluate
    ev = evaluate(record_dir, analytic=False)
    eval_s = time.monotonic() - t1
    from ..runtime.common import default_executor
    return {
        'game': str(game_file), 'stages': res.stages, 'requested_stages': stages, 'ok': res.ok,
        'outcome': res.outcome, 'errors': res.errors, 'faults': len(res.faults),
        'stages_per_second': res.stages_per_second, 'wall_s': wall,
        'peak_rss_mib': {name: kib / 1024 for name, kib in peak.items()},
        'bag_bytes': _dir_size(record_dir), 'bag_messages': sum(ev.message_counts.values()),
        'evaluated_stages': ev.stages, 'evaluate_s': eval_s, 'executor': executor
        or default_executor(),
    }


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m lqgame_ros.benchmarks.soak',
                                description=__doc__.strip().split('\n')[0])
    p.add_argument('--game', help='game file (default: the shipped three_players.yaml)')
    p.add_argument('--stages', type=int, default=100000)
    p.add_argument('--record',
                   help='keep the recording here (default: a temporary directory, removed)')
    p.add_argument('--sample', type=float, default=0.5, help='RSS sampling period (s)')
    p.add_argument('--executor', choices=['single', 'events'],
                   help='the nodes\' rclpy executor (default: '
                   'LQGAME_EXECUTOR or the runtime default)')
    p.add_argument('--json', action='store_true')
    args = p.parse_args(argv)
    tmp = None
    record = args.record
    if record is None:
        tmp = tempfile.mkdtemp(prefix='lqgame-soak-')
        record = os.path.join(tmp, 'bag')
    try:
        # a bar for a person at a terminal only (progress_bar steps aside otherwise and under
        # --json)
        with progress_bar(args, args.stages, 'stage', 'soak') as bar:
            out = soak(args.game or shipped('three_players.yaml'), args.stages, record,
                       args.sample, args.executor,
                       progress=bar.update)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{out['game']}: {out['stages']} of {out['requested_stages']} stages, "
              f"{out['outcome']}, "
              f"ok={out['ok']} ({out['executor']} executor)")
        print(
            f"  plant: {out['stages_per_second']:.0f} stages/s; whole run {out['wall_s']:.1f} s "
            "wall")
        for name, mib in out['peak_rss_mib'].items():
            print(f'  peak RSS {name:<20} {mib:8.1f} MiB')
        print(f"  recording: {out['bag_bytes'] / 2**20:.1f} MiB on disk, {out['bag_messages']} "
              "messages, "
              f"{out['bag_bytes'] / max(out['stages'], 1):.0f} bytes/stage")
        print(f"  lqgame evaluate: {out['evaluated_stages']} stages in {out['evaluate_s']:.1f} s")
        for err in out['errors']:
            print(f'  error: {err}')
    return 0 if out['ok'] else 1


if __name__ == '__main__':
    sys.exit(main())

"""
Start-up benchmarks (``python -m lqgame_ros.benchmarks --only startup``).

Figures, never assertions.

Three rows, each against its floor measured in the same run:

* ``lqgame --help`` against a bare interpreter start (``python -c pass``),
  median of alternating starts (goal: within 3x);
* the wall time of a recorded 60-stage ``lqgame run config/paper_example.yaml``
  (start to exit, recording closed) against N + 2 bare rclpy processes (as
  many as the run starts: N players, the plant and the recorder) started in
  parallel, each creating a node and waiting until it has heard from every
  other one: with the nodes forked from the launcher's warm server
  (``--spawn fork``, the default; goal: at most 0.5x) and as plain
  interpreters (``--spawn plain``), alternating with the floor; each with
  the CPU time of the whole run (every process of it);
* where the forked runs' time goes (:mod:`.phases`: the launcher, the fork
  server's imports, the forks, discovery, the hellos, the stages, the end)
  beside the floor's phases (the imports, ``rclpy.init`` and the node,
  discovery, the exit).

The ROS processes run on a leased domain with LOCALHOST discovery and are
waited for (or killed) before a function returns. A floor process is
``python lqgame_ros/benchmarks/floor.py K TOTAL`` (:mod:`.floor`): an interpreter that
imports rclpy and nothing of this package.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .floor import boot_clock as _boot_clock, FLOOR_PHASES

__all__ = ['startup_rows', 'help_start', 'run_start']

SECTION = 'start-up'
# a floor process: a script run by its path (this package's modules unimported)
FLOOR_SCRIPT = Path(__file__).with_name('floor.py')


def lqgame_command():
    """
    How a user starts ``lqgame``.

    The console script next to this interpreter, else ``python -m``.
    """
    exe = Path(sys.executable).with_name('lqgame')
    return [str(exe)] if exe.exists() else [sys.executable, '-m', 'lqgame_ros.cli']


def _children_cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def wall_time(cmd, env=None, timeout=120.0):
    """Wall seconds from start to exit of ``cmd`` (output discarded); raises on a non-zero exit."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE,
                          env=env, timeout=timeout)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(
            f'{" ".join(map(str, cmd))} exited {proc.returncode}: {proc.stderr.decode()[-500:]}')
    return wall


def help_start(repeat=15):
    """Median wall seconds of ``lqgame --help`` and of ``python -c pass``, started alternately."""
    bare, helps = [], []
    for _ in range(repeat):
        bare.append(wall_time([sys.executable, '-c', 'pass']))
        helps.append(wall_time(lqgame_command() + ['--help']))
    return {'help_s': statistics.median(helps), 'bare_s': statistics.median(bare),
            'help_all': helps, 'bare_all': bare}


def _lease():
    """
    Return a context manager leasing a ROS domain for this process and its children.

    LOCALHOST discovery.
    """
    from ..launcher import isolated_domain
    return isolated_domain(network=False)


def _floor_once(total, timeout, phases=None):
    """
    Time ``total`` floor processes started together to create nodes and hear each other (s).

    With a list ``phases``, append the floor's phases (:data:`FLOOR_PHASES`, seconds from
    the start; each the latest of its processes).
    """
    env = dict(os.environ)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')  # what the launcher gives its nodes
    start, boot = time.perf_counter(), _boot_clock()
    procs = [subprocess.Popen([sys.executable, str(FLOOR_SCRIPT), str(k), str(total)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, env=env,
                              start_new_session=True) for k in range(total)]
    errors, marks = [], []
    for p in procs:
        try:
            out, err = p.communicate(timeout=max(0.1, start + timeout - time.perf_counter()))
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
        if p.returncode != 0:
            errors.append(
                f'floor node exited {p.returncode}: {err.decode(errors="replace")[-300:]}')
        else:
            marks.append(json.loads(out.decode().splitlines()[-1])['marks'])
    wall = time.perf_counter() - start
    if errors:
        raise RuntimeError('; '.join(errors))
    if phases is not None:
        latest = [boot] + [max(m[i] for m in marks) for i in range(len(marks[0]))] + [boot + wall]
        phases.append({name: b - a for name, a, b in zip(FLOOR_PHASES, latest, latest[1:])})
    return wall


def _run_once(game, stages, record, timeout, spawn='fork', phases=None):
    """
    Wall and CPU seconds (every process of the run: they are all waited for) of one run.

    With a list ``phases`` (forked runs on Linux), append the run's phases
    (:func:`~.phases.run_phases`).
    """
    cpu = _children_cpu()
    cmd = lqgame_command() + ['run', str(game), '--stages', str(stages), '--record', str(record),
                              '--spawn', spawn]
    if phases is None:
        wall = wall_time(cmd, timeout=timeout)
    else:
        from .phases import run_phases
        timed = run_phases(cmd, record, timeout=timeout)
        wall = timed['wall_s']
        phases.append(timed['phases'])
    return wall, _children_cpu() - cpu


def run_start(game=None, stages=60, repeat=3, timeout=120.0, spawns=('fork', 'plain')):
    """
    Return median wall seconds of a recorded ``lqgame run`` and of its N + 2 process floor.

    One run with each of ``spawns`` and the floor, alternately; also the
    runs' median CPU seconds.
    """
    from ..gamefile import load_game
    from ..resources import config_path
    game = config_path('paper_example.yaml') if game is None else game
    total = load_game(game).N + 2
    runs, cpus, floors = {s: [] for s in spawns}, {s: [] for s in spawns}, []
    floor_phases, fork_phases = [], ([] if sys.platform.startswith('linux') else None)
    with tempfile.TemporaryDirectory(prefix='lqgame-bench-startup-') as tmp, _lease() as domain:
        for k in range(repeat):
            floors.append(_floor_once(total, timeout, floor_phases))
            for spawn in spawns:
                wall, cpu = _run_once(game, stages, Path(tmp) / f'run{k}-{spawn}', timeout, spawn,
                                      fork_phases if spawn == 'fork' else None)
                runs[spawn].append(wall)
                cpus[spawn].append(cpu)
    out = {'floor_s': statistics.median(floors), 'processes': total, 'stages': stages,
           'floor_all': floors, 'domain_id': domain, 'spawns': list(spawns),
           'floor_phases': _medians(floor_phases), 'fork_phases': _medians(fork_phases or [])}
    for spawn in spawns:
        out[spawn] = {'run_s': statistics.median(runs[spawn]),
                      'cpu_s': statistics.median(cpus[spawn]),
                      'run_all': runs[spawn], 'cpu_all': cpus[spawn]}
    return out


def _medians(phases):
    """Return each phase's median over runs (``{}`` for no runs)."""
    if not phases:
        return {}
    return {name: statistics.median(p[name] for p in phases) for name in phases[0]}


def _phase_text(phases):
    return ', '.join(f'{name} {1e3 * v:.0f}' for name, v in phases.items())


def startup_rows(repeat_help=15, repeat_run=3):
    """
    Return the start-up rows for the benchmark table.

    ``section, case, ours_us, reference_us, ratio, note``.
    """
    h = help_start(repeat_help)
    rows = [dict(section=SECTION, case='lqgame --help vs python -c pass',
                 ours_us=h['help_s'] * 1e6, reference_us=h['bare_s'] * 1e6, ratio=h['help_s']
                 / h['bare_s'],
                 **{f'r_{k}': v for k, v in h.items()},
                 note=f'median of {repeat_help} alternating starts: {h["help_s"] * 1e3:.0f} ms vs '
                      f'{h["bare_s"] * 1e3:.0f} ms (goal: within 3x)')]
    r = run_start(repeat=repeat_run)
    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan')
    for spawn in r['spawns']:
        s = r[spawn]
        goal = 'goal: at most 0.5x' if spawn == 'fork' else 'the plain spawn, for comparison'
        case = f'lqgame run paper_example --stages {r["stages"]} --record --spawn {spawn}'
        rows.append(dict(section=SECTION, case=case,
                         ours_us=s['run_s'] * 1e6, reference_us=r['floor_s'] * 1e6,
                         ratio=s['run_s'] / r['floor_s'], spawn=spawn, cpu_s=s['cpu_s'],
                         **{f'r_{k}': v for k, v in s.items()}, r_floor_all=r['floor_all'],
                         r_processes=r['processes'],
                         note=f'median of {repeat_run}, start to exit: {s["run_s"]:.2f} s vs '
                              f'{r["floor_s"]:.2f} s for {r["processes"]} bare rclpy processes '
                              'started in parallel, each creating a node and hearing from every '
                              f'other one ({goal}); CPU of the whole run {s["cpu_s"]:.2f} s; load '
                              f'average {load:.1f}'))
    if r['fork_phases']:
        rows.append(_breakdown_row(r, repeat_run, load))
    return rows


def _breakdown_row(r, repeat_run, load):
    """Return the row of where the forked run's start-up goes, beside the floor's phases."""
    run, floor = r['fork_phases'], r['floor_phases']
    return dict(section=SECTION,
                case=f'where a forked run goes (--stages {r["stages"]} --record --spawn fork)',
                ours_us=sum(run.values()) * 1e6, reference_us=sum(floor.values()) * 1e6,
                ratio=sum(run.values()) / sum(floor.values()), r_run_phases=run,
                r_floor_phases=floor,
                note=f'median ms of each phase over {repeat_run} runs (the runs of the row '
                     f'above; the figures are sums of medians): {_phase_text(run)}; the '
                     f'floor: {_phase_text(floor)} (each phase ends when its last process '
                     f'ends it); load average {load:.1f}')


def main(argv=None):
    parser = argparse.ArgumentParser(prog='python -m lqgame_ros.benchmarks.startup',
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--repeat-help', type=int, default=15,
                        help='starts of each command (default 15)')
    parser.add_argument('--repeat-run', type=int, default=3, help='runs and floors (default 3)')
    parser.add_argument('--json', action='store_true', help='print the rows as JSON')
    args = parser.parse_args(argv)
    rows = startup_rows(args.repeat_help, args.repeat_run)
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        for r in rows:
            print(f'{r["section"]:<10} {r["case"]:<48} ours {r["ours_us"] / 1e3:8.1f} ms  '
                  f'floor {r["reference_us"] / 1e3:8.1f} ms  ratio {r["ratio"]:5.2f}  '
                  f'({r["note"]})')
    return 0


if __name__ == '__main__':
    sys.exit(main())

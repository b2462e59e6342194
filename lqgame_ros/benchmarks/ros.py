"""
ROS 2 benchmarks (``python -m lqgame_ros.benchmarks --only latency lockstep recorder``).

Figures, never assertions. Every ROS process runs on a leased domain with
LOCALHOST discovery (:func:`lqgame_ros.launcher.allocate_domain`,
:func:`lqgame_ros.launcher.child_env`) and is waited for (or killed) before a function returns.

* :func:`raw_round_trip`: the floor of a lockstep stage. Two processes, plain
  rclpy nodes (one publisher, one subscription each), sensor_msgs/JointState
  with the contract's stream QoS: a pinger publishes, an echo node sends the
  message back, the pinger publishes the next one when it arrives.
* :func:`lockstep`: ``lqgame run`` throughput (stages per second, as the plant
  measures it) for N players, with and without a recording, and the CPU time
  each node process takes per stage. The run is what ``lqgame run`` starts:
  the nodes publish and take their vectors as raw CDR (``protocol.codec.VectorCodec``)
  and get the launcher's Fast DDS profile (``lqgame_ros.launcher.FASTDDS_PROFILE``: a 10 ms
  NACK suppression); the raw round trip has rclpy's and Fast DDS's defaults.
* :func:`player_latency`: the player's step (state received -> control
  published): the core's compute path (``PlayerStrategy.control``) and the
  player node's state callback (message to array, control, message, publish).
* :func:`bench_players` (:mod:`.players`): the lockstep at N = 2, 4, 8, 16
  players (:func:`scaling_game`), recorded and not, one process per node and
  composed (``lqgame run --compose``: one container), authenticated beside
  unauthenticated: stages per second, CPU per stage of each node kind, peak
  RSS, the ratio to the raw round trip of the same run, and how a stage's
  cost grows with N.
* :func:`recorder_throughput`: a publisher process sends JointState on the
  contract's vector topics as fast as reliable QoS lets it, with the recorder
  running; messages recorded per second and the recorder's peak RSS.

The processes of the first and last are started as
``python -m lqgame_ros.benchmarks.roles <role> ...`` (roles ``ping``,
``echo``, ``blast``, ``latency``); each prints one JSON line on stdout. The
role processes, the raw round trip and the figures of one ``lqgame run``
are in :mod:`.runs`.
"""

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..launcher import allocate_domain
from ..protocol import wire
from .games import four_player_game, shipped, varying_paper_game
from .players import bench_players
from .proc import vm_hwm_kib
from .runs import (PING_TOPIC, PONG_TOPIC, finish, last_json, lockstep, node_kind, per_kind,
                   raw_round_trip, role_env, scaling_game, spawn_role, spin_until)

__all__ = ['raw_round_trip', 'lockstep', 'compute_latency', 'node_latency', 'recorder_throughput',
           'bench_latency',
           'bench_lockstep', 'bench_recorder', 'bench_players', 'scaling_game', 'node_kind',
           'per_kind', 'per_call', 'spin_until', 'PING_TOPIC', 'PONG_TOPIC']


# --------------------------------------------------------------------------- player step latency

def per_call(fn, count, repeat=5):
    """Median over ``repeat`` tries of the mean time of one call (seconds)."""
    import time as _t
    tries = []
    for _ in range(repeat):
        t0 = _t.perf_counter()
        for k in range(count):
            fn(k)
        tries.append((_t.perf_counter() - t0) / count)
    return float(np.median(tries))


def compute_latency(game_file, horizons=(10, 100, 1000), count=2000):
    """
    Return the player's per-stage compute through the core's public API; a list of dicts (seconds).

    ``setup_s`` is the one-off solve (``FiniteHorizonStrategy(...).player(i)``),
    ``step_s`` one ``PlayerStrategy.control(x, t)`` at stages before the
    reference settles (the node's path: ``K @ x + offset(t)``).
    """
    import time as _t

    from ..core import FiniteHorizonStrategy
    from ..gamefile import load_game
    game = load_game(game_file)
    x = np.asarray(game.require_x0(), dtype=float)
    span = max(1, min(count, game.reference_settles_at - 1))
    out = []
    for T in horizons:
        t0 = _t.perf_counter()
        ps = FiniteHorizonStrategy(game, {name: T for name in game.names}).player(0)
        setup = _t.perf_counter() - t0
        step = per_call(lambda k: ps.control(x, 1 + k % span), count)
        out.append({'horizon': T, 'constant_reference': game.constant_reference, 'setup_s': setup,
                    'step_s': step})
    return out


def node_latency(game_file, horizons=(10, 100, 1000), count=2000, timeout=120.0):
    """
    Return the player node's state callback.

    State message in -> control published; in its own process.

    The callback is called directly (no transport, no executor; the control
    publisher has no subscriber): the state's CDR bytes to an array, checks,
    control, CDR bytes, ``publish``. A list of dicts (seconds).
    """
    with allocate_domain() as lease:
        env = role_env(lease, 'single')
        proc = spawn_role(env, 'latency', game_file, count, *horizons)
        (rc, out, err), = finish([proc], timeout)
    res = last_json(out)
    if rc != 0 or res is None:
        raise RuntimeError(f'latency process failed ({rc}): {err[-2000:]}')
    return res['rows']


# --------------------------------------------------------------------------- recorder


def recorder_throughput(stages=100000, rate=0.0, game_file=None, executor=None, timeout=600.0):
    """
    Return the recorder under a publisher that sends ``stages`` stages' worth of vectors.

    One process publishes the game, the ``waiting`` event and then, stage by
    stage, the state, output and every player's control (the messages of a
    ``stages``-stage run, 2 + N per stage), flat out (``rate`` 0) or paced at
    ``rate`` messages per second, then ``done``. Returns sent/recorded counts,
    the recorded messages per second (over the span of their log times), the
    publisher's offered rate and the recorder's peak RSS (VmHWM, sampled every
    0.2 s). Flat out, a publisher outruns the recorder: the reliable
    keep_last history (depth 1000) then drops the oldest samples, so
    ``lost`` counts them and ``recorded_per_second`` is the recorder's ceiling.
    """
    if executor is None:
        from ..runtime.common import default_executor
        executor = default_executor()
    import shutil

    from ..bag import BagReader
    game_file = game_file or shipped('paper_example.yaml')
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-rec-')
    bag = os.path.join(tmp, 'bag')
    try:
        with allocate_domain() as lease:
            env = role_env(lease, executor)
            rec = subprocess.Popen([sys.executable, '-m', wire.NODE_MODULES['recorder'],
                                    '--ros-args',
                                    '-p', f'output:={bag}', '-p', 'run_id:=rbench'],
                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, env=env, start_new_session=True)
            blast = spawn_role(env, 'blast', game_file, stages, rate)
            peak = 0
            end = time.monotonic() + timeout
            try:
                while rec.poll() is None and time.monotonic() < end:
                    kib = vm_hwm_kib(rec.pid)
                    if kib:
                        peak = max(peak, kib)
                    if blast.poll() is not None and rec.poll() is None:
                        try:
                            # the recorder closes on 'done' (or after its grace)
                            rec.wait(timeout=10)
                        except subprocess.TimeoutExpired:
                            rec.send_signal(2)
                    time.sleep(0.2)
            finally:
                (brc, bout, berr), = finish([blast], 30)
                if rec.poll() is None:
                    rec.send_signal(2)
                    try:
                        rec.wait(timeout=20)
                    except subprocess.TimeoutExpired:
                        rec.kill()
                        rec.wait()
        sent = last_json(bout)
        if brc != 0 or sent is None:
            raise RuntimeError(f'publisher failed ({brc}): {berr[-2000:]}')
        reader = BagReader(bag)
        vectors = [t for t in reader.topics if t in (wire.STATE_TOPIC, wire.OUTPUT_TOPIC)
                   or t.startswith(wire.CONTROL_PREFIX)]
        first = last = None
        recorded = 0
        for m in reader.messages(vectors):
            recorded += 1
            if first is None:
                first = m.log_time_ns
            last = m.log_time_ns
        span = (last - first) / 1e9 if recorded > 1 else float('nan')
        return {'stages': stages, 'sent': sent['sent'], 'recorded': recorded, 'lost': sent['sent']
                - recorded,
                'recorded_per_second': recorded / span if span > 0 else float('nan'),
                'offered_per_second': sent['per_second'], 'peak_rss_mib': peak / 1024,
                'bag_bytes': sum(os.path.getsize(os.path.join(bag, f)) for f in os.listdir(bag)),
                'executor': executor, 'recorder_exit': rec.returncode,
                'truncated': reader.truncated,
                'rate': rate}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --------------------------------------------------------------------------- sections

def bench_latency(rows, horizons=(10, 100, 1000), count=2000, node=True):
    """Section 5: the player's step through the core's API and through the node's callback."""
    import tempfile
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-lat-')
    try:
        varying = varying_paper_game(os.path.join(tmp, 'varying.yaml'), length=max(horizons) + 2
                                     * count)
        for label, game_file in (('constant', shipped('paper_example.yaml')),
                                 ('time-varying', varying)):
            core = compute_latency(game_file, horizons, count)
            try:
                nodes = node_latency(game_file, horizons, count) if node else None
                why = None
            except Exception as err:  # noqa: BLE001 - no ROS here: the core figures still stand
                nodes, why = None, f'{type(err).__name__}: {err}'
            for k, c in enumerate(core):
                n = nodes[k]['step_s'] if nodes else np.nan
                rows.append(dict(section='5 player step (state -> control)',
                                 case=f'T={c["horizon"]} {label} reference', ours_us=n * 1e6,
                                 reference_us=c['step_s'] * 1e6, ratio=n / c['step_s'],
                                 core_step_us=c['step_s'] * 1e6, node_step_us=n * 1e6,
                                 setup_ms=c['setup_s'] * 1e3,
                                 note='ours = player node callback (CDR bytes -> array, control, '
                                      'CDR bytes, publish); '
                                      'reference = core control(x, t); one-off solve '
                                      f'{c["setup_s"] * 1e3:.1f} ms'
                                      + (f'; node not measured ({why})' if why else '')))
    finally:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)


def bench_lockstep(rows, stages=4000, roundtrips=5000, repeat=2, players=(2, 4), executors=None):
    """
    Section 6: lockstep stages/s (best of ``repeat``) against the raw rclpy round trip, same run.

    The raw round trip (the floor) is measured ``repeat`` times before and
    ``repeat`` times after the lockstep runs, and its best is the reference:
    on a shared machine one measurement can land in a busy moment.
    """
    import tempfile
    from ..runtime.common import default_executor
    executors = executors or (default_executor(),) + tuple(e for e in ('single', 'events') if e
                                                           != default_executor())
    raw_kinds = tuple(dict.fromkeys(('single',) + tuple(executors)))
    raw = {ex: [] for ex in raw_kinds}

    def measure_raw():
        for ex in raw_kinds:
            raw[ex] += [raw_round_trip(roundtrips, executor=ex)['per_second']
                        for _ in range(repeat)]
    measure_raw()
    results = []
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-ls-')
    try:
        games = {2: shipped('paper_example.yaml'),
                 4: four_player_game(os.path.join(tmp, 'four.yaml'))}
        for N in players:
            for record in (False, True):
                for ex in executors:
                    runs = [lockstep(games[N], stages, record=record, executor=ex)
                            for _ in range(repeat)]
                    results.append((N, record, ex, runs))
    finally:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)
    measure_raw()
    best = {ex: max(v) for ex, v in raw.items()}
    base = best['single']  # plain rclpy: its default SingleThreadedExecutor
    rows.append(dict(section='6 lockstep vs raw round trip',
                     case='raw rclpy round trip (2 processes)',
                     ours_us=1e6 / base, reference_us=1e6 / base, ratio=1.0, per_second=base,
                     raw_all=raw,
                     note=f'{base:.0f} round trips/s (best of {len(raw["single"])}, before and '
                          'after the lockstep '
                          f'runs; worst {min(raw["single"]):.0f}), SingleThreadedExecutor (rclpy '
                          'default), JointState '
                          'message objects, stream QoS, Fast DDS defaults'
                          + ''.join(f'; with {ex}: {best[ex]:.0f}/s' for ex in raw if ex
                                    != 'single')
                          + '; the lockstep rows are lqgame run: raw CDR on the lockstep path, '
                            'the launcher\'s '
                            'Fast DDS profile (NACK suppression 10 ms)'))
    for N, record, ex, runs in results:
        good = [r['stages_per_second'] for r in runs if r['ok']]
        sps = max(good) if good else np.nan
        errs = [e for r in runs for e in r['errors']]
        fastest = max((r for r in runs if r['ok']), key=lambda r: r['stages_per_second'],
                      default=None)
        cpu = fastest['cpu_us_per_stage'] if fastest else {}
        rows.append(dict(section='6 lockstep vs raw round trip',
                         case=f'N={N} {"recorded" if record else "no recording"} {ex}',
                         ours_us=1e6 / sps, reference_us=1e6 / base, ratio=sps / base,
                         per_second=sps, raw_per_second=base, raw_same_executor=best[ex],
                         executor=ex, players=N,
                         record=record, cpu_us_per_stage=cpu,
                         note=f'{sps:.0f} stages/s (best of {repeat}, {stages} stages); ratio = '
                              'stages/s / raw '
                              'round trips/s (target >= 0.5 for N=2 recorded); vs the raw round '
                              'trip with the '
                              f'same executor: {sps / best[ex]:.2f}; CPU us a stage: '
                              + (', '.join(f'{name} {us:.0f}' for name, us in sorted(cpu.items()))
                                 or 'n/a')
                              + (f'; errors: {errs[:2]}' if errs else '')))


def bench_recorder(rows, stages=100000, burst_stages=20000, executors=None):
    """
    Run section 7: the recorder flat out (its ceiling), then paced.

    Flat out with each executor, then paced through ``stages`` stages with
    the default one (memory, completeness).
    """
    from ..runtime.common import default_executor
    default = default_executor()
    executors = executors or (default,) + tuple(e for e in ('single', 'events') if e != default)
    ceiling = None
    for ex in executors:
        flat = recorder_throughput(burst_stages, executor=ex)
        ceiling = ceiling or flat['recorded_per_second']
        rows.append(dict(section='7 recorder',
                         case=f'flat out, {burst_stages} stages x 4 msgs, {ex}',
                         ours_us=1e6 / flat['recorded_per_second'], reference_us=1e6
                         / flat['offered_per_second'],
                         ratio=flat['recorded'] / flat['sent'],
                         **{f'r_{k}': v for k, v in flat.items()},
                         note=f'{flat["recorded_per_second"]:.0f} msgs/s recorded while the '
                              'publisher offered '
                              f'{flat["offered_per_second"]:.0f}/s (keep_last 1000 dropped '
                              f'{flat["lost"]} of '
                              f'{flat["sent"]}); peak RSS {flat["peak_rss_mib"]:.1f} MiB; ratio = '
                              'recorded / sent'))
    rate = 0.5 * ceiling
    paced = recorder_throughput(stages, rate=rate, executor=executors[0])
    rows.append(dict(section='7 recorder', case=f'paced, {stages} stages x 4 msgs, {executors[0]}',
                     ours_us=1e6 / paced['recorded_per_second'], reference_us=1e6
                     / paced['offered_per_second'],
                     ratio=paced['recorded'] / paced['sent'],
                     **{f'r_{k}': v for k, v in paced.items()},
                     note=f'{paced["recorded_per_second"]:.0f} msgs/s recorded (offered '
                          f'{rate:.0f}/s = half the '
                          f'ceiling), {paced["recorded"]} of {paced["sent"]} recorded; peak RSS '
                          f'{paced["peak_rss_mib"]:.1f} MiB; bag {paced["bag_bytes"] / 2**20:.1f} '
                          'MiB'))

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
* :func:`bench_players`: the lockstep at N = 2, 4, 8, 16 players (:func:`scaling_game`), recorded
and
  not, one process per node and composed (``lqgame run --compose``: one container), authenticated
  beside unauthenticated: stages per second, CPU per stage of each node kind, peak RSS, the ratio
  to the raw round trip of the same run, and how a stage's cost grows with N.
* :func:`recorder_throughput`: a publisher process sends JointState on the
  contract's vector topics as fast as reliable QoS lets it, with the recorder
  running; messages recorded per second and the recorder's peak RSS.

The processes of the first and last are started as
``python -m lqgame_ros.benchmarks.roles <role> ...`` (roles ``ping``,
``echo``, ``blast``, ``latency``); each prints one JSON line on stdout.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..launcher import allocate_domain, child_env
from ..protocol import wire
from .games import four_player_game, shipped, varying_paper_game
from .proc import cpu_seconds, vm_hwm_kib

__all__ = ['raw_round_trip', 'lockstep', 'compute_latency', 'node_latency', 'recorder_throughput',
           'bench_latency',
           'bench_lockstep', 'bench_recorder', 'bench_players', 'scaling_game', 'node_kind',
           'per_kind']

PING_TOPIC = '/lqgame_bench/ping'
PONG_TOPIC = '/lqgame_bench/pong'


# --------------------------------------------------------------------------- processes

def _spawn(env, role, *args):
    return subprocess.Popen([sys.executable, '-m', 'lqgame_ros.benchmarks.roles', role,
                             *map(str, args)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE,
                            env=env, start_new_session=True)


def _finish(procs, timeout):
    """
    Wait for every process (kill those still running at ``timeout``).

    Return their stdout texts.
    """
    end = time.monotonic() + timeout
    out = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, stderr = p.communicate()
        out.append((p.returncode, stdout.decode(errors='replace'),
                    stderr.decode(errors='replace')))
    return out


def _last_json(text):
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith('{'):
            return json.loads(line)
    return None


def _env(lease, executor):
    env = child_env(lease.domain_id, log_dir=tempfile.gettempdir())
    env['LQGAME_EXECUTOR'] = executor
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    env.setdefault('OMP_NUM_THREADS', '1')
    return env


# --------------------------------------------------------------------------- raw round trip

def raw_round_trip(count=5000, executor='single', size=3, timeout=120.0):
    """Round trips per second between two processes (JointState, stream QoS); a dict of figures."""
    with allocate_domain() as lease:
        env = _env(lease, executor)
        echo = _spawn(env, 'echo')
        ping = _spawn(env, 'ping', count, size)
        (prc, pout, perr), = _finish([ping], timeout)
        echo.terminate()
        _finish([echo], 10)
    res = _last_json(pout)
    if prc != 0 or res is None:
        raise RuntimeError(f'ping failed ({prc}): {perr[-2000:]}')
    res['executor'] = executor
    return res


def spin_until(executor, cond, timeout):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError('not matched in time')
        executor.spin_once(timeout_sec=0.05)


# --------------------------------------------------------------------------- lockstep

def lockstep(game_file, stages=5000, record=False, executor='single', timeout=300.0, compose=False,
             authenticate=False):
    """
    Run one ``lqgame run`` and return its figures as a dict.

    Plant, players and recorder run one process each, or in one container
    with ``compose``.

    ``cpu_us_per_stage``: process name -> CPU time (user + system, all threads)
    of its process per stage, over the stages from S/5 to 4S/5 (start-up and
    the end left out); empty if the run ended before. ``peak_rss_mib``:
    process name -> peak resident memory (VmHWM) at stage 4S/5. In a composed
    run the one process is the container (named ``lqgame_plant``, the plant's
    stand-in).
    """
    import shutil

    from ..launcher import Launch
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-')
    launch = Launch(game_file, stages, record=os.path.join(tmp, 'bag') if record else None,
                    executor=executor,
                    compose=compose, authenticate=authenticate, log_dir=os.path.join(tmp, 'logs'))
    try:
        launch.start()
        cpu, rss = _cpu_per_stage(launch, stages // 5, stages * 4 // 5, timeout)
        res = launch.wait(timeout=timeout)
    finally:
        launch.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    return {'stages': res.stages, 'ok': res.ok, 'stages_per_second': res.stages_per_second,
            'errors': res.errors, 'executor': executor, 'record': record, 'compose': compose,
            'authenticate': authenticate, 'cpu_us_per_stage': cpu, 'peak_rss_mib': rss}


def _cpu_per_stage(launch, first, last, timeout):
    """
    Return each process's CPU microseconds per stage between two stages, and its peak RSS (MiB).

    The stages are two that the running ``launch`` reports; the peak RSS is
    read at the second.
    """
    end = time.monotonic() + timeout
    at = launch.wait_for_stage(first, timeout=timeout)
    before = {name: cpu_seconds(proc.pid) for name, proc in launch.procs.items()}
    reached = launch.wait_for_stage(last, timeout=max(0.0, end - time.monotonic()))
    after = {name: cpu_seconds(proc.pid) for name, proc in launch.procs.items()}
    rss = {name: vm_hwm_kib(proc.pid) for name, proc in launch.procs.items()}
    rss = {name: kib / 1024 for name, kib in rss.items() if kib}
    if at < first or reached < last or reached <= at:
        return {}, rss
    return {name: (after[name] - before[name]) / (reached - at) * 1e6 for name in before
            if before[name] is not None and after[name] is not None}, rss


def node_kind(name, compose=False):
    """
    Return the node kind of a process name: ``'plant'``, ``'player'`` or ``'recorder'``.

    ``'container'`` for a composed run's one process.
    """
    if compose:
        return 'container'
    if name == wire.PLANT_NODE:
        return 'plant'
    if name == wire.RECORDER_NODE:
        return 'recorder'
    return 'player'


def per_kind(figures, compose=False):
    """
    Process name -> figure, as node kind -> figure.

    Players: the mean of the player processes.
    """
    kinds = {}
    for name, value in figures.items():
        kinds.setdefault(node_kind(name, compose), []).append(value)
    return {kind: float(np.mean(v)) for kind, v in kinds.items()}


def scaling_game(path, N, horizon=10, seed=None):
    """
    Write a generated N-player game to ``path``.

    It has n = N + 1 states, one input each, A stable (spectral radius 0.9),
    finite horizons ``horizon``, x0 = 1.
    """
    from ..gamefile import dumps_game
    from .games import random_game
    game = random_game(N + 1, N, 1, seed=N if seed is None else seed).with_x0(np.ones(N + 1))
    game = game.with_horizons({name: horizon for name in game.names})
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(dumps_game(game))
    return path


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
        env = _env(lease, 'single')
        proc = _spawn(env, 'latency', game_file, count, *horizons)
        (rc, out, err), = _finish([proc], timeout)
    res = _last_json(out)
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
            env = _env(lease, executor)
            rec = subprocess.Popen([sys.executable, '-m', 'lqgame_ros.runtime.recorder',
                                    '--ros-args',
                                    '-p', f'output:={bag}', '-p', 'run_id:=rbench'],
                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, env=env, start_new_session=True)
            blast = _spawn(env, 'blast', game_file, stages, rate)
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
                (brc, bout, berr), = _finish([blast], 30)
                if rec.poll() is None:
                    rec.send_signal(2)
                    try:
                        rec.wait(timeout=20)
                    except subprocess.TimeoutExpired:
                        rec.kill()
                        rec.wait()
        sent = _last_json(bout)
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


def _best_raw(roundtrips, repeat):
    return [raw_round_trip(roundtrips, executor='single')['per_second'] for _ in range(repeat)]


def _fit(Ns, values):
    """Return ``(a, b)`` of the least-squares line ``a + b N`` (NaN without two finite points)."""
    pts = [(N, v) for N, v in zip(Ns, values) if np.isfinite(v)]
    if len(pts) < 2:
        return np.nan, np.nan
    b, a = np.polyfit([p[0] for p in pts], [p[1] for p in pts], 1)
    return float(a), float(b)


def bench_players(rows, players=(2, 4, 8, 16), stages=2000, roundtrips=5000, repeat=1,
                  composed=(2, 4, 8, 16),
                  authenticated=(2, 4), executor=None, timeout=300.0, composed_factor=10):
    """
    Run section 8: lockstep at N = 2..16 players.

    The game is generated (:func:`scaling_game`); recorded and not, one
    process per node and composed (one container), authenticated beside
    unauthenticated.

    Each row: stages per second (best of ``repeat``), CPU per stage of each node kind (/proc,
    stages S/5 to 4S/5), peak RSS per process, the ratio to the raw rclpy round trip measured in
    the same run (best of ``repeat`` before and after); then, per series, how a stage's wall time
    and CPU grow with N (a least-squares line a + b N). Composed runs play ``composed_factor``
    times the stages (they are that much faster: the CPU window needs several of the plant's
    progress reports).
    """
    import shutil
    from ..runtime.common import default_executor
    executor = executor or default_executor()
    raw = _best_raw(roundtrips, repeat)
    cases = []
    for N in players:
        for record in (False, True):
            cases.append((N, record, False, False))
            if N in composed:
                cases.append((N, record, True, False))
        if N in authenticated:
            cases += [(N, True, False, True), (N, True, True, True)]
    results = []
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-np-')
    try:
        games = {N: scaling_game(os.path.join(tmp, f'players{N}.yaml'), N) for N in players}
        for N, record, compose, auth in cases:
            S = stages * composed_factor if compose else stages
            runs = [lockstep(games[N], S, record=record, executor=executor, compose=compose,
                             authenticate=auth,
                             timeout=timeout) for _ in range(repeat)]
            results.append(((N, record, compose, auth), runs))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    raw += _best_raw(roundtrips, repeat)
    base = max(raw)
    section = '8 lockstep in N players'
    rows.append(dict(section=section, case='raw rclpy round trip (2 processes)', ours_us=1e6
                     / base,
                     reference_us=1e6 / base, ratio=1.0, per_second=base, raw_all=raw,
                     note=f'{base:.0f} round trips/s (best of {len(raw)}, before and after; worst '
                          f'{min(raw):.0f}), '
                          'SingleThreadedExecutor, JointState objects, stream QoS, Fast DDS '
                          'defaults; the rows '
                          f'below: lqgame run, {executor} executor, a generated game (n = N + 1, '
                          'one input each, '
                          f'T = 10), {stages} stages ({stages * composed_factor} composed)'))
    table = {}
    for (N, record, compose, auth), runs in results:
        good = [r for r in runs if r['ok']]
        best = max(good, key=lambda r: r['stages_per_second'], default=None)
        sps = best['stages_per_second'] if best else np.nan
        cpu = best['cpu_us_per_stage'] if best else {}
        kinds = per_kind(cpu, compose)
        rss = best['peak_rss_mib'] if best else {}
        total = float(sum(cpu.values())) if cpu else np.nan
        table[(N, record, compose, auth)] = (sps, total)
        errs = [e for r in runs for e in r['errors']]
        mode = 'composed' if compose else 'separate'
        case = f'N={N} {"recorded" if record else "no recording"} {mode}' + (' authenticated'
                                                                             if auth else '')
        extra = ''
        if compose and (N, record, False, auth) in table:
            extra = f'; {sps / table[(N, record, False, auth)][0]:.2f}x the separate processes'
        if auth and (N, record, compose, False) in table:
            plain = table[(N, record, compose, False)][0]
            extra += f'; {sps / plain:.2f}x the unauthenticated run'
        rows.append(dict(section=section, case=case, ours_us=1e6 / sps, reference_us=1e6 / base,
                         ratio=sps / base,
                         per_second=sps, players=N, record=record, compose=compose,
                         authenticate=auth,
                         executor=executor, cpu_us_per_stage=cpu, cpu_us_per_stage_by_kind=kinds,
                         cpu_us_per_stage_total=total, peak_rss_mib=rss,
                         note=f'{sps:.0f} stages/s; CPU us a stage: '
                              + (', '.join(f'{k} {v:.0f}' for k, v in sorted(kinds.items()))
                                 or 'n/a')
                              + (f', all {total:.0f}' if np.isfinite(total) else '')
                              + (f' ({N} player processes)' if not compose and cpu else '')
                              + '; peak RSS MiB: ' + (', '.join(f'{k} {v:.0f}' for k, v in
                                                                sorted(per_kind(rss,
                                                                                compose).items()))
                                                      or 'n/a')
                              + (' each' if not compose else '') + extra
                              + (f'; errors: {errs[:2]}' if errs else '')))
    for record in (False, True):
        for compose in (False, True):
            Ns = [N for N in players if (N, record, compose, False) in table]
            if len(Ns) < 2:
                continue
            wall = [1e6 / table[(N, record, compose, False)][0] for N in Ns]
            cpu = [table[(N, record, compose, False)][1] for N in Ns]
            (wa, wb), (ca, cb) = _fit(Ns, wall), _fit(Ns, cpu)
            rows.append(dict(section=section,
                             case=f'growth {"recorded" if record else "no recording"} '
                                  f'{"composed" if compose else "separate"}',
                             ours_us=wb, reference_us=1e6 / base, ratio=wb * 1e-6 * base,
                             wall_fit=(wa, wb), cpu_fit=(ca, cb), players=Ns,
                             note=f'a stage takes {wa:.0f} + {wb:.0f} N us of wall time and '
                                  f'{ca:.0f} + {cb:.0f} N '
                                  f'us of CPU (least squares over N = {", ".join(map(str, Ns))}); '
                                  'ours = us per '
                                  'added player; ratio = that over one raw round trip'))

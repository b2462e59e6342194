"""ROS 2 benchmarks (``python -m lqgame_ros.bench --only roundtrip lockstep latency recorder``).

Figures, never assertions. Every ROS process runs on a leased domain with
LOCALHOST discovery (:func:`.launch.allocate_domain`, :func:`.launch.child_env`)
and is waited for (or killed) before a function returns.

* :func:`raw_round_trip`: the floor of a lockstep stage. Two processes, plain
  rclpy nodes (one publisher, one subscription each), sensor_msgs/JointState
  with the contract's stream QoS: a pinger publishes, an echo node sends the
  message back, the pinger publishes the next one when it arrives.
* :func:`lockstep`: ``lqgame run`` throughput (stages per second, as the plant
  measures it) for N players, with and without a recording, and the CPU time
  each node process takes per stage. The run is what ``lqgame run`` starts:
  the nodes publish and take their vectors as raw CDR (``protocol.codec.VectorCodec``)
  and get the launcher's Fast DDS profile (``launch.FASTDDS_PROFILE``: a 10 ms
  NACK suppression); the raw round trip has rclpy's and Fast DDS's defaults.
* :func:`player_latency`: the player's step (state received -> control
  published): the core's compute path (``PlayerStrategy.control``) and the
  player node's state callback (message to array, control, message, publish).
* :func:`recorder_throughput`: a publisher process sends JointState on the
  contract's vector topics as fast as reliable QoS lets it, with the recorder
  running; messages recorded per second and the recorder's peak RSS.

The processes of the first and last are started as
``python -m lqgame_ros.runtime.bench_ros <role> ...`` (roles ``ping``,
``echo``, ``blast``, ``latency``); each prints one JSON line on stdout.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..protocol import wire
from .launch import allocate_domain, child_env
from .soak import _vm_hwm_kib

__all__ = ['raw_round_trip', 'lockstep', 'compute_latency', 'node_latency', 'recorder_throughput', 'four_player_game',
           'varying_paper_game']

PING_TOPIC = '/lqgame_bench/ping'
PONG_TOPIC = '/lqgame_bench/pong'
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIG = os.path.join(ROOT, 'config')


# --------------------------------------------------------------------------- processes

def _spawn(env, role, *args):
    return subprocess.Popen([sys.executable, '-m', 'lqgame_ros.runtime.bench_ros', role, *map(str, args)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, start_new_session=True)


def _finish(procs, timeout):
    """Wait for every process (kill those still running at ``timeout``); return their stdout texts."""
    end = time.monotonic() + timeout
    out = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, stderr = p.communicate()
        out.append((p.returncode, stdout.decode(errors='replace'), stderr.decode(errors='replace')))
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


def _spin_until(executor, cond, timeout):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError('not matched in time')
        executor.spin_once(timeout_sec=0.05)


def _role_echo(_args):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from .common import STREAM_QOS, make_executor
    rclpy.init()
    node = Node('lqgame_bench_echo')
    pub = node.create_publisher(JointState, PONG_TOPIC, STREAM_QOS)
    node.create_subscription(JointState, PING_TOPIC, pub.publish, STREAM_QOS)
    executor = make_executor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.5)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    os._exit(0)  # a terminated echo has nothing to save (and the EventsExecutor's teardown can hang)


def _role_ping(args):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from .common import STREAM_QOS, make_executor
    count, size = int(args[0]), int(args[1])
    warmup = max(100, count // 10)
    rclpy.init()
    node = Node('lqgame_bench_ping')
    pub = node.create_publisher(JointState, PING_TOPIC, STREAM_QOS)
    msg = _vector_msg('ping@bench', [f'x{k + 1}' for k in range(size)])
    x = np.linspace(0.1, 1.0, size)
    state = {'k': 0, 't0': None, 'lat': []}
    total = warmup + count

    def send():
        k = state['k'] + 1
        state['k'] = k
        msg.header.stamp.sec = k
        msg.position = (x * k).tolist()
        state['sent'] = time.perf_counter()
        pub.publish(msg)

    def on_pong(reply):
        now = time.perf_counter()
        k = state['k']
        if reply.header.stamp.sec != k:
            return
        if k > warmup:
            state['lat'].append(now - state['sent'])
        if k == warmup:
            state['t0'] = now
        if k < total:
            send()
        else:
            state['t1'] = now

    sub = node.create_subscription(JointState, PONG_TOPIC, on_pong, STREAM_QOS)
    executor = make_executor()
    executor.add_node(node)
    _spin_until(executor, lambda: pub.get_subscription_count() >= 1 and sub.get_publisher_count() >= 1, 30)
    # the echo's subscription may match our publisher before its own publisher matches us: probe
    end = time.monotonic() + 30
    probe = _vector_msg('probe@bench', [])
    got = []
    probe_sub = node.create_subscription(JointState, PONG_TOPIC, lambda m: got.append(1), STREAM_QOS)
    while not got:
        if time.monotonic() > end:
            raise TimeoutError('echo never answered')
        pub.publish(probe)
        executor.spin_once(timeout_sec=0.1)
    node.destroy_subscription(probe_sub)
    executor.spin_once(timeout_sec=0.05)
    send()
    end = time.monotonic() + 120
    while 't1' not in state and time.monotonic() < end:
        executor.spin_once(timeout_sec=1.0)
    if 't1' not in state:
        raise TimeoutError(f'round trips stopped at {state["k"]}')
    elapsed = state['t1'] - state['t0']
    lat = np.array(state['lat'])
    print(json.dumps({'round_trips': count, 'elapsed_s': elapsed, 'per_second': count / elapsed,
                      'median_us': float(np.median(lat) * 1e6), 'p99_us': float(np.percentile(lat, 99) * 1e6)}),
          flush=True)
    os._exit(0)


# --------------------------------------------------------------------------- lockstep

def four_player_game(path, horizons=(5, 10, 20, 40)):
    """Write a 4-player game (n=4, one input each, constant references, finite horizons) to ``path``."""
    from ..bench import random_game
    from ..gamefile import dumps_game
    game = random_game(4, 4, 1, seed=5).with_x0([1.0, -0.5, 0.8, 0.2])
    game = game.with_horizons(dict(zip(game.names, horizons)))
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(dumps_game(game))
    return path


def lockstep(game_file, stages=5000, record=False, executor='single', timeout=300.0):
    """One ``lqgame run`` (plant, players, recorder: one process each); its figures as a dict.

    ``cpu_us_per_stage``: node name -> CPU time (user + system, all threads)
    of its process per stage, over the stages from S/5 to 4S/5 (start-up and
    the end left out); empty if the run ended before.
    """
    import shutil

    from .launch import Launch
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-')
    launch = Launch(game_file, stages, record=os.path.join(tmp, 'bag') if record else None, executor=executor)
    try:
        launch.start()
        cpu = _cpu_per_stage(launch, stages // 5, stages * 4 // 5, timeout)
        res = launch.wait(timeout=timeout)
    finally:
        launch.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    return {'stages': res.stages, 'ok': res.ok, 'stages_per_second': res.stages_per_second,
            'errors': res.errors, 'executor': executor, 'record': record, 'cpu_us_per_stage': cpu}


_CLOCK_TICKS = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def _cpu_seconds(pid):
    """User + system CPU time of a process (all its threads), or ``None`` if it is gone."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as fh:
            fields = fh.read().rsplit(b')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS
    except (OSError, IndexError, ValueError):
        return None


def _cpu_per_stage(launch, first, last, timeout):
    """CPU microseconds per stage of each node of a running ``launch`` between two stages it reports."""
    end = time.monotonic() + timeout
    at = launch.wait_for_stage(first, timeout=timeout)
    before = {name: _cpu_seconds(proc.pid) for name, proc in launch.procs.items()}
    reached = launch.wait_for_stage(last, timeout=max(0.0, end - time.monotonic()))
    after = {name: _cpu_seconds(proc.pid) for name, proc in launch.procs.items()}
    if at < first or reached < last or reached <= at:
        return {}
    return {name: (after[name] - before[name]) / (reached - at) * 1e6 for name in before
            if before[name] is not None and after[name] is not None}


# --------------------------------------------------------------------------- player step latency

def varying_paper_game(path, length=2000):
    """The paper example with time-varying references of ``length`` stages for both players."""
    import yaml
    with open(os.path.join(CONFIG, 'paper_example.yaml'), encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    for k, pl in enumerate(data['players']):
        base = np.asarray(pl.get('reference', [1.0, 1.0]), dtype=float)
        t = np.arange(length)[:, None]
        pl['reference'] = {'sequence': (base + 0.5 * np.sin(0.01 * (k + 1) * t)).round(6).tolist()}
    data['name'] = 'paper_example_varying'
    with open(path, 'w', encoding='utf-8') as fh:
        yaml.safe_dump(data, fh)
    return path


def _per_call(fn, count, repeat=5):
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
    """The player's per-stage compute through the core's public API; a list of dicts (seconds).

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
        step = _per_call(lambda k: ps.control(x, 1 + k % span), count)
        out.append({'horizon': T, 'constant_reference': game.constant_reference, 'setup_s': setup, 'step_s': step})
    return out


def node_latency(game_file, horizons=(10, 100, 1000), count=2000, timeout=120.0):
    """The player node's state callback (state message in -> control published), in its own process.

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


def _role_latency(args):
    import rclpy

    from ..gamefile import load_game
    from ..protocol.codec import VectorCodec, labels
    from .player import PlayerNode
    game_file, count = args[0], int(args[1])
    horizons = [int(a) for a in args[2:]]
    game = load_game(game_file)
    rows = []
    for T in horizons:
        rclpy.init(args=['--ros-args', '-p', f'player:={game.names[0]}', '-p', f'game_file:={game_file}',
                         '-p', f'horizon:={T}'])
        node = PlayerNode('lqgame_bench_player')
        node.binding.offer({'event': 'waiting', 'run_id': 'bench'})  # bound, as after the plant's 'waiting' event
        node._bind_streams()
        state = VectorCodec(wire.STATE_TOPIC, 'plant', 'bench', labels('state', game.n))
        x = np.asarray(game.require_x0(), dtype=float)
        span = max(1, min(count, game.reference_settles_at - 1))
        calls = {'t': 0}

        def call(_k):
            # a fresh stage each call (the node ignores stale ones); stages stay before the settle stage
            t = calls['t'] = calls['t'] + 1
            node.last = 0 if (t - 1) % span == 0 else node.last
            node._on_state(state.encode(1 + (t - 1) % span, x))

        step = _per_call(call, count)
        if node.last == 0:
            raise RuntimeError('the player node answered no state')
        rows.append({'horizon': T, 'constant_reference': game.constant_reference, 'step_s': step})
        node.destroy_node()
        rclpy.shutdown()
    print(json.dumps({'rows': rows}), flush=True)
    os._exit(0)


# --------------------------------------------------------------------------- recorder



def recorder_throughput(stages=100000, rate=0.0, game_file=None, executor=None, timeout=600.0):
    """The recorder under a publisher that sends ``stages`` stages' worth of vectors.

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
        from .common import default_executor
        executor = default_executor()
    import shutil

    from ..bag import BagReader
    game_file = game_file or os.path.join(CONFIG, 'paper_example.yaml')
    tmp = tempfile.mkdtemp(prefix='lqgame-bench-rec-')
    bag = os.path.join(tmp, 'bag')
    try:
        with allocate_domain() as lease:
            env = _env(lease, executor)
            rec = subprocess.Popen([sys.executable, '-m', 'lqgame_ros.runtime.recorder', '--ros-args',
                                    '-p', f'output:={bag}', '-p', 'run_id:=rbench'],
                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, env=env, start_new_session=True)
            blast = _spawn(env, 'blast', game_file, stages, rate)
            peak = 0
            end = time.monotonic() + timeout
            try:
                while rec.poll() is None and time.monotonic() < end:
                    kib = _vm_hwm_kib(rec.pid)
                    if kib:
                        peak = max(peak, kib)
                    if blast.poll() is not None and rec.poll() is None:
                        try:
                            rec.wait(timeout=10)  # the recorder closes on 'done' (or after its grace)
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
        return {'stages': stages, 'sent': sent['sent'], 'recorded': recorded, 'lost': sent['sent'] - recorded,
                'recorded_per_second': recorded / span if span > 0 else float('nan'),
                'offered_per_second': sent['per_second'], 'peak_rss_mib': peak / 1024,
                'bag_bytes': sum(os.path.getsize(os.path.join(bag, f)) for f in os.listdir(bag)),
                'executor': executor, 'recorder_exit': rec.returncode, 'truncated': reader.truncated,
                'rate': rate}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _role_blast(args):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from ..gamefile import dumps_game, load_game
    from ..protocol.codec import labels
    from ..protocol.events import event_text, game_digest
    from .common import LATCHED_QOS, STATUS_QOS, STREAM_QOS, make_executor
    game_file, stages, rate = args[0], int(args[1]), float(args[2])
    game = load_game(game_file)
    run = 'rbench'
    rclpy.init()
    node = Node('lqgame_bench_blast')
    executor = make_executor()
    executor.add_node(node)
    text = dumps_game(game)
    game_pub = node.create_publisher(String, wire.GAME_TOPIC, LATCHED_QOS)
    status_pub = node.create_publisher(String, wire.STATUS_TOPIC, STATUS_QOS)
    closed = []
    node.create_subscription(String, wire.RECORDER_READY_TOPIC,
                             lambda m: closed.append(m.data) if '"closed"' in m.data else None, LATCHED_QOS)
    ready = []
    node.create_subscription(String, wire.RECORDER_READY_TOPIC,
                             lambda m: ready.append(1) if '"ready"' in m.data else None, LATCHED_QOS)
    streams = [(node.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS),
                _vector_msg(f'plant@{run}', labels('state', game.n)), game.n),
               (node.create_publisher(JointState, wire.OUTPUT_TOPIC, STREAM_QOS),
                _vector_msg(f'plant@{run}', labels('output', game.p)), game.p)]
    for name, m in zip(game.names, game.m):
        streams.append((node.create_publisher(JointState, wire.control_topic(name), STREAM_QOS),
                        _vector_msg(f'{name}@{run}', labels('control', m, name)), m))
    game_pub.publish(String(data=text))
    status_pub.publish(String(data=event_text('waiting', run, wire.STATUS_TOPIC, players=list(game.names),
                                              stages=stages, control_subscribers=2, recorder=True,
                                              game_sha256=game_digest(text))))
    end = time.monotonic() + 60
    while not ready:
        if time.monotonic() > end:
            raise TimeoutError('the recorder never got ready')
        executor.spin_once(timeout_sec=0.1)
    status_pub.publish(String(data=event_text('start', run, wire.STATUS_TOPIC, stages=stages,
                                              players=list(game.names), horizons={n: 1 for n in game.names},
                                              x0=game.x0, on_timeout='abort', rate_hz=0.0, timeout_s=10.0,
                                              game=game.name)))
    values = [np.linspace(0.1, 1.0, size) for _, _, size in streams]
    sent = 0
    t0 = time.perf_counter()
    for t in range(1, stages + 1):
        if rate > 0:
            ahead = t0 + sent / rate - time.perf_counter()
            if ahead > 0.002:
                time.sleep(ahead)
        for (pub, msg, _), v in zip(streams, values):
            msg.header.stamp.sec = t
            msg.position = (v * (t % 97)).tolist()
            pub.publish(msg)
            sent += 1
    elapsed = time.perf_counter() - t0
    status_pub.publish(String(data=event_text(
        'done', run, wire.STATUS_TOPIC, outcome='completed', stages=stages, requested_stages=stages, final_state=[0.0] * game.n,
        costs={}, faults=0, rejected={}, stages_per_second=0.0,
        expect={wire.STATE_TOPIC: stages, wire.OUTPUT_TOPIC: stages,
                **{wire.control_topic(n): stages for n in game.names}})))
    print(json.dumps({'sent': sent, 'elapsed_s': elapsed, 'per_second': sent / elapsed}), flush=True)
    # a reliable sample dies with its writer: stay until the bag is closed (the recorder may leave
    # before its 'closed' reaches us: it waits for no reader of ours, so this wait is bounded)
    end = time.monotonic() + 15
    while not closed and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    os._exit(0)


def _vector_msg(frame, names):
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.frame_id = frame
    msg.name = list(names)
    return msg


ROLES = {'echo': _role_echo, 'ping': _role_ping, 'latency': _role_latency, 'blast': _role_blast}

if __name__ == '__main__':
    ROLES[sys.argv[1]](sys.argv[2:])

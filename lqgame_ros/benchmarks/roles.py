"""
The processes of the ROS 2 benchmarks: ``python -m lqgame_ros.benchmarks.roles <role> ARGS...``.

Roles ``echo``, ``ping`` (the raw round trip), ``latency`` (the player
node's state callback) and ``blast`` (a publisher for the recorder); each
prints one JSON line on stdout (see :mod:`.ros`).
"""

import json
import os
import sys
import time

import numpy as np

from ..protocol import wire
from .ros import per_call
from .runs import PING_TOPIC, PONG_TOPIC, spin_until


def _role_echo(_args):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ..runtime.common import STREAM_QOS, make_executor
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
    # a terminated echo has nothing to save (and the EventsExecutor's teardown can hang)
    os._exit(0)


def _role_ping(args):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ..runtime.common import STREAM_QOS, make_executor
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
    spin_until(executor, lambda: pub.get_subscription_count() >= 1
               and sub.get_publisher_count() >= 1, 30)
    # the echo's subscription may match our publisher before its own publisher matches us: probe
    end = time.monotonic() + 30
    probe = _vector_msg('probe@bench', [])
    got = []
    probe_sub = node.create_subscription(JointState, PONG_TOPIC, lambda m: got.append(1),
                                         STREAM_QOS)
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
                      'median_us': float(np.median(lat) * 1e6),
                      'p99_us': float(np.percentile(lat, 99) * 1e6)}),
          flush=True)
    os._exit(0)


def _role_latency(args):
    import rclpy

    from ..gamefile import load_game
    from ..protocol.codec import VectorCodec, labels
    from ..runtime.player import PlayerNode
    game_file, count = args[0], int(args[1])
    horizons = [int(a) for a in args[2:]]
    game = load_game(game_file)
    rows = []
    for T in horizons:
        rclpy.init(args=['--ros-args', '-p', f'player:={game.names[0]}', '-p',
                         f'game_file:={game_file}',
                         '-p', f'horizon:={T}'])
        node = PlayerNode('lqgame_bench_player')
        # bound, as after the plant's 'waiting' event
        node.binding.offer({'event': 'waiting', 'run_id': 'bench'})
        node._bind_streams()
        state = VectorCodec(wire.STATE_TOPIC, 'plant', 'bench', labels('state', game.n))
        x = np.asarray(game.require_x0(), dtype=float)
        span = max(1, min(count, game.reference_settles_at - 1))
        calls = {'t': 0}

        def call(_k):
            # a fresh stage each call (the node ignores stale ones); stages stay before the settle
            # stage
            t = calls['t'] = calls['t'] + 1
            node.last = 0 if (t - 1) % span == 0 else node.last
            node._on_state(state.encode(1 + (t - 1) % span, x))

        step = per_call(call, count)
        if node.last == 0:
            raise RuntimeError('the player node answered no state')
        rows.append({'horizon': T, 'constant_reference': game.constant_reference, 'step_s': step})
        node.destroy_node()
        rclpy.shutdown()
    print(json.dumps({'rows': rows}), flush=True)
    os._exit(0)


def _role_blast(args):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from ..gamefile import dumps_game, load_game
    from ..protocol.codec import labels
    from ..protocol.events import event_text, game_digest
    from ..runtime.common import LATCHED_QOS, STATUS_QOS, STREAM_QOS, make_executor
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
                             lambda m: closed.append(m.data) if '"closed"' in m.data else None,
                             LATCHED_QOS)
    ready = []
    node.create_subscription(String, wire.RECORDER_READY_TOPIC,
                             lambda m: ready.append(1) if '"ready"' in m.data else None,
                             LATCHED_QOS)
    streams = [(node.create_publisher(JointState, wire.STATE_TOPIC, STREAM_QOS),
                _vector_msg(f'plant@{run}', labels('state', game.n)), game.n),
               (node.create_publisher(JointState, wire.OUTPUT_TOPIC, STREAM_QOS),
                _vector_msg(f'plant@{run}', labels('output', game.p)), game.p)]
    for name, m in zip(game.names, game.m):
        streams.append((node.create_publisher(JointState, wire.control_topic(name), STREAM_QOS),
                        _vector_msg(f'{name}@{run}', labels('control', m, name)), m))
    game_pub.publish(String(data=text))
    status_pub.publish(String(data=event_text('waiting', run, wire.STATUS_TOPIC,
                                              players=list(game.names),
                                              stages=stages, control_subscribers=2, recorder=True,
                                              game_sha256=game_digest(text))))
    end = time.monotonic() + 60
    while not ready:
        if time.monotonic() > end:
            raise TimeoutError('the recorder never got ready')
        executor.spin_once(timeout_sec=0.1)
    status_pub.publish(String(data=event_text('start', run, wire.STATUS_TOPIC, stages=stages,
                                              players=list(game.names),
                                              horizons={n: 1 for n in game.names},
                                              x0=game.x0, on_timeout='abort', rate_hz=0.0,
                                              timeout_s=10.0,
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
        'done', run, wire.STATUS_TOPIC, outcome='completed', stages=stages,
        requested_stages=stages, final_state=[0.0] * game.n,
        costs={}, faults=0, rejected={}, stages_per_second=0.0,
        expect={wire.STATE_TOPIC: stages, wire.OUTPUT_TOPIC: stages,
                **{wire.control_topic(n): stages for n in game.names}})))
    print(json.dumps({'sent': sent, 'elapsed_s': elapsed, 'per_second': sent / elapsed}),
          flush=True)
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

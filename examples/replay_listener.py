"""
Replay a recording and listen to it from a small rclpy node.

``lqgame replay BAG`` republishes the recorded messages on their topics with
their recorded QoS. Any ROS 2 node can subscribe: here a plain rclpy node
(std_msgs/String and sensor_msgs/JointState, nothing lqgame-specific) prints
the game it receives on the latched /lqgame/game and the states and outputs
stage by stage, then checks it got every recorded state, unchanged.

Run it::

    .venv/bin/python examples/replay_listener.py runs/demo [--rate 1]

The replay runs as a child process (``python -m lqgame_ros.cli replay``) on
the same ROS domain as this node: ``lqgame_ros.launcher.isolated_domain``
leases a free ROS_DOMAIN_ID (so it never meets another lqgame run) and sets
it, with LOCALHOST discovery, in ``os.environ`` while the block runs; the
child inherits it. Under ``lqgame domain -- python examples/replay_listener.py
BAG`` it uses the domain that command leased instead.
"""

import argparse
import os
import subprocess
import sys
import time

import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', help='recording directory or .mcap')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='speed factor on the recorded spacing (0: as fast as possible)')
    parser.add_argument('--show', type=int, default=3, help='print this many stages (default 3)')
    args = parser.parse_args(argv)

    from lqgame_ros.protocol.recording import read_recording
    from lqgame_ros.launcher import isolated_domain

    # stage -> state, from the bag
    recorded = {t: v[0] for t, v in read_recording(args.bag).states.items()}
    # before rclpy.init, which reads the environment
    with isolated_domain() as domain:
        print(
            f'ROS_DOMAIN_ID={domain} '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}')
        states, outputs, code = listen(args, expected=len(recorded))
    same = all(t in states and np.array_equal(states[t], recorded[t]) for t in recorded)
    print(f'received {len(states)}/{len(recorded)} states and {len(outputs)} outputs; '
          f'identical to the recording: {same}; replay exit code {code}')
    return 0 if same and code == 0 and len(states) == len(recorded) else 1


def listen(args, expected):
    """Subscribe, start the replay and collect until it exits: ``(states, outputs, exit code)``."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    # QoS compatible with the wire contract's: the game is latched (reliable,
    # transient_local); the streams are reliable. KEEP_ALL on our side: a
    # keep_last reader whose queue overflows (a fast replay of a long
    # recording, --rate 0) drops the oldest samples even on a reliable topic.
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    stream = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)

    states, outputs = {}, {}

    def on_game(msg):
        first = next((line for line in msg.data.splitlines() if line.startswith('name:')),
                     'name: ?')
        print(f'/lqgame/game: {len(msg.data)} bytes of YAML, {first}')

    def on_vector(table, topic):
        def callback(msg):                 # header.stamp.sec is the stage, position the vector
            t = msg.header.stamp.sec
            table[t] = np.array(msg.position)
            if t <= args.show:
                print(f'{topic} t={t} from {msg.header.frame_id}: '
                      + ', '.join(f'{n}={v:+.4f}' for n, v in zip(msg.name, msg.position)))
        return callback

    rclpy.init()
    node = rclpy.create_node('replay_listener')
    replay = None
    try:
        node.create_subscription(String, '/lqgame/game', on_game, latched)
        node.create_subscription(JointState, '/lqgame/state', on_vector(states, '/lqgame/state'),
                                 stream)
        node.create_subscription(JointState, '/lqgame/output',
                                 on_vector(outputs, '/lqgame/output'), stream)
        # the replay waits until each of these topics has a subscriber, then publishes
        replay = subprocess.Popen([sys.executable, '-m', 'lqgame_ros.cli', 'replay', args.bag,
                                   '--rate', str(args.rate), '--topics', '/lqgame/game',
                                   '/lqgame/state',
                                   '/lqgame/output'])             # inherits the domain
        give_up = time.monotonic() + 300
        # it exits once all is acknowledged
        while replay.poll() is None and time.monotonic() < give_up:
            rclpy.spin_once(node, timeout_sec=0.05)
        code = replay.returncode           # None if it had to be stopped (below)
        drain = time.monotonic() + 2.0     # take what is still queued on our side
        while time.monotonic() < drain and len(states) < expected:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if replay is not None and replay.poll() is None:
            replay.terminate()
            replay.wait()
        node.destroy_node()
        rclpy.try_shutdown()
    return states, outputs, code


if __name__ == '__main__':
    sys.exit(main())

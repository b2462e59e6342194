"""
A floor process of the start-up benchmark: a bare rclpy node that hears every other one.

Run by its path, ``python lqgame_ros/benchmarks/floor.py K TOTAL``, so that nothing of this
package (numpy, scipy, the core) is imported: the interpreter, rclpy and ``std_msgs`` only.
It prints one JSON line, its marks on the boot clock (:func:`boot_clock`): after the imports,
after ``rclpy.init`` and its node, and once it has heard every other one and they have heard
it.
"""

import json
import sys
import time

__all__ = ['FLOOR_PHASES', 'FLOOR_TOPIC', 'boot_clock', 'floor_node']

FLOOR_TOPIC = '/lqgame_bench/startup'
# the floor's phases: the interpreter and rclpy's import; rclpy.init and the node (with its
# publisher and subscription); until it has heard every other one and they have heard it;
# its exit
FLOOR_PHASES = ('imports', 'init and node', 'discovery', 'exit')


def boot_clock():
    """Return seconds on the kernel's boot clock (``CLOCK_BOOTTIME``: process start times')."""
    return time.clock_gettime(time.CLOCK_BOOTTIME)


def floor_node(k, total, timeout=60.0):
    """
    Run one floor process: a node that publishes who it has heard from until all have heard all.

    Process ``k`` of ``total`` publishes ``{"id": k, "complete": bool}`` on
    :data:`FLOOR_TOPIC` every 10 ms and when it hears someone new; it is
    complete once it has heard all others, and exits once every other one has
    said it is complete (after its own messages are acknowledged).
    """
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    marks = [boot_clock()]
    rclpy.init()
    node = rclpy.create_node(f'lqgame_bench_startup_{k}')
    qos = QoSProfile(depth=total * 4, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(String, FLOOR_TOPIC, qos)
    heard, complete = set(), set()

    def say():
        pub.publish(String(data=json.dumps({'id': k, 'complete': len(heard) == total - 1})))

    def hear(msg):
        data = json.loads(msg.data)
        if data['id'] == k:
            return
        new = data['id'] not in heard
        heard.add(data['id'])
        if data['complete']:
            complete.add(data['id'])
        if new:
            say()

    node.create_subscription(String, FLOOR_TOPIC, hear, qos)
    node.create_timer(0.01, say)
    marks.append(boot_clock())
    end = time.monotonic() + timeout
    while len(complete) < total - 1 and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
    say()
    pub.wait_for_all_acked(Duration(seconds=1.0))
    marks.append(boot_clock())
    ok = len(complete) == total - 1
    node.destroy_node()
    rclpy.shutdown()
    print(json.dumps({'id': k, 'marks': marks}), flush=True)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(floor_node(int(sys.argv[1]), int(sys.argv[2])))

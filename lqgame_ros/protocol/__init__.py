"""
The lqgame wire protocol without ROS: names, QoS, message layout, checks, run binding.

The contract itself is written down in ``docs/protocol.md``; this package is
its one implementation, shared by the nodes (:mod:`lqgame_ros.runtime`), the
recorder, ``lqgame evaluate`` and the plots. It imports no ROS code.
"""

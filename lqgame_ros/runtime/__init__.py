"""The game as a distributed ROS 2 system: plant, player and recorder nodes, and tools.

Modules: :mod:`.common` (rclpy glue), :mod:`.plant`, :mod:`.player`,
:mod:`.recorder` (the nodes), :mod:`.evaluate` (costs from a recording;
ROS-free), :mod:`.replay` (republish a recording), :mod:`.commands` (the
``lqgame run/node/evaluate/replay/domain`` CLI commands). The wire contract
is :mod:`lqgame_ros.protocol`; the launcher that starts a whole run is
:mod:`lqgame_ros.launch`.

Nothing here is imported by :mod:`lqgame_ros.core`; rclpy is imported only by
the node, replay and common modules.
"""

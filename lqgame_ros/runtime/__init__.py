"""
The game as a distributed ROS 2 system: plant, player and recorder nodes, and tools.

Modules: :mod:`.common` (rclpy glue), :mod:`.plant`, :mod:`.player`,
:mod:`.recorder` (the nodes), :mod:`.container` (every node of a run in
one process), :mod:`.replay` (republish a recording). The wire contract
is :mod:`lqgame_ros.protocol`; the launcher that starts a whole run is
:mod:`lqgame_ros.launcher`.

Nothing here is imported by :mod:`lqgame_ros.core`; rclpy is imported only by
the node, replay and common modules.
"""

"""The game as a distributed ROS 2 system: plant, player and recorder nodes, launcher, tools.

Modules: :mod:`.wire` (topic names, QoS, CDR; ROS-free), :mod:`.common`
(rclpy glue), :mod:`.plant`, :mod:`.player`, :mod:`.recorder` (the nodes),
:mod:`.launch` (start a whole run from Python), :mod:`.evaluate` (costs from
a recording; ROS-free), :mod:`.replay` (republish a recording),
:mod:`.commands` (the ``lqgame run/node/evaluate/replay`` CLI commands).

Nothing here is imported by :mod:`lqgame_ros.core`; rclpy is imported only by
the node, replay and common modules.
"""

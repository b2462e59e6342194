"""
Watch a run while it plays: a Foxglove WebSocket server of a run's topics (``lqgame watch``).

:mod:`.address` reads and checks ``[HOST:]PORT`` (ROS-free, no SDK),
:mod:`.channels` holds the channels' schemas and the derived channels
(``/lqgame/live/cost``, ``/lqgame/live/events``, ROS-free), :mod:`.server`
the Foxglove SDK's server, :mod:`.watcher` the rclpy node that forwards a
run's messages, :mod:`.recording` serves a recording. docs/live.md is the
user's reference.
"""

__all__ = ['WATCH_NODE']

WATCH_NODE = 'lqgame_watch'   # the watcher's node name (a plant's wait_for_readers names it)

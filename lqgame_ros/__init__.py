"""
lqgame_ros: feedback Nash equilibria of discrete-time N-player LQ games.

``lqgame_ros.core`` is the ROS-free numerical core (numpy/scipy only).
``lqgame_ros.runtime`` runs the finite-horizon strategy as ROS 2 nodes.
"""

__version__ = '0.1.0'

"""
Benchmarks (``make bench`` / ``python -m lqgame_ros.benchmarks``): figures, never assertions.

Writes a markdown table and a JSON file (default ``bench/results.md`` and
``bench/results.json``). Each ratio is measured in the same run. Sections:

1. backward recursion per stage vs a textbook implementation kept here;
2. scaling in n, N, m_i against the floor of N pairs of n x n products;
3. a horizon sweep T = 1..2000 vs a single T = 2000 solve;
4. the infinite-horizon limit vs QuantEcon's ``nnash`` (optional dependency,
   ``requirements-bench.txt``; ``make bench`` installs it);
5. the player's step (state -> control) at T^i = 10, 100, 1000, constant and
   time-varying references: the core's compute path and the player node's
   state callback (``latency``);
6. lockstep throughput over ROS 2 (2 and 4 players, with and without a
   recording) against the raw rclpy round trip measured in the same run
   (``lockstep``);
7. the recorder: messages per second and peak RSS over 100,000 stages'
   worth of messages (``recorder``);
8. lockstep at N = 2, 4, 8, 16 players (a generated game), recorded and not,
   separate processes and composed (one container), authenticated beside
   unauthenticated: stages per second, CPU per stage of each node kind, peak
   RSS, the ratio to the raw round trip, growth with N (``players``);
9. what the protocol costs per message: CDR encode, the receiver's match and
   the full check, signed against unsigned (``protocol``);
10. start-up: ``lqgame --help`` against a bare interpreter, and a recorded
    60-stage run against N + 2 bare rclpy processes (``startup``);
11. experiment throughput: recorded 60-stage runs per minute, fresh and kept
    players, separate and composed (``experiments``);
12. the horizon-selection game, whole ``lqgame horizons`` commands: the paper
    example's 30 x 30 grid (goal 2 s) and the three-player game's 20^3 (goal
    20 s) (``horizons``);
13. the gap sweep ``lqgame sweep --horizons 1:2000`` against one 2000-stage
    ``lqgame solve``, whole commands (goal 3x) (``gapsweep``);
14. the live view: lockstep with ``--foxglove`` and a connected Foxglove client
    against the same run without (floor 0.9) (``live``).

Sections 5 (node part), 6, 7, 8, 10 and 11 start ROS 2 processes (on leased
domains, LOCALHOST discovery): see :mod:`lqgame_ros.benchmarks.ros`; the soak
(a long recorded run) is ``python -m lqgame_ros.benchmarks.soak``.
"""

from .core import bench_nnash, bench_recursion, bench_scaling, bench_sweep, textbook_fne
from .games import random_game
from .report import SECTIONS, main
from .ros import bench_latency, bench_lockstep, bench_players, bench_recorder

__all__ = ['main', 'SECTIONS', 'bench_recursion', 'bench_scaling', 'bench_sweep', 'bench_nnash',
           'bench_latency',
           'bench_lockstep', 'bench_recorder', 'bench_players', 'textbook_fne', 'random_game']

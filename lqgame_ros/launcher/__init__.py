"""
Start a whole run (recorder, players, plant: one OS process each) from Python or ``lqgame run``.

    >>> from lqgame_ros.launcher import run
    >>> res = run('config/paper_example.yaml', 60, horizons={'p1': 3, 'p2': 8}, record='runs/demo')
    # doctest: +SKIP
    >>> res.ok, res.costs, res.stages_per_second
    # doctest: +SKIP

:func:`run` blocks until the run is over; :class:`Launch` gives a handle on a
run in progress (its processes, the stage reached) for scripts and tests.
Every option is a field of :class:`RunConfig`, validated before anything starts.

Modules, one job each: :mod:`.config` (the options), :mod:`.domain` (ROS
domain environments, ``lqgame domain``; the leases in :mod:`.lease`, the
RTPS ports they probe in :mod:`.ports`), :mod:`.fastdds` (the nodes' Fast
DDS profile), :mod:`.supervisor` (the node processes of a run; one
process's command line, environment and start in :mod:`.processes`),
:mod:`.result` (what a run returns), :mod:`.warm` (the fork server that
starts node processes warm). Nothing here imports rclpy (the fork server's
process imports the node modules by name).
"""

from .config import RunConfig
from .errors import RunConfigError
from .domain import (LEASE_ENV, MAX_DOMAIN_ID, DomainLease, RosEnv, allocate_domain, child_env,
                     hold_domain,
                     inherited_domain, isolated_domain, lease_domain, ros_env, run_in_domain)
from .fastdds import FASTDDS_PROFILE, FASTDDS_PROFILE_ENV, use_fastdds_profile
from .result import RunResult
from .supervisor import Launch, RunInterrupted, run

__all__ = ['run', 'Launch', 'RunConfig', 'RunConfigError', 'RunResult', 'RunInterrupted',
           'DomainLease', 'allocate_domain',
           'lease_domain', 'inherited_domain', 'isolated_domain', 'ros_env', 'RosEnv',
           'run_in_domain',
           'hold_domain', 'child_env', 'LEASE_ENV', 'MAX_DOMAIN_ID', 'FASTDDS_PROFILE',
           'FASTDDS_PROFILE_ENV',
           'use_fastdds_profile']

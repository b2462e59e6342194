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

import importlib

# every public name and the module that defines it: imported on first use (PEP 562), so that
# `lqgame --help`, which needs the options of :mod:`.config` only, does not import the rest
_EXPORTS = {
    'RunConfig': 'config',
    'RunConfigError': 'errors',
    'LEASE_ENV': 'domain', 'MAX_DOMAIN_ID': 'domain', 'DomainLease': 'domain',
    'RosEnv': 'domain', 'allocate_domain': 'domain', 'child_env': 'domain',
    'hold_domain': 'domain', 'inherited_domain': 'domain', 'isolated_domain': 'domain',
    'lease_domain': 'domain', 'ros_env': 'domain', 'run_in_domain': 'domain',
    'FASTDDS_PROFILE': 'fastdds', 'FASTDDS_PROFILE_ENV': 'fastdds',
    'use_fastdds_profile': 'fastdds',
    'RunResult': 'result',
    'Launch': 'supervisor', 'RunInterrupted': 'supervisor', 'run': 'supervisor',
}


def __getattr__(name):
    """Import a public name's module (or a submodule) on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        try:
            return importlib.import_module(f'{__name__}.{name}')
        except ModuleNotFoundError as err:
            if err.name != f'{__name__}.{name}':
                raise
            raise AttributeError(f'module {__name__!r} has no attribute {name!r}') from None
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value
    return value


def __dir__():
    """List the public names beside those already imported."""
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = list(_EXPORTS)

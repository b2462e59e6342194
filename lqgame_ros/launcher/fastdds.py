"""
The Fast DDS profile the launcher gives the nodes of a run on this machine.

A reliable writer restarts a "NACK suppression" timer for each sample it
sends; with Fast DDS's default duration (0 s) the timer fires at once, so
every publication also wakes the participant's event thread (about 25-35 us
of CPU a stage in each of the plant and the players). A running timer is not
restarted, so with 10 ms it fires at most 100 times a second. The only other
effect: a NACK that arrives within 10 ms of the sample it asks for is ignored
(the sample is still in flight) and answered at the next heartbeat.

A reliable writer with samples not yet acknowledged sends a heartbeat every
``heartbeatPeriod`` (Fast DDS's default: 3 s), and readers acknowledge on a
heartbeat. With 100 ms a plant knows within about 0.1 s that players that
stay after a run (``exit_on_done:=false``) have every status event and state
of it (``Publisher.wait_for_all_acked``), and leaves then instead of after
its 1 s bound; a writer whose samples are all acknowledged sends none.

A participant announces itself a few times when it starts and then every
``leaseAnnouncement`` (Fast DDS's default: 3 s); one started earlier (a
player kept between runs, ``reuse_players``) is found by a new one only at
its next announcement, so with the default a kept player's next run waited
2-2.5 s for its recorder and plant to see it. With 0.5 s that wait is at
most half a second, for a few hundred bytes a second per participant. QoS
(history, depth, reliability, durability) still comes from the nodes; nothing
here changes what is delivered.

Applied only to ``rmw_fastrtps_cpp``, only to runs on this machine (not
``network=True``: on a lossy link a suppressed NACK waits for the next
periodic heartbeat, 3 s by default, and the lockstep with it), and not when
the user gives a profiles file (``FASTRTPS_DEFAULT_PROFILES_FILE``).
"""

import os

__all__ = ['FASTDDS_PROFILE_ENV', 'FASTDDS_PROFILE', 'use_fastdds_profile']

FASTDDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'  # Fast DDS 2.x (Jazzy) reads this name
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by lqgame_ros.launcher for the nodes of one run -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="lqgame_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="lqgame_writer" is_default_profile="true">
    <times>
      <nackSupressionDuration><sec>0</sec><nanosec>10000000</nanosec></nackSupressionDuration>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


def use_fastdds_profile(env, directory, network=False):
    """
    Point ``env`` (a node environment) at the launcher's Fast DDS profile.

    Written to ``directory``.

    Does nothing (returns ``None``) for a run across the network, for another
    RMW or when ``env`` names a profiles file already; else returns the
    profile's path.
    """
    if network or env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return None
    if env.get(FASTDDS_PROFILE_ENV) or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return None
    path = os.path.join(directory, 'fastdds_profile.xml')
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write(FASTDDS_PROFILE)
    env[FASTDDS_PROFILE_ENV] = path
    return path

# ROS 2 parameters for running the paper example node by node (no launcher),
# on a domain of their own (`lqgame domain --` leases a free ROS_DOMAIN_ID):
#
#   lqgame domain -- bash -c 'P=config/paper_example.params.yaml
#     lqgame node recorder --ros-args --params-file $P &
#     lqgame node player --ros-args --params-file $P -p player:=p1 &
#     lqgame node player --ros-args --params-file $P -p player:=p2 &
#     lqgame node plant --ros-args --params-file $P; wait'
#
# In separate terminals: `lqgame domain` prints a free id and holds it until
# Ctrl-C; `export ROS_DOMAIN_ID=<that id> ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`
# in each, then one node each.
#
# (`lqgame node plant|player|recorder --ros-args ...` is the same.) A player
# started with `-p player:=NAME` is named lqgame_player_NAME, so it reads its
# own block below; `-r __node:=...` names it explicitly. game_file names a game
# shipped with the package (or a path: relative to the working directory), so
# this file works from any directory, also as installed in
# share/lqgame_ros/config; the recording goes to output relative to the
# working directory. `lqgame run` starts all of this (with a free domain id).
lqgame_plant:
  ros__parameters:
    game_file: paper_example
    stages: 60
    timeout_s: 10.0
    on_timeout: abort          # abort | hold | zero
    rate_hz: 0.0               # 0: lockstep as fast as possible
    wait_for_recorder: true    # start only once lqgame_recorder is ready
    startup_timeout_s: 60.0
    result_file: ""            # a path: JSON summary at the end
    # x0: [-0.353, -1.926, -2.595]   # override the game file's initial state

lqgame_player_p1:
  ros__parameters:
    player: p1
    horizon: 3                 # T^1; "inf" for the limiting FNE gain
    game_file: paper_example

lqgame_player_p2:
  ros__parameters:
    player: p2
    horizon: 8
    game_file: ""              # none: take the game from the latched /lqgame/game

lqgame_recorder:
  ros__parameters:
    output: runs/paper_example_nodes   # must not exist yet

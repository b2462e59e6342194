# A 2 x 2 grid of the paper example's horizons, played through the ROS runtime (docs/experiments.md):
#   lqgame experiment examples/horizon_grid.yaml --output runs/horizon_grid
game: paper_example
stages: 60
horizons: {p1: [3, 8], p2: [3, 8]}
output: runs/horizon_grid
compose: true   # every run's nodes in one process: several times the runs per minute

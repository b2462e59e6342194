# The (T^1, T^2) heatmap of docs/img/paper_example_horizons.png:
#   lqgame experiment docs/img/paper_grid.yaml --jobs 2
game: ../../config/paper_example.yaml
stages: 60
horizons: {p1: [1, 2, 3, 5, 8, 13, 20], p2: [1, 2, 3, 5, 8, 13, 20]}
output: ../../runs/paper_grid

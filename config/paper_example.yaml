# The two-player game of Section 4 of Huang, Yang, Mu, Mei (finite_horizon_fne.tex).
# Limiting FNE (paper): K1* = [-0.527, 0.217, 0.075], L1* = 1.235,
#                       K2* = [-0.160, -0.210, 0.306], L2* = -0.401,
#                       J1 = 38.784, J2 = 17.050.
name: paper_example
A: [[0.3, 0.0, -0.2], [0.2, 0.4, 0.1], [-0.2, 0.3, 0.5]]
C: [[0.3, -0.2, 0.5], [0.4, 0.1, -0.7]]
x0: [-0.353, -1.926, -2.595]
players:
  - name: p1
    B: [[0.2], [0.9], [-0.3]]
    D: [[0.6], [0.2]]
    Q: [[4, 0], [0, 4]]
    R: {p1: [[0.7]], p2: [[0.1]]}
    discount: 0.9
    reference: [1, 1]
    horizon: 20
  - name: p2
    B: [[0.5], [0.4], [0.6]]
    D: [[-0.1], [0.3]]
    Q: [[2, 0], [0, 2]]
    R: {p1: [[0.2]], p2: [[0.5]]}
    discount: 0.6
    reference: [-1, -1]
    horizon: 20

# The paper's Section 4 game with zero references: the setting of Theorem 1.
name: paper_example_zero_reference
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
    reference: [0, 0]
    horizon: 20
  - name: p2
    B: [[0.5], [0.4], [0.6]]
    D: [[-0.1], [0.3]]
    Q: [[2, 0], [0, 2]]
    R: {p1: [[0.2]], p2: [[0.5]]}
    discount: 0.6
    reference: [0, 0]
    horizon: 20

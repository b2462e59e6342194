# p2's private model of the paper example (config/paper_example.yaml): the same game
# with every entry of A 10% too large. `lqgame gap config/paper_example.yaml
# --belief p2=config/paper_example_p2_belief.yaml` prices the error (docs/analysis.md).
name: paper_example_p2_belief
A: [[0.33, 0.0, -0.22], [0.22, 0.44, 0.11], [-0.22, 0.33, 0.55]]   # 1.1 x the game's A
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

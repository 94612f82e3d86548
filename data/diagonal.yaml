# Unseen-geometry check: a corridor at 45 degrees through a diagonal wall, five UAVs.
name: diagonal
model: {kind: double_integrator, dim: 2, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5]
  velocity_box: [2.0, 2.0]
  arena: {lower: [-30, -30], upper: [30, 30]}
disturbance: {Bd: input, box: [0.05, 0.05]}
terminal: {kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}
corridors:
  - name: D1
    entrance: [0, 0, 0, 0]
    exit: [5, 5, 0, 0]
    region: [[-0.3536, -1.7678], [6.7678, 5.3536], [5.3536, 6.7678], [-1.7678, -0.3536]]
    max_sets: 60
obstacles:
  - [[-0.7071, 0.7071], [4.2929, 5.7071], [-4.8995, 14.8995], [-9.8995, 9.8995]]
  - [[9.8995, -9.8995], [14.8995, -4.8995], [5.7071, 4.2929], [0.7071, -0.7071]]
team:
  levels: [[1], [2, 3], [4, 5]]
  start: {1: [-12, -12], 2: [-14, -12], 3: [-12, -14], 4: [-16, -12], 5: [-12, -16]}
  goal: [15, 15, 0, 0]
  spacing: 2.0
coordination: {alpha_min: 0.5, alpha_max: 30.0}
perception: {radius: 6.5}
simulation: {steps: 800, seed: 0}

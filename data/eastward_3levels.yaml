# Unseen-geometry check: an east-west corridor, six UAVs on three levels (1, 2, 3).
name: eastward
model: {kind: double_integrator, dim: 2, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5]
  velocity_box: [2.0, 2.0]
  arena: {lower: [-40, -20], upper: [40, 20]}
disturbance: {Bd: input, box: [0.05, 0.05]}
terminal: {kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}
corridors:
  - name: E1
    entrance: [-10, 2, 0, 0]
    exit: [8, 2, 0, 0]
    region: [[-11.5, 1], [9.5, 1], [9.5, 3], [-11.5, 3]]
    max_sets: 60
obstacles:
  - [[-10, -20], [8, -20], [8, 1], [-10, 1]]
  - [[-10, 3], [8, 3], [8, 20], [-10, 20]]
team:
  levels: [[1], [2, 3], [4, 5, 6]]
  start: {1: [-30, 0], 2: [-32, 2], 3: [-32, -2], 4: [-34, 4], 5: [-34, 0], 6: [-34, -4]}
  goal: [30, -10, 0, 0]
  spacing: 2.0
coordination: {alpha_min: 0.5, alpha_max: 30.0}
perception: {radius: 6.5}
simulation: {steps: 800, seed: 0}

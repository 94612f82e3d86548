# A small 3-D mission: three UAVs climb through one 2 m x 2 m window in a 2 m thick wall that fills
# the arena's height (the wall is four convex boxes around the window). Quick to build and fly.
name: window-3d
model: {kind: double_integrator, dim: 3, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5, 0.5]
  velocity_box: [2.0, 2.0, 2.0]
  arena: {lower: [-12, -16, 0], upper: [12, 18, 12]}
disturbance: {Bd: input, box: [0.05, 0.05, 0.05]}
terminal: {kind: max_rpi, Q: [1, 1, 1, 1, 1, 1], R: [10, 10, 10]}
corridors:
  - name: W
    entrance: [0, 0, 5, 0, 0, 0]
    exit: [0, 2, 5, 0, 0, 0]
    region: [[-1, -1.5, 4], [1, -1.5, 4], [1, 3.5, 4], [-1, 3.5, 4],
             [-1, -1.5, 6], [1, -1.5, 6], [1, 3.5, 6], [-1, 3.5, 6]]
    max_sets: 20
obstacles:
  - [[-12, 0, 0], [-1, 0, 0], [-1, 2, 0], [-12, 2, 0], [-12, 0, 12], [-1, 0, 12], [-1, 2, 12], [-12, 2, 12]]
  - [[1, 0, 0], [12, 0, 0], [12, 2, 0], [1, 2, 0], [1, 0, 12], [12, 0, 12], [12, 2, 12], [1, 2, 12]]
  - [[-1, 0, 0], [1, 0, 0], [1, 2, 0], [-1, 2, 0], [-1, 0, 4], [1, 0, 4], [1, 2, 4], [-1, 2, 4]]
  - [[-1, 0, 6], [1, 0, 6], [1, 2, 6], [-1, 2, 6], [-1, 0, 12], [1, 0, 12], [1, 2, 12], [-1, 2, 12]]
team:
  levels: [[1], [2, 3]]
  start: {1: [0, -12, 3], 2: [-2, -14, 3], 3: [2, -14, 3]}
  goal: [0, 12, 7, 0, 0, 0]
  spacing: 2.0
coordination: {alpha_min: 0.5, alpha_max: 30.0}
perception: {radius: 6.5}
simulation: {steps: 600, seed: 0}

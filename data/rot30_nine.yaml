# Held-out check: a 30-degree corridor, nine UAVs on four levels, delay-sized spacing.
name: rot30-nine
model: {kind: double_integrator, dim: 2, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5]
  velocity_box: [2.0, 2.0]
  arena: {lower: [-40, -40], upper: [40, 40]}
disturbance: {Bd: input, box: [0.05, 0.05]}
terminal: {kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}
corridors:
  - name: R30
    entrance: [0.0000, 0.0000, 0, 0]
    exit: [6.0622, 3.5000, 0, 0]
    region: [[-0.7995, -1.6152], [7.8607, 3.3848], [6.8617, 5.1152], [-1.7985, 0.1152]]   # 1.998 m wide: inside the walls
    max_sets: 40
obstacles:
  - [[-0.5000, 0.8660], [5.5622, 4.3660], [0.0622, 13.8923], [-6.0000, 10.3923]]
  - [[6.0000, -10.3923], [12.0622, -6.8923], [6.5622, 2.6340], [0.5000, -0.8660]]
team:
  levels: [[1], [2, 3], [4, 5, 6], [7, 8, 9]]
  start: {1: [-12.124, -7.000], 2: [-15.676, -6.048], 3: [-13.076, -10.552], 4: [-19.228, -5.097], 5: [-16.628, -9.600], 6: [-14.028, -14.103], 7: [-22.779, -4.145], 8: [-18.879, -10.900], 9: [-14.979, -17.655]}
  goal: [18.187, 10.500, 0, 0]
  spacing: 2.6
coordination: {alpha_min: 0.5, alpha_max: 30.0}
communication: {max_delay: 2}
perception: {radius: 6.5}
simulation: {steps: 900, seed: 0}

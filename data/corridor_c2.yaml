# Corridor-only file (no team): corridor C2 of the reference scenario.
name: corridor-c2
model: {kind: double_integrator, dim: 2, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5]                 # |u_j| <= 0.5 m/s^2
  velocity_box: [2.0, 2.0]              # |v_j| <= 2 m/s
  arena: {lower: [-25, -45], upper: [30, 50]}
disturbance: {Bd: input, box: [0.05, 0.05]}   # acceleration gusts, |d_j| <= 0.05 m/s^2
terminal: {kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}
corridors:
  - name: C2
    entrance: [4.5, 6.75, 0, 0]
    exit: [4.5, 28, 0, 0]
    R_in: 1.0
    R_fin: 1.0
    region: [[3.5, 5.25], [5.5, 5.25], [5.5, 29.5], [3.5, 29.5]]
    max_sets: 60

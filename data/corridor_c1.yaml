# Corridor-only file (no team): corridor C1 of the reference scenario.
name: corridor-c1
model: {kind: double_integrator, dim: 2, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5]                 # |u_j| <= 0.5 m/s^2
  velocity_box: [2.0, 2.0]              # |v_j| <= 2 m/s
  arena: {lower: [-25, -45], upper: [30, 50]}
disturbance: {Bd: input, box: [0.05, 0.05]}   # acceleration gusts, |d_j| <= 0.05 m/s^2
terminal: {kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}
corridors:
  - name: C1
    entrance: [-4.3, -21.5, 0, 0]
    exit: [-4.3, 0, 0, 0]
    R_in: 1.0
    R_fin: 1.0
    region: [[-5.3, -23], [-3.3, -23], [-3.3, 1.5], [-5.3, 1.5]]
    max_sets: 60

# Stress case: a corridor at 45 degrees to the input box (facet counts grow fast). Corridor-only file.
name: corridor-rot45
model: {kind: double_integrator, dim: 2, Ts: 0.5}
constraints:
  input_box: [0.5, 0.5]
  velocity_box: [2.0, 2.0]
  arena: {lower: [-25, -45], upper: [30, 50]}
disturbance: {Bd: input, box: [0.05, 0.05]}
terminal: {kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}
corridors:
  - name: R45
    entrance: [0, 0, 0, 0]
    exit: [5, 5, 0, 0]
    region: [[-0.3536, -1.7678], [6.7678, 5.3536], [5.3536, 6.7678], [-1.7678, -0.3536]]
    max_sets: 60

# Mixed team: the reference mission (paper_fig3.yaml) with two UAV types. UAVs 4 and 5 are
# "heavy": a smaller input box and a larger disturbance (issue 10, deliverable 3). Every family
# is built per (corridor, type); each UAV flies its own type's model, tube, gain and families.
name: mixed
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
  - name: C2
    entrance: [4.5, 6.75, 0, 0]
    exit: [4.5, 28, 0, 0]
    R_in: 1.0
    R_fin: 1.0
    region: [[3.5, 5.25], [5.5, 5.25], [5.5, 29.5], [3.5, 29.5]]
    max_sets: 60
obstacles:
  - [[-25, -21.5], [-5.3, -21.5], [-5.3, 0], [-25, 0]]
  - [[-3.3, -21.5], [30, -21.5], [30, 0], [-3.3, 0]]
  - [[-25, 6.75], [3.5, 6.75], [3.5, 28], [-25, 28]]
  - [[5.5, 6.75], [17, 6.75], [17, 28], [5.5, 28]]
  - [[17, 6.75], [30, 6.75], [30, 10], [17, 10]]
team:
  levels: [[1], [2, 3], [4, 5]]
  start: {1: [-4.3, -38], 2: [-6.3, -40], 3: [-2.3, -40], 4: [-8.3, -42], 5: [-0.3, -42]}
  goal: [25, 15, 0, 0]
  spacing: 2.0
  types: {4: heavy, 5: heavy}             # UAVs 1-3 fly the top-level model
coordination: {alpha_min: 0.5, alpha_max: 30.0}
perception: {radius: 6.5}
simulation: {steps: 800, seed: 0}
types:
  heavy:
    constraints: {input_box: [0.4, 0.4]}      # |u_j| <= 0.4 m/s^2 (a heavier airframe)
    disturbance: {box: [0.07, 0.07]}           # stronger gusts: |d_j| <= 0.07 m/s^2
    grid: {position_box: [0.8, 0.8]}           # a wider tube Xi_0 (setsynth extension)

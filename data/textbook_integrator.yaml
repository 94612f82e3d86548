# Textbook case with sets known by hand (used by tests/test_synthesis.py; not a mission scenario).
# Two decoupled single integrators, x+ = x + u + w, |u_i| <= 1, |w_i| <= 0.1, |x_i| <= 10, Q = R = I.
# LQR: P = (1 + sqrt 5)/2, F = -P/(1 + P) I = -0.6180 I, A + B F = 0.3820 I.
# Maximal RPI set: |x_i| <= 1/|F| = 1.6180 (the input bound binds; the disturbance tightening of
#   later rows leaves them redundant), determined at k* = 0.
# One-step family: T_j = {|x_i| <= min(10, 1.6180 + j (1 - 0.1))}, so T_10 = X and T_11 = T_10 (saturated).
# Inscribed ellipsoid of a centred square of half-width r: the disk of radius r, shape r^2 I.
A: [[1, 0], [0, 1]]
B: [[1, 0], [0, 1]]
input_box: [1.0, 1.0]
disturbance_box: [0.1, 0.1]
state_box: [10.0, 10.0]
Q: [1, 1]
R: [1, 1]
expected:
  F: -0.6180339887498949
  T0_radius: 1.618033988749895
  step: 0.9
  saturation_index: 10

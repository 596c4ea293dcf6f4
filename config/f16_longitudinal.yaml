# Longitudinal F-16 (Stevens & Lewis), linearised at 502 ft/s, sea level, x_cg = 0.30.
# The reference case of D. T. Horak's paper (docs/method.md, the F-16 reference case).
name: f16_longitudinal
description: Longitudinal F-16, 502 ft/s, sea level, x_cg = 0.30 (Stevens & Lewis)
dt: 0.2                      # sampling period, s
time_domain: continuous      # discretised by zero-order hold
states: [Vt, alpha, theta, q, h]   # ft/s, rad, rad, rad/s, ft
inputs: [elevator]                 # deg
outputs: [theta, q, alpha]         # rad, rad/s, rad
A:
- [-0.0202456, 7.87686, -32.17, -0.654002, 5.6726e-05]
- [-0.00025372, -1.015759, 0.0, 0.904827, 1.8606e-06]
- [0.0, 0.0, 0.0, 1.0, 0.0]
- [0.0, -2.487751, 0.0, -1.386168, 0.0]
- [0.0, -502.0, 502.0, 0.0, 0.0]
B:
- [0.170228]
- [-0.00215075]
- [0.0]
- [-0.182432]
- [0.0]
C:
- [0, 0, 1, 0, 0]
- [0, 0, 0, 1, 0]
- [0, 1, 0, 0, 0]
# D omitted: zero
# the seven aerodynamic entries; weight defaults to 1/|nominal|, variation to slow
uncertain:
- {name: X_V, matrix: A, row: Vt, col: Vt}
- {name: Z_V, matrix: A, row: alpha, col: Vt}
- {name: Z_alpha, matrix: A, row: alpha, col: alpha}
- {name: Z_q, matrix: A, row: alpha, col: q}
- {name: M_alpha, matrix: A, row: q, col: alpha}
- {name: M_q, matrix: A, row: q, col: q}
- {name: M_de, matrix: B, row: q, col: elevator}
# noise allowance per output (e.g. 3 sigma of the sensor noise); the paper's case is noise-free
noise: {theta: 0.0, q: 0.0, alpha: 0.0}
correction: {enabled: true, g: 0.01}

# Longitudinal F-16 (Stevens & Lewis), linearised at 502 ft/s, sea level, x_cg = 0.30, for the
# flights of `modelerr simulate f16 --noise`: the nominal model runs as a one-step predictor
# corrected by the measured outputs through the steady-state Kalman gain (see README,
# "Observer-based intervals"). Without the `observer` key it is the paper's open-loop method.
name: f16_longitudinal_observer
description: Longitudinal F-16, 502 ft/s, sea level, x_cg = 0.30 (Stevens & Lewis), observer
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
uncertain:
- {name: X_V, matrix: A, row: Vt, col: Vt}
- {name: Z_V, matrix: A, row: alpha, col: Vt}
- {name: Z_alpha, matrix: A, row: alpha, col: alpha}
- {name: Z_q, matrix: A, row: alpha, col: q}
- {name: M_alpha, matrix: A, row: q, col: alpha}
- {name: M_q, matrix: A, row: q, col: q}
- {name: M_de, matrix: B, row: q, col: elevator}
# noise allowance: 3 sigma of the simulator's sensor noise (theta 2e-4, q 3e-4, alpha 5e-4)
noise: {theta: 6.0e-4, q: 9.0e-4, alpha: 1.5e-3}
correction: {enabled: true, g: 0.01}
observer:
  kind: kalman                                    # steady-state Kalman predictor gain
  sensor_noise: {theta: 2.0e-4, q: 3.0e-4, alpha: 5.0e-4}   # sigma per output
  process_noise: 1.0e-4      # scale (modelerr estimate --tune-observer picks it) ...
  process_scale: 1.0e-6      # ... times this per state: variance per state per sample

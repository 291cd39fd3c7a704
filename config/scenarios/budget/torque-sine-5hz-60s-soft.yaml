# The tank's budget over a long task: 60 s of contact-torque tracking at 5 Hz
# (tau_d_f = 0.3 + 0.1 sin(2 pi 5 t) N m) against a softer, lossier contact (k_c 10, d_c 20: the link moves 5x more in contact).
# Long runs live in budget/: the test suite runs a short part of them (tests/test_tank_budget.py).
name: torque-sine-5hz-60s-soft
config: ../../sil.yaml
overrides:
  controller:
    impedance: {stiffness: 0.25, damping_ratio: 0.7}
duration: 60.0
seed: 1
trajectory:
  start: 0.0
  segments:
    - {hold: 0.5}
    - {move_to: -0.8, duration: 1.0}
torque: {offset: 0.3, amplitude: 0.1, frequency: 5.0}
environment:
  - {at: 0.0, contact_angle_deg: -0.57, stiffness: 10.0, damping: 20.0}
metrics: {kind: tracking, settle: 1.0}

# Sinusoidal contact-torque tracking at 7 Hz (paper Fig. 7 / Fig. 9): the link is pushed onto
# the contact until it is recognised, then the PID tracks tau_d_f = 0.3 + 0.1 sin(2 pi 7 t) N m.
name: torque-sine-7hz
config: ../sil.yaml
overrides:
  controller:
    impedance: {stiffness: 0.25, damping_ratio: 0.7}
duration: 6.5
seed: 1
trajectory:
  start: 0.0
  segments:
    - {hold: 0.5}
    - {move_to: -0.8, duration: 1.0}   # the end point lies inside the object
torque: {offset: 0.3, amplitude: 0.1, frequency: 7.0}
environment:
  - {at: 0.0, contact_angle_deg: -0.57}
metrics: {kind: tracking, settle: 1.0}

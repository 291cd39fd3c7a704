# Step tracking of the contact torque at a few offsets (paper Fig. 7, lower row): the link is
# pushed onto the contact until it is recognised, then tau_d_f steps by 0.1 N m every second.
name: torque-step
config: ../sil.yaml
overrides:
  controller:
    impedance: {stiffness: 0.25, damping_ratio: 0.7}
duration: 9.0
seed: 1
trajectory:
  start: 0.0
  segments:
    - {hold: 0.5}
    - {move_to: -0.8, duration: 1.0}
torque:
  offset: 0.2
  steps:
    - {at: 3.0, value: 0.3}
    - {at: 4.0, value: 0.2}
    - {at: 5.0, value: 0.3}
    - {at: 6.0, value: 0.4}
    - {at: 7.0, value: 0.3}
    - {at: 8.0, value: 0.4}
environment:
  - {at: 0.0, contact_angle_deg: -0.57}
metrics: {kind: step}

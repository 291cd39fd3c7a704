# Fig. 11 protocol in simulation: track, push into the contact until it is recognised,
# regulate the contact torque, lose the contact while torque control is active, hold, realign.
name: contact-loss
description: unified torque/impedance control with a sudden contact loss (paper Fig. 11a)
config: ../sil.yaml
# paper section IV-A simulation parameters: k_imp 0.25 N m/rad, d_imp 0.7 (read as a damping
# ratio, docs/design.md, "Traps in the paper", 3), PID 0.56 / 0.03 s / 180 1/s, K_O 40 1/s,
# band 0.01 rad, d_max 0.05 rad, eps 1 deg, lambda 2000, threshold 0.15 N m for 0.2 s: all are
# the config defaults.
overrides:
  controller:
    impedance: {stiffness: 0.25, damping_ratio: 0.7}
duration: 10.0
seed: 1
trajectory:
  start: 0.0
  segments:
    - {hold: 0.5}
    - {move_to: 0.4, duration: 1.0}     # (a)
    - {hold: 0.5}
    - {move_to: 0.0, duration: 1.0}     # (b)
    - {move_to: -0.8, duration: 1.0}    # (c): the end point lies inside the object
    - {hold: 4.0}
    - {move_to: 0.0, duration: 1.0}
    - {hold: 1.0}
torque:                                 # tau_d_f = 0.1 sin(2 pi 2 t) + 0.3 N m
  offset: 0.3
  amplitude: 0.1
  frequency: 2.0
environment:
  - {at: 0.0, contact_angle_deg: -0.57}     # contact active for q < -0.57 deg, k_c 50, d_c 50
  - {at: 6.0, remove_contact: true}         # while torque control is active
metrics: {kind: contact_loss}

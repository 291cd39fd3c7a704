# The joint against the simulated plant (software in the loop).
extends: joint.yaml
name: sil
driver: sil

sil:
  step: 1.0e-5              # paper: Runge-Kutta at 1e-5 s
  seed: 1
  initial:
    q: 0.0
    dq: 0.0
    pretension: 15.0        # N in each tendon, split to hold the link against gravity
    bore_pressure: 2.0e+5
  sensors:
    pressure_noise: 1000.0  # assumed: 0.1 % of a 10 bar full scale
    pressure_min: 0.0
    pressure_max: 1.0e+6
    pressure_bits: 16
    encoder_resolution: 1.0e-6   # assumed: 1 um linear encoders
    encoder_noise: 0.0
  contact:
    enabled: false
    angle_deg: -0.57        # paper: contact active for q < -0.57 deg
    stiffness: 50.0         # paper
    damping: 50.0           # paper

# Lateness policy for SIL on the development VMs: their host stalls the guest for 5-100 ms
# now and then (docs/design.md, "Timing on our machines"), which is no hazard for a simulated
# plant (it advances by the time that really passed). Late cycles are still counted and logged. A rig config keeps the
# defaults (late_max 5 ms, late_cycles 25).
watchdog:
  late_max: 0.1
  late_cycles: 250

# Watchdog demonstration: a pressure spike latches a fault while the link tracks a move,
# a reset while a sensor is still dropped is refused, a reset after it recovered clears the
# fault, and the supervisor realigns q_d with the trajectory from where the link is.
name: fault-reset
config: ../sil.yaml
duration: 4.0
overrides:
  watchdog: {on_fault: hold}   # stay in FAULT until a reset (the default stops the run)
seed: 1
trajectory:
  start: 0.0
  segments:
    - {hold: 0.5}
    - {move_to: 0.3, duration: 1.0}
    - {hold: 0.5}
    - {move_to: 0.0, duration: 1.0}
faults:
  - {at: 0.8, kind: spike, channel: p12, value: 9.0e+5, duration: 0}   # one bad sample: FAULT, safe valves
  - {at: 1.2, kind: drop, channel: x1, duration: 0.5}                  # a dead encoder for 0.5 s
expect:
  faults: [pressure_range]     # the spike's; the drop comes while that fault is latched
commands:
  - {at: 1.4, command: reset, expect: refused}     # the encoder is still dead
  - {at: 2.0, command: reset}     # accepted: clears after watchdog.clear_cycles clean cycles

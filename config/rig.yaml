# The paper's rig on NI-DAQmx hardware (driver: daqmx; pip install 'pneuctl[daqmx]').
#
#   pneuctl doctor --config config/rig.yaml     # before a bench day: machine, NI runtime, channels
#   pneuctl check-config config/rig.yaml
#   pneuctl run --config config/rig.yaml --record runs/bench-1
#
# >>> PLACEHOLDERS: every channel name below (Dev1/ai0 ... Dev1/ctr1, Dev1/ao0, Dev1/ao1) is a
# >>> placeholder for an X-series-like device named Dev1. Set them to your device's names as
# >>> NI MAX (or nilsdev) shows them, e.g. cDAQ1Mod1/ai0 or PXI1Slot2/ctr0, before a run.
#
# Without hardware, the same driver runs on a simulated device: config/rig-sim.yaml.
extends: joint.yaml
name: rig (NI-DAQ; channel names are placeholders)
driver: daqmx

daqmx:
  sample_clock: ""                  # the ai task's own sample clock; the others share it
  read_timeout: 0.01                # s past one period before a read without a sample is an error
  pressure:
    channels:
      p11: Dev1/ai0                 # PLACEHOLDER  cylinder 1, bore side
      p12: Dev1/ai1                 # PLACEHOLDER  cylinder 1, rod side
      p21: Dev1/ai2                 # PLACEHOLDER  cylinder 2, bore side
      p22: Dev1/ai3                 # PLACEHOLDER  cylinder 2, rod side
    terminal: differential
    range: [0.0, 10.0]              # V input range
    sensor:                         # 0-10 bar absolute transducer with a 0-10 V output
      voltage: [0.0, 10.0]
      pressure: [0.0, 1.0e+6]       # Pa at 0 V and at 10 V
      reference: absolute           # gauge sensors: reference: gauge (plant.gas.p_atm is added)
  encoders:                         # quadrature linear encoders on the pistons, x4 decoding
    x1:
      counter: Dev1/ctr0            # PLACEHOLDER
      decoding: x4
      # m per encoder period: 1 um per tick with x4 (assumed, docs/design.md, "Parameters")
      distance_per_pulse: 4.0e-6
      position_at_start: 0.0        # the pistons are at mid stroke (q = 0) when the run starts
      invert: false
    x2:
      counter: Dev1/ctr1            # PLACEHOLDER
      decoding: x4
      distance_per_pulse: 4.0e-6
      position_at_start: 0.0
      invert: false
  valves:
    channels:
      u1: Dev1/ao0                  # PLACEHOLDER  valve of cylinder 1 (MPYE: 0-10 V, 5 V closed)
      u2: Dev1/ao1                  # PLACEHOLDER  valve of cylinder 2
    range: [0.0, 10.0]              # output limits, V: commands are clamped into them
  watchdog:
    use: required                   # a rig without a hardware safe state does not start
    timeout: 0.05                   # s without a write: the device sets the valves to 5 V itself

# The rig's watchdog defaults (the schema's): a cycle later than 5 ms is a fault, and so are 25
# late cycles in a row or 3 transient driver errors (late reads) in a row.
watchdog:
  late_max: 5.0e-3
  late_cycles: 25
  transient_cycles: 3
  on_fault: stop

loop:
  realtime:
    priority: 80
    lock_memory: true
    cpu_dma_latency: 0              # us: no CPU halts while the loop runs (/dev/cpu_dma_latency, README, bench)
    require: []                     # a bench machine adds [sched_fifo, lock_memory] (README, bench)

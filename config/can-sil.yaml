# Bench rehearsal without hardware: the CAN driver in one process, the device emulator (the
# sensor and valve nodes with the SIL plant of sil.yaml) in another, the frames between them
# over a Unix socket (no network at all):
#   terminal 1:  pneuctl emulate-can --config config/can-sil.yaml
#   terminal 2:  pneuctl run --config config/can-sil.yaml --duration 10
# On a Linux box with a vcan interface (sudo ip link add dev vcan0 type vcan && sudo ip link set
# vcan0 mtu 72 up) the same two commands run over SocketCAN with
#   --interface socketcan --channel vcan0   (emulate-can), and can.interface/channel in a copy.
extends: sil.yaml
name: can-sil
driver: can

can:
  interface: pneuctl-unix
  channel: /tmp/pneuctl-can.sock
  fd: true
  bitrate: 1000000
  data_bitrate: 5000000
  dbc: can/pneuctl.dbc
  rx_timeout: 1.0e-4
  # The development VMs stall a process for 5-100 ms now and then (docs/design.md, "Timing on
  # our machines"); here that is the loop or the emulator, so the node's timeouts are set above
  # that: on a rig keep them short (a valve node times out in ~10-20 ms, a dead node is seen in 2-5 heartbeats).
  heartbeat_timeout: 0.2
  valve_node:
    command_timeout: 0.15

# As sil.yaml, for the same reason: a stall of either process misses sensor frames for its
# length (250 cycles = 100 ms), which is no hazard for a simulated plant; they are still counted.
# A rig keeps the defaults (3 in a row, 25 within 1 s).
watchdog:
  late_max: 0.1
  late_cycles: 250
  transient_cycles: 250
  transient_max: 2500

# The CAN driver against its device emulator in this process (lockstep scenarios, tests):
# every frame goes through python-can's virtual interface, packed and judged by the can
# driver; the emulator runs the SIL plant of sil.yaml behind the frames (hal/can/emulated.py).
#   pneuctl sim config/scenarios/contact-loss-can.yaml --out runs/cl-can
extends: sil.yaml
name: can-emulated
driver: can-emulated

can:
  fd: true                  # the 24-byte sensor frame needs CAN FD
  bitrate: 1000000          # arbitration 1 Mbit/s
  data_bitrate: 5000000     # data phase 5 Mbit/s: 36 % bus load at 2.5 kHz
  dbc: can/pneuctl.dbc
  valve_node:
    command_timeout: 0.02

# The contact-loss scenario (contact-loss.yaml) through the CAN driver and its device emulator,
# in lockstep: the same plant, trajectory, torque and events; the sensor data now comes in CAN
# frames one cycle old (tests/test_can_lockstep.py states the differences to the sil driver).
extends: contact-loss.yaml
name: contact-loss-can
description: contact-loss (paper Fig. 11a) through the CAN driver and the device emulator
config: ../can-emulated.yaml

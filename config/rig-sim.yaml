# The rig config on a SIMULATED NI device (driver: daqmx-sim, hal/daqmx/simulated.py): the
# daqmx driver and nidaqmx's own Task, timing, stream and watchdog code run; only nidaqmx's
# interpreter layer (its calls into the C library) is simulated, backed by the SIL plant.
#
#   pneuctl run --config config/rig-sim.yaml --duration 5     # a bench dry run without hardware
#
# The plant comes from sil.yaml (its sil: section), the channels and scaling from rig.yaml.
extends: [rig.yaml, sil.yaml]
name: rig on a simulated NI device
driver: daqmx-sim

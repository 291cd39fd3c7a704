"""`pneuctl doctor`'s checks for the daqmx drivers (`DaqmxDriver.doctor`): is NI-DAQmx there,
and does this machine have the devices and channels the config names?"""

from __future__ import annotations

from typing import Any

from hal.contract import DoctorCheck, DoctorStatus
from hal.daqmx.driver import DaqmxSetupError, daq_text, hardware_findings, import_nidaqmx

PASS: DoctorStatus = "PASS"
WARN: DoctorStatus = "WARN"
FAIL: DoctorStatus = "FAIL"


def checks(cfg: Any, simulated: bool = False) -> list[DoctorCheck]:
    """The NI-DAQmx package and runtime, and every device and channel `cfg.daqmx` names (the
    checks the driver makes at configure, all of them instead of the first failure); on the
    simulated device (`simulated`: driver daqmx-sim) the same questions asked of it."""
    try:
        nx = import_nidaqmx()
    except DaqmxSetupError as e:
        # the fix goes in the check's own field; the error's text says it again for other callers
        what = str(e).removeprefix("daqmx: ").split("; install it with")[0]
        return [DoctorCheck(FAIL, "nidaqmx", what, "pip install 'pneuctl[daqmx]'")]
    out = [DoctorCheck(PASS, "nidaqmx", f"package {getattr(nx, '__version__', '')} installed".replace("  ", " "))]
    scope: Any = None
    if simulated:
        from hal.daqmx.simulated import SimulatedDaqmxDriver

        scope = SimulatedDaqmxDriver.from_config(cfg).device.installed()
        out.append(DoctorCheck(PASS, "daqmx", "driver daqmx-sim: the checks below ask the SIMULATED device "
                               "(hal/daqmx/simulated.py)"))
    try:
        if scope is not None:
            scope.__enter__()
        try:
            system = nx.system.System.local()
            v = system.driver_version
        except nx.errors.DaqNotFoundError as e:
            out.append(DoctorCheck(FAIL, "daqmx", f"no NI-DAQmx runtime on this machine ({type(e).__name__})",
                                   "install NI-DAQmx for Linux (NI's repository packages ni-daqmx), reboot, list the "
                                   "devices with nilsdev"))
            return out
        except nx.errors.DaqError as e:
            out.append(DoctorCheck(FAIL, "daqmx", f"the NI-DAQmx runtime does not answer ({daq_text(e)})",
                                   "check the installation with nilsdev / NI MAX"))
            return out
        names = list(system.devices.device_names)
        out.append(DoctorCheck(PASS, "daqmx", f"NI-DAQmx {v.major_version}.{v.minor_version}.{v.update_version}, "
                               f"devices: {', '.join(names) or 'none'}"))
        for f in hardware_findings(nx, system, cfg.daqmx, cfg.loop.period):
            status: DoctorStatus = {"pass": PASS, "warn": WARN, "fail": FAIL}[f.status]
            where = f.path if f.path.startswith("loop") else f"daqmx.{f.path}"
            out.append(DoctorCheck(status, "daqmx", f"{where}: {f.text}",
                                   "" if status == PASS else "fix the name in the config or the device in NI MAX"))
        if cfg.daqmx.watchdog.use != "off":
            out.append(DoctorCheck(PASS, "daqmx", f"watchdog {cfg.daqmx.watchdog.use}: armed and checked at start (a "
                                   f"watchdog task here would reserve {cfg.daqmx.watchdog_device})"))
    finally:
        if scope is not None:
            scope.__exit__(None, None, None)
    return out

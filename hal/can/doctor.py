"""`pneuctl doctor`'s checks for the can driver (`CanDriver.doctor`): what python-can itself can
tell about the configured interface."""

from __future__ import annotations

from typing import Any

from hal.contract import DoctorCheck, DoctorStatus

PASS: DoctorStatus = "PASS"
WARN: DoctorStatus = "WARN"
FAIL: DoctorStatus = "FAIL"


def checks(section: Any) -> list[DoctorCheck]:
    """What python-can itself can tell about the configured interface (opened and closed, never
    written to): that it opens, its protocol (classic CAN or FD) against the config, its state."""
    try:
        import can
    except ImportError as e:
        return [DoctorCheck(FAIL, "can", f"python-can is not installed ({e})", "pip install python-can")]

    def get(*names: str) -> Any:
        return next((getattr(section, n) for n in names if getattr(section, n, None) is not None), None)

    interface = get("interface", "bustype")
    channel = get("channel")
    fd = get("fd")
    bitrate = get("bitrate", "nominal_bitrate")
    data_bitrate = get("data_bitrate")
    if interface is None:
        return [DoctorCheck(WARN, "can", "the can: section names no interface: nothing to check",
                            "set can.interface (socketcan, virtual, ...)")]
    out: list[DoctorCheck] = []
    kw: dict[str, Any] = {"interface": interface, "channel": channel}
    if fd is not None:
        kw["fd"] = bool(fd)
    if bitrate is not None:
        kw["bitrate"] = bitrate
    if data_bitrate is not None:
        kw["data_bitrate"] = data_bitrate
    try:
        bus = can.Bus(**kw)
    except Exception as e:
        return [DoctorCheck(FAIL, "can", f"python-can cannot open {interface} {channel}: {type(e).__name__}: {e}",
                            "check the interface (ip -details link show; for SocketCAN: ip link set CHANNEL up type "
                            "can bitrate ... dbitrate ... fd on)")]
    try:
        proto = getattr(getattr(bus, "protocol", None), "name", "unknown")
        state = getattr(getattr(bus, "state", None), "name", "unknown")
        out.append(DoctorCheck(PASS, "can", f"{interface} {channel} opens: protocol {proto}, state {state}"))
        # python-can's virtual bus carries FD frames whatever protocol it reports
        if fd and interface != "virtual" and proto not in ("CAN_FD", "CAN_FD_NON_ISO", "unknown"):
            out.append(DoctorCheck(FAIL, "can", f"the config asks for CAN FD but {channel} is {proto}",
                                   "enable FD on the interface (SocketCAN: ... type can fd on dbitrate ...)"))
        if state not in ("ACTIVE", "unknown"):
            out.append(DoctorCheck(WARN, "can", f"bus state {state}", "check termination and the other nodes"))
        if bitrate is not None:
            out.append(DoctorCheck(WARN if interface == "socketcan" else PASS, "can",
                                   f"bitrate {bitrate}" + (f", data bitrate {data_bitrate}" if data_bitrate else "") +
                                   (": set by the OS for SocketCAN, python-can cannot read it back" if interface ==
                                    "socketcan" else ": passed to the interface"),
                                   "ip -details link show " + str(channel) if interface == "socketcan" else ""))
    finally:
        bus.shutdown()
    return out

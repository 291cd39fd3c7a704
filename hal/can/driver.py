"""The `can` driver: the valve and sensor nodes of the rig over python-can (SocketCAN, CAN FD).

Per cycle (`write` of cycle k-1, then `read` of cycle k):

    write  ValveCommand (counter c, the two voltages) -> the valve node applies it; the sensor
           node samples on it and answers with SensorData (its own counter, CmdCounter = c)
    read   drain the receive queue until this cycle's SensorData (the answer to command c)
           is in, waiting at most until the cycle's deadline + rx_timeout (lockstep: never);
           keep the newest, unwrap its counter into the sample index (a jump counts as lost
           samples), judge heartbeats and error frames, fill the sample

Timing, honestly: the sample read in cycle k was taken when command k-1 arrived, i.e. about
one cycle before the read (Ts minus the compute and transport time of cycle k-1). Against the
`sil` driver, whose sample is taken at the cycle's start, the loop therefore runs with one more
cycle of measurement delay; the valves get the command of cycle k at the same time as with sil.
Measured in SIL (tests/test_can_lockstep.py, docs/drivers.md) on the contact-loss scenario.

Every bus problem is a named error, raised once per cycle with the cycle's worst:

    DriverError (latches at once)           TransientDriverError (the watchdog's policy)
      bus-off (error frame, bus state)        sensor frame missing by the deadline + rx_timeout
      valve node silent (heartbeat timeout)   sensor frame late (answers an older command)
      valve node in TIMEOUT or FAULT          sensor frame duplicated, out of order, wrong length
      sensor node fault (Status bit 7)        error frames, error-passive
      the bus or bridge gone                  send failed (TX queue full)

Anomalies that come alongside this cycle's good frame (a duplicate, an older frame) are
counted in `diagnostics` but do not fail the cycle; bus-level events (error frames, a bus
state change) always do. A persisting condition (bus-off, a silent or faulted node) raises in
every cycle while it lasts, so a reset is refused until it is gone.

Error frames are read the SocketCAN way (linux/can/error.h: class bits in the id, controller
state in data[1]); the device emulator sends them the same way. Interfaces that report their
state through python-can's `BusABC.state` are polled each cycle as well.

The valve node's command timeout is the hardware safe state (`Capabilities`): the driver
never uses python-can's periodic send tasks, so commands stop when the loop stops, and after a
bus-off it stops transmitting altogether. A TIMEOUT or FAULT latched in the node is cleared
only by a command with Reset = 1, which the driver sends at activation (and waits for the
node's heartbeat to confirm OPERATIONAL) and after `clear_fault`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from hal.can.busload import BusLoad, bus_load
from hal.can.config import CHANNELS, CanConfig
from hal.can.frames import FrameLayout, LayoutError, Layouts, build_layouts
from hal.can.semantics import dbc_problems
from hal.can.semantics import io_ranges as semantic_io_ranges
from hal.configfile import ConfigError
from hal.contract import (
    ALL_VALID,
    CHANNEL_BIT,
    Capabilities,
    ConfigCheck,
    CycleInfo,
    DoctorCheck,
    Driver,
    DriverError,
    IoRanges,
    SafeConfirmation,
    SensorSample,
    SensorStatus,
    TransientDriverError,
    ValveCommand,
)

# linux/can/error.h: error class bits in the id of an error frame, controller status in data[1]
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
_CLASS_NAMES = ((CAN_ERR_TX_TIMEOUT, "TX timeout"), (CAN_ERR_LOSTARB, "lost arbitration"),
                (CAN_ERR_CRTL, "controller"), (CAN_ERR_PROT, "protocol violation"), (CAN_ERR_TRX, "transceiver"),
                (CAN_ERR_ACK, "no ACK"), (CAN_ERR_BUSOFF, "bus-off"), (CAN_ERR_BUSERROR, "bus error"),
                (CAN_ERR_RESTARTED, "restarted"))

STATUS_NODE_FAULT = 0x80  # SensorData.Status bit 7; bits 0-5 are the channels in CHANNELS order

# what went wrong in this cycle's drain, worst last (only the first of a kind keeps its details)
_OK, _MISSING, _OUT_OF_ORDER, _DUPLICATE, _WRONG_LENGTH, _LATE = range(6)


def error_class_text(cls: int) -> str:
    return ", ".join(n for bit, n in _CLASS_NAMES if cls & bit) or "unspecified"


def _status_table() -> list[tuple[int, int]]:
    """Status bits 0-5 -> (valid bits, SensorStatus bits), for all 64 combinations (no loop per cycle)."""
    out = []
    for bits in range(64):
        valid = ALL_VALID
        status = 0
        for i, ch in enumerate(CHANNELS):
            if bits & (1 << i):
                valid &= ~CHANNEL_BIT[ch]
                status |= SensorStatus.PRESSURE_INVALID if ch.startswith("p") else SensorStatus.ENCODER_INVALID
        out.append((valid, int(status)))
    return out


_STATUS = _status_table()


def frames_load(section: CanConfig, layouts: Layouts, period: float) -> BusLoad:
    """The bus load of the loop's frames: command + sensor each cycle, the heartbeat at its period."""
    c, s, h = layouts.command, layouts.sensor, layouts.heartbeat
    return bus_load([(c.name, c.length, c.extended), (s.name, s.length, s.extended)],
                    [(h.name, h.length, h.extended, h.cycle_time or 0.01)], period, section.fd, section.bitrate,
                    section.data_bitrate)


def check_section(section: CanConfig, period: float) -> tuple[list[tuple[str, str]], list[str], Layouts | None]:
    """(errors as (path, message), summary lines, layouts) of a `can:` section, without hardware."""
    errors: list[tuple[str, str]] = []
    try:
        layouts: Layouts | None = build_layouts(section, section.dbc_path())
    except LayoutError as e:
        return e.problems, [], None
    assert layouts is not None
    errors += dbc_problems(section, layouts)
    load = frames_load(section, layouts, period)
    if load.split:
        for name, n, k in load.split:
            errors.append(("fd", f"classic CAN carries at most 8 data bytes; {name} has {n} (its payload needs at "
                                 f"least {k} classic frames and the driver reads one sensor frame per cycle: this "
                                 f"frame layout needs CAN FD)"))
    if load.load > section.budget:
        errors.append(("budget" if section.fd else "fd",
                       f"bus load {100 * load.load:.1f} % exceeds the budget of {100 * section.budget:g} % at "
                       f"{1 / period:.0f} Hz on {load.rates()} (worst-case bit stuffing): {load.arithmetic()}"))
    hb = layouts.heartbeat.cycle_time or 0.0
    if section.heartbeat_timeout < 2 * hb:
        errors.append(("heartbeat_timeout", f"must be at least two heartbeat periods, 2 x {hb * 1e3:g} ms (the "
                                            f"DBC's {layouts.heartbeat.name} cycle time), or one late heartbeat "
                                            f"is a dead node (got {section.heartbeat_timeout * 1e3:g} ms)"))
    if section.valve_node.command_timeout < 2 * period:
        errors.append(("valve_node.command_timeout", f"must be at least two loop periods "
                                                     f"({2 * period * 1e3:g} ms), or one late cycle takes the valves "
                                                     f"safe (got {section.valve_node.command_timeout * 1e3:g} ms)"))
    summary = [f"can         {load.rates()} on {section.interface}:{section.channel}, DBC {layouts.file} "
               f"({layouts.version}); bus load {100 * load.load:.1f} % of a {100 * section.budget:g} % budget "
               f"(worst-case stuffing)",
               f"            {load.arithmetic()}",
               f"            valve node command timeout {section.valve_node.command_timeout * 1e3:g} ms (the "
               f"hardware safe state), heartbeat timeout {section.heartbeat_timeout * 1e3:g} ms, receive timeout "
               f"{section.rx_timeout * 1e3:g} ms after the deadline"]
    return errors, summary, layouts


def _mask_half(layout: FrameLayout, name: str) -> tuple[int, int]:
    bits = layout.signals[name].bits
    return (1 << bits) - 1, 1 << (bits - 1)


class CanDriver(Driver):
    name = "can"

    def __init__(self, section: CanConfig, period: float):
        super().__init__()
        self.section = section
        self.period = period
        self.layouts: Layouts | None = None
        self.bus: Any = None
        self._sample = SensorSample()
        self._bus_errors: tuple[type[Exception], ...] = (OSError,)  # python-can's CanError too, once imported
        self._reset_counters()

    # --- configuration ------------------------------------------------------------------------
    @classmethod
    def from_config(cls, config: Any) -> CanDriver:
        section = getattr(config, "can", None) or CanConfig()
        return cls(section, config.loop.period)

    @classmethod
    def check_config(cls, section: Any, period: float) -> ConfigCheck:
        errors, summary, _ = check_section(section or CanConfig(), period)
        return ConfigCheck(errors=errors, summary=summary)

    @classmethod
    def io_ranges(cls, config: Any) -> IoRanges | None:
        """What the DBC's signals carry through the config's scaling (hal/can/semantics.py);
        None while the DBC itself is refused (check_config says why)."""
        section = getattr(config, "can", None) or CanConfig()
        try:
            layouts = build_layouts(section, section.dbc_path())
        except LayoutError:
            return None
        if dbc_problems(section, layouts):
            return None
        return semantic_io_ranges(section, layouts)

    @classmethod
    def doctor(cls, config: Any) -> list[DoctorCheck] | None:
        from hal.can.doctor import checks

        return checks(getattr(config, "can", None) or CanConfig())

    @property
    def capabilities(self) -> Capabilities:
        return Capabilities(paces_loop=False, period=None, timebase="device", hardware_safe_state=True,
                            safe_state_timeout=self.section.valve_node.command_timeout, ground_truth=False)

    def _reset_counters(self) -> None:
        self._index = 0
        self._lost = 0
        self._t_dev_ns = 0
        self._last_c: int | None = None
        self._last_time: int | None = None
        self._tx_c = -1
        self._sent_c: int | None = None
        self._reset_next = False
        self._reset_c: int | None = None  # counter of the last command with Reset = 1
        self._hb_ns: int | None = None  # when the last heartbeat arrived (the read's clock)
        self._hb_c: int | None = None
        self._hb_echo: int | None = None  # the command counter the last heartbeat echoes
        self._ack_c: int | None = None  # the command counter the last sensor frame outside a cycle echoes
        self._hb_state: int | None = None
        self._hb_code = 0
        self._hb_judge = True  # False while only heartbeats sent before our last Reset arrived
        self._bus_off = False
        self._passive = False
        self._bus_state = "error-active"
        self._silent_ns = 0  # how long the valve node had been silent at the last read (0: it is not)
        self._cycle_errors = 0  # error-frame classes seen in this cycle's drain
        self._cycle_ctrl = 0
        self._err_cls = 0
        self.n = dict.fromkeys(("error_frames", "bus_off", "error_passive", "missing", "late", "duplicates",
                                "out_of_order", "wrong_length", "superseded", "other_frames", "heartbeats_lost",
                                "heartbeat_anomalies", "tx_errors", "resets_sent"), 0)

    def _open_bus(self) -> Any:
        import can

        s = self.section
        kw: dict[str, Any] = {"fd": s.fd, "bitrate": s.bitrate}
        if s.fd:
            kw["data_bitrate"] = s.data_bitrate
        kw.update(s.options)
        try:
            return can.Bus(interface=s.interface, channel=s.channel, **kw)
        except NotImplementedError as e:  # python-can: unknown interface name
            raise ConfigError(f"can.interface: python-can has no interface {s.interface!r} ({e})") from None
        except (can.CanError, OSError, ValueError) as e:
            raise DriverError(f"can: cannot open {s.interface}:{s.channel} ({e})") from None

    def _on_configure(self) -> None:
        s = self.section
        try:
            self.layouts = lay = build_layouts(s, s.dbc_path())
        except LayoutError as e:
            raise ConfigError([f"can.{path}: {msg}" for path, msg in e.problems]) from None
        errors, _, _ = check_section(s, self.period)
        if errors:
            raise ConfigError([f"can.{path}: {msg}" for path, msg in errors])
        self._compile(lay)
        self.bus = self._open_bus()
        self._bus_state_polled = type(self.bus).state is not _base_state()
        # the node is there: a heartbeat within the heartbeat timeout (not in the hot path)
        if not self._lifecycle_wait(lambda: self._hb_c is not None, s.heartbeat_timeout, "waiting for the valve "
                                    "node's heartbeat"):
            raise DriverError(f"can: no heartbeat ({lay.heartbeat.name} 0x{lay.heartbeat.frame_id:X}) from the valve "
                              f"node within {s.heartbeat_timeout * 1e3:g} ms on {s.interface}:{s.channel} (is the "
                              f"node powered, is `pneuctl emulate-can` running?)")

    def _compile(self, lay: Layouts) -> None:
        """Everything the hot path needs, precomputed: ids, lengths, tuple positions, factors."""
        import can

        s = self.section
        c, sn, hb = lay.command, lay.sensor, lay.heartbeat
        self._sid, self._slen = sn.frame_id, sn.length
        self._hid, self._hlen = hb.frame_id, hb.length
        self._sunpack = sn.codec.unpack_from
        self._hunpack = hb.codec.unpack_from
        sig = sn.signals
        self._si_c, self._si_echo = sig["Counter"].index, sig["CmdCounter"].index
        self._si_status, self._si_time = sig["Status"].index, sig["SampleTime"].index
        self._s_mask, self._s_half = _mask_half(sn, "Counter")
        self._e_mask, _ = _mask_half(sn, "CmdCounter")
        self._t_mask = (1 << sig["SampleTime"].bits) - 1
        st = sig["SampleTime"]
        self._t_ns_per_raw = st.factor * {"us": 1e3, "ms": 1e6, "ns": 1.0, "s": 1e9}.get(st.unit, 1e3)
        self._decode = _decoder(sn, s)
        h = hb.signals
        self._hi_c, self._hi_state, self._hi_code, self._hi_echo = (h["Counter"].index, h["State"].index,
                                                                    h["FaultCode"].index, h["CmdCounter"].index)
        self._h_mask, self._h_half = _mask_half(hb, "Counter")
        ch = h["State"].choices
        self._ST_OPERATIONAL, self._ST_TIMEOUT, self._ST_FAULT = ch["OPERATIONAL"], ch["TIMEOUT"], ch["FAULT"]
        self._state_names = {v: k for k, v in ch.items()}
        self._hb_timeout_ns = int(s.heartbeat_timeout * 1e9)
        self._rx_ns = int(s.rx_timeout * 1e9)
        # the command frame: one reusable Message over one preallocated buffer
        cs = c.signals
        self._c_mask, self._c_half = _mask_half(c, "Counter")
        self._tx_data = bytearray(c.length)
        self._tx = can.Message(arbitration_id=c.frame_id, is_extended_id=c.extended, is_fd=s.fd,
                               bitrate_switch=s.fd, data=self._tx_data, dlc=c.length, check=False)
        self._tx.data = self._tx_data  # python-can copies data given to the constructor: use our buffer
        self._pack = _packer(c, s)
        self._ci_c = cs["Counter"].index
        self._tx_timeout = s.tx_timeout
        self._bus_errors = (can.CanError, OSError)  # what python-can's recv raises when the bus fails

    def _service(self) -> None:
        """Hook for a device living in this process (the in-process emulator): let it run."""

    def _wait(self, done: Callable[[], bool], timeout: float) -> bool:
        """Receive and dispatch frames until done() or timeout s (lifecycle only, never per cycle)."""
        end = time.monotonic() + timeout
        while True:
            self._service()
            now = time.monotonic_ns()
            while True:
                msg = self.bus.recv(0.0)
                if msg is None:
                    break
                self._dispatch_slow(msg, now)
            if done():
                return True
            left = end - time.monotonic()
            if left <= 0:
                return False
            msg = self.bus.recv(min(left, 0.002))
            if msg is not None:
                self._dispatch_slow(msg, time.monotonic_ns())

    def _lifecycle_wait(self, done: Callable[[], bool], timeout: float, doing: str) -> bool:
        """`_wait` in a lifecycle step: a bus that fails meanwhile is a DriverError saying so (the
        bridge's own line: the node gone, or busy serving another host)."""
        try:
            return self._wait(done, timeout)
        except self._bus_errors as e:
            raise DriverError(f"can: {self.section.interface}:{self.section.channel} failed while {doing} "
                              f"({e})") from None

    def _dispatch_slow(self, msg: Any, now: int) -> None:
        """Frames outside a cycle: heartbeats and error frames count; a sensor frame (the answer to
        the reset at activation) sets the counter the first sample's index counts from."""
        if msg.is_error_frame:
            self._error_frame(msg)
        elif msg.arbitration_id == self._hid and len(msg.data) == self._hlen:
            self._heartbeat(self._hunpack(msg.data), now)
        elif msg.arbitration_id == self._sid and len(msg.data) == self._slen:
            t = self._sunpack(msg.data)
            self._last_c = t[self._si_c]
            self._ack_c = t[self._si_echo]

    # --- lifecycle ------------------------------------------------------------------------------
    def _on_activate(self) -> None:
        self._reset_counters()
        # a fresh start: the node may hold TIMEOUT from a previous run; a command with Reset
        # (the safe voltages) clears it, and the run starts only once its heartbeat says so
        self._reset_next = True
        self._send(self.safe_command)
        self._hb_state = None
        ok = self._lifecycle_wait(lambda: self._hb_state == self._ST_OPERATIONAL and self._hb_judge,
                                  max(self.section.heartbeat_timeout, 0.01), "resetting the valve node")
        if not ok:
            st = "no heartbeat" if self._hb_state is None else f"its heartbeat says {self._state_name()}"
            raise DriverError(f"can: the valve node did not confirm the reset at activation ({st} within "
                              f"{max(self.section.heartbeat_timeout, 0.01) * 1e3:g} ms)")
        while True:  # what else came during activation (the answer to the reset, if not in yet)
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            self._dispatch_slow(msg, time.monotonic_ns())
        self._hb_ns = None  # the heartbeat age counts from the first cycle, on the loop's clock

    def _on_close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            bus.shutdown()

    def confirm_safe(self, timeout: float) -> SafeConfirmation:
        """The node's answer to the last command sent: a sensor frame that echoes its counter
        (the frame was on the bus, ACKed) or a heartbeat of the valve node that does (the valve
        node took it)."""
        if self._bus_off:
            return SafeConfirmation("not sent", "the CAN controller is bus-off and transmits nothing")
        target = self._sent_c
        if self.bus is None or target is None:
            return SafeConfirmation("not sent", "no command went out on this bus")
        mask, half = self._c_mask, self._c_half
        self._ack_c = self._hb_echo = None  # only answers that come after the write count

        def echoes(c: int | None) -> bool:
            return c is not None and ((c - target) & mask) < half

        try:
            ok = self._wait(lambda: echoes(self._hb_echo) or echoes(self._ack_c), timeout)
        except self._bus_errors as e:
            return SafeConfirmation("unacknowledged", f"the bus failed while waiting for the node's answer: {e}")
        if not ok:
            return SafeConfirmation("unacknowledged", f"no frame of the nodes answered command {target} within "
                                                      f"{timeout * 1e3:g} ms")
        who = "the valve node's heartbeat echoes" if echoes(self._hb_echo) else "the sensor node answered"
        return SafeConfirmation("acknowledged", f"{who} command {target}; the valve node's last heartbeat said "
                                                f"{self._state_name()}")

    # --- per cycle -----------------------------------------------------------------------------
    def write(self, cmd: ValveCommand, cycle: CycleInfo) -> None:
        if self._bus_off:
            return  # a bus-off controller does not transmit: the node's command timeout takes the valves safe
        self._send(cmd)

    def _send(self, cmd: ValveCommand) -> None:
        c = (self._tx_c + 1) & self._c_mask
        reset = 1 if self._reset_next else 0
        self._pack(self._tx_data, c, reset, cmd.u1, cmd.u2)
        try:
            self.bus.send(self._tx, self._tx_timeout)
        except Exception as e:
            self.n["tx_errors"] += 1
            if _gone(e):
                raise DriverError(f"can: the bus is gone: send failed ({e})") from None
            raise TransientDriverError(f"can: send of {self._tx_name()} failed ({e})") from None
        self._tx_c = self._sent_c = c
        if reset:
            self._reset_next = False
            self._reset_c = c
            self._hb_judge = False  # heartbeats sent before the node saw this reset say nothing about it
            self.n["resets_sent"] += 1

    def read(self, cycle: CycleInfo) -> SensorSample:
        recv = self.bus.recv
        lockstep = cycle.lockstep
        now = cycle.start_ns if lockstep else time.monotonic_ns()
        end = cycle.deadline_ns + self._rx_ns
        sid, slen, hid = self._sid, self._slen, self._hid
        mask, half = self._s_mask, self._s_half
        prior = self._last_c
        sent = self._sent_c
        best = None
        best_d = 0
        worst = _OK
        detail = 0
        self._cycle_errors = 0
        self._cycle_ctrl = 0
        timeout = 0.0
        while True:
            try:
                msg = recv(timeout)
            except self._bus_errors as e:
                raise self._recv_failed(e) from None
            if msg is None:
                if best is not None and best[self._si_echo] == sent:
                    break  # this cycle's frame is in and the queue is empty
                if lockstep:
                    break  # in lockstep nothing may block: what has not arrived is missing
                left = end - time.monotonic_ns()
                if left <= 0:
                    break
                timeout = left * 1e-9
                continue
            timeout = 0.0
            if msg.is_error_frame:
                self._error_frame(msg)
                continue
            aid = msg.arbitration_id
            if aid == sid:
                data = msg.data
                if len(data) != slen:
                    self.n["wrong_length"] += 1
                    if worst < _WRONG_LENGTH:
                        worst, detail = _WRONG_LENGTH, len(data)
                    continue
                t = self._sunpack(data)
                c = t[self._si_c]
                d = ((c - prior) & mask) if prior is not None else 1
                if d == 0 or d == best_d:
                    self.n["duplicates"] += 1
                    if worst < _DUPLICATE:
                        worst, detail = _DUPLICATE, c
                elif d >= half:
                    self.n["out_of_order"] += 1
                    if worst < _OUT_OF_ORDER:
                        worst, detail = _OUT_OF_ORDER, c
                elif d > best_d:
                    if best is not None:
                        self.n["superseded"] += 1
                    best, best_d = t, d
                else:
                    self.n["superseded"] += 1
            elif aid == hid:
                if len(msg.data) == self._hlen:
                    self._heartbeat(self._hunpack(msg.data), now)
                else:
                    self.n["heartbeat_anomalies"] += 1
            else:
                self.n["other_frames"] += 1
        if self._bus_state_polled:
            self._poll_state()
        s = self._sample
        if best is not None:
            self._accept(best, best_d, now, s)
        # judge the cycle: faults first, then bus events, then the sensor frame
        if self._bus_off:
            raise DriverError(f"can: bus-off: the CAN controller left the bus ({self.n['error_frames']} error "
                              f"frames so far); the valve node goes safe by its command timeout")
        self._judge_node(now)
        if self._cycle_errors:
            self._raise_bus_event()
        if best is None:
            if worst == _OK:
                self.n["missing"] += 1
                raise TransientDriverError(self._missing_text(lockstep))
            raise TransientDriverError(self._anomaly_text(worst, detail, prior))
        status = best[self._si_status]
        if status & STATUS_NODE_FAULT:
            raise DriverError(f"can: the sensor node reports a fault (Status 0x{status:02X})")
        if best[self._si_echo] != sent and sent is not None:
            self.n["late"] += 1
            raise TransientDriverError(f"can: sensor frame late: sample {best[self._si_c]} answers command "
                                       f"{best[self._si_echo]}, the last one sent was {sent} (it is a cycle older "
                                       f"than it should be)")
        return s

    def _accept(self, t: tuple[Any, ...], d: int, now: int, s: SensorSample) -> None:
        self._last_c = t[self._si_c]
        self._index += d
        self._lost += d - 1
        raw_t = t[self._si_time]
        if self._last_time is None:
            self._t_dev_ns = int(raw_t * self._t_ns_per_raw)
        else:
            self._t_dev_ns += int(((raw_t - self._last_time) & self._t_mask) * self._t_ns_per_raw)
        self._last_time = raw_t
        self._decode(t, s)
        valid, status = _STATUS[t[self._si_status] & 0x3F]
        s.valid = valid
        s.status = status
        s.index = self._index
        s.t_ns = self._t_dev_ns
        s.host_ns = now
        s.lost = self._lost

    def _heartbeat(self, t: tuple[Any, ...], now: int) -> None:
        c = t[self._hi_c]
        if self._hb_c is not None:
            d = (c - self._hb_c) & self._h_mask
            if d == 0 or d >= self._h_half:
                self.n["heartbeat_anomalies"] += 1
                return
            self.n["heartbeats_lost"] += d - 1
        self._hb_c = c
        self._hb_ns = now
        self._hb_echo = t[self._hi_echo]
        if not self._hb_judge and self._reset_c is not None:
            # a heartbeat the node sent after it got our reset (its command echo is the reset's or later)
            if (t[self._hi_echo] - self._reset_c) & self._c_mask < self._c_half:
                self._hb_judge = True
        if self._hb_judge:
            self._hb_state = t[self._hi_state]
            self._hb_code = t[self._hi_code]

    def _judge_node(self, now: int) -> None:
        hb = self._hb_ns
        self._silent_ns = 0
        if hb is None:
            self._hb_ns = now  # the first cycle: the age counts from here
        elif now - hb > self._hb_timeout_ns:
            self._silent_ns = now - hb
            raise DriverError(f"can: the valve node is silent: no heartbeat for {(now - hb) / 1e6:.1f} ms "
                              f"(heartbeat_timeout {self.section.heartbeat_timeout * 1e3:g} ms): a dead node")
        st = self._hb_state
        if st == self._ST_TIMEOUT:
            raise DriverError(f"can: the valve node is in TIMEOUT (no command for its "
                              f"{self.section.valve_node.command_timeout * 1e3:g} ms command timeout): it holds its "
                              f"valves safe until a reset")
        if st == self._ST_FAULT:
            raise DriverError(f"can: the valve node reports FAULT (code {self._hb_code}): it holds its valves safe")

    def _error_frame(self, msg: Any) -> None:
        self.n["error_frames"] += 1
        cls = msg.arbitration_id & 0x1FFFFFFF
        ctrl = msg.data[1] if len(msg.data) > 1 else 0
        self._err_cls = cls
        if cls & CAN_ERR_RESTARTED:
            self._bus_off = False
            self._passive = False
            self._bus_state = "error-active"
            return  # the controller is back: the frame says so, nothing failed
        if cls & CAN_ERR_BUSOFF:
            if not self._bus_off:
                self.n["bus_off"] += 1
            self._bus_off = True
            self._bus_state = "bus-off"
        if cls & CAN_ERR_CRTL:
            if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
                if not self._passive:
                    self.n["error_passive"] += 1
                self._passive = True
                self._bus_state = "error-passive"
            elif ctrl & CAN_ERR_CRTL_ACTIVE:
                self._passive = False
                self._bus_state = "error-active"
                return
            elif ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING) and not self._passive:
                self._bus_state = "error-warning"
        self._cycle_errors |= cls
        self._cycle_ctrl |= ctrl

    def _poll_state(self) -> None:
        """python-can's BusABC.state, for interfaces that report it (PCAN, Kvaser, ...)."""
        import can

        st = self.bus.state
        if st == can.BusState.ERROR and not self._bus_off:
            self._bus_off = True
            self.n["bus_off"] += 1
            self._bus_state = "bus-off"
        elif st == can.BusState.PASSIVE and not self._passive:
            self._passive = True
            self.n["error_passive"] += 1
            self._bus_state = "error-passive"
            self._cycle_errors |= CAN_ERR_CRTL
            self._cycle_ctrl |= CAN_ERR_CRTL_RX_PASSIVE

    def _raise_bus_event(self) -> None:
        cls, ctrl = self._cycle_errors, self._cycle_ctrl
        if cls & CAN_ERR_CRTL and ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            raise TransientDriverError(f"can: error-passive: the CAN controller's error counters passed 127 "
                                       f"(controller status 0x{ctrl:02X}); the bus is degraded")
        raise TransientDriverError(f"can: error frame ({error_class_text(cls)}; class 0x{cls:03X}): a frame on the "
                                   f"bus was destroyed this cycle ({self.n['error_frames']} error frames so far)")

    def _recv_failed(self, e: Exception) -> DriverError:
        s = self.section
        if _gone(e):
            return DriverError(f"can: the bus is gone: receive on {s.interface}:{s.channel} failed ({e}); the "
                               f"valve node goes safe by its command timeout")
        return TransientDriverError(f"can: receive on {s.interface}:{s.channel} failed ({e})")

    # --- texts (only on the error path) ---------------------------------------------------------
    def _tx_name(self) -> str:
        return self.layouts.command.name if self.layouts else "the command frame"

    def _state_name(self) -> str:
        return self._state_names.get(self._hb_state, str(self._hb_state)) if self._hb_state is not None else "-"

    def _missing_text(self, lockstep: bool) -> str:
        lay = self.layouts
        assert lay is not None
        when = "in this lockstep cycle" if lockstep else \
            f"by the cycle's deadline + {self.section.rx_timeout * 1e3:g} ms"
        return f"can: sensor frame missing: no {lay.sensor.name} (0x{lay.sensor.frame_id:X}) {when}"

    def _anomaly_text(self, worst: int, detail: int, prior: int | None) -> str:
        lay = self.layouts
        assert lay is not None
        if worst == _WRONG_LENGTH:
            return (f"can: sensor frame with the wrong length: {lay.sensor.name} (0x{lay.sensor.frame_id:X}) came "
                    f"with {detail} bytes, the DBC says {lay.sensor.length}")
        if worst == _DUPLICATE:
            return f"can: sensor frame duplicated: counter {detail} again (and no new sample)"
        return f"can: sensor frame out of order: counter {detail} after {prior} (and no new sample)"

    # --- faults the node and the bus hold ------------------------------------------------------
    def _on_error(self, exc: DriverError) -> None:
        pass  # bus-off stops transmitting in write(); nothing else to undo

    def clear_fault(self) -> tuple[bool, str]:
        # judged on what the last read saw (it drained the queue just before the commands are taken)
        if self.bus is None:
            return False, "the CAN bus is closed"
        if getattr(self.bus, "connected", True) is False:  # the bridge's node side went away: it never comes back
            return False, (f"the bus is gone ({self.section.interface}:{self.section.channel} closed); stop this run "
                           f"and start it again once the nodes serve")
        if self._bus_off:
            return False, ("the CAN controller is still bus-off (no restart seen); on SocketCAN enable the "
                           "automatic restart (ip link set can0 type can restart-ms 100) or restart the interface")
        if self._silent_ns:
            return False, f"the valve node is still silent (no heartbeat for {self._silent_ns / 1e6:.0f} ms)"
        st = self._hb_state
        if st in (self._ST_TIMEOUT, self._ST_FAULT):
            self._reset_next = True
            period = self.layouts.heartbeat.cycle_time if self.layouts is not None else None
            return False, (f"the valve node holds {self._state_name()}: a reset goes to it with the next command; "
                           f"reset again once its heartbeat says OPERATIONAL (within {(period or 0.01) * 1e3:g} "
                           f"ms)")
        return True, ""

    def diagnostics(self) -> dict[str, int | float | str]:
        d: dict[str, int | float | str] = {"bus_state": self._bus_state, "node_state": self._state_name(),
                                           "lost_samples": self._lost}
        d.update({k: v for k, v in self.n.items() if v})
        return d


def _base_state() -> Any:
    import can

    return can.BusABC.state


def _gone(e: Exception) -> bool:
    from hal.can.bridge import BridgeClosedError

    return isinstance(e, (BridgeClosedError, OSError)) and not isinstance(e, BlockingIOError)


def _decoder(layout: FrameLayout, s: CanConfig) -> Callable[[tuple[Any, ...], SensorSample], None]:
    """A function that writes the six channels of an unpacked sensor frame into a sample: each
    value = raw x a + b (the DBC's factor and offset, then the config's scale and offset), with
    the positions and coefficients bound as constants (no lookups per cycle)."""
    coef = []
    for ch in CHANNELS:
        m = getattr(s.sensors, ch)
        sig = layout.signals[m.signal]
        coef.append((sig.index, sig.factor * m.scale, sig.offset * m.scale + m.offset))
    (i0, a0, b0), (i1, a1, b1), (i2, a2, b2), (i3, a3, b3), (i4, a4, b4), (i5, a5, b5) = coef

    def decode(t: tuple[Any, ...], out: SensorSample) -> None:
        out.p11 = t[i0] * a0 + b0
        out.p12 = t[i1] * a1 + b1
        out.p21 = t[i2] * a2 + b2
        out.p22 = t[i3] * a3 + b3
        out.x1 = t[i4] * a4 + b4
        out.x2 = t[i5] * a5 + b5

    return decode


def _packer(layout: FrameLayout, s: CanConfig) -> Callable[[bytearray, int, int, float, float], None]:
    """A function that packs (counter, reset, u1, u2) into the command frame's buffer: each
    voltage as raw = round(u x ka + kb), clamped to the signal's raw range (never wraps)."""
    sig = layout.signals
    order = sorted(sig.values(), key=lambda x: x.index)
    names = [x.name for x in order]
    u1s, u2s = sig[s.valves.u1.signal], sig[s.valves.u2.signal]

    def coefs(m: Any, x: Any) -> tuple[float, float, int, int]:
        # u_dbc = (u - offset) / scale; raw = (u_dbc - dbc_offset) / dbc_factor
        ka = 1.0 / (m.scale * x.factor)
        kb = -(m.offset / m.scale + x.offset) / x.factor
        return ka, kb, x.raw_min, x.raw_max

    ka1, kb1, lo1, hi1 = coefs(s.valves.u1, u1s)
    ka2, kb2, lo2, hi2 = coefs(s.valves.u2, u2s)
    pack_into = layout.codec.pack_into
    pos = {n: i for i, n in enumerate(names)}
    if (pos["Counter"], pos["Reset"], pos[u1s.name], pos[u2s.name]) == (0, 1, 2, 3) and len(names) == 4:
        def pack(buf: bytearray, c: int, reset: int, u1: float, u2: float) -> None:
            r1 = round(u1 * ka1 + kb1)
            r2 = round(u2 * ka2 + kb2)
            pack_into(buf, 0, c, reset, lo1 if r1 < lo1 else hi1 if r1 > hi1 else r1,
                      lo2 if r2 < lo2 else hi2 if r2 > hi2 else r2)
        return pack

    vals = [0] * len(names)  # another order or extra signals (sent as 0): the general, slower path
    ic, ir, i1, i2 = pos["Counter"], pos["Reset"], pos[u1s.name], pos[u2s.name]

    def pack_general(buf: bytearray, c: int, reset: int, u1: float, u2: float) -> None:
        r1 = round(u1 * ka1 + kb1)
        r2 = round(u2 * ka2 + kb2)
        vals[ic], vals[ir] = c, reset
        vals[i1] = lo1 if r1 < lo1 else hi1 if r1 > hi1 else r1
        vals[i2] = lo2 if r2 < lo2 else hi2 if r2 > hi2 else r2
        pack_into(buf, 0, *vals)

    return pack_general


__all__ = ["CanDriver", "check_section", "frames_load"]

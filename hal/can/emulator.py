"""The device emulator: the rig's sensor and valve nodes, with the SIL plant behind the frames.

    valve node   receives ValveCommand; applies the voltages while OPERATIONAL; a command with
                 Reset = 1 takes it from WAITING (power-up) or TIMEOUT (or FAULT once its cause
                 is gone) to OPERATIONAL; no command for `can.valve_node.command_timeout` ->
                 TIMEOUT: both valves to the safe voltages, latched until a Reset; sends
                 ValveHeartbeat every GenMsgCycleTime and at once on a state change
    sensor node  samples the plant when a ValveCommand arrives and answers with SensorData
                 (its own rolling counter, the command's counter, status, sample time)

The plant (hal.sil.Plant, from the config's `sil:` section) runs on the emulator's time: in
lockstep the in-process driver (`can-emulated`) moves it to each cycle's start
(`advance_to`), exactly like the sil driver, and hands it each command (`poll`); as a process
(`pneuctl emulate-can`) `run_realtime` moves it by the monotonic clock in whole RK4 steps.
Either way the plant holds the voltages the valve node applies between two commands.

Injected faults (`can.emulator.faults`, times in s of the emulator's time; duration omitted:
to the end, 0: one frame):
    drop           sensor frames are not sent
    delay          sensor frames are sent `delay` s late
    duplicate      the previous sensor frame is sent again instead of the new one
    out_of_order   the sensor frame from two samples before is sent instead of the new one
    corrupt        the sensor frame is sent 4 bytes short (a wrong length)
    error_frame    an error frame (bus error, protocol violation) comes with each sensor frame
    error_passive  a controller error frame "error-passive" at the start; "error-active" at the end
    bus_off        a bus-off error frame at the start; nothing passes either way while it lasts
                   (the node sees no commands: its command timeout takes the valves safe); a
                   "restarted" error frame at the end
    stop_heartbeat the valve node sends no heartbeat (a dead node, seen after heartbeat_timeout)
    node_fault     the valve node goes to FAULT (`code`) and holds its valves safe; a Reset
                   clears it once the fault has ended
    sensor_fault   SensorData.Status bit 7 (sensor node fault)
    stop_sensor    the sensor node sends nothing (a dead sensor node)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from hal.can.config import CHANNELS, BusFaultEvent, CanConfig
from hal.can.driver import (
    CAN_ERR_BUSERROR,
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_PROT,
    CAN_ERR_RESTARTED,
    STATUS_NODE_FAULT,
)
from hal.can.frames import Layouts, encode
from hal.contract import SensorSample
from hal.sil.plant import Plant

PER_FRAME = {"drop", "delay", "duplicate", "out_of_order", "corrupt", "error_frame", "sensor_fault"}


class DeviceEmulator:
    def __init__(self, section: CanConfig, layouts: Layouts, plant: Plant, bus: Any,
                 safe: tuple[float, float] = (5.0, 5.0), echo: Callable[[str], None] | None = None):
        import can

        self.can = can
        self.section = section
        self.layouts = layouts
        self.plant = plant
        self.bus = bus
        self.safe = (float(safe[0]), float(safe[1]))
        self.echo = echo
        self.h_ns = int(round(plant.h * 1e9))
        self.t_ns = 0  # the emulator's time
        self._plant_ns = 0  # the plant's, in whole RK4 steps (at most one step behind t_ns)
        self.u = self.safe  # what the valves hold now
        st = layouts.heartbeat.signals["State"].choices
        self.WAITING, self.OPERATIONAL, self.TIMEOUT, self.FAULT = (st["WAITING"], st["OPERATIONAL"], st["TIMEOUT"],
                                                                    st["FAULT"])
        self.state_names = {v: k for k, v in st.items()}
        self.state = self.WAITING
        self.fault_code = 0
        self.timeout_ns = int(round(section.valve_node.command_timeout * 1e9))
        self.hb_period_ns = int(round((layouts.heartbeat.cycle_time or 0.01) * 1e9))
        self.next_hb_ns = 0
        self.last_cmd_ns: int | None = None
        self.cmd_c: int | None = None  # counter of the last command received
        self.faults = sorted(section.emulator.faults, key=lambda e: e.at)
        self._fired: set[int] = set()
        self._on: set[int] = set()  # state faults active now
        self._delayed: list[tuple[int, bytes]] = []  # (release time, payload) of delayed sensor frames
        self._history: list[bytes] = []  # the last two sensor payloads (duplicate, out_of_order)
        self._sample = SensorSample()
        c, sn, hb = layouts.command, layouts.sensor, layouts.heartbeat
        self._c_unpack = c.codec.unpack_from
        cs = c.signals
        self._ci = (cs["Counter"].index, cs["Reset"].index)
        u1, u2 = section.valves.u1, section.valves.u2
        s1, s2 = cs[u1.signal], cs[u2.signal]
        self._u_dec = ((s1.index, s1.factor * u1.scale, s1.offset * u1.scale + u1.offset),
                       (s2.index, s2.factor * u2.scale, s2.offset * u2.scale + u2.offset))
        self._c_mask = (1 << cs["Counter"].bits) - 1
        self._sn = sn
        self._s_c = 0
        self._s_mask = (1 << sn.signals["Counter"].bits) - 1
        self._t_mask = (1 << sn.signals["SampleTime"].bits) - 1
        self._enc = [(sn.signals[getattr(section.sensors, ch).signal], getattr(section.sensors, ch)) for ch in CHANNELS]
        self._s_vals = [0] * len(sn.signals)
        self._hb = hb
        self._hb_c = 0
        self._hb_vals = [0] * len(hb.signals)
        self._smsg = can.Message(arbitration_id=sn.frame_id, is_extended_id=sn.extended, is_fd=section.fd,
                                 bitrate_switch=section.fd, dlc=sn.length, data=bytearray(sn.length))
        self._hmsg = can.Message(arbitration_id=hb.frame_id, is_extended_id=hb.extended, is_fd=section.fd,
                                 bitrate_switch=section.fd, dlc=hb.length, data=bytearray(hb.length))
        self.counts = dict.fromkeys(("commands", "command_gaps", "samples", "sensor_frames", "heartbeats",
                                     "timeouts", "resets", "ignored_commands", "error_frames"), 0)
        self.safe_since_ns: int | None = 0  # when the valves last went to the safe state (None: not safe)

    # --- time -------------------------------------------------------------------------------------
    def start(self) -> None:
        """Power-up: the first heartbeat (WAITING) at the emulator's time now."""
        self._faults_now()
        self._heartbeat()
        self.next_hb_ns = self.t_ns + self.hb_period_ns

    def advance_to(self, t_ns: int) -> None:
        """Let the emulator's time run to t_ns: the plant with the held voltages, the command
        timeout, heartbeats, delayed frames and the faults' start and end."""
        if t_ns > self.t_ns:
            if self.state == self.OPERATIONAL and self.last_cmd_ns is not None \
                    and t_ns - self.last_cmd_ns > self.timeout_ns:
                t_to = self.last_cmd_ns + self.timeout_ns
                self._plant_to(t_to)
                self.t_ns = max(self.t_ns, t_to)
                self._go_safe(self.TIMEOUT, f"command timeout: no command for {self.timeout_ns / 1e6:g} ms")
            self._plant_to(t_ns)
            self.t_ns = t_ns
        self._faults_now()
        if self.t_ns >= self.next_hb_ns:
            if not self._kind_on("stop_heartbeat") and not self._kind_on("bus_off"):
                self._heartbeat()
            n = (self.t_ns - self.next_hb_ns) // self.hb_period_ns + 1
            self.next_hb_ns += n * self.hb_period_ns
        if self._delayed:
            due = [p for r, p in self._delayed if r <= self.t_ns]
            if due:
                self._delayed = [(r, p) for r, p in self._delayed if r > self.t_ns]
                for p in due:
                    self._send_payload(p)

    def _plant_to(self, t_ns: int) -> None:
        """The plant in whole RK4 steps up to t_ns (the rest carries over to the next advance).
        Before the first command the plant waits: a run starts from the config's initial state,
        as with the sil driver, however long the emulator waited for the loop (from then on it
        runs on, between runs too, as the rig would)."""
        if self.cmd_c is None:
            self._plant_ns = t_ns - t_ns % self.h_ns
            return
        n = (t_ns - self._plant_ns) // self.h_ns
        if n > 0:
            self.plant.advance(self.u[0], self.u[1], n * self.plant.h)
            self._plant_ns += n * self.h_ns

    # --- frames in --------------------------------------------------------------------------------
    def poll(self, t_ns: int | None = None) -> None:
        """Handle every frame that has arrived, at the emulator's time t_ns (default: now)."""
        if t_ns is not None:
            self.advance_to(t_ns)
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            self.handle(msg)

    def handle(self, msg: Any) -> None:
        c = self.layouts.command
        if msg.is_error_frame or msg.arbitration_id != c.frame_id or len(msg.data) != c.length:
            return
        if self._kind_on("bus_off"):
            self.counts["ignored_commands"] += 1
            return  # the host's controller is off the bus: its frames never arrive
        t = self._c_unpack(msg.data)
        ic, ir = self._ci
        cnt, reset = t[ic], t[ir]
        (i1, a1, b1), (i2, a2, b2) = self._u_dec
        u1, u2 = t[i1] * a1 + b1, t[i2] * a2 + b2
        self.counts["commands"] += 1
        if self.cmd_c is not None and (cnt - self.cmd_c) & self._c_mask != 1:
            self.counts["command_gaps"] += 1
        self.cmd_c = cnt
        self.last_cmd_ns = self.t_ns
        old = self.state
        if reset:
            self.counts["resets"] += 1
            if self.state in (self.WAITING, self.TIMEOUT) or (self.state == self.FAULT
                                                               and not self._kind_on("node_fault")):
                self.state = self.OPERATIONAL
                self.fault_code = 0
        if self.state == self.OPERATIONAL:
            if self.safe_since_ns is not None and (u1, u2) != self.safe:
                self.safe_since_ns = None
            self.u = (u1, u2)
        else:
            self.u = self.safe
        self._sample_and_send(cnt)
        if self.state != old:
            self._say(f"valve node {self.state_names[old]} -> {self.state_names[self.state]} (reset by the host)")
            self._heartbeat()

    # --- frames out -------------------------------------------------------------------------------
    def _sample_and_send(self, cmd_counter: int) -> None:
        s = self.plant.measure(self._sample)
        self.counts["samples"] += 1
        self._s_c = (self._s_c + 1) & self._s_mask
        if self._kind_on("stop_sensor") or self._kind_on("bus_off"):
            return
        sig = self._sn.signals
        vals = self._s_vals
        vals[sig["Counter"].index] = self._s_c
        vals[sig["CmdCounter"].index] = cmd_counter & ((1 << sig["CmdCounter"].bits) - 1)
        status = 0
        for i in range(len(CHANNELS)):
            if not s.valid & (1 << i):
                status |= 1 << i
        if self._frame_fault("sensor_fault"):
            status |= STATUS_NODE_FAULT
        vals[sig["Status"].index] = status
        vals[sig["SampleTime"].index] = (self.t_ns // 1000) & self._t_mask
        for (sg, m), ch in zip(self._enc, CHANNELS):
            v = getattr(s, ch)
            vals[sg.index] = encode(sg, (v - m.offset) / m.scale) if math.isfinite(v) else 0
        payload = self._sn.codec.pack(*vals)
        hist = self._history
        hist.append(payload)
        if len(hist) > 3:
            del hist[0]
        if self._frame_fault("drop"):
            return
        if self._frame_fault("duplicate") and len(hist) >= 2:
            payload = hist[-2]
        elif self._frame_fault("out_of_order") and len(hist) >= 3:
            payload = hist[-3]
        if self._frame_fault("corrupt"):
            payload = payload[:-4]
        if self._frame_fault("error_frame"):
            self._error_frame(CAN_ERR_PROT | CAN_ERR_BUSERROR, 0)
        e = self._frame_event("delay")
        if e is not None:
            self._delayed.append((self.t_ns + int(round(e.delay * 1e9)), payload))
            return
        self._send_payload(payload)

    def _send_payload(self, payload: bytes) -> None:
        m = self._smsg
        if len(payload) == len(m.data):
            m.data[:] = payload
            m.dlc = len(payload)
            self._send(m)
        else:  # a corrupted length: a frame of its own
            c = self.can
            self._send(c.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id, is_fd=m.is_fd,
                                 bitrate_switch=m.bitrate_switch, dlc=len(payload), data=payload))
        self.counts["sensor_frames"] += 1

    def _heartbeat(self) -> None:
        sig = self._hb.signals
        vals = self._hb_vals
        vals[sig["Counter"].index] = self._hb_c
        vals[sig["State"].index] = self.state
        vals[sig["FaultCode"].index] = self.fault_code
        vals[sig["CmdCounter"].index] = self.cmd_c if self.cmd_c is not None else 0
        self._hb.codec.pack_into(self._hmsg.data, 0, *vals)
        self._hb_c = (self._hb_c + 1) & ((1 << sig["Counter"].bits) - 1)
        self._send(self._hmsg)
        self.counts["heartbeats"] += 1

    def _error_frame(self, cls: int, ctrl: int) -> None:
        data = bytearray(8)
        data[1] = ctrl
        self._send(self.can.Message(is_error_frame=True, arbitration_id=cls, is_extended_id=False, dlc=8, data=data))
        self.counts["error_frames"] += 1

    def _send(self, msg: Any) -> None:
        try:
            self.bus.send(msg)
        except self.can.CanError:
            pass  # no host to take it (a closed bridge): the frame is lost, as on an empty bus

    # --- node state -------------------------------------------------------------------------------
    def _go_safe(self, state: int, why: str) -> None:
        self.u = self.safe
        if self.safe_since_ns is None:
            self.safe_since_ns = self.t_ns
        if state == self.TIMEOUT:
            self.counts["timeouts"] += 1
        if self.state != state:
            old = self.state
            self.state = state
            self._say(f"valve node {self.state_names[old]} -> {self.state_names[state]}: {why}; valves to the safe "
                      f"state {self.safe[0]:.3f}/{self.safe[1]:.3f} V")
            if not self._kind_on("stop_heartbeat") and not self._kind_on("bus_off"):
                self._heartbeat()

    def _say(self, text: str) -> None:
        if self.echo is not None:
            self.echo(f"{self.t_ns / 1e9:10.4f} s  {text}")

    # --- faults -----------------------------------------------------------------------------------
    def _kind_on(self, kind: str) -> bool:
        return any(self.faults[i].kind == kind for i in self._on)

    def _frame_event(self, kind: str) -> BusFaultEvent | None:
        t = self.t_ns / 1e9
        for i, e in enumerate(self.faults):
            if e.kind != kind or t < e.at - 1e-12:
                continue
            if e.duration == 0:
                if i in self._fired:
                    continue
                self._fired.add(i)
                return e
            if e.duration is None or t < e.at + e.duration - 1e-12:
                return e
        return None

    def _frame_fault(self, kind: str) -> bool:
        return self._frame_event(kind) is not None

    def _faults_now(self) -> None:
        """Start and end of the faults that are states (not per frame), with their bus events."""
        t = self.t_ns / 1e9
        for i, e in enumerate(self.faults):
            if e.kind in PER_FRAME:
                continue
            started = t >= e.at - 1e-12
            if e.duration == 0:
                active = started and i not in self._fired
                if active:
                    self._fired.add(i)
            else:
                active = started and (e.duration is None or t < e.at + e.duration - 1e-12)
            if active and i not in self._on:
                self._on.add(i)
                self._fault_starts(e)
            elif not active and i in self._on:
                self._on.discard(i)
                self._fault_ends(e)

    def _fault_starts(self, e: BusFaultEvent) -> None:
        self._say(f"fault injected: {e.kind}")
        if e.kind == "bus_off":
            self._error_frame(CAN_ERR_BUSOFF, 0)
        elif e.kind == "error_passive":
            self._error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)
        elif e.kind == "node_fault":
            self.fault_code = e.code
            self._go_safe(self.FAULT, f"node fault (code {e.code})")

    def _fault_ends(self, e: BusFaultEvent) -> None:
        self._say(f"fault ended: {e.kind}")
        if e.kind == "bus_off":
            self._error_frame(CAN_ERR_RESTARTED, 0)
        elif e.kind == "error_passive":
            self._error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE)

    # --- as a process -----------------------------------------------------------------------------
    def run_realtime(self, duration: float | None = None, should_stop: Callable[[], bool] | None = None) -> None:
        """Serve the bus on the monotonic clock until `duration` s or should_stop(); one thread."""
        origin = time.monotonic_ns() - self.t_ns
        end = None if duration is None else self.t_ns + int(duration * 1e9)
        self.start()
        conns = getattr(self.bus, "connections", None)
        away = getattr(self.bus, "turned_away", None)
        while True:
            now = time.monotonic_ns() - origin
            if (end is not None and now >= end) or (should_stop is not None and should_stop()):
                return
            wait = self.next_hb_ns - now
            if self.state == self.OPERATIONAL and self.last_cmd_ns is not None:
                wait = min(wait, self.last_cmd_ns + self.timeout_ns - now + 1)
            msg = self.bus.recv(min(max(wait, 0), 50_000_000) / 1e9)
            self.advance_to(time.monotonic_ns() - origin)
            if msg is not None:
                self.handle(msg)
            c = getattr(self.bus, "connections", None)
            if c != conns:
                conns = c
                self._say("host connected")
            a = getattr(self.bus, "turned_away", None)
            if a != away:
                away = a
                self._say("another host was turned away: busy serving the one connected")
            if getattr(self.bus, "peer_closed", False):
                self.bus.peer_closed = False
                self._say("host disconnected")

    def summary(self) -> str:
        c = self.counts
        return (f"{c['commands']} commands ({c['command_gaps']} gaps, {c['resets']} resets), {c['sensor_frames']} "
                f"sensor frames, {c['heartbeats']} heartbeats, {c['timeouts']} command timeouts, "
                f"{c['error_frames']} error frames; valve node {self.state_names[self.state]}, valves "
                f"{self.u[0]:.3f}/{self.u[1]:.3f} V")

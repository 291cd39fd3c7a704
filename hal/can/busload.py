"""Bus load of the loop's frames: worst-case bit stuffing, classic CAN and CAN FD's two bit rates.

Bits on the wire per frame with n data bytes, worst case (a stuff bit after every 4 bits of
the stuffed region once the first run of 5 is out: floor((g - 1) / 4) for g stuffed bits):

classic CAN (ISO 11898-1), all at the nominal rate:
    11-bit id: 34 + 8n stuffed bits (SOF, id, RTR, IDE, r0, DLC, data, CRC 15) + 13 unstuffed
               (CRC delimiter, ACK slot + delimiter, EOF 7, intermission 3)
               -> 47 + 8n + floor((34 + 8n - 1) / 4)        (n = 8: 135 bits)
    29-bit id: 54 + 8n stuffed + 13  -> 67 + 8n + floor((54 + 8n - 1) / 4)

CAN FD (ISO 11898-1:2015), bit-rate switch on:
    nominal rate: arbitration SOF, id 11 (29-bit: + SRR, IDE, 18), RRS, IDE, FDF, res, BRS =
                  17 (36) bits, their share of the dynamic stuff bits floor((17 - 1) / 4) = 4
                  (floor(35 / 4) = 8), and the tail: CRC delimiter, ACK slot + delimiter,
                  EOF 7, intermission 3 = 13 bits (the CRC delimiter counted at the slow rate,
                  which over-counts by a fraction of a bit)
    data rate:    ESI, DLC 4, data 8n, the rest of the dynamic stuff bits
                  (floor((a + 5 + 8n - 1) / 4) minus the arbitration's share), the stuff count
                  (4 bits) and the CRC (17 bits up to 16 data bytes, 21 above) with their fixed
                  stuff bits, one before the stuff count and one after every 4th bit:
                  1 + floor((4 + crc) / 4)

The load is the time those bits take per second: per-cycle frames x loop rate, plus the
cyclic frames (the heartbeat) at their own rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FrameTime:
    name: str
    data_bytes: int
    nominal_bits: int
    data_bits: int  # at the data rate (CAN FD); 0 for classic
    seconds: float


def classic_bits(n: int, extended: bool = False) -> int:
    g = (54 if extended else 34) + 8 * n
    return g + 13 + (g - 1) // 4


def fd_bits(n: int, extended: bool = False) -> tuple[int, int]:
    """(nominal-rate bits, data-rate bits) of one CAN FD frame with bit-rate switch."""
    arb = 36 if extended else 17
    arb_stuff = (arb - 1) // 4
    dyn = 5 + 8 * n
    data_stuff = (arb + dyn - 1) // 4 - arb_stuff
    crc = 17 if n <= 16 else 21
    fixed = 1 + (4 + crc) // 4
    return arb + arb_stuff + 13, dyn + data_stuff + 4 + crc + fixed


def frame_time(name: str, n: int, fd: bool, bitrate: float, data_bitrate: float,
               extended: bool = False) -> FrameTime:
    if fd:
        nom, dat = fd_bits(n, extended)
        return FrameTime(name, n, nom, dat, nom / bitrate + dat / data_bitrate)
    bits = classic_bits(n, extended)
    return FrameTime(name, n, bits, 0, bits / bitrate)


@dataclass
class BusLoad:
    load: float  # fraction of the bus time
    per_cycle: list[FrameTime]  # sent once per control cycle
    cyclic: list[tuple[FrameTime, float]]  # (frame, its period in s)
    period: float
    fd: bool
    bitrate: float
    data_bitrate: float
    split: list[tuple[str, int, int]]  # classic CAN: (frame, its bytes, the 8-byte frames it needs)

    @property
    def cycle_seconds(self) -> float:
        return sum(f.seconds for f in self.per_cycle)

    def rates(self) -> str:
        if self.fd:
            return f"CAN FD {self.bitrate / 1e6:g}/{self.data_bitrate / 1e6:g} Mbit/s"
        return f"classic CAN {self.bitrate / 1e6:g} Mbit/s"

    def arithmetic(self) -> str:
        """The sum, written out: per-cycle frames (bits, us) at the loop rate plus cyclic frames."""
        parts = []
        for f in self.per_cycle:
            bits = f"{f.nominal_bits}+{f.data_bits} bits" if self.fd else f"{f.nominal_bits} bits"
            parts.append(f"{f.name} {f.data_bytes} B = {bits} = {f.seconds * 1e6:.1f} us")
        text = (f"per {self.period * 1e3:g} ms cycle " + " + ".join(parts) +
                f" = {self.cycle_seconds * 1e6:.1f} us = {100 * self.cycle_seconds / self.period:.1f} %")
        for f, p in self.cyclic:
            text += f", plus {f.name} {f.seconds * 1e6:.1f} us every {p * 1e3:g} ms = {100 * f.seconds / p:.2f} %"
        return text


def bus_load(per_cycle: list[tuple[str, int, bool]], cyclic: list[tuple[str, int, bool, float]], period: float,
             fd: bool, bitrate: float, data_bitrate: float) -> BusLoad:
    """per_cycle: (name, data bytes, extended id) sent every cycle; cyclic: (name, bytes,
    extended, period s). On classic CAN a frame above 8 bytes is counted as the 8-byte frames
    its payload would need at least (a lower bound: a real split adds a counter to each)."""
    split: list[tuple[str, int, int]] = []

    def times(name: str, n: int, ext: bool) -> list[FrameTime]:
        if fd or n <= 8:
            return [frame_time(name, n, fd, bitrate, data_bitrate, ext)]
        k = math.ceil(n / 8)
        split.append((name, n, k))
        sizes = [8] * (k - 1) + [n - 8 * (k - 1)]
        return [frame_time(f"{name}[{i + 1}/{k}]", m, False, bitrate, data_bitrate, ext) for i, m in enumerate(sizes)]

    pc = [t for name, n, ext in per_cycle for t in times(name, n, ext)]
    cy = [(t, p) for name, n, ext, p in cyclic for t in times(name, n, ext)]
    load = sum(f.seconds for f in pc) / period + sum(f.seconds / p for f, p in cy)
    return BusLoad(load, pc, cy, period, fd, bitrate, data_bitrate, split)

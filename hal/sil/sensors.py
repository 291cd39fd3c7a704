"""Sensor models of the SIL plant: noise and quantisation from a seeded generator."""

from __future__ import annotations

from typing import Any

import numpy as np

from hal.contract import ALL_VALID, SensorSample, SensorStatus
from hal.model.jit import jitable
from hal.sil.config import SensorConfig

BLOCK = 4096  # noise is drawn in blocks: one generator call per 4096 samples, not per sample
LO, HI, LSB, RES = range(4)  # SensorModel.consts


@jitable
def transduce(p11: float, p12: float, p21: float, p22: float, x1: float, x2: float, n: Any,
              c: Any) -> tuple[float, float, float, float, float, float]:
    """What the transducers and ADCs report for the true values, with noise row n (6 values)
    and constants c (SensorModel.consts): pressure clipped to the range and quantised to
    the ADC step from its bottom, encoder quantised to the count.

    Plain Python for SensorModel.measure, and inlined into the sil driver's compiled read
    (hal.sil.plant): both give the same floats. `round` is round-half-to-even in both
    (Python's float rounding; numba's llvm.rint), its int times a float is the int's exact
    float times it, and that compiled code has no fastmath (no fma contraction of lo + k lsb).
    """
    lo, hi, lsb, res = c[LO], c[HI], c[LSB], c[RES]
    return (lo + round((min(max(p11 + n[0], lo), hi) - lo) / lsb) * lsb,
            lo + round((min(max(p12 + n[1], lo), hi) - lo) / lsb) * lsb,
            lo + round((min(max(p21 + n[2], lo), hi) - lo) / lsb) * lsb,
            lo + round((min(max(p22 + n[3], lo), hi) - lo) / lsb) * lsb,
            round((x1 + n[4]) / res) * res,
            round((x2 + n[5]) / res) * res)


class SensorModel:
    """Turns the true state into what the transducers and ADCs would report.

    Pressure: Gaussian noise, clipped to the sensor range, quantised to the ADC step.
    Encoder: optional Gaussian noise, quantised to the count. Two models with the same seed
    produce the same sequence; a different seed changes only the noise.

    `noise[row]` is the next sample's noise: the sil driver's compiled read takes that row
    itself and then advances `row` (hal.sil.plant.Plant.advance_and_measure).
    """

    def __init__(self, cfg: SensorConfig, seed: int):
        self.cfg = cfg
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.p_lsb = (cfg.pressure_max - cfg.pressure_min) / (2 ** cfg.pressure_bits - 1)
        self.consts = np.array([cfg.pressure_min, cfg.pressure_max, self.p_lsb, cfg.encoder_resolution])
        self.noise = np.zeros((BLOCK, 6))
        self.row = BLOCK
        self.refill()  # the first block now, not inside the first cycle: drawing one takes longer than a cycle

    def refill(self) -> None:
        """A new block of noise when the current one is used up (an unused row stays next)."""
        if self.row >= BLOCK:
            z = self.rng.standard_normal((BLOCK, 6))
            z[:, :4] *= self.cfg.pressure_noise
            z[:, 4:] *= self.cfg.encoder_noise
            self.noise = z
            self.row = 0

    def measure(self, t_ns: int, index: int, p11: float, p12: float, p21: float, p22: float,
                x1: float, x2: float, out: SensorSample) -> SensorSample:
        self.refill()
        n = self.noise[self.row].tolist()  # Python floats, as the compiled read's float64s
        self.row += 1
        out.p11, out.p12, out.p21, out.p22, out.x1, out.x2 = transduce(
            p11, p12, p21, p22, x1, x2, n, self.consts.tolist())
        out.index = index
        out.t_ns = t_ns
        out.valid = ALL_VALID
        out.status = SensorStatus.OK
        return out

"""Sensor models of the SIL plant: noise and quantisation from a seeded generator."""

from __future__ import annotations

import numpy as np

from hal.contract import ALL_VALID, SensorSample, SensorStatus
from hal.sil.config import SensorConfig

_BLOCK = 4096  # noise is drawn in blocks: one generator call per 4096 samples, not per sample


class SensorModel:
    """Turns the true state into what the transducers and ADCs would report.

    Pressure: Gaussian noise, clipped to the sensor range, quantised to the ADC step.
    Encoder: optional Gaussian noise, quantised to the count. Two models with the same seed
    produce the same sequence; a different seed changes only the noise.
    """

    def __init__(self, cfg: SensorConfig, seed: int):
        self.cfg = cfg
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.p_lsb = (cfg.pressure_max - cfg.pressure_min) / (2 ** cfg.pressure_bits - 1)
        self._noise: list = []
        self._i = _BLOCK
        self._next_noise()  # the first block now, not inside the first cycle (~2 ms)
        self._i = 0

    def _next_noise(self):
        if self._i >= len(self._noise):
            z = self.rng.standard_normal((_BLOCK, 6))
            z[:, :4] *= self.cfg.pressure_noise
            z[:, 4:] *= self.cfg.encoder_noise
            self._noise = z.tolist()  # python floats: cheaper to index per sample than numpy
            self._i = 0
        row = self._noise[self._i]
        self._i += 1
        return row

    def measure(self, t_ns: int, index: int, p11: float, p12: float, p21: float, p22: float,
                x1: float, x2: float, out: SensorSample) -> SensorSample:
        n = self._next_noise()
        c = self.cfg
        lo, hi, lsb, res = c.pressure_min, c.pressure_max, self.p_lsb, c.encoder_resolution
        # written out rather than a helper per channel: this runs every cycle
        v = p11 + n[0]
        out.p11 = lo + round((min(max(v, lo), hi) - lo) / lsb) * lsb
        v = p12 + n[1]
        out.p12 = lo + round((min(max(v, lo), hi) - lo) / lsb) * lsb
        v = p21 + n[2]
        out.p21 = lo + round((min(max(v, lo), hi) - lo) / lsb) * lsb
        v = p22 + n[3]
        out.p22 = lo + round((min(max(v, lo), hi) - lo) / lsb) * lsb
        out.x1 = round((x1 + n[4]) / res) * res
        out.x2 = round((x2 + n[5]) / res) * res
        out.index = index
        out.t_ns = t_ns
        out.valid = ALL_VALID
        out.status = SensorStatus.OK
        return out

"""On-board sensor noise."""

from __future__ import annotations

import numpy as np


class Sensing:
    """Gaussian sensor noise on measured positions and speeds, drawn once per step."""

    def __init__(self, n: int, position_noise_m: float, speed_noise_mps: float, seed: int):
        self.n = n
        self.sx = position_noise_m
        self.sv = speed_noise_mps
        self.rng = np.random.default_rng(seed)
        self.dx = np.zeros(n)
        self.dv = np.zeros(n)

    @property
    def active(self) -> bool:
        return self.sx > 0 or self.sv > 0

    def begin_step(self) -> None:
        if self.sx > 0:
            self.dx = self.rng.normal(0.0, self.sx, self.n)
        if self.sv > 0:
            self.dv = self.rng.normal(0.0, self.sv, self.n)

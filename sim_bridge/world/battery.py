"""Battery model of the fleet (ground truth the SYS_STATUS / BATTERY_STATUS builders report)."""

from __future__ import annotations

import numpy as np


class BatteryBank:
    """Battery of N vehicles: ``consumed += I dt`` with I = hover current when the motors run.

    Voltage of a 4S pack ``V = 4 (3.5 + 0.7 r)`` with remaining fraction ``r = 1 − consumed/capacity``.
    """

    HOVER_A = 12.0
    IDLE_A = 0.5
    CELLS = 4

    def __init__(self, n: int, capacity_mah: float = 5000.0) -> None:
        self.capacity_mah = np.full(n, float(capacity_mah))
        self.consumed_mah = np.zeros(n)
        self.current_a = np.zeros(n)

    def step(self, dt_s: float, motors_on: np.ndarray, speed_m_s: np.ndarray) -> None:
        # I = I_hover (1 + 0.02 v) when flying, I_idle otherwise;  consumed += I dt / 3.6 (mAh)
        self.current_a = np.where(motors_on, self.HOVER_A * (1.0 + 0.02 * speed_m_s), self.IDLE_A)
        self.consumed_mah += self.current_a * dt_s / 3.6

    def remaining(self, i: int) -> float:
        cap = self.capacity_mah[i]
        return float(np.clip(1.0 - self.consumed_mah[i] / cap, 0.0, 1.0)) if cap > 0 else 1.0

    def voltage_mv(self, i: int) -> int:
        return int(self.CELLS * (3.5 + 0.7 * self.remaining(i)) * 1000)

"""Energy stored in the machine, and the running account of energy moved.

Balance, in every mode: d/dt [1/2 I1 w1^2 + 1/2 I3 w3^2 + 1/2 k delta^2]
= Tin w1 - Tout w3 - b (w2 - w3)^2. The plant integrates the right-hand
side exactly per segment, so ``residual`` is rounding alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from .modes import TH2, TH3, W1, W3, FloatArray
from .params import Parameters


class StoredEnergy(NamedTuple):
    """Energy held by each element [J]."""

    flywheel: float
    output: float
    spring: float

    @property
    def total(self) -> float:
        return self.flywheel + self.output + self.spring


def stored_energy(p: Parameters, x: FloatArray) -> StoredEnergy:
    delta = float(x[TH2] - x[TH3])
    return StoredEnergy(
        flywheel=0.5 * p.flywheel_inertia * float(x[W1]) ** 2,
        output=0.5 * p.output_inertia * float(x[W3]) ** 2,
        spring=0.5 * p.spring_rate * delta * delta,
    )


@dataclass
class EnergyLedger:
    """Cumulative work and losses since the plant's initial state [J]."""

    initial: StoredEnergy
    input_work: float = 0.0   # integral of Tin w1
    load_work: float = 0.0    # integral of Tout w3 (energy delivered to the load)
    dissipated: float = 0.0   # integral of b (w2 - w3)^2 (damper)
    parameter_steps: float = 0.0  # stored-energy jumps from runtime parameter changes

    def residual(self, now: StoredEnergy) -> float:
        """(stored now - stored initially) - (input - load - dissipated + steps) [J]."""
        return (now.total - self.initial.total) - (
            self.input_work - self.load_work - self.dissipated + self.parameter_steps)

    def relative_residual(self, now: StoredEnergy) -> float:
        """Residual over the largest energy term of the account (dimensionless)."""
        scale = max(abs(self.initial.total), abs(now.total), abs(self.input_work),
                    abs(self.load_work), abs(self.dissipated), 1e-300)
        return self.residual(now) / scale

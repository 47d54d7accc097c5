"""What a PWM period did: mode changes, and the exact figures of each closed period.

:func:`make_report` is the one place a :class:`PeriodReport` is built,
from the period's exact integrals; the sequential path folds its pieces
into a :class:`PeriodAccumulator` first, the batch path
(:mod:`.speculative`) has its integrals from vectorized quadrature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .commands import PwmCommand
from .energy import StoredEnergy
from .modes import Mode


class ModeChange(NamedTuple):
    """A change of mode at an exact simulated time [s]."""

    time: float
    previous: Mode
    mode: Mode
    cause: str  # "command", "switch_off", "period", "ratchet_release", "ratchet_lock", ...


class PeriodReport(NamedTuple):
    """Exact figures of one closed PWM period."""

    period_index: int
    start: float            # [s]
    duration: float         # [s]
    command: PwmCommand     # what was applied
    integral_torque: float  # integral of y dt [N*m*s]
    integral_torque_sq: float  # integral of y^2 dt [N^2*m^2*s]
    peak_torque: float      # max y [N*m]
    min_torque: float       # min y [N*m]
    tracking_error: float   # sqrt(integral of (y - reference)^2 dt) [N*m*s^0.5]
    input_work: float       # [J]
    load_work: float        # [J]
    dissipated: float       # damper [J]
    stored_start: StoredEnergy
    stored_end: StoredEnergy
    mode_changes: int

    @property
    def mean_torque(self) -> float:
        return self.integral_torque / self.duration

    @property
    def rms_error(self) -> float:
        """RMS of y - reference over the period [N*m]."""
        return self.tracking_error / math.sqrt(self.duration)


def make_report(index: int, start: float, duration: float, command: PwmCommand, int_y: float, int_y2: float,
                peak: float, low: float, input_work: float, load_work: float, dissipated: float,
                stored_start: StoredEnergy, stored_end: StoredEnergy, mode_changes: int) -> PeriodReport:
    """The report of a closed period; the tracking error follows from the torque integrals.

    ||y - T||^2 = int y^2 - 2 T int y + T^2 duration, with T the command's reference.
    """
    ref = command.torque_reference
    err_sq = int_y2 - 2.0 * ref * int_y + ref * ref * duration
    # tuple.__new__ skips NamedTuple's Python-level constructor: the batch path
    # builds thousands of these (same objects, a third of the cost).
    return tuple.__new__(PeriodReport, (
        index, start, duration, command, int_y, int_y2, peak, low,
        math.sqrt(err_sq) if err_sq > 0.0 else 0.0, input_work, load_work, dissipated,
        stored_start, stored_end, mode_changes))


@dataclass
class PeriodAccumulator:
    """The running integrals of the period in progress (summed piece by piece)."""

    start: float
    stored_start: StoredEnergy
    int_y: float = 0.0
    int_y2: float = 0.0
    peak: float = -math.inf
    low: float = math.inf
    input_work: float = 0.0
    load_work: float = 0.0
    dissipated: float = 0.0
    mode_changes: int = 0

    def copy(self) -> PeriodAccumulator:
        return PeriodAccumulator(**self.__dict__)

    def close(self, index: int, duration: float, command: PwmCommand, stored_end: StoredEnergy) -> PeriodReport:
        return make_report(index, self.start, duration, command, self.int_y, self.int_y2, self.peak, self.low,
                           self.input_work, self.load_work, self.dissipated, self.stored_start, stored_end,
                           self.mode_changes)

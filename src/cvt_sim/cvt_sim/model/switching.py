"""What the switches can do: dwell-time and duty limits, and the switching period.

:class:`ActuatorLimits` is the hardware: a clutch or brake cannot be on,
or off, for less than ``min_dwell``, and may be held at most ``max_duty``
of a period. :class:`AdaptivePeriod` chooses the PWM period from the
operating point: while the ratchet holds, the spring unwinds at the output
speed, so the torque falls by about k * |omega3| * period over a period.
Keeping that droop near ``ripple_fraction`` of the torque asks for

    period = ripple_fraction * max(|T|, floor_torque) / (k * |omega3|),

clamped to [min_period, max_period] and rounded down to ``step`` (whole
sample intervals, so every period starts on a sample and holds at least
one). At a standstill the spring does not unwind and the longest period
is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import FieldSpec


@dataclass(frozen=True)
class ActuatorLimits:
    """Switching limits of the clutch and brake (SI units)."""

    min_dwell: float = 0.0   # shortest on and off interval [s] (0: the paper's ideal switch)
    max_duty: float = 1.0    # longest on-time as a fraction of the period [-]

    def __post_init__(self) -> None:
        FieldSpec("min_dwell", "s", "shortest on and off interval", low=0.0, high=1.0).check(self.min_dwell)
        FieldSpec("max_duty", "-", "longest on-time per period", low=0.0, high=1.0,
                  low_inclusive=False).check(self.max_duty)

    def highest(self, period: float) -> float:
        """The longest allowed on-time in a period [s]."""
        top = self.max_duty * period
        return top if top >= period else min(top, period - self.min_dwell)

    def project(self, on_time: float, period: float) -> float:
        """The allowed on-time nearest to ``on_time`` [s].

        Allowed: 0, [min_dwell, period - min_dwell], and the whole period when
        max_duty is 1; a pulse shorter than the dwell rounds to 0 or to the dwell.
        """
        d = self.min_dwell
        on = min(max(on_time, 0.0), self.highest(period))
        if d <= 0.0 or on == 0.0:
            return on
        if on < d:
            return 0.0 if on < 0.5 * d or d > self.highest(period) else d
        if period - d < on < period:
            return period if self.max_duty >= 1.0 and on >= period - 0.5 * d else period - d
        return on

    def allows(self, on_time: float, period: float) -> bool:
        return self.project(on_time, period) == on_time


@dataclass(frozen=True)
class AdaptivePeriod:
    """Period from output speed and torque (see the module text); SI units."""

    min_period: float = 0.01
    max_period: float = 0.05
    step: float = 0.001
    ripple_fraction: float = 0.05
    floor_torque: float = 100.0

    def __post_init__(self) -> None:
        # Names as the controller's parameters; the lower bounds follow the fields before.
        FieldSpec("period_step", "s", "adaptive period step", low=1e-6, high=1.0).check(self.step)
        FieldSpec("min_pwm_period", "s", "shortest adaptive period, >= period_step", low=self.step,
                  high=10.0).check(self.min_period)
        FieldSpec("max_pwm_period", "s", "longest adaptive period, >= min_pwm_period", low=self.min_period,
                  high=10.0).check(self.max_period)
        FieldSpec("ripple_fraction", "-", "aimed torque droop per period", low=0.0, high=1.0,
                  low_inclusive=False).check(self.ripple_fraction)
        FieldSpec("floor_torque", "N*m", "least torque the droop is taken of", low=0.0,
                  low_inclusive=False).check(self.floor_torque)

    def period(self, output_speed: float, torque: float, spring_rate: float, *, floor: float = 0.0) -> float:
        """The PWM period [s] for output speed [rad/s] and reference torque [N*m].

        ``floor`` [s]: a shortest period on top of min_period (a real-time
        controller's solve time), rounded up to whole steps.
        """
        unwind = spring_rate * abs(output_speed)  # torque lost per second while held [N*m/s]
        want = math.inf if unwind == 0.0 else self.ripple_fraction * max(abs(torque), self.floor_torque) / unwind
        p = min(max(want, self.min_period), self.max_period)
        # Whole steps on the nanosecond grid, never below min_period.
        step_ns = round(self.step * 1e9)
        n = max(math.floor(round(p * 1e9) / step_ns + 1e-9), math.ceil(round(self.min_period * 1e9) / step_ns - 1e-9))
        if n * step_ns < floor * 1e9:
            return min(math.ceil(round(floor * 1e9) / step_ns) * step_ns / 1e9, self.max_period)
        return n * step_ns / 1e9

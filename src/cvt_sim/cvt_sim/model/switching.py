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

# The limits and the adaptive period as settings (the controller's parameters), each with its range.
LIMIT_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("min_dwell", "s", "shortest clutch or brake on and off interval; 0 = the paper's ideal switch",
              low=0.0, high=1.0, default=0.0, read_only=True),
    FieldSpec("max_duty", "-", "longest on-time, fraction of the period", low=0.0, high=1.0, low_inclusive=False,
              default=1.0, read_only=True),
)
PERIOD_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("min_pwm_period", "s", "adaptive period: shortest, >= period_step and >= the plant's sample "
              "interval", low=1e-6, high=10.0, default=0.01, read_only=True, attr="min_period"),
    FieldSpec("max_pwm_period", "s", "adaptive period: longest, >= min_pwm_period", low=1e-6, high=10.0,
              default=0.05, read_only=True, attr="max_period"),
    FieldSpec("period_step", "s", "adaptive period: whole multiples of this (the plant's sample interval)",
              low=1e-6, high=1.0, default=0.001, read_only=True, attr="step"),
    FieldSpec("ripple_fraction", "-", "adaptive period: aimed droop of the torque per period, fraction of |T|",
              low=0.0, high=1.0, low_inclusive=False, default=0.05, read_only=True),
    FieldSpec("floor_torque", "N*m", "adaptive period: the least torque the droop is taken of", low=0.0,
              low_inclusive=False, default=100.0, read_only=True),
)


def _checked(record: object, table: tuple[FieldSpec, ...]) -> None:
    for spec in table:
        spec.check(getattr(record, spec.attr or spec.name))


@dataclass(frozen=True)
class ActuatorLimits:
    """Switching limits of the clutch and brake (SI units); ranges: :data:`LIMIT_FIELDS`."""

    min_dwell: float = 0.0   # shortest on and off interval [s] (0: the paper's ideal switch)
    max_duty: float = 1.0    # longest on-time as a fraction of the period [-]

    def __post_init__(self) -> None:
        _checked(self, LIMIT_FIELDS)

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
    """Period from output speed and torque (see the module text); SI units; ranges: :data:`PERIOD_FIELDS`."""

    min_period: float = 0.01
    max_period: float = 0.05
    step: float = 0.001
    ripple_fraction: float = 0.05
    floor_torque: float = 100.0

    def __post_init__(self) -> None:
        _checked(self, PERIOD_FIELDS)
        # And each bound against the one before (names as the controller's parameters).
        if self.min_period < self.step:
            raise ValueError(f"min_pwm_period = {self.min_period!r} is out of range: allowed [period_step = "
                             f"{self.step!r}, 10.0] [s]")
        if self.max_period < self.min_period:
            raise ValueError(f"max_pwm_period = {self.max_period!r} is out of range: allowed [min_pwm_period = "
                             f"{self.min_period!r}, 10.0] [s]")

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

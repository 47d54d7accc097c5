"""PWM commands: what the actuators do over each switching period."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .modes import Actuator
from .params import FIELD_BY_NAME
from .refusal import Refusal, RefusalKind


@dataclass(frozen=True)
class PwmCommand:
    """One PWM setting, kept from the next period boundary until replaced.

    The actuator is on for ``on_time`` seconds at the start of every period
    of ``period`` seconds, then off. ``torque_reference`` [N*m] is the spring
    torque the command aims at; it only feeds the tracking-error report.
    """

    actuator: Actuator = Actuator.NONE
    on_time: float = 0.0
    period: float = 0.05
    torque_reference: float = 0.0
    _period_ns: int = field(init=False, repr=False, compare=False, default=0)

    def __post_init__(self) -> None:
        """Every field checked; a bad one raises a :class:`Refusal` naming it and its range."""
        try:
            object.__setattr__(self, "actuator", Actuator(self.actuator))
        except ValueError:
            allowed = "one of " + ", ".join(f"{a.value} ({a.name.lower()})" for a in Actuator)
            raise Refusal(RefusalKind.VALUE, "actuator", self.actuator, allowed,
                          f"actuator = {self.actuator!r} is not allowed: {allowed}") from None
        try:
            period = FIELD_BY_NAME["pwm_period"].check(self.period)
        except Refusal as exc:
            raise Refusal(RefusalKind.VALUE, "period", exc.value, exc.allowed, str(exc)) from None
        object.__setattr__(self, "period", period)
        on = self.on_time
        if isinstance(on, bool) or not isinstance(on, (int, float)) or not math.isfinite(on) \
                or not 0.0 <= on <= period:
            raise Refusal(RefusalKind.VALUE, "on_time", on, f"[0, period = {period!r}] [s]")
        object.__setattr__(self, "on_time", float(on))
        ref = self.torque_reference
        if isinstance(ref, bool) or not isinstance(ref, (int, float)) or not math.isfinite(ref):
            raise Refusal(RefusalKind.VALUE, "torque_reference", ref, "finite numbers [N*m]",
                          f"torque_reference = {ref!r} must be a finite number [N*m]")
        object.__setattr__(self, "torque_reference", float(ref))
        # Computed once: the plant asks for it for every period it runs.
        object.__setattr__(self, "_period_ns", max(1, round(period * 1e9)))

    @classmethod
    def from_duty(cls, actuator: Actuator, duty: float, period: float = 0.05,
                  torque_reference: float = 0.0) -> "PwmCommand":
        """Command from a duty ratio in [0, 1] instead of an on-time."""
        if isinstance(duty, bool) or not isinstance(duty, (int, float)) or not math.isfinite(duty) \
                or not 0.0 <= duty <= 1.0:
            raise ValueError(f"duty = {duty!r} is out of range: allowed [0, 1]")
        period = FIELD_BY_NAME["pwm_period"].check(period)
        return cls(actuator, duty * period, period, torque_reference)

    @property
    def period_ns(self) -> int:
        """The period on ROS's nanosecond grid (what the plant uses)."""
        return self._period_ns

    @property
    def duty(self) -> float:
        return self.on_time / self.period

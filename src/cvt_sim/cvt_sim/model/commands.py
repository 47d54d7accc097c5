"""PWM commands: what the actuators do over each switching period."""

from __future__ import annotations

import math
from collections.abc import Sequence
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


# The joints of a command given as joint positions (sensor_msgs/JointState, the message
# ros2_control's topic-based hardware interfaces publish): each switch's duty over the
# period in [0, 1], and optionally the period itself [s].
SWITCH_JOINTS = {"clutch": Actuator.CLUTCH, "brake": Actuator.BRAKE}
PERIOD_JOINT = "pwm_period"


def command_from_joints(names: Sequence[str], positions: Sequence[float], default_period: float) -> PwmCommand:
    """The command a joint-command message asks for: ``names`` among 'clutch', 'brake' and
    'pwm_period', ``positions`` the duty of each switch in [0, 1] (at most one above 0;
    none: both released) and the period [s] (default ``default_period``).

    A bad message raises a :class:`Refusal` naming the field (``name``,
    ``position[<joint>]``) and what is allowed.
    """
    names, positions = list(names), list(positions)
    allowed_names = ", ".join([*SWITCH_JOINTS, PERIOD_JOINT])
    if len(names) != len(positions) or not names:
        raise Refusal(RefusalKind.VALUE, "position", len(positions), f"one position per name ({len(names)} names)",
                      f"position has {len(positions)} values for {len(names)} names: allowed one per name, "
                      f"names among {allowed_names}")
    values: dict[str, float] = {}
    for name, value in zip(names, positions, strict=True):
        if name not in SWITCH_JOINTS and name != PERIOD_JOINT:
            raise Refusal(RefusalKind.VALUE, "name", name, allowed_names,
                          f"name {name!r} is not a command joint: allowed {allowed_names}")
        if name in values:
            raise Refusal(RefusalKind.VALUE, "name", name, "each joint once", f"name {name!r} appears twice")
        values[name] = value
    period = values.get(PERIOD_JOINT, default_period)
    try:
        period = FIELD_BY_NAME["pwm_period"].check(period)
    except Refusal as exc:
        raise Refusal(RefusalKind.VALUE, f"position[{PERIOD_JOINT}]", exc.value, exc.allowed,
                      f"position[{PERIOD_JOINT}] = {exc.value!r} is out of range: allowed {exc.allowed} [s]") from None
    on = []
    for name, actuator in SWITCH_JOINTS.items():
        duty = values.get(name, 0.0)
        if isinstance(duty, bool) or not isinstance(duty, (int, float)) or not math.isfinite(duty) \
                or not 0.0 <= duty <= 1.0:
            raise Refusal(RefusalKind.VALUE, f"position[{name}]", duty, "[0, 1] (duty over the period)")
        if duty > 0.0:
            on.append((actuator, duty))
    if len(on) > 1:
        raise Refusal(RefusalKind.VALUE, "position", [d for _, d in on], "a duty above 0 for one switch at most",
                      "position: clutch and brake both have a duty above 0: allowed one switch at a time")
    if not on:
        return PwmCommand(Actuator.NONE, 0.0, period)
    actuator, duty = on[0]
    return PwmCommand(actuator, min(duty * period, period), period)

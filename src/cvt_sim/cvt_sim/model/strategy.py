"""The controller's decision, without ROS: one PWM command per period.

:class:`PwmController` is what the ``controller`` node runs and what the
core's closed loop (:mod:`.closedloop`) runs, so both decide alike. It is
handed a model standing at the start of the period to command (the
measured state, advanced exactly to that boundary) and the reference: a
function of time [s] from that boundary to torque [N*m].

- ``threshold``: the paper's rule (Fig. 5), aimed at the present reference;
- ``optimal``: the paper's Optimization I over the one period;
- ``predictive``: :func:`.predictive.solve_horizon` over ``horizon``
  periods of the previewed reference.

Every on-time then obeys :class:`ActuatorLimits`. The period is fixed
(``pwm_period``) or chosen by :class:`AdaptivePeriod`; ``period_mode``
``auto`` adapts it for ``predictive`` only, so the paper's rules run as
the paper ran them.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from .commands import PwmCommand
from .control import optimal_on_time, threshold_on_time
from .modes import W3, Actuator
from .plant import Plant
from .predictive import Plan, PredictiveSettings, actuator_for, solve_horizon
from .switching import ActuatorLimits, AdaptivePeriod

Reference = Callable[[float], float]


class Strategy(enum.Enum):
    THRESHOLD = "threshold"
    OPTIMAL = "optimal"
    PREDICTIVE = "predictive"


class PeriodMode(enum.Enum):
    AUTO = "auto"
    FIXED = "fixed"
    ADAPTIVE = "adaptive"


E = TypeVar("E", bound=enum.Enum)


def parse_enum(kind: type[E], field_name: str, value: str) -> E:
    """The member of ``kind`` with this value, or a ValueError naming the field and the choices."""
    try:
        return kind(value)
    except ValueError:
        allowed = ", ".join(str(m.value) for m in kind)
        raise ValueError(f"{field_name} = {value!r} is not allowed: one of {allowed}") from None


@dataclass
class ControllerSettings:
    strategy: Strategy = Strategy.THRESHOLD
    period_mode: PeriodMode = PeriodMode.AUTO
    threshold_margin: float = 0.01
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    adaptive: AdaptivePeriod = field(default_factory=AdaptivePeriod)
    predictive: PredictiveSettings = field(default_factory=PredictiveSettings)

    @property
    def adapts(self) -> bool:
        if self.period_mode is PeriodMode.AUTO:
            return self.strategy is Strategy.PREDICTIVE
        return self.period_mode is PeriodMode.ADAPTIVE


def mean_reference(reference: Reference, a: float, b: float) -> float:
    """Simpson's mean of the reference over [a, b] [N*m]."""
    return (reference(a) + 4.0 * reference(0.5 * (a + b)) + reference(b)) / 6.0


class PwmController:
    """Chooses each period's command; keeps the predictive plan between periods."""

    def __init__(self, settings: ControllerSettings | None = None) -> None:
        self.settings = settings or ControllerSettings()
        self.plan: Plan | None = None
        self.worst_solve_time = 0.0
        self.last_solve_time = 0.0
        # The shortest adaptive period allowed [s], on top of min_pwm_period. A real-time
        # caller raises it to what its solves take; simulated time needs none.
        self.period_floor = 0.0

    def reset(self) -> None:
        self.plan = None

    def choose_period(self, model: Plant, reference: float, fixed_period: float) -> float:
        s = self.settings
        if not s.adapts:
            return fixed_period
        return s.adaptive.period(float(model.state[W3]), reference, model.params.spring_rate,
                                 floor=self.period_floor)

    def decide(self, model: Plant, reference: Reference, fixed_period: float) -> PwmCommand:
        """The command for the period starting where ``model`` stands."""
        t0 = time.perf_counter()
        s = self.settings
        now_ref = reference(0.0)
        period = self.choose_period(model, now_ref, fixed_period)
        if s.strategy is Strategy.PREDICTIVE:
            refs = [mean_reference(reference, j * period, (j + 1) * period) for j in range(s.predictive.horizon)]
            warm = None
            if self.plan is not None and self.plan.period == period and len(self.plan.on_times) > 1:
                warm = [*self.plan.on_times[1:], self.plan.on_times[-1]]
                warm = [w if actuator_for(r) is not Actuator.NONE else 0.0 for w, r in zip(warm, refs, strict=True)]
            self.plan = solve_horizon(model, refs, period, limits=s.limits, settings=s.predictive, warm=warm)
            cmd = self.plan.command(0)
        else:
            cmd = self._single(model, now_ref, period)
        self.last_solve_time = time.perf_counter() - t0
        self.worst_solve_time = max(self.worst_solve_time, self.last_solve_time)
        return cmd

    def _single(self, model: Plant, ref: float, period: float) -> PwmCommand:
        s = self.settings
        actuator = actuator_for(ref)
        if actuator is Actuator.NONE:
            return PwmCommand(Actuator.NONE, 0.0, period, 0.0)
        if s.strategy is Strategy.OPTIMAL:
            on, _ = optimal_on_time(model, ref, period=period, actuator=actuator, grid=24,
                                    max_on_time=s.limits.highest(period))
        else:
            on = threshold_on_time(model, ref, margin=s.threshold_margin, period=period, actuator=actuator)
        return PwmCommand(actuator, s.limits.project(on, period), period, ref)

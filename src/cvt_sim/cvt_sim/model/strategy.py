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
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from .commands import PwmCommand
from .control import optimal_on_time, threshold_on_time
from .modes import W3, Actuator
from .params import FieldSpec, settings_from
from .plant import Plant
from .predictive import PREDICTIVE_FIELDS, Plan, PredictiveSettings, actuator_for, solve_horizon
from .switching import LIMIT_FIELDS, PERIOD_FIELDS, ActuatorLimits, AdaptivePeriod

Reference = Callable[[float], float]


class Strategy(enum.Enum):
    THRESHOLD = "threshold"
    OPTIMAL = "optimal"
    PREDICTIVE = "predictive"


class PeriodMode(enum.Enum):
    AUTO = "auto"
    FIXED = "fixed"
    ADAPTIVE = "adaptive"


# The controller's own settings (the limits', period's and search's tables come on top).
CONTROLLER_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("strategy", "", "on-time rule", kind=str, choices=tuple(m.value for m in Strategy), default="threshold"),
    FieldSpec("period_mode", "", "PWM period: fixed (pwm_period), adaptive, or auto (adaptive for the strategies "
              "that adapt it)", kind=str, choices=tuple(m.value for m in PeriodMode), default="auto", read_only=True),
    FieldSpec("threshold_margin", "-", "threshold rule: switch off at (1 + margin) * |T|", low=0.0, high=1.0,
              default=0.01),
)


class Capabilities(NamedTuple):
    """What a strategy reads and how the controller serves it: one row of :data:`CAPABILITIES`."""

    looks_ahead: bool     # aims at the previewed reference over its horizon (else the present value)
    adapts_period: bool   # period_mode 'auto' adapts the period for it
    multi_period: bool    # plans PredictiveSettings.horizon periods (else one)
    decide: Callable[[PwmController, Plant, Reference, float], PwmCommand]  # (ctrl, model, reference, period)


@dataclass
class ControllerSettings:
    strategy: Strategy = Strategy.THRESHOLD
    period_mode: PeriodMode = PeriodMode.AUTO
    threshold_margin: float = 0.01
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    adaptive: AdaptivePeriod = field(default_factory=AdaptivePeriod)
    predictive: PredictiveSettings = field(default_factory=PredictiveSettings)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> ControllerSettings:
        """From parameters keyed by name (CONTROLLER, LIMIT, PERIOD and PREDICTIVE_FIELDS); missing: defaults."""
        own = settings_from(CONTROLLER_FIELDS, values)
        return cls(strategy=Strategy(own["strategy"]), period_mode=PeriodMode(own["period_mode"]),
                   threshold_margin=own["threshold_margin"],
                   limits=ActuatorLimits(**settings_from(LIMIT_FIELDS, values)),
                   adaptive=AdaptivePeriod(**settings_from(PERIOD_FIELDS, values)),
                   predictive=PredictiveSettings(**settings_from(PREDICTIVE_FIELDS, values)))

    @property
    def capabilities(self) -> Capabilities:
        return CAPABILITIES[self.strategy]

    @property
    def adapts(self) -> bool:
        if self.period_mode is PeriodMode.AUTO:
            return self.capabilities.adapts_period
        return self.period_mode is PeriodMode.ADAPTIVE

    @property
    def reference_horizon(self) -> float:
        """How far ahead of the next boundary a decision reads the reference [s]."""
        periods = self.predictive.horizon if self.capabilities.multi_period else 1
        return self.adaptive.max_period * periods


def _constant(value: float) -> Reference:
    return lambda tau: value


# fit_horizon: the decisions over which the guard's hold on the period is counted, and the share
# of them it must have held the period above the adaptive rule's choice for the horizon to drop.
FIT_WINDOW = 50
FIT_SHARE = 0.5


def mean_reference(reference: Reference, a: float, b: float) -> float:
    """Simpson's mean of the reference over [a, b] [N*m]."""
    return (reference(a) + 4.0 * reference(0.5 * (a + b)) + reference(b)) / 6.0


class PwmController:
    """Chooses each period's command; keeps the predictive plan between periods."""

    def __init__(self, settings: ControllerSettings | None = None) -> None:
        self.settings = settings or ControllerSettings()
        self.plan: Plan | None = None
        # The last answers [s] (optimal; predictive: the pulses sent), newest first, and their actuator
        self.recent_on: tuple[Actuator, list[float]] = (Actuator.NONE, [])
        self.worst_solve_time = 0.0
        self.last_solve_time = 0.0  # the last decision's wall time [s]
        self.last_solve_cpu = 0.0   # and its thread's CPU time [s]: the rest waited for a CPU
        # The shortest adaptive period allowed [s], on top of min_pwm_period. A real-time
        # caller raises it to what its solves take; simulated time needs none.
        self.period_floor = 0.0
        # predictive: the horizon in use (fit_horizon may lower it), and whether the floor
        # held each of the last decisions' periods above the adaptive rule's choice.
        self.horizon = self.settings.predictive.horizon
        self.held: deque[bool] = deque(maxlen=FIT_WINDOW)
        self.guard_held = 0  # decisions whose period the floor lengthened, in all

    def fit_horizon(self) -> bool:
        """Lower the predictive horizon by one where the period floor held the period above the
        adaptive rule's choice in more than FIT_SHARE of the last FIT_WINDOW decisions: a shorter
        horizon solves in a fraction of the time, so the periods the rule wants come back. True
        when it did (the caller's solve times then change). It is not raised again: the machine
        that could not hold it is the same."""
        s = self.settings
        if not (s.capabilities.multi_period and s.predictive.fit_horizon) or self.horizon <= 1:
            return False
        if len(self.held) < FIT_WINDOW or sum(self.held) <= FIT_SHARE * FIT_WINDOW:
            return False
        self.horizon -= 1
        self.held.clear()
        self.plan = None
        return True

    def reset(self) -> None:
        self.plan = None
        self.recent_on = (Actuator.NONE, [])

    def warm_up(self, model: Plant) -> None:
        """Decide once for a drive and a brake from a copy of ``model``, then forget it: the first
        real solve then pays no first-call costs (a real-time caller sizes its period by its solves)."""
        for ref in (0.5 * model.params.max_spring_torque, -0.5 * model.params.max_spring_torque):
            self.decide(model.clone(), _constant(ref), model.command.period)
        self.reset()
        self.worst_solve_time = self.last_solve_time = 0.0

    def choose_period(self, model: Plant, reference: float, fixed_period: float) -> float:
        s = self.settings
        if not s.adapts:
            return fixed_period
        w3, k = float(model.state[W3]), model.params.spring_rate
        period = s.adaptive.period(w3, reference, k, floor=self.period_floor)
        if self.period_floor > 0.0:
            lengthened = period > s.adaptive.period(w3, reference, k)
            self.held.append(lengthened)
            self.guard_held += lengthened
        return period

    def decide(self, model: Plant, reference: Reference, fixed_period: float) -> PwmCommand:
        """The command for the period starting where ``model`` stands."""
        t0, cpu0 = time.perf_counter(), time.thread_time()
        period = self.choose_period(model, reference(0.0), fixed_period)
        cmd = self.settings.capabilities.decide(self, model, reference, period)
        self.last_solve_time = time.perf_counter() - t0
        self.last_solve_cpu = time.thread_time() - cpu0
        self.worst_solve_time = max(self.worst_solve_time, self.last_solve_time)
        return cmd


def _one_period(ctrl: PwmController, model: Plant, reference: Reference, period: float,
                rule: Callable[[Plant, float, float, Actuator], float]) -> PwmCommand:
    """A one-period rule aimed at the reference's present value, within the actuator limits."""
    ref = reference(0.0)
    actuator = actuator_for(ref)
    if actuator is Actuator.NONE:
        return PwmCommand(Actuator.NONE, 0.0, period, 0.0)
    on = rule(model, ref, period, actuator)
    return PwmCommand(actuator, ctrl.settings.limits.project(on, period), period, ref)


def _threshold(ctrl: PwmController, model: Plant, reference: Reference, period: float) -> PwmCommand:
    margin = ctrl.settings.threshold_margin
    return _one_period(ctrl, model, reference, period,
                       lambda m, ref, p, a: threshold_on_time(m, ref, margin=margin, period=p, actuator=a))


# optimal: a guess's grid spans four times how far that answer moved from the one two periods
# before it (a pulse that alternates between two lengths repeats every other period), and at
# least this [s]: 16 times the 1 ns the search resolves. Beside them, a last grid (1 ns apart)
# on the trend (trend_guess): in steady driving the answers move smoothly, the trend meets the
# next within a few ns, and the search then ends with its first batch.
GUESS_SPAN = 2.5e-7
RECENT_KEPT = 5  # answers kept for the guesses


def trend_guess(recent: Sequence[float]) -> float | None:
    """The next answer of a sequence (the latest first) on its trend: the line through the last
    two, or, where the answers alternate between two lengths (braking), through the last two
    of the same phase; whichever would have foretold the latest answer better."""
    if len(recent) < 2:
        return None
    line = 2.0 * recent[0] - recent[1]
    if len(recent) < 5:
        return line
    by_one = abs(recent[0] - (2.0 * recent[1] - recent[2]))
    by_two = abs(recent[0] - (2.0 * recent[2] - recent[4]))
    return 2.0 * recent[1] - recent[3] if by_two < by_one else line


def _optimal(ctrl: PwmController, model: Plant, reference: Reference, period: float) -> PwmCommand:
    top = ctrl.settings.limits.highest(period)

    def rule(m: Plant, ref: float, p: float, a: Actuator) -> float:
        act, recent = ctrl.recent_on
        if act is not a:
            recent = []
        guesses = [(recent[j], max(4.0 * abs(recent[j] - recent[j + 2]) if j + 2 < len(recent) else 0.0,
                                   GUESS_SPAN)) for j in range(min(2, len(recent)))]
        trend = trend_guess(recent)
        if trend is not None:
            guesses.append((trend, 0.0))  # (half-width 0: a last grid)
        on = optimal_on_time(m, ref, period=p, actuator=a, grid=24, max_on_time=top, guesses=guesses)[0]
        ctrl.recent_on = (a, [on, *recent[:RECENT_KEPT - 1]])
        return on

    return _one_period(ctrl, model, reference, period, rule)


def _predictive(ctrl: PwmController, model: Plant, reference: Reference, period: float) -> PwmCommand:
    s = ctrl.settings
    refs = [mean_reference(reference, j * period, (j + 1) * period) for j in range(ctrl.horizon)]
    warm = None
    if ctrl.plan is not None and ctrl.plan.period == period and len(ctrl.plan.on_times) == len(refs) > 1:
        warm = [*ctrl.plan.on_times[1:], ctrl.plan.on_times[-1]]
        warm = [w if actuator_for(r) is not Actuator.NONE else 0.0 for w, r in zip(warm, refs, strict=True)]
    act, recent = ctrl.recent_on
    trend: list[float | None] = []
    if len(recent) >= 2:  # the line through the last two answers, over the periods that act the same way
        step = recent[0] - recent[1]
        trend = [recent[0] + (j + 1) * step if actuator_for(r) is act else None for j, r in enumerate(refs)]
    ctrl.plan = solve_horizon(model, refs, period, limits=s.limits, settings=s.predictive, warm=warm, trend=trend)
    first = ctrl.plan.command(0)
    kept = recent if first.actuator is act else []
    ctrl.recent_on = (first.actuator, [first.on_time, *kept[:RECENT_KEPT - 1]] if first.on_time > 0.0 else [])
    return first


# The strategies: a new one adds its enum member, its module and its row here.
CAPABILITIES: dict[Strategy, Capabilities] = {
    Strategy.THRESHOLD: Capabilities(looks_ahead=False, adapts_period=False, multi_period=False, decide=_threshold),
    Strategy.OPTIMAL: Capabilities(looks_ahead=False, adapts_period=False, multi_period=False, decide=_optimal),
    Strategy.PREDICTIVE: Capabilities(looks_ahead=True, adapts_period=True, multi_period=True, decide=_predictive),
}

"""Receding-horizon choice of on-times over several PWM periods.

From the predicted state at the next period start, choose on-times
u_1..u_N for the next N periods minimising the predicted

    J = sum_j integral over period j of (y - r_j)^2 dt,

r_j the reference averaged over period j (a preview of the reference, not
just its present value), subject to the actuator limits (u_j = 0 or
min_dwell <= u_j <= the highest allowed on-time) and to the spring's
capacity (no pulse may wind the spring past ``max_spring_torque``: the
search stops at the on-time that would reach it). Only u_1 is sent; the
rest warm-starts the next solve.

Predictions are the exact model's (one :class:`Plant` run per candidate),
so ratchet releases and an emptied flywheel are in the prediction. The
search is coordinate descent: each u_j in turn by bounded Brent over its
interval, compared with u_j = 0 (skip the pulse, which the dwell limit
makes worth having). A terminal cost (one more period under the threshold
rule) keeps the plan from deferring pulses past the horizon. Each candidate is scored on the periods it affects
only (the prefix state is cached), N(N+1)/2 period runs per pass point.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from scipy.optimize import minimize_scalar

from .commands import PwmCommand
from .control import threshold_on_time
from .modes import Actuator
from .plant import Plant
from .switching import ActuatorLimits


@dataclass(frozen=True)
class PredictiveSettings:
    """Horizon and search effort of the predictive strategy."""

    horizon: int = 2          # periods optimised together
    passes: int = 1           # coordinate-descent sweeps per solve
    xatol: float = 1e-7       # on-time resolution of the search [s] (0.2 N*m of winding at 2000 rad/s)
    max_evaluations: int = 20  # Brent evaluations per bracket

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 1 <= self.horizon <= 20):
            raise ValueError(f"horizon = {self.horizon!r} is out of range: allowed integers [1, 20] [periods]")
        if not (isinstance(self.passes, int) and 1 <= self.passes <= 10):
            raise ValueError(f"passes = {self.passes!r} is out of range: allowed integers [1, 10]")


@dataclass
class Plan:
    """A solved horizon: the on-times, what they were aimed at and what it cost."""

    on_times: list[float]
    actuators: list[Actuator]
    references: list[float]   # per-period mean reference [N*m]
    period: float             # [s]
    cost: float               # predicted J [N^2*m^2*s]
    solve_time: float         # wall time of the solve [s]
    evaluations: int = 0      # period predictions run

    def command(self, j: int = 0) -> PwmCommand:
        return PwmCommand(self.actuators[j], self.on_times[j], self.period, self.references[j])


def actuator_for(reference: float) -> Actuator:
    if reference > 0.0:
        return Actuator.CLUTCH
    if reference < 0.0:
        return Actuator.BRAKE
    return Actuator.NONE


def solve_horizon(model: Plant, references: list[float], period: float, *,
                  limits: ActuatorLimits | None = None, settings: PredictiveSettings | None = None,
                  warm: list[float] | None = None) -> Plan:
    """Minimise the predicted tracking error over ``len(references)`` periods of ``period`` [s].

    ``model`` stands at the first period's start (it is not changed);
    ``references`` [N*m] are the per-period mean references; ``warm`` an
    earlier plan's on-times to start from.
    """
    t_start = time.perf_counter()
    limits = limits or ActuatorLimits()
    settings = settings or PredictiveSettings()
    n = len(references)
    acts = [actuator_for(r) for r in references]
    cap = model.params.max_spring_torque
    evals = 0

    def run(start: Plant, j: int, ons: list[float]) -> tuple[float, Plant]:
        """Cost of periods j.. from ``start`` with on-times ``ons`` (for j, j+1, ...), and the end plant."""
        nonlocal evals
        p = start.clone()
        cmds = [PwmCommand(acts[j + i], on if acts[j + i] is not Actuator.NONE else 0.0, period, references[j + i])
                for i, on in enumerate(ons)]
        reps = p.run_periods(cmds).periods
        evals += len(cmds)
        total = sum(r.tracking_error ** 2 for r in reps)
        if j + len(ons) == n and acts[-1] is not Actuator.NONE:
            total += tail(p)
        return total, p

    def tail(end: Plant) -> float:
        """The terminal cost: one more period under the threshold rule from the horizon's end.

        Without it the horizon's last pulse shows its cost but not its benefit,
        and the plan keeps deferring pulses past its end.
        """
        nonlocal evals
        p = end.clone()
        u = threshold_on_time(p, references[-1], margin=0.0, period=period, actuator=acts[-1])
        u = limits.project(min(u, limits.highest(period)), period)
        evals += 1
        rep = p.run_periods([PwmCommand(acts[-1], u, period, references[-1])]).periods[0]
        return float(rep.tracking_error ** 2)

    top_ref = max(abs(r) for r in references)

    def highest(start: Plant, j: int) -> float:
        """Longest on-time worth searching in period j: the limits, and a torque bound.

        No pulse may wind the spring past its capacity, and none that winds it
        past twice the largest reference (plus a margin) can lower the error:
        the search stops at the on-time (an exact root) that reaches either.
        A pulse that never gets there (an emptied flywheel) may use the limit.
        """
        if acts[j] is Actuator.NONE:
            return 0.0
        bound = min(cap, 2.0 * top_ref + 0.1 * cap)
        reach = threshold_on_time(start, math.copysign(bound, references[j]), margin=0.0, period=period,
                                  actuator=acts[j])
        return min(limits.highest(period), reach)

    def interior(j: int, start: Plant, rest: list[float]) -> list[tuple[float, float]]:
        """(cost, u) of the best pulse in [min_dwell, highest] for period j, and of the highest."""
        lo, hi = limits.min_dwell, highest(start, j)
        if hi <= 0.0 or hi < lo:
            return []

        def cost(u: float) -> float:
            return run(start, j, [u, *rest])[0]

        out = [(cost(hi), hi)]
        if hi - lo <= settings.xatol:
            return out
        # The minimum lies near the on-time that just reaches the reference (an
        # exact root, cheap): search around it first, the whole interval only if
        # the minimum sits on that bracket's edge.
        reach = threshold_on_time(start, references[j], margin=0.0, period=period, actuator=acts[j])
        a, b = max(lo, 0.5 * reach, 0.0), min(hi, 2.0 * max(reach, lo) + lo)
        brackets = [(a, b), (max(lo, 0.0), hi)] if lo <= a < b <= hi and (a, b) != (lo, hi) else [(max(lo, 0.0), hi)]
        for a, b in brackets:
            res = minimize_scalar(cost, bounds=(a, b), method="bounded",
                                  options={"xatol": settings.xatol, "maxiter": settings.max_evaluations})
            x = float(res.x)
            out.append((float(res.fun), limits.project(x, period)))
            edge = 0.02 * (b - a)
            if (x - a > edge or a <= lo) and (b - x > edge or b >= hi):
                break
        return out

    def descend(plan: list[float], first: int) -> tuple[float, list[float]]:
        """Coordinate descent over periods first.. (settings.passes sweeps); (cost from first, plan)."""
        plan = list(plan)
        starts: list[Plant] = [prefix_at(first, plan)]
        for i in range(first, n - 1):
            starts.append(run(starts[-1], i, [plan[i]])[1])
        best = run(starts[0], first, plan[first:])[0]
        for _ in range(settings.passes):
            for j in range(first, n):
                if acts[j] is Actuator.NONE:
                    continue
                start = starts[j - first]
                head = run(starts[0], first, plan[first:j])[0] if j > first else 0.0
                rest = plan[j + 1:]
                cands = [(run(start, j, [0.0, *rest])[0], 0.0), *interior(j, start, rest)]
                c, u = min(cands)
                if head + c < best:
                    plan[j], best = u, head + c
                    for i in range(j, n - 1):
                        starts[i + 1 - first] = run(starts[i - first], i, [plan[i]])[1]
        return best, plan

    prefixes: dict[tuple[float, ...], Plant] = {(): model}

    def prefix_at(j: int, plan: list[float]) -> Plant:
        key = tuple(plan[:j])
        if key not in prefixes:
            prefixes[key] = run(prefix_at(j - 1, plan), j - 1, [plan[j - 1]])[1]
        return prefixes[key]

    # Start: the warm plan, else the threshold rule period by period.
    plan: list[float] = []
    for j in range(n):
        start = prefix_at(j, plan)
        if acts[j] is Actuator.NONE:
            u = 0.0
        elif warm is not None and j < len(warm):
            u = warm[j]
        else:
            u = threshold_on_time(start, references[j], margin=0.0, period=period, actuator=acts[j])
        plan.append(limits.project(min(u, highest(start, j)), period) if acts[j] is not Actuator.NONE else 0.0)

    # Pulse now or wait? The two branches of the first period, each with the
    # rest re-optimised: coordinate descent alone gets stuck between them.
    branches: list[tuple[float, list[float]]] = []
    if acts[0] is Actuator.NONE:
        branches.append(descend(plan, 0))
    else:
        pulses = interior(0, model, plan[1:])
        for u0 in [0.0] + ([min(pulses)[1]] if pulses else []):
            trial = [u0, *plan[1:]]
            if n > 1:
                rest_cost, trial = descend(trial, 1)
                branches.append((run(model, 0, [u0])[0] + rest_cost, trial))
            else:
                branches.append((run(model, 0, trial)[0], trial))
    best, plan = min(branches)
    return Plan(plan, acts, list(references), period, best, time.perf_counter() - t_start, evals)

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

Predictions are the exact model's, so ratchet releases and an emptied
flywheel are in them: the candidates of one on-time are predicted together
(:mod:`.batch`), and a candidate with a state event the batch does not
model is run on a :class:`Plant`. The search is coordinate descent: each
u_j in turn over its interval, by a grid and then finer grids around its
best point (each one batch) down to ``xatol``, compared with u_j = 0 (skip
the pulse, which the dwell limit makes worth having). ``terminal_periods``
more periods under the threshold rule can be added to the cost, a terminal
cost against deferring pulses past the horizon; none is the default, since
in the closed loop each one made the tracking worse and the solve slower
(docs/control.md). Each candidate is scored on the periods it affects only
(the prefix state is cached).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import roadload
from .batch import BoolArray, predict_periods, threshold_on_times
from .commands import PwmCommand
from .control import minimize_on_grids, threshold_on_time
from .modes import N_AUG, TOUT, W3, Actuator, FloatArray
from .params import FieldSpec
from .plant import Plant
from .switching import ActuatorLimits

# The search's settings (horizon is the controller's parameter), each with its range.
PREDICTIVE_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("horizon", "periods", "predictive: periods optimised together", low=1, high=20, kind=int, default=2,
              read_only=True),
    FieldSpec("passes", "", "predictive: coordinate-descent sweeps per solve", low=1, high=10, kind=int, default=1,
              read_only=True),
    FieldSpec("xatol", "s", "predictive: on-time resolution of the search", low=0.0, high=1e-3, low_inclusive=False,
              default=1e-7, read_only=True),
    FieldSpec("max_evaluations", "", "predictive: refining grids per on-time search, at most", low=1, high=1000,
              kind=int, default=20, read_only=True),
    FieldSpec("terminal_periods", "periods", "predictive: periods under the threshold rule after the horizon that "
              "the cost also counts (0: none)", low=0, high=4, kind=int, default=0, read_only=True),
    FieldSpec("fit_horizon", "", "predictive: lower the horizon by one (to 1 at least) where the solves' guard "
              "held the period above the adaptive rule's choice in most of the last 50 decisions (real time)",
              kind=bool, default=True, read_only=True),
)
GRID = 24  # cells of an on-time search's first grid
GUESS_CELLS = 64  # half-width of the grid around the plan's on-time, in xatol (it moves little per period)


@dataclass(frozen=True)
class PredictiveSettings:
    """Horizon and search effort of the predictive strategy."""

    horizon: int = 2          # periods optimised together
    passes: int = 1           # coordinate-descent sweeps per solve
    xatol: float = 1e-7       # on-time resolution of the search [s] (0.2 N*m of winding at 2000 rad/s)
    max_evaluations: int = 20  # refining grids per on-time search, at most
    terminal_periods: int = 0  # threshold-rule periods after the horizon in the cost (see tail)
    fit_horizon: bool = True   # a shorter horizon where the solve guard holds the period up (PwmController)

    def __post_init__(self) -> None:
        for spec in PREDICTIVE_FIELDS:
            spec.check(getattr(self, spec.attr or spec.name))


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
                  warm: list[float] | None = None, trend: Sequence[float | None] = ()) -> Plan:
    """Minimise the predicted tracking error over ``len(references)`` periods of ``period`` [s].

    ``model`` stands at the first period's start (it is not changed);
    ``references`` [N*m] are the per-period mean references; ``warm`` an
    earlier plan's on-times to start from; ``trend`` a foretold on-time [s] per
    period (None: none), each searched on a last grid in its period's first batch:
    where it holds the minimum, that search ends there.
    """
    t_start = time.perf_counter()
    search = _HorizonSearch(model, references, period, limits or ActuatorLimits(), settings or PredictiveSettings(),
                            trend)
    best, plan = search.solve(warm)
    return Plan(plan, search.acts, list(references), period, best, time.perf_counter() - t_start, search.evals)


@dataclass(eq=False)
class _Prefix:
    """Where a plan prefix ends: its last period's cost, the state there, and the plant there,
    run only where a candidate after it must be predicted the sequential way."""

    cost: float               # its last period's ∫(y - r)² [N^2*m^2*s]
    state: FloatArray         # the augmented state at its end
    plant: Plant | None       # the plant there (None until needed)
    parent: _Prefix | None = None
    j: int = -1               # its last period's index in the horizon (the root: -1)
    on: float = 0.0           # and on-time [s]
    high: float | None = None  # the next period's on-time bound [s] (_HorizonSearch.highest)


class _HorizonSearch:
    """One solve: the exact predictions it runs, cached by plan prefix, and the descent over them."""

    def __init__(self, model: Plant, references: list[float], period: float, limits: ActuatorLimits,
                 settings: PredictiveSettings, trend: Sequence[float | None] = ()) -> None:
        self.model = model
        self.trend = list(trend)
        self.references = references
        self.period = period
        self.limits = limits
        self.settings = settings
        self.n = len(references)
        self.acts = [actuator_for(r) for r in references]
        self.cap = model.params.max_spring_torque
        self.top_ref = max(abs(r) for r in references)
        self.evals = 0
        # Each plan prefix's end: one batch prediction (a plant run only where that is not exact).
        self.root = _Prefix(0.0, model.augmented_state(), model)
        self.prefixes: dict[tuple[float, ...], _Prefix] = {(): self.root}
        # The first period of each batch costs() ran, by the prefix it ran from (id): on-times,
        # that period's ∫(y - r)², end states, exact. extend() takes a prefix from them.
        self.firsts: dict[int, list[tuple[FloatArray, FloatArray, FloatArray, BoolArray]]] = {}

    def run(self, start: Plant, j: int, ons: list[float]) -> tuple[float, Plant]:
        """Cost of periods j.. from ``start`` with on-times ``ons`` (for j, j+1, ...), and the end plant;
        the terminal cost counted where they reach the horizon's end."""
        total, p = self.run_plain(start, j, ons)
        if j + len(ons) == self.n and self.acts[-1] is not Actuator.NONE:
            total += self.tail(p)
        return total, p

    def run_plain(self, start: Plant, j: int, ons: list[float]) -> tuple[float, Plant]:
        """Periods j.. from ``start`` with on-times ``ons`` on the plant, one at a time: their cost
        (no terminal cost) and the end plant."""
        acts, refs = self.acts, self.references
        p = start.clone()
        cmds = [PwmCommand(acts[j + i], on if acts[j + i] is not Actuator.NONE else 0.0, self.period, refs[j + i])
                for i, on in enumerate(ons)]
        reps = p.run_periods(cmds).periods
        self.evals += len(cmds)
        return sum(r.tracking_error ** 2 for r in reps), p

    def tail(self, end: Plant) -> float:
        """The terminal cost: ``terminal_periods`` more periods under the threshold rule from the
        horizon's end (0.0 for none), the last reference held."""
        if not self.settings.terminal_periods:
            return 0.0
        p = end.clone()
        ref, act, period = self.references[-1], self.acts[-1], self.period
        total = 0.0
        for _ in range(self.settings.terminal_periods):
            u = self.tail_on_time(threshold_on_time(p, ref, margin=0.0, period=period, actuator=act))
            self.evals += 1
            total += float(p.run_periods([PwmCommand(act, u, period, ref)]).periods[0].tracking_error ** 2)
        return total

    def tail_on_time(self, reach: float) -> float:
        """The terminal period's on-time from the threshold rule's ``reach`` [s], within the limits."""
        limits, period = self.limits, self.period
        return limits.project(min(reach, limits.highest(period)), period)

    def highest(self, start: _Prefix) -> float:
        """Longest on-time worth searching in the period after ``start``: the limits, and a torque bound.

        No pulse may wind the spring past its capacity, and none that winds it
        past twice the largest reference (plus a margin) can lower the error:
        the search stops at the on-time (an exact root) that reaches either.
        A pulse that never gets there (an emptied flywheel) may use the limit.
        """
        if self.acts[start.j + 1] is Actuator.NONE:
            return 0.0
        self.highests([start])
        assert start.high is not None
        return start.high

    def highests(self, starts: list[_Prefix]) -> None:
        """:meth:`highest` for each of ``starts`` (of one period) not known yet, in one batch scan."""
        todo = list({id(s): s for s in starts if s.high is None}.values())
        if not todo:
            return
        j = todo[0].j + 1
        assert all(s.j + 1 == j for s in todo)
        if self.acts[j] is Actuator.NONE:
            return
        bound = min(self.cap, 2.0 * self.top_ref + 0.1 * self.cap)
        reach = threshold_on_times(self.model.tables, np.array([s.state for s in todo]), self.acts[j], self.period,
                                   math.copysign(bound, self.references[j]), margin=0.0)
        for s, r in zip(todo, reach.tolist(), strict=True):
            s.high = min(self.limits.highest(self.period), r)

    def costs(self, start: _Prefix, j: int, first: FloatArray, rest: list[float]) -> FloatArray:
        """:meth:`run`'s cost for each on-time of ``first`` in period j (``rest`` after it), in one batch.

        Batched (:mod:`.batch`) where the two-piece prediction holds; a candidate with a
        state event in one of its periods is run the sequential way.
        """
        m = first.size
        tables, params, period = self.model.tables, self.model.params, self.period
        z = np.broadcast_to(start.state, (m, N_AUG))
        total = np.zeros(m)
        exact = np.ones(m, dtype=bool)
        ons: list[FloatArray | float] = [first, *rest]
        steps: list[tuple[Actuator, FloatArray | float | None, float]] = [
            (self.acts[j + i], on, self.references[j + i]) for i, on in enumerate(ons)]
        if j + len(ons) == self.n and self.acts[-1] is not Actuator.NONE:
            steps += [(self.acts[-1], None, self.references[-1])] * self.settings.terminal_periods
        for act, on, ref in steps:
            if on is None:  # a terminal period: each candidate's threshold on-time from where it stands
                on = np.array([self.tail_on_time(float(x))
                               for x in threshold_on_times(tables, z, act, period, ref, margin=0.0)])
            b = predict_periods(tables, z, act, np.broadcast_to(on, (m,)), period, ref)
            total += b.error_sq
            exact &= b.exact
            z = b.end
            if params.road_load_active:  # held over each period, updated at its end (as the plant does)
                z[:, TOUT] = roadload.load_torques(params, z[:, W3])
            if on is first:
                self.firsts.setdefault(id(start), []).append((first, b.error_sq, z, b.exact))
        self.evals += m * len(steps)
        for i in np.flatnonzero(~exact).tolist():
            total[i] = self.run(self.plant_at(start), j, [float(first[i]), *rest])[0]
        return total

    def interior(self, j: int, start: _Prefix, rest: list[float], guess: float | None = None,
                 extra: tuple[float, ...] = ()) -> tuple[list[tuple[float, float]], list[float]]:
        """(cost, u) of the best pulse in [min_dwell, highest] for period j, and the costs of the
        on-times ``extra`` (outside that interval or not), taken in the search's first batch.

        A grid over the interval (its ends included), then finer grids around the best
        point down to ``xatol``, each one batch of predictions; ``guess`` (the plan's
        present u) adds a grid around it to the first (:func:`.control.minimize_on_grids`).
        """
        limits, settings, period = self.limits, self.settings, self.period
        lo, hi = max(limits.min_dwell, 0.0), self.highest(start)
        extras = np.array(extra, dtype=float)
        taken: list[float] = []

        def cost(us: FloatArray) -> FloatArray:
            if taken or not extra:
                return self.costs(start, j, us, rest)
            both = self.costs(start, j, np.concatenate([us, extras]), rest)
            taken.extend(both[us.size:].tolist())
            return both[:us.size]

        if hi <= 0.0 or hi < lo:
            return [], (self.costs(start, j, extras, rest).tolist() if extra else [])
        if hi - lo <= settings.xatol:
            return [(float(cost(np.array([hi]))[0]), hi)], taken
        guesses = [] if guess is None or guess <= 0.0 else [(guess, GUESS_CELLS * settings.xatol)]
        foretold = self.trend[j] if j < len(self.trend) else None
        if foretold is not None:
            guesses.append((foretold, 0.0))  # (half-width 0: a last grid)
        x, v = minimize_on_grids(cost, lo, hi, GRID, xatol=settings.xatol, rounds=settings.max_evaluations,
                                 guesses=guesses)
        return [(v, limits.project(x, period))], taken

    def descend(self, plan: list[float], first: int) -> tuple[float, list[float]]:
        """Coordinate descent over periods first.. (settings.passes sweeps); (cost from first, plan).

        Each period's search also prices skipping its pulse and keeping the plan's, in its
        first batch; the periods before it come from the cached prefixes.
        """
        plan = list(plan)
        best: float | None = None
        for _ in range(self.settings.passes):
            for j in range(first, self.n):
                if self.acts[j] is Actuator.NONE:
                    continue
                head = self.chain_cost(first, plan, stop=j)
                pulses, (zero, present) = self.interior(j, self.prefix_at(j, plan), plan[j + 1:], plan[j],
                                                        extra=(0.0, plan[j]))
                if best is None:
                    best = head + present
                c, u = min([(zero, 0.0), *pulses])
                if head + c < best:
                    plan[j], best = u, head + c
        return (self.chain_cost(first, plan) if best is None else best), plan

    def prefix(self, key: tuple[float, ...]) -> _Prefix:
        """The end of the plan prefix ``key``, predicted once per solve (:meth:`extend`)."""
        pre = self.prefixes.get(key)
        if pre is None:
            self.extend(key[:-1], [key[-1]])
            pre = self.prefixes[key]
        return pre

    def extend(self, head: tuple[float, ...], ons: list[float]) -> None:
        """The prefixes ``head`` + (u,) for each u of ``ons`` not known yet, in one batch call;
        each the batch does not model (a state event it leaves to the plant) on the plant."""
        todo = [u for u in dict.fromkeys(ons) if (*head, u) not in self.prefixes]
        if not todo:
            return
        parent, j = self.prefix(head), len(head)
        act, ref = self.acts[j], self.references[j]
        if act is not Actuator.NONE:  # a candidate a search's batch from this parent ran already
            for us, costs, ends, exact in self.firsts.get(id(parent), []):
                for u in list(todo):
                    hit = np.flatnonzero(us == u)
                    if hit.size and exact[hit[0]]:
                        i = int(hit[0])
                        self.prefixes[(*head, u)] = _Prefix(float(costs[i]), ends[i].copy(), None, parent, j, u)
                        todo.remove(u)
            if not todo:
                return
        on = np.array(todo) if act is not Actuator.NONE else np.zeros(len(todo))
        b = predict_periods(self.model.tables, parent.state, act, on, self.period, ref)
        self.evals += len(todo)
        params = self.model.params
        if params.road_load_active:  # as in costs(): the load torque updated at the period's end
            b.end[:, TOUT] = roadload.load_torques(params, b.end[:, W3])
        for i, u in enumerate(todo):
            if b.exact[i]:
                pre = _Prefix(float(b.error_sq[i]), b.end[i].copy(), None, parent, j, float(on[i]))
            else:
                cost, p = self.run_plain(self.plant_at(parent), j, [float(on[i])])
                pre = _Prefix(cost, p.augmented_state(), p, parent, j, float(on[i]))
            self.prefixes[(*head, u)] = pre

    def plant_at(self, pre: _Prefix) -> Plant:
        """The plant at a prefix's end, run from its parent's the first time it is asked for."""
        if pre.plant is None:
            assert pre.parent is not None  # the root has the model
            pre.plant = self.run_plain(self.plant_at(pre.parent), pre.j, [pre.on])[1]
        return pre.plant

    def prefix_at(self, j: int, plan: list[float]) -> _Prefix:
        return self.prefix(tuple(plan[:j]))

    def chain_cost(self, first: int, plan: list[float], stop: int | None = None) -> float:
        """Cost of periods first..stop - 1 of ``plan`` from the cached prefixes; to the horizon's
        end (and the terminal cost) where ``stop`` is None."""
        total = 0.0
        for i in range(first, self.n if stop is None else stop):
            total += self.prefix(tuple(plan[:i + 1])).cost
        if stop is None and self.acts[-1] is not Actuator.NONE and self.settings.terminal_periods:
            total += self.tail(self.plant_at(self.prefix_at(self.n, plan)))
        return total

    def start_plan(self, warm: list[float] | None) -> list[float]:
        """The warm plan, else the threshold rule period by period, within the limits."""
        plan: list[float] = []
        for j in range(self.n):
            start = self.prefix_at(j, plan)
            if self.acts[j] is Actuator.NONE:
                u = 0.0
            elif warm is not None and j < len(warm):
                u = warm[j]
            else:
                u = threshold_on_time(self.plant_at(start), self.references[j], margin=0.0, period=self.period,
                                      actuator=self.acts[j])
            plan.append(self.limits.project(min(u, self.highest(start)), self.period)
                        if self.acts[j] is not Actuator.NONE else 0.0)
        return plan

    def solve(self, warm: list[float] | None) -> tuple[float, list[float]]:
        """Pulse now or wait? The two branches of the first period, each with the rest re-optimised:
        coordinate descent alone gets stuck between them."""
        plan = self.start_plan(warm)
        branches: list[tuple[float, list[float]]] = []
        if self.acts[0] is Actuator.NONE:
            branches.append(self.descend(plan, 0))
        else:
            pulses, (skip,) = self.interior(0, self.root, plan[1:], plan[0], extra=(0.0,))
            if self.n == 1:
                return min([(skip, [0.0]), *((c, [u]) for c, u in pulses)])
            # The branch that looks better with the rest of the plan held goes first. The other
            # is not searched where its first period alone costs more than that branch in all
            # (no period costs less than 0): it could not win, so the answer is the same.
            order = sorted([(skip, 0.0), *pulses[:1]])
            self.extend((), [u0 for _, u0 in order])  # both first periods in one batch,
            self.highests([self.prefix((u0,)) for _, u0 in order])  # and their second's bounds
            for _, u0 in order:
                head = self.prefix((u0,)).cost
                if branches and head > min(branches)[0]:
                    continue
                rest_cost, trial = self.descend([u0, *plan[1:]], 1)
                branches.append((head + rest_cost, trial))
        return min(branches)

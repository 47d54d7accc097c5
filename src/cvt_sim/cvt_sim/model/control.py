"""On-time choices for one PWM period, predicted with the exact model.

A clutch pulse lasts a fraction of a millisecond, shorter than a sensor
sample, so a controller cannot wait to see the torque cross its threshold:
it predicts, from the state at the period start, when it will. Both rules
take a :class:`Plant` whose state is the measured one as the predictor and
leave it untouched.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from .batch import predict_periods
from .commands import PwmCommand
from .modes import Actuator, FloatArray
from .plant import Plant

Cost = Callable[[float], float]


def threshold_on_time(model: Plant, reference: float, *, margin: float = 0.01,
                      period: float | None = None, actuator: Actuator = Actuator.CLUTCH,
                      scan: int = 64) -> float:
    """The paper's rule: on until y - T exceeds margin |T| (Fig. 5), predicted exactly.

    Clutch: the first time y rises to T + margin |T|. Brake (regenerative,
    T < 0): the first time y falls to T - margin |T|. Returns the on-time
    [s] in [0, period]: 0 when the torque is already past the threshold,
    the whole period when the pulse never gets there.
    """
    period = model.command.period if period is None else period
    sign = 1.0 if actuator is Actuator.CLUTCH else -1.0
    level = reference + sign * margin * abs(reference)
    y = model.actuated_torque(actuator)

    def excess(t: float) -> float:
        return sign * (y(t) - level)

    prev = 0.0
    if excess(prev) >= 0.0:
        return 0.0
    # The actuated torque is a sum of a few exponentials: a fine scan cannot
    # step over its first crossing, which brentq then pins down.
    for i in range(1, scan + 1):
        t = period * i / scan
        if excess(t) >= 0.0:
            return float(brentq(excess, prev, t, xtol=1e-13))
        prev = t
    return period


def optimal_on_time(model: Plant, reference: float, *, period: float | None = None,
                    actuator: Actuator = Actuator.CLUTCH, grid: int = 48,
                    max_on_time: float | None = None, xatol: float = 1e-9) -> tuple[float, float]:
    """The paper's Optimization I from the model's state.

    The on-time in [0, max_on_time] minimising the predicted
    ||y - T||_L2 over one period. Returns (on_time [s], predicted norm
    [N*m*s^0.5]). Candidates are predicted in batches (:mod:`.batch`): the
    grid, then finer grids around its best point down to ``xatol`` [s] (1 ns
    of on-time winds the spring by ~0.002 N*m at the paper's speeds).
    """
    period = model.command.period if period is None else period
    hi = period if max_on_time is None else min(max_on_time, period)
    costs = batch_costs(model, actuator, period, reference)
    return minimize_on_grids(costs, 0.0, hi, grid, xatol=xatol, refine=32)


BatchCost = Callable[[FloatArray], FloatArray]


def batch_costs(model: Plant, actuator: Actuator, period: float, reference: float) -> BatchCost:
    """Tracking errors of one period for an array of on-times [s], from the model's state.

    Batched where the two-piece prediction holds; the rest (a state event in
    the period) one by one with the plant's exact event location.
    """
    z0 = model.augmented_state()
    tables = model.tables

    def cost(on_times: FloatArray) -> FloatArray:
        on = np.clip(on_times, 0.0, period)
        b = predict_periods(tables, z0, actuator, on, period, reference)
        out = b.tracking_error
        for i in np.flatnonzero(~b.exact).tolist():
            out[i] = model.predict_period(PwmCommand(actuator, float(on[i]), period, reference)).tracking_error
        return out

    return cost


def minimize_on_grids(cost: BatchCost, lo: float, hi: float, n: int, *, xatol: float = 1e-12,
                      refine: int = 16, rounds: int = 100) -> tuple[float, float]:
    """Global-then-local minimum of a scalar cost on [lo, hi], every step one batch.

    A grid of n + 1 points, then grids of ``refine`` + 1 points on the two
    cells around the best point so far, until a cell is narrower than ``xatol``
    (or after ``rounds`` of them).
    """
    xs = np.linspace(lo, hi, n + 1)
    vals = cost(xs)
    i = int(np.argmin(vals))
    best_x, best_v = float(xs[i]), float(vals[i])
    step = (hi - lo) / n if n else 0.0
    for _ in range(rounds):
        if step <= xatol:
            break
        a, b = max(best_x - step, lo), min(best_x + step, hi)
        if b <= a:
            break
        xs = np.linspace(a, b, refine + 1)
        vals = cost(xs)
        i = int(np.argmin(vals))
        if vals[i] < best_v:
            best_x, best_v = float(xs[i]), float(vals[i])
        step = (b - a) / refine
    return best_x, best_v


def minimize_on_grid(cost: Cost, lo: float, hi: float, n: int, *,
                     xatol: float = 1e-12) -> tuple[float, float]:
    """Global-then-local minimum of a scalar cost on [lo, hi]: grid, then bounded Brent."""
    xs = [lo + (hi - lo) * i / n for i in range(n + 1)]
    vals = [cost(x) for x in xs]
    i = min(range(len(vals)), key=vals.__getitem__)
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, n)]
    if b <= a:
        return xs[i], vals[i]
    res = minimize_scalar(cost, bounds=(a, b), method="bounded", options={"xatol": xatol})
    x, v = float(res.x), float(res.fun)
    return (x, v) if v <= vals[i] else (xs[i], vals[i])

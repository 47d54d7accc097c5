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
    (or after ``rounds`` of them). Where the cost is smooth around an interior
    best point, the next grid instead spans only the uncertainty of its
    parabola's vertex (:func:`_vertex`), which skips the rounds a grid needs to
    get there; a grid so placed that does not hold the minimum is followed by
    the usual one.
    """
    xs = np.linspace(lo, hi, n + 1)
    vals = cost(xs)
    i = int(np.argmin(vals))
    best_x, best_v = float(xs[i]), float(vals[i])
    cell = (hi - lo) / n if n else 0.0
    a, b, guessed = _next_grid(xs, vals, i, best_x, cell, refine, xatol)
    for _ in range(rounds):
        if cell <= xatol:
            break
        a, b = max(a, lo), min(b, hi)
        if b <= a:
            break
        xs = np.linspace(a, b, refine + 1)
        vals = cost(xs)
        i = int(np.argmin(vals))
        improved = vals[i] < best_v
        if improved:
            best_x, best_v = float(xs[i]), float(vals[i])
        if guessed and not (improved and 0 < i < refine):
            # A vertex's grid without the minimum inside it: the cells around the best point.
            a, b, guessed = best_x - cell, best_x + cell, False
            continue
        cell = (b - a) / refine
        a, b, guessed = _next_grid(xs, vals, i, best_x, cell, refine, xatol)
    return best_x, best_v


def _next_grid(xs: FloatArray, vals: FloatArray, i: int, best_x: float, cell: float, refine: int,
               xatol: float) -> tuple[float, float, bool]:
    """The span of the next grid: the two cells around the best point, or less around a vertex
    (then True)."""
    guess = _vertex(xs, vals, i) if float(xs[i]) == best_x else None
    if guess is not None:
        centre, spread = guess
        half = max(spread, 0.5 * refine * xatol)  # no finer than the final grid needs
        if half < cell:
            return centre - half, centre + half, True
    return best_x - cell, best_x + cell, False


def _vertex(xs: FloatArray, vals: FloatArray, i: int) -> tuple[float, float] | None:
    """The vertex of the parabola through point i and its neighbours, and a bound on its error.

    The same vertex from the points two cells away differs by about three times
    the first one's error (it falls with the spacing squared): four times that
    difference is the half-width returned. None where the points are not convex
    on both spacings or too few.
    """
    if not 2 <= i <= xs.size - 3:
        return None
    h = float(xs[i + 1] - xs[i])
    f0 = float(vals[i])
    c1 = float(vals[i + 1] - 2.0 * f0 + vals[i - 1])
    c2 = float(vals[i + 2] - 2.0 * f0 + vals[i - 2])
    if not (c1 > 0.0 and c2 > 0.0):
        return None
    near = float(xs[i]) + 0.5 * h * float(vals[i - 1] - vals[i + 1]) / c1
    far = float(xs[i]) + h * float(vals[i - 2] - vals[i + 2]) / c2
    if not abs(near - float(xs[i])) <= h:
        return None
    return near, 4.0 * abs(near - far)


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

"""On-time choices for one PWM period, predicted with the exact model.

A clutch pulse lasts a fraction of a millisecond, shorter than a sensor
sample, so a controller cannot wait to see the torque cross its threshold:
it predicts, from the state at the period start, when it will. Both rules
take a :class:`Plant` whose state is the measured one as the predictor and
leave it untouched.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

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

    if excess(0.0) >= 0.0:
        return 0.0
    # The actuated torque is a sum of a few exponentials: a fine scan cannot
    # step over its first crossing, which brentq then pins down. In a hold most
    # pulses reach the level before the scan's first point; past it, the other
    # points in one product (a pulse that never gets there, a third of the
    # demo's periods, cost 64 scalar sums). brentq needs its ends' signs to
    # differ on the scalar sum it solves: where the product's rounding put a
    # point within rounding of the level on the other side, the scan is made
    # again point by point.
    first = period / scan
    if excess(first) >= 0.0:
        return float(brentq(excess, 0.0, first, xtol=1e-13))
    grid = period * np.arange(1, scan + 1) / scan  # as period * i / scan, point for point
    reached = np.flatnonzero(sign * (y.at(grid[1:]) - level) >= 0.0)
    if reached.size == 0:
        return period
    k = int(reached[0]) + 1
    if excess(float(grid[k])) >= 0.0 and excess(float(grid[k - 1])) < 0.0:
        return float(brentq(excess, float(grid[k - 1]), float(grid[k]), xtol=1e-13))
    prev = 0.0
    for i in range(1, scan + 1):
        t = period * i / scan
        if excess(t) >= 0.0:
            return float(brentq(excess, prev, t, xtol=1e-13))
        prev = t
    return period


def optimal_on_time(model: Plant, reference: float, *, period: float | None = None,
                    actuator: Actuator = Actuator.CLUTCH, grid: int = 48,
                    max_on_time: float | None = None, xatol: float = 1e-9,
                    guesses: Sequence[tuple[float, float]] = ()) -> tuple[float, float]:
    """The paper's Optimization I from the model's state.

    The on-time in [0, max_on_time] minimising the predicted
    ||y - T||_L2 over one period. Returns (on_time [s], predicted norm
    [N*m*s^0.5]). Candidates are predicted in batches (:mod:`.batch`): the
    grid, then finer grids around its best point down to ``xatol`` [s] (1 ns
    of on-time winds the spring by ~0.002 N*m at the paper's speeds). Each of
    ``guesses`` (on-time, half-width) [s], such as recent periods' answers, adds a
    grid around it to the first batch (:func:`minimize_on_grids`).
    """
    period = model.command.period if period is None else period
    hi = period if max_on_time is None else min(max_on_time, period)
    # The square is searched: a smooth function of the on-time, where its root has a cusp at a zero.
    squares = batch_squares(model, actuator, period, reference)
    on, square = minimize_on_grids(squares, 0.0, hi, grid, xatol=xatol, refine=16, guesses=guesses)
    return on, math.sqrt(max(square, 0.0))


BatchCost = Callable[[FloatArray], FloatArray]


def batch_squares(model: Plant, actuator: Actuator, period: float, reference: float) -> BatchCost:
    """∫(y - reference)² over one period [N^2*m^2*s] for an array of on-times [s], from the model's state.

    Batched where the two-piece prediction holds; the rest (a state event in
    the period) one by one with the plant's exact event location.
    """
    z0 = model.augmented_state()
    tables = model.tables

    def cost(on_times: FloatArray) -> FloatArray:
        on = np.clip(on_times, 0.0, period)
        b = predict_periods(tables, z0, actuator, on, period, reference)
        out = b.error_sq
        for i in np.flatnonzero(~b.exact).tolist():
            err = model.predict_period(PwmCommand(actuator, float(on[i]), period, reference)).tracking_error
            out[i] = err * err
        return out

    return cost


def minimize_on_grids(cost: BatchCost, lo: float, hi: float, n: int, *, xatol: float = 1e-12,
                      refine: int = 16, rounds: int = 100,
                      guesses: Sequence[tuple[float, float]] = ()) -> tuple[float, float]:
    """Global-then-local minimum of a scalar cost on [lo, hi], every step one batch.

    A grid of n + 1 points, then grids of ``refine`` + 1 points inside the cell
    that holds the minimum, until a cell is narrower than ``xatol`` (or after
    ``rounds`` of them). Each grid but the last also carries every point's slope,
    from a second point a small step away in the same batch. The slopes' signs
    pick the cell beside the best point that holds the minimum, and the cubic
    through that cell's ends (values and slopes) places the next grid on its
    lowest point, spanning only that estimate's uncertainty (:func:`_in_cell`).
    A minimum at an end of [lo, hi] whose slope points out of it ends the search
    there, once a grid on the cell beside it has shown the same. A grid so
    placed whose best point is an edge is followed by a grid of the rest of the
    cell beyond that edge; where the slopes do not tell, the cells around the
    best point are next.

    Each of ``guesses`` (centre, half-width) [as x] adds a grid of ``refine`` + 1
    points on that span to the first batch, or on the end cell of [lo, hi] where
    the centre is an end. Where one holds the lowest point, inside it or at an
    end of [lo, hi], the search goes on from there: a minimum that moved little
    since a recent search costs two batches (one at an end). A half-width of 0 with
    the centre inside asks for a last grid there: spaced xatol, no slopes; where it
    holds the lowest point inside it, the search ends with the first batch. The first
    grid is searched all the same.
    """
    xs = np.linspace(lo, hi, n + 1)
    cell = coarse = (hi - lo) / n if n else 0.0
    nears = [g for g in (_near_grid(c, h, lo, hi, cell, refine, xatol) for c, h in guesses) if g is not None] \
        if n else []
    grids = [xs, *nears]
    slopes: FloatArray | None
    last = xatol * (1.0 + 1e-9)  # a grid this fine is a last one (its spacing rounds either way)
    vals, slopes = _sloped(cost, grids, lo, hi, final=last)
    j, at = _chosen_grid(grids, vals, lo, hi)
    xs, vals, slopes = grids[j], vals[at:at + grids[j].size], slopes[at:at + grids[j].size]
    # Going on from a guess's grid that spans an end's whole cell, a corner there is checked.
    corner_seen = j > 0 and float(xs[-1] - xs[0]) >= cell * (1.0 - 1e-9)
    if j > 0:
        cell = float(xs[1] - xs[0])
    i = int(np.argmin(vals))
    best_x, best_v = float(xs[i]), float(vals[i])
    bracket: tuple[float, float] | None = None
    for _ in range(rounds):
        on_edge = i in (0, xs.size - 1) and float(xs[i]) == best_x and best_x not in (lo, hi)
        if on_edge and bracket is not None and bracket[0] < best_x < bracket[1]:
            # The cubic's estimate was off: the minimum lies between this edge and the cell's end.
            a, b = (bracket[0], best_x) if i == 0 else (best_x, bracket[1])
            bracket = None
        elif slopes is None or cell <= last:
            if not on_edge:
                break
            # A grid at the tolerance with its best point on an edge: the minimum may lie beyond.
            a, b = best_x - 16.0 * cell, best_x + 16.0 * cell
        else:
            span = _in_cell(xs, vals, slopes, i, best_x, lo, hi, refine, xatol)
            if span is None:  # a minimum at an end of [lo, hi] ...
                if corner_seen:
                    break
                # ... by the cubic: a dip inside the cell beside it would not show. Once, a grid
                # on that cell.
                corner_seen = True
                span = (best_x - coarse, best_x + coarse, None)
            a, b, bracket = span if span[2] is not None else (best_x - cell, best_x + cell, None)
        a, b = max(a, lo), min(b, hi)
        if b <= a:
            break
        cell = (b - a) / refine
        xs = np.linspace(a, b, refine + 1)
        if cell <= last:  # the last grid needs no slopes
            vals, slopes = cost(xs), None
        else:
            vals, slopes = _sloped(cost, [xs], lo, hi)
        i = int(np.argmin(vals))
        if vals[i] < best_v:
            best_x, best_v = float(xs[i]), float(vals[i])
    return best_x, best_v


def _sloped(cost: BatchCost, grids: Sequence[FloatArray], lo: float, hi: float,
            final: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """The cost at the points of ``grids`` (one after the other) and its slope there, from one
    batch with a partner point per point; a grid whose spacing is at most ``final`` (a last
    grid, whose slopes no search step uses) has no partners, and NaN slopes.

    The partner lies 1e-3 of its grid's spacing away (inward at hi): far enough
    that the cost's rounding (an event located to 1e-13 s) stays small in the
    difference, near enough that the slope half a step over moves an estimate by
    5e-4 of the spacing.
    """
    floor = 1e-12 * max(abs(lo), abs(hi), hi - lo)
    spacing = [float(g[1] - g[0]) if g.size > 1 else hi - lo for g in grids]
    sloped = [g for g, h in zip(grids, spacing, strict=True) if h > final]
    steps = [np.full(g.size, max(1e-3 * h, floor)) for g, h in zip(grids, spacing, strict=True) if h > final]
    pts = np.concatenate(sloped)
    step = np.concatenate(steps)
    partner = np.where(pts + step <= hi, pts + step, pts - step)
    m = pts.size
    last = [g for g, h in zip(grids, spacing, strict=True) if h <= final]
    both = cost(np.concatenate([pts, partner, *last]))
    slopes = (both[m:2 * m] - both[:m]) / (partner - pts)
    if not last:
        return both[:m], slopes
    # Back in the grids' order, the last grids' slopes NaN.
    vals, out = np.empty(both.size - m), np.full(both.size - m, np.nan)
    at = done = tail = 0
    for g, h in zip(grids, spacing, strict=True):
        if h > final:
            vals[at:at + g.size], out[at:at + g.size] = both[done:done + g.size], slopes[done:done + g.size]
            done += g.size
        else:
            vals[at:at + g.size] = both[2 * m + tail:2 * m + tail + g.size]
            tail += g.size
        at += g.size
    return vals, out


def _chosen_grid(grids: list[FloatArray], vals: FloatArray, lo: float, hi: float) -> tuple[int, int]:
    """Which of the first batch's grids the search goes on from, and where its values start:
    a guess's grid (after the first) that holds the lowest point, inside it or at an end of
    [lo, hi] (a tie: the same end, on the finer grid), else the first grid."""
    chosen, lowest, start = (0, 0), float(np.min(vals[:grids[0].size])), grids[0].size
    for j, near in enumerate(grids[1:], 1):
        k = int(np.argmin(vals[start:start + near.size]))
        last = near.size - 1
        inside = 0 < k < last or (k == 0 and near[0] == lo) or (k == last and near[-1] == hi)
        if inside and vals[start + k] <= lowest:
            chosen, lowest = (j, start), float(vals[start + k])
        start += near.size
    return chosen


def _near_grid(centre: float, half: float, lo: float, hi: float, cell: float, refine: int,
               xatol: float) -> FloatArray | None:
    """The grid for a guess: the end cell where the centre is an end of [lo, hi], else the span
    centre +- half within [lo, hi] (None where that is empty); half 0 inside: centre +- refine
    xatol / 2 (a last grid, spaced xatol), None where that reaches an end (an end's minimum is
    the end cell's grid to find: a dip beside it must be looked for)."""
    if not hi > lo:
        return None
    if centre >= hi:
        a, b = hi - cell, hi
    elif centre <= lo:
        a, b = lo, lo + cell
    elif half == 0.0:
        a, b = centre - 0.5 * refine * xatol, centre + 0.5 * refine * xatol
        return np.linspace(a, b, refine + 1) if lo < a and b < hi else None
    else:
        a, b = max(centre - half, lo), min(centre + half, hi)
    return np.linspace(a, b, refine + 1) if b > a else None


def _in_cell(xs: FloatArray, vals: FloatArray, slopes: FloatArray, i: int, best_x: float, lo: float,
             hi: float, refine: int, xatol: float) -> tuple[float, float, tuple[float, float] | None] | None:
    """Where the next grid goes, from a sloped grid whose point i is its lowest.

    (a, b, cell): around the lowest point of the cubic in the cell beside point i
    that its slope points into, within that cell; (0, 0, None): the usual cells
    around the best point (an earlier grid holds it, or the slopes do not tell);
    None: the minimum is an end of [lo, hi] (its slope points out, and the cubic
    in the cell beside it has no lower point).
    """
    usual = (0.0, 0.0, None)
    last = xs.size - 1
    if float(xs[i]) != best_x or last < 1:
        return usual
    if slopes[i] > 0.0:
        k = max(i - 1, 0)
    elif slopes[i] < 0.0:
        k = min(i, last - 1)
    else:
        return usual
    x0, x1 = float(xs[k]), float(xs[k + 1])
    f0, f1, d0, d1 = float(vals[k]), float(vals[k + 1]), float(slopes[k]), float(slopes[k + 1])
    x, s = _cubic_minimum(x0, x1, f0, f1, d0, d1)
    if s in (0.0, 1.0):
        end = x0 if s == 0.0 else x1
        return None if end == best_x and end in (lo, hi) else usual
    if best_x == x1 == hi and abs(d1) * (x1 - x0) < 0.01 * abs(f1 - f0) and x1 - x < 0.1 * (x1 - x0):
        # Flat at hi, the best point (one period's cost is stationary at the period's end): a
        # cubic cannot place a minimum beside such an end. The whole cell.
        return x0, x1, (x0, x1)
    # The spread of lower-order estimates bounds the cubic's error where the cost is smooth,
    # and widens the grid where it is not (a kink, an event's onset in the cell).
    others = _lower_order_minima(x0, x1, f0, f1, d0, d1)
    spread = max(abs(e - x) for e in others)
    # Within the cell, but never closer to the estimate than the last grid's half-width: a slope's
    # sign a fraction of xatol from the minimum is rounding's to decide.
    floor = 0.5 * refine * xatol
    half = max(2.0 * spread, floor)
    return max(x0 - floor, x - half), min(x1 + floor, x + half), (x0, x1)


def _cubic_minimum(x0: float, x1: float, f0: float, f1: float, d0: float, d1: float) -> tuple[float, float]:
    """The lowest point of the cubic with values f and slopes d at x0 < x1: (x, its place s in [0, 1])."""
    h = x1 - x0
    b, c, e = d0 * h, 3.0 * (f1 - f0) - (2.0 * d0 + d1) * h, 2.0 * (f0 - f1) + (d0 + d1) * h
    places = [0.0, 1.0]
    # Roots of p'(s) = b + 2c s + 3e s^2, in the form that does not cancel.
    qa, qb = 3.0 * e, 2.0 * c
    disc = qb * qb - 4.0 * qa * b
    if qa != 0.0 and disc >= 0.0:
        q = -0.5 * (qb + math.copysign(math.sqrt(disc), qb))
        places += [r for r in ((q / qa), (b / q if q != 0.0 else -1.0)) if 0.0 < r < 1.0]
    elif qa == 0.0 and qb != 0.0 and 0.0 < -b / qb < 1.0:
        places.append(-b / qb)
    s = min(places, key=lambda r: f0 + r * (b + r * (c + r * e)))
    return x0 + s * h, s


def _lower_order_minima(x0: float, x1: float, f0: float, f1: float, d0: float, d1: float) -> list[float]:
    """Three coarser estimates of the minimum in [x0, x1]: the slopes' secant root, and the vertices
    of the parabolas through both values and the slope at either end (each clipped to the cell)."""
    h = x1 - x0
    out = [x0 - d0 * h / (d1 - d0) if d1 != d0 else x0]
    left, right = f1 - f0 - d0 * h, f0 - f1 + d1 * h  # the parabolas' curvatures (times h^2)
    if left > 0.0:
        out.append(x0 - 0.5 * d0 * h * h / left)
    if right > 0.0:
        out.append(x1 - 0.5 * d1 * h * h / right)
    return [min(max(e, x0), x1) for e in out]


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

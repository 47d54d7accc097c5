"""Root finding on the exact solution: state events and the extrema of y.

Event functions and the spring torque are sums of a low-degree polynomial
and exponentials (:mod:`.propagator`), evaluated exactly at any time. They
are scanned on panels short enough that neither a function nor its rate
can cross zero twice unseen, and crossings are then pinned by ``brentq``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.optimize import brentq

from .modes import FloatArray
from .propagator import ModePropagator

# Root-finding tolerance on segment-local time [s] (the requirement is 1e-9 s).
EVENT_XTOL = 1e-13
# Relative rounding of an output evaluated as a sum of terms (x its sum of |terms|).
ROUNDING = 1e-12
# A piece shorter than this [s] ends at the instant it began: events in a row there are counted.
AT_ONE_INSTANT = 1e-12


def root_past(g: Callable[[float], float], a: float, b: float) -> float:
    """The root of g in (a, b] (g(a) > 0 > g(b)), taken where g <= 0.

    brentq may stop a hair before the crossing; the event must be taken on
    its far side, or the next mode sees its own release condition at once
    (a ratchet that locks while the output still creeps forward).
    """
    if g(a) <= 0.0:
        return a  # the scan (vectorized) said > 0, the scalar path says not: a, to rounding
    r = float(brentq(g, a, b, xtol=EVENT_XTOL))
    step = EVENT_XTOL
    while g(r) > 0.0 and r < b:
        r = min(b, r + step)
        step *= 2.0
    return r


def bracketed_root(g: Callable[[float], float], a: float, b: float) -> float | None:
    """A root of g in [a, b] if g changes sign there as evaluated, else None.

    The scan's vectorized values and this scalar evaluation round differently,
    so a derivative that is ~0 at an endpoint may disagree in sign: then the
    stationary point is the endpoint itself.
    """
    ga, gb = g(a), g(b)
    if ga == 0.0:
        return a
    if gb == 0.0:
        return b
    if (ga < 0.0) == (gb < 0.0):
        return None
    return float(brentq(g, a, b, xtol=EVENT_XTOL))


def scan_grid(prop: ModePropagator, tau: float) -> FloatArray:
    """Scan points on [0, tau]: panels of 0.5 / rate, on which no function the
    mode produces crosses zero twice unseen (the extremum check relies on it)."""
    n = max(1, math.ceil(tau * prop.rate / 0.5))
    if n == 1:
        return np.array((0.0, tau))
    g: FloatArray = np.arange(n + 1, dtype=float) * (tau / n)
    g[-1] = tau
    return g


def output_at(prop: ModePropagator, value0: float, coeffs: FloatArray) -> Callable[[float], float]:
    """An output as a scalar function of piece time: value0 + basis(t) . coeffs."""
    return lambda t: value0 + float(np.dot(prop.basis(t), coeffs))


def first_crossing(prop: ModePropagator, g0: float, hg: FloatArray, gd0: float, hd: FloatArray,
                   g_arr: FloatArray, gd_arr: FloatArray, grid: FloatArray, g_tol: float,
                   gd_tol: float) -> float | None:
    """First time in [0, tau] where g goes from >= 0 to < 0.

    At the start, values within rounding (``g_tol``, ``gd_tol``) of zero
    do not count: a mode entered at its own boundary (a ratchet that just
    locked, a flywheel just released) must not read rounding as a reason
    to leave at once.
    """
    gf = output_at(prop, g0, hg)
    gdf = output_at(prop, gd0, hd)
    g = g_arr.tolist()
    gd = gd_arr.tolist()
    if g[0] < -g_tol or (abs(g[0]) <= g_tol and gd[0] < -gd_tol):
        return 0.0  # inconsistent on entry: the one-way device acts at once
    at_boundary = g[0] <= g_tol  # entered at its own boundary, moving inwards (or still)
    for i in range(len(g) - 1):
        a, b = float(grid[i]), float(grid[i + 1])
        if g[i + 1] < 0.0:
            if i == 0 and at_boundary:
                return _leaving_at_once(gf, a, b, heading_in=gd0 > gd_tol)
            return root_past(gf, a, b) if g[i] > 0.0 else a
        if gd[i] < 0.0 < gd[i + 1]:
            # A dip between scan points: does its minimum go below zero?
            tm = bracketed_root(gdf, a, b)
            if tm is not None and gf(tm) < 0.0 and gf(a) > 0.0:
                return root_past(gf, a, tm)
    return None


def _leaving_at_once(gf: Callable[[float], float], a: float, b: float, *, heading_in: bool) -> float:
    """Entered at the boundary and outside again by the first scan point: where it leaves."""
    if heading_in:
        # Heading inwards, yet out again by the next scan point: the
        # excursion is short; halve towards the start until inside.
        t_in = b
        for _ in range(80):
            t_in = a + 0.5 * (t_in - a)
            if gf(t_in) > 0.0:
                return root_past(gf, t_in, b)
        return a
    # Off the boundary and back within one scan step? With dg/dt ~ 0
    # at the start its sign is rounding, so look inside the step.
    sub = [a + (b - a) * j / 16 for j in range(1, 17)]
    vals = [gf(t) for t in sub]
    top = max(range(16), key=vals.__getitem__)
    if vals[top] <= 0.0:
        return a
    for j in range(top + 1, 16):
        if vals[j] < 0.0:
            return root_past(gf, sub[j - 1] if vals[j - 1] > 0.0 else sub[top], sub[j])
    return a


def extrema(prop: ModePropagator, y0: float, hy: FloatArray, yd0: float, hd: FloatArray,
            grid: FloatArray, y: FloatArray, yd: FloatArray) -> tuple[float, float]:
    """The exact (max, min) of y over a piece.

    Candidates are the scan points and the stationary points of y between
    them (sign changes of dy/dt on the scan grid).
    """
    yl = y.tolist()
    hi, lo = max(yl), min(yl)
    ydl = yd.tolist()
    for i in range(len(ydl) - 1):
        if ydl[i] * ydl[i + 1] < 0.0:
            tm = bracketed_root(output_at(prop, yd0, hd), float(grid[i]), float(grid[i + 1]))
            if tm is None:
                continue
            val = output_at(prop, y0, hy)(tm)
            hi, lo = max(hi, val), min(lo, val)
    return hi, lo

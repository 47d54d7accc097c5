"""One PWM period predicted for many candidates at once: a controller's search in a few numpy calls.

A controller deciding an on-time asks the same question many times: from
this state, what does one period with on-time t do? :meth:`Plant.predict_period`
answers one t at a time with the plant's full bookkeeping (60-150 us each).
Here the answer for m candidates comes from the mode tables directly: the
pulse (ENGAGED or BRAKED for t), then the mode the switch-off leaves (HELD,
RELEASED, or FREE where the spring is unwound) for the rest of the period,
each piece's ∫(y - r)² by the propagator's Gauss rule and its end state from
one basis evaluation.

Each piece may meet its mode's one state event: the ratchet or the
over-running clutch letting go (HELD or RELEASED -> FREE), or the flywheel
drained to rest in the pulse (ENGAGED -> STALLED). The event's instant is
located by Newton's method on the exact solution, and the event's mode runs
the rest of the piece. A candidate is ``exact`` only when nothing this leaves
out can happen in it: each piece's event functions stay positive at the ends
and on every node, with no dip between two nodes that could reach zero (in
FREE, where either of two events could come first, neither may come). The
rest (a second event, an event in FREE, a pulse from a flywheel at rest) are
the caller's to predict the sequential way. Both are exact, so they agree to
rounding (tests compare them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .modes import N_AUG, TH2, TH3, W1, Actuator, FloatArray, Mode
from .propagator import ModePropagator
from .tables import ROW_Y, ROW_YD, ModeTables

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class BatchPrediction:
    """m candidates' periods. Entries with ``exact`` False are not to be used."""

    error_sq: FloatArray  # ∫ (y - reference)^2 dt over the period [N^2*m^2*s]
    end: FloatArray       # (m, N_AUG): the augmented state at the period's end
    exact: BoolArray      # the two-piece prediction holds for this candidate

    @property
    def tracking_error(self) -> FloatArray:
        """sqrt(∫ (y - reference)^2 dt), as :attr:`PeriodReport.tracking_error` [N*m*s^0.5]."""
        out: FloatArray = np.sqrt(np.maximum(self.error_sq, 0.0))
        return out


def predict_periods(tables: Mapping[Mode, ModeTables], start: FloatArray, actuator: Actuator,
                    on_times: FloatArray, period: float, reference: float) -> BatchPrediction:
    """Periods of length ``period`` [s] from ``start`` (N_AUG, or (m, N_AUG) one per candidate),
    switch ``actuator`` on for ``on_times`` [s] (m,), tracking ``reference`` [N*m].

    The period length is taken on the nanosecond grid, as a command's is.
    """
    t_on = np.asarray(on_times, dtype=float)
    m = t_on.shape[0]
    z0 = np.empty((m, N_AUG))
    z0[:] = start  # (np.broadcast_to costs more than this copy at these sizes)
    length = round(period * 1e9) / 1e9
    exact = np.ones(m, dtype=bool)
    if actuator is Actuator.NONE:  # both switches off all period
        t_on = np.zeros(m)
        err_on, z_sw = np.zeros(m), z0.copy()
    else:
        t_on = np.minimum(np.maximum(t_on, 0.0), length)
        if actuator is Actuator.CLUTCH:
            exact &= z0[:, W1] > 0.0  # a flywheel at rest would stall against the ratchet
        on_mode = Mode.ENGAGED if actuator is Actuator.CLUTCH else Mode.BRAKED
        err_on, z_sw, ok = _event_piece(tables, on_mode, z0, t_on, reference)
        exact &= ok
    t_off = length - t_on
    delta = z_sw[:, TH2] - z_sw[:, TH3]
    tol = 1e-12 + 8 * _EPS * np.abs(z_sw[:, TH3])  # the plant's own settle tolerance
    error_sq = err_on.copy()
    end = z_sw.copy()
    rest = t_off > 0.0
    free = np.abs(delta) <= tol
    for mode, mask in ((Mode.HELD, rest & (delta > tol)), (Mode.RELEASED, rest & (delta < -tol)),
                       (Mode.FREE, rest & free)):
        idx = np.flatnonzero(mask)
        if idx.size == m:  # the common case: every candidate's rest in one mode
            _snap(mode, end)
            e, end, ok = _event_piece(tables, mode, end, t_off, reference)
            error_sq += e
            exact &= ok
            break
        if idx.size:
            z_off = z_sw[idx]
            _snap(mode, z_off)  # FREE: delta = 0 exactly, as the plant settles it
            e, z1, ok = _event_piece(tables, mode, z_off, t_off[idx], reference)
            error_sq[idx] += e
            end[idx] = z1
            exact[idx] &= ok
    return BatchPrediction(error_sq, end, exact)


def _snap(mode: Mode, z: FloatArray) -> None:
    """What the plant makes exact in ``mode`` (states z, in place): delta = 0 in FREE, omega1 = 0 STALLED."""
    if mode is Mode.FREE:
        z[:, TH2] = z[:, TH3]
    elif mode is Mode.STALLED:
        z[:, W1] = 0.0


def _event_piece(tables: Mapping[Mode, ModeTables], mode: Mode, z0: FloatArray, tau: FloatArray,
                 reference: float) -> tuple[FloatArray, FloatArray, BoolArray]:
    """``mode`` for tau, and the mode its one event leads to after the event where it comes first:
    HELD or RELEASED -> FREE (the spring unwound to zero: the ratchet, or the over-running clutch,
    lets go), ENGAGED -> STALLED (the flywheel drained to rest in the pulse)."""
    t = tables[mode]
    if mode is Mode.FREE:
        error_sq, z1, bad = _coast(t, z0, tau, reference)
        return error_sq, z1, bad == _CLEAN
    error_sq, z1, bad, piece = _piece(t, z0, tau, reference)
    crossing = np.flatnonzero(bad == _CROSSED)
    ok = bad == _CLEAN
    if crossing.size == 0:
        return error_sq, z1, ok
    # The event's instant, from the bracket the scan found, by Newton's method on the exact g.
    hz, a, b = piece.hz[crossing], piece.before[crossing], piece.at[crossing]
    g, gd = hz[:, 1, :], hz[:, 2, :]
    te = _newton(t.prop, piece.base[crossing, 1], g, piece.base[crossing, 2], gd, a, b,
                 piece.g_before[crossing], piece.g_at[crossing])
    e1, z_e, bad1, _ = _piece(t, z0[crossing], te, reference, check_end=False)
    (target,) = {ev.target for ev in t.events}
    _snap(target, z_e)  # as the plant's event handling makes it
    if target is Mode.FREE:
        e2, z2, bad2 = _coast(tables[target], z_e, tau[crossing] - te, reference)
    else:
        e2, z2, bad2, _ = _piece(tables[target], z_e, tau[crossing] - te, reference)
    if target is Mode.STALLED:
        _snap(target, z2)  # the plant holds the flywheel at rest exactly through the piece
    error_sq[crossing] = e1 + e2
    z1[crossing] = z2
    ok[crossing] = (bad1 == _CLEAN) & (bad2 == _CLEAN)
    return error_sq, z1, ok


def _coast(t: ModeTables, z0: FloatArray, tau: FloatArray, reference: float) -> tuple[FloatArray, FloatArray, IntArray]:
    """FREE for tau [s] from states z0 with delta = 0: ∫(y - r)², end states, status (as :func:`_piece`).

    FREE holds delta at 0, so y = k delta = 0 and no spring torque acts: both
    speeds change at a constant rate, and so do both event functions (omega3,
    omega1 - omega3). The integral is r² tau, and an event function positive at
    both ends stays positive between them: only the end needs evaluating.
    """
    m = z0.shape[0]
    nb = t.prop.n_basis
    fn = t.prop.basis_rows(tau)  # (nb, m)
    z1 = z0 + np.einsum("mkb,bm->mk", (z0 @ t.state_op.T).reshape(m, N_AUG, nb), fn)
    g_rows = t.watch_full[:, 1::2]
    clean = np.all(z0 @ g_rows > 0.0, axis=1) & np.all(z1 @ g_rows > 0.0, axis=1)
    status = np.where(clean | (tau <= 0.0), _CLEAN, _UNSURE).astype(np.intp)
    return reference * reference * tau, z1, status


def _newton(prop: ModePropagator, v0: FloatArray, hv: FloatArray, d0: FloatArray, hd: FloatArray, a: FloatArray,
            b: FloatArray, va: FloatArray, vb: FloatArray) -> FloatArray:
    """The root in [a, b] of v(t) = v0 + hv . basis(t), given v(a) = va and v(b) = vb of
    opposite signs (or vb = 0) [s].

    From the secant's root, Newton's steps on the exact v and its rate (d0 + hd . basis),
    kept inside the shrinking bracket (else bisection), to 1e-13 s.
    """
    neg_a = va < 0.0  # the sign on the bracket's left
    x = a + (b - a) * (va / (va - vb))
    for _ in range(60):
        f = prop.basis_rows(x)
        v = v0 + np.einsum("mb,bm->m", hv, f)
        vd = d0 + np.einsum("mb,bm->m", hd, f)
        left = (v < 0.0) == neg_a
        a = np.where(left, x, a)
        b = np.where(left, b, x)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = x - v / vd
        inside = (newton >= a) & (newton <= b) & np.isfinite(newton)
        x_new = np.where(inside, newton, 0.5 * (a + b))
        done = bool(np.all((b - a <= 1e-13) | (np.abs(x_new - x) <= 1e-14)))
        x = x_new
        if done:
            break
    return x


def threshold_on_times(tables: Mapping[Mode, ModeTables], start: FloatArray, actuator: Actuator, period: float,
                       reference: float, *, margin: float = 0.0, scan: int = 64) -> FloatArray:
    """The threshold rule's on-time [s] for each state of ``start`` (m, N_AUG), as
    :func:`.control.threshold_on_time`: the first time the actuated torque reaches
    reference + margin |reference| (clutch; brake: falls to reference - margin |reference|),
    0 when it is already past, the whole period when it never gets there.

    The same scan, then a safeguarded Newton iteration in each bracket (the torque's rate
    is one of the tables' rows) to 1e-13 s.
    """
    if actuator is Actuator.NONE:
        raise ValueError("actuator must be clutch or brake")
    t = tables[Mode.ENGAGED if actuator is Actuator.CLUTCH else Mode.BRAKED]
    prop = t.prop
    nb = prop.n_basis
    z = np.asarray(start, dtype=float)
    m = z.shape[0]
    sign = 1.0 if actuator is Actuator.CLUTCH else -1.0
    level = reference + sign * margin * abs(reference)
    per_row = t.op.reshape(-1, nb, N_AUG)
    hy = z @ per_row[ROW_Y].T    # (m, nb)
    hd = z @ per_row[ROW_YD].T
    y0 = z @ t.full[:, ROW_Y]
    d0 = z @ t.full[:, ROW_YD]
    grid = period * np.arange(1, scan + 1) / scan
    excess = sign * (y0[:, None] + hy @ prop.basis_rows(grid) - level)  # (m, scan)
    out = np.full(m, period)
    out[sign * (y0 - level) >= 0.0] = 0.0
    crossed = excess >= 0.0
    k = np.argmax(crossed, axis=1)
    todo = np.flatnonzero(crossed[np.arange(m), k] & (out > 0.0))
    if todo.size == 0:
        return out
    kt = k[todo]
    a = np.where(kt > 0, grid[np.maximum(kt - 1, 0)], 0.0)
    b = grid[kt]
    v0 = sign * (y0[todo] - level)
    va = np.where(kt > 0, excess[todo, np.maximum(kt - 1, 0)], v0)
    x = _newton(prop, v0, sign * hy[todo], sign * d0[todo], sign * hd[todo], a, b, va, excess[todo, kt])
    out[todo] = x
    return out


_EPS = float(np.finfo(float).eps)
_CLEAN, _CROSSED, _UNSURE = 0, 1, 2  # a piece's status: no event; g crossed zero (bracketed); maybe


@dataclass(frozen=True)
class _Piece:
    """What locating a piece's first event needs (event rows only: g, dg/dt)."""

    hz: FloatArray      # (m, watch rows, nb): increment coefficients of y, then g and dg/dt per event
    base: FloatArray    # (m, watch rows): their values at the piece's start
    before: FloatArray  # (m,): the last point with g > 0 before the first crossing [s]
    at: FloatArray      # (m,): the first point with g <= 0 [s]
    g_before: FloatArray  # (m,): g there
    g_at: FloatArray      # (m,): and there


def _piece(t: ModeTables, z0: FloatArray, tau: FloatArray, reference: float, *,
           check_end: bool = True) -> tuple[FloatArray, FloatArray, IntArray, _Piece]:
    """m pieces of one mode from states z0 (m, N_AUG) for tau (m,) [s].

    Returns ∫(y - r)², the end states, each piece's status (_CLEAN: its event function
    stays positive; _CROSSED: it crosses zero, first between ``before`` and ``at``;
    _UNSURE: a dip between two points might touch zero) and the event data. A piece
    that ends at its own event (``check_end`` False) is not judged by its last point.
    """
    m = z0.shape[0]
    prop = t.prop
    nb = prop.n_basis
    empty = np.zeros(m)
    if m == 0:
        return empty, z0.copy(), np.zeros(0, dtype=np.intp), _Piece(np.zeros((0, 0, nb)), np.zeros((0, 0)),
                                                                     empty, empty, empty, empty)
    unit, wunit = prop.unit_rule(float(tau.max()))
    q = unit.size
    # Every node of the rule, then the piece's end, as times from its start.
    times = np.empty((m, q + 2))
    times[:, 0] = 0.0
    np.multiply(tau[:, None], unit[None, :], out=times[:, 1:-1])
    times[:, -1] = tau
    fn = prop.basis_rows(times[:, 1:].ravel()).reshape(nb, m, q + 1).transpose(1, 0, 2)  # (m, nb, q + 1)
    hz = (z0 @ t.watch_op.T).reshape(m, -1, nb)
    base = z0 @ t.watch_full
    watch = np.empty((m, base.shape[1], q + 2))
    watch[:, :, 0] = base
    np.matmul(hz, fn, out=watch[:, :, 1:])
    watch[:, :, 1:] += base[:, :, None]
    dev = watch[:, 0, 1:-1] - reference
    error_sq = (dev * dev) @ wunit * tau
    z1 = z0 + np.matmul((z0 @ t.state_op.T).reshape(m, N_AUG, nb), fn[:, :, -1:])[:, :, 0]
    status = np.zeros(m, dtype=np.intp)
    if not t.events:
        return error_sq, z1, status, _Piece(hz, base, empty, empty, empty, empty)
    g, gd = watch[:, 1::2, :], watch[:, 2::2, :]  # (m, events, points)
    if not check_end:
        g, gd, times = g[:, :, :-1], gd[:, :, :-1], times[:, :-1]
    nonpositive = g <= 0.0
    dip = (gd[:, :, :-1] < 0.0) & (gd[:, :, 1:] > 0.0)  # the rate turning from falling to rising
    if not (nonpositive.any() or dip.any()):
        return error_sq, z1, status, _Piece(hz, base, empty, empty, empty, empty)  # the common case: clean
    live = tau > 0.0
    # The first point where some event function is <= 0 ...
    down = np.any(nonpositive, axis=1)
    first_down = np.where(down.any(axis=1), np.argmax(down, axis=1), g.shape[2])
    # ... and the first stretch between two points where a dip could touch zero
    # unseen: how low g can get there is bounded.
    first_dip = np.full(m, g.shape[2])
    if dip.any():
        dt = np.diff(times, axis=1)[:, None, :]
        low = np.minimum(g[:, :, :-1], g[:, :, 1:]) - dt * np.maximum(-gd[:, :, :-1], gd[:, :, 1:])
        risky = np.any(dip & (low <= 0.0), axis=1)
        first_dip = np.where(risky.any(axis=1), np.argmax(risky, axis=1) + 1, g.shape[2])
    n_pts = g.shape[2]
    crossed = live & (first_down < n_pts) & (first_down <= first_dip) & (first_down > 0)
    if len(t.events) > 1:
        crossed &= False  # which event comes first is the plant's to find
    status[live & ((first_down < n_pts) | (first_dip < n_pts))] = _UNSURE
    status[crossed] = _CROSSED
    status[live & (first_down == 0)] = _UNSURE  # at its own boundary already
    k = np.minimum(first_down, n_pts - 1)
    rows = np.arange(m)
    km = np.maximum(k - 1, 0)
    return error_sq, z1, status, _Piece(hz, base, times[rows, km], times[rows, k], g[rows, 0, km], g[rows, 0, k])


__all__ = ["BatchPrediction", "predict_periods", "threshold_on_times"]

"""One PWM period predicted for many candidates at once: a controller's search in a few numpy calls.

A controller deciding an on-time asks the same question many times: from
this state, what does one period with on-time t do? :meth:`Plant.predict_period`
answers one t at a time with the plant's full bookkeeping (60-150 us each).
Here the answer for m candidates comes from the mode tables directly: the
pulse (ENGAGED or BRAKED for t), then the mode the switch-off leaves (HELD,
RELEASED, or FREE where the spring is unwound) for the rest of the period,
each piece's ∫(y - r)² by the propagator's Gauss rule and its end state from
one basis evaluation.

The pulse may meet its mode's one state event, the flywheel run down to
rest (ENGAGED -> STALLED; under a drag Tin < 0, BRAKED -> BRAKED_AT_REST),
and the event's mode runs the rest of it. The rest of the period is followed
event to event, up to MAX_PIECES pieces: the ratchet or the over-running
clutch letting go (HELD or RELEASED -> FREE), the flywheel run down to rest
and held there (RELEASED -> RELEASED_AT_REST, under a drag HELD ->
HELD_AT_REST, and out again), and in FREE, where both speeds change at constant
rates, the car stopping against the ratchet (FREE -> HELD) or the flywheel
catching the shaft up (-> RELEASED), each located on its line. Other
instants are located by Newton's method on the exact solution (in a mode of
two events, where one alone falls first). A car braked to rest goes
RELEASED -> FREE -> HELD within a period. Each piece starts as the plant's
do (:func:`.events.first_crossing`: an event function within rounding of
zero at a piece's start does not count unless heading out). A candidate is
``exact`` only when nothing this leaves out can happen in it: each piece's
event functions stay positive at the ends and on every node, with no dip
between two nodes that could reach zero. The rest (a longer chain, two
events at one instant in a row, where the plant's chatter dwell holds the
mode, a pulse from a flywheel at rest) are the caller's to predict the
sequential way. Both are exact, so they agree to rounding (tests compare
them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .events import AT_ONE_INSTANT, ROUNDING
from .modes import AT_REST, N_AUG, TH2, TH3, TIN, W1, Actuator, FloatArray, Mode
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
    idx = np.flatnonzero(t_off > 0.0)
    if idx.size == m:  # the common case: every candidate has a rest (z_sw is the chain's to change)
        e, end, ok = _chain(tables, _off_modes(tables, z_sw, delta, tol), z_sw, t_off, reference)
        return BatchPrediction(err_on + e, end, exact & ok)
    error_sq = err_on.copy()
    end = z_sw.copy()
    if idx.size:
        z_off = z_sw[idx]
        e, z1, ok = _chain(tables, _off_modes(tables, z_off, delta[idx], tol[idx]), z_off, t_off[idx], reference)
        error_sq[idx] += e
        end[idx] = z1
        exact[idx] &= ok
    return BatchPrediction(error_sq, end, exact)


def _off_modes(tables: Mapping[Mode, ModeTables], z: FloatArray, delta: FloatArray,
               tol: FloatArray) -> Mode | IntArray:
    """The mode the switch-off leaves each candidate (states z) in, as the plant settles it: from
    the spring deflection, and held at rest where the flywheel is at rest and would turn backwards
    (RELEASED: the ratchet's lock torque >= 0; HELD: Tin < 0). One Mode where all share it (the
    common case), else one int per candidate."""
    held, released = delta > tol, delta < -tol
    stopped = z[:, W1] <= 0.0
    caught = run_down = None
    if stopped.any():  # held at rest: by a lock torque >= 0 (RELEASED, as the plant's), or a drag (HELD)
        caught = released & stopped & (z @ tables[Mode.RELEASED_AT_REST].watch_full[:, 1] >= 0.0)
        run_down = held & stopped & (z[:, TIN] < 0.0)
        if not (caught.any() or run_down.any()):
            caught = run_down = None
    if caught is None and held.all():
        return Mode.HELD
    if caught is None and released.all():
        return Mode.RELEASED
    modes = np.where(held, int(Mode.HELD), np.where(released, int(Mode.RELEASED), _FREE))
    if caught is not None and run_down is not None:
        modes[caught] = _RELEASED_AT_REST
        modes[run_down] = _HELD_AT_REST
    return modes


def _snap(mode: Mode, z: FloatArray) -> None:
    """What the plant makes exact in ``mode`` (states z, in place): delta = 0 in FREE, omega1 = 0
    where the flywheel is held at rest (modes.AT_REST)."""
    if mode is Mode.FREE:
        z[:, TH2] = z[:, TH3]
    elif mode in AT_REST:
        z[:, W1] = 0.0


def _snap_each(modes: IntArray, z: FloatArray) -> None:
    """:func:`_snap` with one mode (an int) per state."""
    free = modes == _FREE
    if free.any():
        z[free, TH2] = z[free, TH3]
    at_rest = modes >= _STALLED  # the at-rest modes are numbered last (modes.AT_REST)
    if at_rest.any():
        z[at_rest, W1] = 0.0


def _event_piece(tables: Mapping[Mode, ModeTables], mode: Mode, z0: FloatArray, tau: FloatArray,
                 reference: float) -> tuple[FloatArray, FloatArray, BoolArray]:
    """A pulse: ``mode`` (ENGAGED or BRAKED) for tau, and where its one event comes first, the
    mode it leads to after it (the flywheel run down to rest in the pulse: ENGAGED -> STALLED,
    and under a drag BRAKED -> BRAKED_AT_REST)."""
    t = tables[mode]
    error_sq, z1, status, te, _ = _step(t, z0, tau, reference)
    ok = status == _CLEAN
    crossing = np.flatnonzero(status == _CROSSED)
    if crossing.size == 0:
        return error_sq, z1, ok
    target = t.events[0].target  # a pulse's mode has one event
    e2, z2, bad2, _ = _piece(tables[target], z1[crossing], tau[crossing] - te[crossing], reference)
    _snap(target, z2)  # the plant holds the flywheel at rest exactly through the piece
    error_sq[crossing] += e2
    z1[crossing] = z2
    ok[crossing] = bad2 == _CLEAN
    return error_sq, z1, ok


def _step(t: ModeTables, z0: FloatArray, tau: FloatArray, reference: float, *,
          entry: bool = False) -> tuple[FloatArray, FloatArray, IntArray, FloatArray, IntArray]:
    """A mode for tau from states z0, stopping at its first event: ∫(y - r)², end states (at the
    event, as the plant's event handling leaves them), status, the event's time [s] (inf where
    none) and the mode it leads to (as ints). ``entry``: the piece starts at an event (see
    :func:`_piece`); an event due at once is _CROSSED at time 0."""
    error_sq, z1, status, piece = _piece(t, z0, tau, reference, entry=entry)
    m = z0.shape[0]
    te = np.full(m, np.inf)
    if piece is None or not status.any():  # the common case: no event
        return error_sq, z1, status, te, np.full(m, int(t.events[0].target) if t.events else _FREE, dtype=np.intp)
    target = np.array([int(ev.target) for ev in t.events], dtype=np.intp)[piece.event]
    now = np.flatnonzero(status == _AT_ONCE)
    if now.size:
        te[now], error_sq[now], z1[now] = 0.0, 0.0, z0[now]
        status[now] = _CROSSED
    crossing = np.flatnonzero((status == _CROSSED) & (te > 0.0))
    if crossing.size:
        # The event's instant, from the bracket the scan found, by Newton's method on the exact g.
        row = 1 + 2 * piece.event[crossing]  # g's watch row; its rate follows
        hz, a, b = piece.hz[crossing], piece.before[crossing], piece.at[crossing]
        sel = np.arange(crossing.size)
        g, gd = hz[sel, row, :], hz[sel, row + 1, :]
        base = piece.base[crossing]
        te[crossing] = _newton(t.prop, base[sel, row], g, base[sel, row + 1], gd, a, b,
                               piece.g_before[crossing], piece.g_at[crossing])
        e1, z_e, bad1, _ = _piece(t, z0[crossing], te[crossing], reference, check_end=False)
        error_sq[crossing], z1[crossing] = e1, z_e
        status[crossing[bad1 != _CLEAN]] = _UNSURE
    hit = np.flatnonzero(status == _CROSSED)
    if hit.size:
        z_hit = z1[hit]
        _snap_each(target[hit], z_hit)  # as the plant's event handling makes it
        z1[hit] = z_hit
    return error_sq, z1, status, te, target


def _entry_rule(t: ModeTables, z0: FloatArray, g0: FloatArray, gd0: FloatArray) -> tuple[BoolArray, BoolArray]:
    """The plant's rule at a piece's start (:func:`.events.first_crossing`), for each state of z0
    and event of ``t`` whose function and rate are g0 and gd0 (m, events) there: (due at once,
    at its boundary and not counted). Due at once: below rounding of zero, or within it and
    heading out. At the boundary: within it otherwise (a ratchet that has just caught)."""
    az = np.abs(z0)
    g_tol, gd_tol = ROUNDING * (az @ np.abs(t.watch_full[:, 1::2])), ROUNDING * (az @ np.abs(t.watch_full[:, 2::2]))
    at_once = (g0 < -g_tol) | ((np.abs(g0) <= g_tol) & (gd0 < -gd_tol))
    return at_once, ~at_once & (g0 <= g_tol)


def _free_step(t: ModeTables, z0: FloatArray, tau: FloatArray,
               reference: float) -> tuple[FloatArray, FloatArray, IntArray, FloatArray, IntArray]:
    """FREE for tau [s] from states z0 with delta = 0, stopping at its first event: ∫(y - r)²,
    end states (at the event: delta = 0 exactly, as the plant leaves FREE), status, the
    event's time [s] (inf where none) and the mode it leads to (as ints).

    FREE holds delta at 0, so y = k delta = 0 and no spring torque acts: both
    speeds change at a constant rate, and so do both event functions (omega3,
    omega1 - omega3). The integral is r² tau; each event's time is where its line
    reaches zero. The plant's rules at a piece's start apply (:func:`_piece`): an
    event function below rounding of zero, or at it and heading out, is an event at
    once; one at zero heading in is none. Where both events come at one instant, or
    an event function at zero is neither, the plant decides.
    """
    m = z0.shape[0]
    nb = t.prop.n_basis
    fn = t.prop.basis_rows(tau)  # (nb, m)
    z1 = z0 + np.einsum("mkb,bm->mk", (z0 @ t.state_op.T).reshape(m, N_AUG, nb), fn)
    g_rows, gd_rows = t.watch_full[:, 1::2], t.watch_full[:, 2::2]
    g0, g1, gd = z0 @ g_rows, z1 @ g_rows, z0 @ gd_rows  # (m, events)
    status = np.full(m, _CLEAN, dtype=np.intp)
    te = np.full(m, np.inf)
    target = np.full(m, int(Mode.FREE), dtype=np.intp)
    if bool(np.all(g0 > 0.0) and np.all(g1 > 0.0)):
        return reference * reference * tau, z1, status, te, target  # the common case: no event
    at_once, boundary = _entry_rule(t, z0, g0, gd)
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.where(at_once, 0.0, np.where((g1 < 0.0) & ~boundary & (gd < 0.0), g0 / -gd, np.inf))
    live = tau > 0.0
    # At zero and below it by the end (the plant looks closer), or below it with a rate that
    # says otherwise (rounding), or two events at once: the plant's.
    unsure = (((boundary | ~(gd < 0.0)) & ~at_once & (g1 < 0.0)).any(axis=1)
              | (np.count_nonzero(at_once, axis=1) > 1))
    k = np.argmin(root, axis=1)
    rows = np.arange(m)
    first = root[rows, k]
    hit = live & ~unsure & (first < np.inf)
    status[live & unsure] = _UNSURE
    idx = np.flatnonzero(hit)
    if idx.size:
        # The plant takes an event on its far side (events.root_past): g <= 0 there.
        tk = np.minimum(first[idx], tau[idx])
        z_e = z0[idx] + np.einsum("mkb,bm->mk", (z0[idx] @ t.state_op.T).reshape(idx.size, N_AUG, nb),
                                  t.prop.basis_rows(tk))
        z_e[:, TH2] = z_e[:, TH3]
        z1[idx] = z_e
        te[idx] = tk
        status[idx] = _CROSSED
        target[idx] = [int(t.events[j].target) for j in k[idx].tolist()]
    error_sq = reference * reference * np.minimum(te, tau)
    return error_sq, z1, status, te, target


def _chain(tables: Mapping[Mode, ModeTables], modes: Mode | IntArray, z0: FloatArray, tau: FloatArray,
           reference: float) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Switches off for tau [s] from states z0 (m, N_AUG, changed in place), in ``modes`` (HELD,
    RELEASED, FREE, or one of those holding the flywheel at rest: one for all, or an int each),
    through the state events that follow, up to MAX_PIECES pieces: ∫(y - r)², end states, exact.
    Not exact: a chain longer than that, a piece the batch cannot judge (:func:`_piece`), or two
    events at one instant in a row, where the plant's chatter dwell would hold the mode."""
    m = z0.shape[0]
    ready: dict[int, _Step] = {}
    if isinstance(modes, Mode):
        _snap(modes, z0)  # FREE: delta = 0 exactly, as the plant settles it
        only = _one_piece(tables, int(modes), z0, tau, reference, entry=False)
        if not only[2].any():  # the common case: one mode, no event
            return only[0], only[1], np.ones(m, dtype=bool)
        ready[int(modes)] = only
        modes = np.full(m, int(modes), dtype=np.intp)
    else:
        _snap_each(modes, z0)  # as the plant settles each
    err = np.zeros(m)
    end = z0.copy()
    ok = np.ones(m, dtype=bool)
    live = np.arange(m)
    z, left, mode_of = z0, tau, np.asarray(modes)
    in_row = np.zeros(m, dtype=np.intp)  # events in a row at one instant, as the plant counts them
    entry = False  # the first piece starts at the switch-off, the rest at an event
    for _ in range(MAX_PIECES):
        parts: list[tuple[IntArray, FloatArray, FloatArray, IntArray, IntArray]] = []
        for mode in _OFF_MODES:
            sel = np.flatnonzero(mode_of == mode)
            if sel.size == 0:
                continue
            zs, ls = z[sel], left[sel]
            e, z1, status, te, target = ready.pop(mode) if mode in ready else _one_piece(
                tables, mode, zs, ls, reference, entry=entry)
            gi = live[sel]
            err[gi] += e
            end[gi] = z1
            ok[gi] &= status != _UNSURE
            hit = np.flatnonzero(status == _CROSSED)
            if hit.size:
                row = np.where(te[hit] < _INSTANT, in_row[sel[hit]] + 1, 0)
                go = row < 2
                ok[gi[hit[~go]]] = False
                hit = hit[go]
                parts.append((gi[hit], z1[hit], ls[hit] - te[hit], target[hit], row[go]))
        if not parts:
            return err, end, ok
        live = np.concatenate([p[0] for p in parts])
        z = np.concatenate([p[1] for p in parts])
        left = np.concatenate([p[2] for p in parts])
        mode_of = np.concatenate([p[3] for p in parts])
        in_row = np.concatenate([p[4] for p in parts])
        entry = True
    ok[live] = False  # still going after MAX_PIECES pieces: the plant's to follow
    return err, end, ok


_Step = tuple[FloatArray, FloatArray, IntArray, FloatArray, IntArray]
_MODES = {int(mode): mode for mode in Mode}
_FREE, _STALLED = int(Mode.FREE), int(Mode.STALLED)
_RELEASED_AT_REST, _HELD_AT_REST = int(Mode.RELEASED_AT_REST), int(Mode.HELD_AT_REST)
_OFF_MODES = (int(Mode.HELD), int(Mode.RELEASED), _FREE, _RELEASED_AT_REST, _HELD_AT_REST)  # switches off


def _one_piece(tables: Mapping[Mode, ModeTables], mode: int, z: FloatArray, tau: FloatArray, reference: float, *,
               entry: bool) -> _Step:
    """One piece of a switches-off chain in ``mode`` (an int), stopping at its first event (:func:`_step`,
    :func:`_free_step`); the event's target mode per state, as ints."""
    if mode == _FREE:
        return _free_step(tables[Mode.FREE], z, tau, reference)
    return _step(tables[_MODES[mode]], z, tau, reference, entry=entry)


def _newton(prop: ModePropagator, v0: FloatArray, hv: FloatArray, d0: FloatArray, hd: FloatArray, a: FloatArray,
            b: FloatArray, va: FloatArray, vb: FloatArray) -> FloatArray:
    """The root in [a, b] of v(t) = v0 + hv . basis(t), given v(a) = va and v(b) = vb of
    opposite signs (or vb = 0) [s].

    From the secant's root, Newton's steps on the exact v and its rate (d0 + hd . basis),
    kept inside the shrinking bracket (else bisection), to 1e-13 s.
    """
    if v0.shape[0] <= _SCALAR_ROOTS:
        return np.array([_newton_one(prop, float(v0[i]), hv[i].tolist(), float(d0[i]), hd[i].tolist(),
                                     float(a[i]), float(b[i]), float(va[i]), float(vb[i]))
                         for i in range(v0.shape[0])])
    neg_a = va < 0.0  # the sign on the bracket's left
    x = a + (b - a) * (va / (va - vb))
    coef, start = np.stack((hv, hd), axis=1), np.stack((v0, d0), axis=1)  # v and its rate at once
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(60):
            v, vd = (start + np.einsum("mkb,bm->mk", coef, prop.basis_rows(x))).T
            left = (v < 0.0) == neg_a
            a = np.where(left, x, a)
            b = np.where(left, b, x)
            newton = x - v / vd
            inside = (newton >= a) & (newton <= b)  # (false for an infinite or NaN step)
            x_new = np.where(inside, newton, 0.5 * (a + b))
            done = bool(np.all((b - a <= 1e-13) | (np.abs(x_new - x) <= 1e-14)))
            x = x_new
            if done:
                break
    return x


# Up to this many roots, :func:`_newton` runs one at a time in Python floats: a numpy
# call costs more than a scalar step (a search's bound is one root, an event a few).
_SCALAR_ROOTS = 2


def _newton_one(prop: ModePropagator, v0: float, hv: list[float], d0: float, hd: list[float], a: float, b: float,
                va: float, vb: float) -> float:
    """:func:`_newton` for one root, the same steps in Python floats."""
    neg_a = va < 0.0
    x = a + (b - a) * (va / (va - vb))
    for _ in range(60):
        f = prop.basis(x)
        v = v0 + sum(h * e for h, e in zip(hv, f, strict=True))
        vd = d0 + sum(h * e for h, e in zip(hd, f, strict=True))
        if (v < 0.0) == neg_a:
            a = x
        else:
            b = x
        newton = x - v / vd if vd != 0.0 else math.nan
        x_new = newton if a <= newton <= b else 0.5 * (a + b)
        done = b - a <= 1e-13 or abs(x_new - x) <= 1e-14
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
# A piece's status: no event; g crossed zero (bracketed); maybe; due at once (entered out of bounds).
_CLEAN, _CROSSED, _UNSURE, _AT_ONCE = 0, 1, 2, 3
_INSTANT = AT_ONE_INSTANT
# Pieces of a period's switches-off part followed event to event (a car braked to rest needs three).
MAX_PIECES = 4


@dataclass(frozen=True)
class _Piece:
    """What locating a piece's first event needs (event rows only: g, dg/dt)."""

    hz: FloatArray      # (m, watch rows, nb): increment coefficients of y, then g and dg/dt per event
    base: FloatArray    # (m, watch rows): their values at the piece's start
    before: FloatArray  # (m,): the last point with g > 0 before the first crossing [s]
    at: FloatArray      # (m,): the first point with g <= 0 [s]
    g_before: FloatArray  # (m,): g there
    g_at: FloatArray      # (m,): and there
    event: IntArray       # (m,): which of the mode's events that is


def _piece(t: ModeTables, z0: FloatArray, tau: FloatArray, reference: float, *,
           check_end: bool = True, entry: bool = False) -> tuple[FloatArray, FloatArray, IntArray, _Piece | None]:
    """m pieces of one mode from states z0 (m, N_AUG) for tau (m,) [s].

    Returns ∫(y - r)², the end states, each piece's status (_CLEAN: its event function
    stays positive; _CROSSED: it crosses zero, first between ``before`` and ``at``;
    _UNSURE: a dip between two points might touch zero) and the event data. A piece
    that ends at its own event (``check_end`` False) is not judged by its last point.

    ``entry``: the piece starts at an event, and the plant's rule for a piece's start
    applies (:func:`.events.first_crossing`): an event function within rounding of zero
    and not heading out does not count there (a ratchet that has just caught), and one
    below that, or at zero heading out, is due at once (_AT_ONCE). Else a start at zero
    is _UNSURE. Where the start counts so, a function at or below zero at the next point
    (the plant looks closer there) is _UNSURE. The event data is None where no piece has an
    event to locate (every status _CLEAN).
    """
    m = z0.shape[0]
    prop = t.prop
    nb = prop.n_basis
    if m == 0:
        return np.zeros(0), z0.copy(), np.zeros(0, dtype=np.intp), None
    longest = float(tau.max())
    unit, wunit = prop.unit_rule(longest)
    # The piece's start, every node of the rule, then its end, as times from its start (0 and tau exactly).
    times = tau[:, None] * unit[None, :]
    # One length for all (a period after the searched one): one row of basis values serves all.
    fn = (prop.basis_rows(times[0]) if m > 1 and tau[0] == longest == tau.min()  # (nb, q + 2)
          else prop.basis_rows(times.ravel()).reshape(nb, m, unit.size).transpose(1, 0, 2))  # (m, nb, q + 2)
    hz = (z0 @ t.watch_op.T).reshape(m, -1, nb)
    base = z0 @ t.watch_full
    # The increments vanish at the start (every basis function is 0 at t = 0): there, base exactly.
    watch = np.matmul(hz, fn)
    watch += base[:, :, None]
    dev = watch[:, 0, 1:-1] - reference
    error_sq = (dev * dev) @ wunit * tau
    z1 = z0 + np.matmul((z0 @ t.state_op.T).reshape(m, N_AUG, nb), fn[..., -1:])[:, :, 0]
    status = np.zeros(m, dtype=np.intp)
    if not t.events:
        return error_sq, z1, status, None
    g, gd = watch[:, 1::2, :], watch[:, 2::2, :]  # (m, events, points)
    if not check_end:
        g, gd, times = g[:, :, :-1], gd[:, :, :-1], times[:, :-1]
    nonpositive = g <= 0.0
    at_once = boundary = None
    if entry:
        at_once, boundary = _entry_rule(t, z0, g[:, :, 0], gd[:, :, 0])
        nonpositive[:, :, 0][boundary] = False
    dip = (gd[:, :, :-1] < 0.0) & (gd[:, :, 1:] > 0.0)  # the rate turning from falling to rising
    if not (nonpositive.any() or dip.any() or (at_once is not None and at_once.any())):
        return error_sq, z1, status, None  # the common case
    live = tau > 0.0
    rows = np.arange(m)
    n_ev, n_pts = g.shape[1], g.shape[2]
    # The first point where some event function is <= 0 ...
    down = np.any(nonpositive, axis=1)
    first_down = np.where(down.any(axis=1), np.argmax(down, axis=1), n_pts)
    # ... and the first stretch between two points where a dip could touch zero
    # unseen: how low g can get there is bounded.
    first_dip = np.full(m, n_pts)
    if dip.any():
        dt = np.diff(times, axis=1)[:, None, :]
        low = np.minimum(g[:, :, :-1], g[:, :, 1:]) - dt * np.maximum(-gd[:, :, :-1], gd[:, :, 1:])
        risky = np.any(dip & (low <= 0.0), axis=1)
        first_dip = np.where(risky.any(axis=1), np.argmax(risky, axis=1) + 1, n_pts)
    k = np.minimum(first_down, n_pts - 1)
    # Which event is down there: one alone, or the plant decides which comes first.
    down_at_k = nonpositive[rows, :, k]  # (m, events)
    event = np.argmax(down_at_k, axis=1)
    crossed = live & (first_down < n_pts) & (first_down > 0)
    if n_ev == 1:
        crossed &= first_down <= first_dip
    else:  # another event's dip in the same stretch could come first
        crossed &= (first_down < first_dip) & (np.count_nonzero(down_at_k, axis=1) == 1)
    status[live & ((first_down < n_pts) | (first_dip < n_pts))] = _UNSURE
    status[crossed] = _CROSSED
    status[live & (first_down == 0)] = _UNSURE  # at its own boundary already
    if at_once is not None and boundary is not None:
        status[live & (boundary & nonpositive[:, :, 1]).any(axis=1)] = _UNSURE  # caught, out by the next point
        once = at_once.any(axis=1)
        status[live & once] = _AT_ONCE
        status[live & (np.count_nonzero(at_once, axis=1) > 1)] = _UNSURE  # two at once: the plant's
        event = np.where(once, np.argmax(at_once, axis=1), event)
    km = np.maximum(k - 1, 0)
    return error_sq, z1, status, _Piece(hz, base, times[rows, km], times[rows, k], g[rows, event, km],
                                        g[rows, event, k], event)


__all__ = ["BatchPrediction", "predict_periods", "threshold_on_times"]

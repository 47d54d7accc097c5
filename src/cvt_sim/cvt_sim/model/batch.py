"""One PWM period predicted for many candidates at once: a controller's search in a few numpy calls.

A controller deciding an on-time asks the same question many times: from
this state, what does one period with on-time t do? :meth:`Plant.predict_period`
answers one t at a time with the plant's full bookkeeping (60-150 us each).
Here the answer for m candidates comes from the mode tables directly: the
pulse (ENGAGED or BRAKED for t), then the mode the switch-off leaves (HELD
or RELEASED) for the rest of the period, each piece's ∫(y - r)² by the
propagator's Gauss rule and its end state from one basis evaluation.

A candidate is ``exact`` only when nothing the two pieces leave out can
happen in it: the piece's state-event function stays positive at the ends
and on every node, with no dip between two nodes that could reach zero. The
rest (a ratchet that releases, a flywheel that stalls, a switch-off into
FREE) are the caller's to predict the sequential way, which locates the
event by root finding. Both are exact, so they agree to rounding (tests
compare them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .modes import N_AUG, TH2, TH3, W1, Actuator, FloatArray, Mode
from .tables import ModeTables

BoolArray = NDArray[np.bool_]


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
    if actuator is Actuator.NONE:
        raise ValueError("actuator must be clutch or brake")
    t_on = np.asarray(on_times, dtype=float)
    m = t_on.shape[0]
    z0 = np.broadcast_to(np.asarray(start, dtype=float), (m, N_AUG))
    length = round(period * 1e9) / 1e9
    t_on = np.clip(t_on, 0.0, length)
    exact = np.ones(m, dtype=bool)
    if actuator is Actuator.CLUTCH:
        exact &= z0[:, W1] > 0.0  # a flywheel at rest would stall against the ratchet
        on_mode = Mode.ENGAGED
    else:
        on_mode = Mode.BRAKED
    err_on, z_sw, ok = _piece(tables[on_mode], z0, t_on, reference)
    exact &= ok
    t_off = length - t_on
    delta = z_sw[:, TH2] - z_sw[:, TH3]
    tol = 1e-12 + 8 * np.finfo(float).eps * np.abs(z_sw[:, TH3])  # the plant's own settle tolerance
    error_sq = err_on.copy()
    end = z_sw.copy()
    rest = t_off > 0.0
    exact &= ~rest | (np.abs(delta) > tol)  # a switch-off into FREE is left to the plant
    for mode, mask in ((Mode.HELD, rest & (delta > tol)), (Mode.RELEASED, rest & (delta < -tol))):
        idx = np.flatnonzero(mask)
        if idx.size:
            e, z1, ok = _piece(tables[mode], z_sw[idx], t_off[idx], reference)
            error_sq[idx] += e
            end[idx] = z1
            exact[idx] &= ok
    return BatchPrediction(error_sq, end, exact)


def _piece(t: ModeTables, z0: FloatArray, tau: FloatArray, reference: float) -> tuple[FloatArray, FloatArray,
                                                                                        BoolArray]:
    """m pieces of one mode from states z0 (m, N_AUG) for tau (m,) [s]: (∫(y - r)², end states, no event)."""
    m = z0.shape[0]
    if m == 0:
        return np.zeros(0), z0.copy(), np.ones(0, dtype=bool)
    prop = t.prop
    nb = prop.n_basis
    unit, wunit = prop.unit_rule(float(tau.max()))
    q = unit.size
    # Every node of the rule, then the piece's end, as times from its start.
    times = np.empty((m, q + 2))
    times[:, 0] = 0.0
    np.multiply(tau[:, None], unit[None, :], out=times[:, 1:-1])
    times[:, -1] = tau
    fn = prop.basis_rows(times[:, 1:].ravel()).reshape(nb, m, q + 1).transpose(1, 0, 2)  # (m, nb, q + 1)
    watch = np.empty((m, t.watch_full.shape[1], q + 2))
    watch[:, :, 0] = z0 @ t.watch_full
    np.matmul((z0 @ t.watch_op.T).reshape(m, -1, nb), fn, out=watch[:, :, 1:])
    watch[:, :, 1:] += watch[:, :, :1]
    dev = watch[:, 0, 1:-1] - reference
    error_sq = (dev * dev) @ wunit * tau
    z1 = z0 + np.einsum("mjb,mb->mj", (z0 @ t.state_op.T).reshape(m, N_AUG, nb), fn[:, :, -1])
    if not t.events:
        return error_sq, z1, np.ones(m, dtype=bool)
    g, gd = watch[:, 1::2, :], watch[:, 2::2, :]  # (m, events, points)
    ok = np.all(g > 0.0, axis=(1, 2)) | (tau == 0.0)
    # A minimum between two points (the rate turning from falling to rising) could touch
    # zero unseen: bound how low g can get there, and leave the candidate if it may.
    dip = (gd[:, :, :-1] < 0.0) & (gd[:, :, 1:] > 0.0)
    if dip.any():
        dt = np.diff(times, axis=1)[:, None, :]
        low = np.minimum(g[:, :, :-1], g[:, :, 1:]) - dt * np.maximum(-gd[:, :, :-1], gd[:, :, 1:])
        ok &= ~np.any(dip & (low <= 0.0), axis=(1, 2))
    return error_sq, z1, ok


__all__ = ["BatchPrediction", "predict_periods"]

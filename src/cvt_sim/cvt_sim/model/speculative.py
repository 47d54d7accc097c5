"""Many PWM periods at once, for the common pattern: a clutch pulse, then HELD.

The sequential path (:meth:`Plant._advance`) pays numpy's per-call cost for
every piece. When a block of periods shares one period length and each is
"clutch on for ts, then off", the whole block is done in a few vectorized
calls: the transition matrices of all pieces from one basis evaluation, a
7x7 recursion for the states, then every period is checked for anything the
speculation assumed away (a state event, a piece too long for the
two-point event scan, delta <= 0 at the switch). The clean prefix is
accepted with its samples, integrals and reports computed in batch; the
first flagged period is left to the exact sequential path. Results are the
same to rounding (tests compare the two).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .modes import N_AUG, N_STATE, TH1, TH2, TH3, W1, W3, Actuator, FloatArray, Mode
from .propagator import _GL_UNIT_W, _GL_UNIT_X

if TYPE_CHECKING:
    from collections.abc import Sequence

    from .commands import PwmCommand
    from .plant import Plant, _SampleSink
    from .propagator import ModePropagator

BLOCK_MIN, BLOCK_MAX = 4, 256
_SCAN = 0.5  # the sequential path's two-point scan bound on rate * tau


def eligible(commands: "Sequence[PwmCommand]", start: int, limit: int) -> int:
    """How many commands from ``start`` (at most ``limit``) fit the pattern."""
    first = commands[start]
    pns = first.period_ns
    n = 0
    for cmd in commands[start:start + limit]:
        if cmd.actuator is not Actuator.CLUTCH or cmd.period_ns != pns or not 0.0 < cmd.on_time < cmd.period:
            break
        n += 1
    return n


def _uniform_samples(prop: "ModePropagator", hz: FloatArray, z0: FloatArray, rel0: FloatArray,
                     count: int, step: float) -> FloatArray:
    """States at rel0 + j * step (j < count) into each of n pieces of one LTI mode.

    The first sample of each piece comes from the basis; the rest follow
    exactly as x_j = x_0 + (Phi(h)^j - I) x_0, the power increments built
    once per mode and step (a few 7x7 products) instead of count basis
    evaluations per piece. Returns (n, count, N_STATE).
    """
    n = z0.shape[0]
    x0 = z0.copy()
    x0[:, :N_STATE] += np.einsum("ncb,bn->nc", hz[:, :N_STATE, :], prop.basis_rows(rel0))
    d = _power_increments(prop, step, count)  # (count, N_STATE, N_AUG)
    out = (x0 @ d.reshape(count * N_STATE, N_AUG).T).reshape(n, count, N_STATE)  # one BLAS product
    out += x0[:, None, :N_STATE]
    return out


def _power_increments(prop: "ModePropagator", step: float, count: int) -> FloatArray:
    """Phi(h)^j - I for j < count, state rows only; cached on the propagator."""
    cache: dict[float, FloatArray] = prop.__dict__.setdefault("_power_increments", {})
    d = cache.get(step)
    if d is None or d.shape[0] < count:
        inc = np.tensordot(np.array(prop.basis(step)), prop.basis_matrices, axes=1)  # Phi(h) - I
        m = max(count, 64)
        full = np.zeros((m, N_AUG, N_AUG))
        for j in range(1, m):
            # Phi^j - I = (Phi^(j-1) - I) + inc (I + (Phi^(j-1) - I)): increments stay small-exact.
            full[j] = full[j - 1] + inc + inc @ full[j - 1]
        d = full[:, :N_STATE, :].copy()
        cache[step] = d
    return d[:count]


def run_block(plant: "Plant", commands: "Sequence[PwmCommand]", ts: FloatArray, cursor: int,
              sink: "_SampleSink", grid_step: float | None = None) -> tuple[int, int]:
    """Run as many of ``commands`` as pass the checks; returns (accepted, cursor).

    Call with the plant at the start of the first command's period, that
    command already applied (mode ENGAGED). ``grid_step`` [s]: the sample
    times are a uniform grid of that spacing (enables the one-step recursion).
    """
    from .energy import StoredEnergy
    from .plant import (
        _COL_SLIP,
        _COL_W2,
        _COL_Y,
        _COL_YD,
        ModeChange,
        PeriodReport,
        _bracketed_root,
        _PeriodAccumulator,
    )

    k = len(commands)
    if k == 0 or plant.mode is not Mode.ENGAGED:
        return 0, cursor
    p = plant.params
    on_t = plant._tables[Mode.ENGAGED]
    off_t = plant._tables[Mode.HELD]
    period_ns = commands[0].period_ns
    period = period_ns / 1e9
    t_on = np.array([c.on_time for c in commands])
    t_off = period - t_on
    starts_ns = plant.period_start_ns + period_ns * np.arange(k + 1, dtype=np.int64)
    starts = starts_ns / 1e9
    t_sw = starts[:-1] + t_on

    # Transition matrices of every piece: Phi(tau) = sum_m f_m(tau) G_m.
    # Increments Phi(tau) - I = sum_m d_m(tau) G_m keep short pulses accurate.
    inc_on = np.einsum("mk,mij->kij", on_t.prop.basis_rows(t_on), on_t.prop.basis_matrices)
    inc_off = np.einsum("mk,mij->kij", off_t.prop.basis_rows(t_off), off_t.prop.basis_matrices)
    z = np.empty((k + 1, N_AUG))
    z[0, :N_STATE] = plant.state
    z[0, N_STATE] = plant.input_torque
    z[0, N_STATE + 1] = plant.load_torque
    # I + increment holds a short pulse's small entries to full relative precision.
    eye = np.eye(N_AUG)
    step = (eye + inc_off) @ (eye + inc_on)
    z_rows = list(z)  # row views: ndarray.dot(out=) on views is the cheapest call per step
    for s_i, z_i, z_next in zip(list(step), z_rows[:-1], z_rows[1:], strict=True):
        s_i.dot(z_i, out=z_next)
    z_sw = z[:-1] + np.einsum("kij,kj->ki", inc_on, z[:-1])

    # What the speculation assumed; the first period breaking it ends the block.
    d_sw = z_sw[:, TH2] - z_sw[:, TH3]
    d_end = z[1:, TH2] - z[1:, TH3]
    tol = 1e-12 + 8 * np.finfo(float).eps * np.abs(z_sw[:, TH3])
    ok = (on_t.prop.rate * t_on <= _SCAN) & (off_t.prop.rate * t_off <= _SCAN)
    # No flywheel stall in the pulse: omega1 > 0 at both ends and no dip between
    # (the sequential path's two-point rule: dw1/dt rising through zero).
    m_on = on_t.prop.matrix
    w1dot_0 = z[:-1] @ m_on[W1]
    w1dot_1 = z_sw @ m_on[W1]
    ok &= (z[:-1, W1] > 0.0) & (z_sw[:, W1] > 0.0) & (z[1:, W1] > 0.0)
    ok &= ~((w1dot_0 < 0.0) & (w1dot_1 > 0.0))
    ok &= d_sw > tol                                               # HELD after the pulse
    ok &= d_end > 0.0                                              # no ratchet release ...
    ok &= ~((z_sw[:, W3] > 0.0) & (z[1:, W3] < 0.0))               # ... nor a dip to zero between
    bad = np.flatnonzero(~ok)
    n = int(bad[0]) if bad.size else k
    if n == 0:
        return 0, cursor

    # Batch evaluation of samples, integrals and extrema of the accepted pieces.
    stop = int(ts.searchsorted(starts[n]))
    t_samp = ts[cursor:stop]
    seg_of = np.searchsorted(starts[:n + 1], t_samp, side="right") - 1  # period of each sample
    in_on = t_samp < t_sw[seg_of]
    o = N_AUG
    nx = _GL_UNIT_X.size
    parts = []
    for tables, z0, z1, tau, t0, mask in ((on_t, z[:n], z_sw[:n], t_on[:n], starts[:n], in_on),
                                          (off_t, z_sw[:n], z[1:n + 1], t_off[:n], t_sw[:n], ~in_on)):
        prop = tables.prop
        nb = prop.n_basis
        hz = (tables.op @ z0.T).reshape(-1, nb, n).transpose(2, 0, 1)  # (n, cols, nb)
        # Gauss nodes: only y and the damper slip are integrated.
        fn = prop.basis_rows((tau[:, None] * _GL_UNIT_X[None, :]).ravel()).reshape(nb, n, nx)
        cols = [o + _COL_Y, o + _COL_SLIP]
        vn = hz[:, cols, :] @ fn.transpose(1, 0, 2)  # (n, 2, nx)
        vn += (z0 @ tables.full[:, cols])[:, :, None]
        gy, gs = vn[:, 0], vn[:, 1]
        int_y = tau * (gy @ _GL_UNIT_W)
        int_y2 = tau * ((gy * gy) @ _GL_UNIT_W)
        diss = p.damping_rate * tau * ((gs * gs) @ _GL_UNIT_W)
        # Extrema: both ends exactly (from the recursion's states), and any stationary point.
        ends0 = z0 @ tables.full[:, [o + _COL_Y, o + _COL_YD]]
        ends1 = z1 @ tables.full[:, [o + _COL_Y, o + _COL_YD]]
        peak = np.maximum(ends0[:, 0], ends1[:, 0])
        low = np.minimum(ends0[:, 0], ends1[:, 0])
        for i in np.flatnonzero(ends0[:, 1] * ends1[:, 1] < 0.0).tolist():
            hd, hy = hz[i, o + _COL_YD], hz[i, o + _COL_Y]
            yd0, y0 = float(ends0[i, 1]), float(ends0[i, 0])
            tm = _bracketed_root(lambda t: yd0 + float(np.dot(prop.basis(t), hd)), 0.0, float(tau[i]))
            if tm is not None:
                val = y0 + float(np.dot(prop.basis(tm), hy))
                peak[i], low[i] = max(peak[i], val), min(low[i], val)
        # Samples: the state only, padded per piece, then compressed.
        sidx = np.flatnonzero(mask)
        if sidx.size:
            sseg = seg_of[sidx]
            counts = np.bincount(sseg, minlength=n)
            lmax = int(counts.max())
            first = np.concatenate(([0], np.cumsum(counts)[:-1]))
            slot = np.arange(sidx.size) - first[sseg]
            rel = np.zeros((n, lmax))
            rel[sseg, slot] = t_samp[sidx] - t0[sseg]
            valid = np.zeros((n, lmax), dtype=bool)
            valid[sseg, slot] = True
            if grid_step is not None and lmax > 2:
                xs = _uniform_samples(prop, hz, z0, rel[:, 0], lmax, grid_step)[valid].T
            else:
                fs = prop.basis_rows(rel.ravel()).reshape(nb, n, lmax).transpose(1, 0, 2)
                xs = hz[:, :N_STATE, :] @ fs
                xs += z0[:, :N_STATE, None]
                xs = xs.transpose(1, 0, 2).reshape(N_STATE, -1)[:, valid.ravel()]
        else:
            xs = np.zeros((N_STATE, 0))
        parts.append((int_y, int_y2, diss, peak, low, sidx, xs))

    # Samples in time order: scatter both groups back.
    if t_samp.size:
        # Written in place into the run's sample buffer (every one of its rows).
        rows = sink.reserve(t_samp, np.where(in_on, int(Mode.ENGAGED), int(Mode.HELD)))
        for part in parts:
            rows[:N_STATE, part[5]] = part[6]
        rows[N_STATE] = plant.input_torque
        rows[N_STATE + 1] = plant.load_torque
        # Outputs from the state and the mode: omega2 = omega1 (ENGAGED) or 0 (HELD).
        w2 = np.where(in_on, rows[W1], 0.0)
        slip = w2 - rows[W3]
        rows[o + _COL_Y] = p.spring_rate * (rows[TH2] - rows[TH3])
        rows[o + _COL_YD] = p.spring_rate * slip
        rows[o + _COL_SLIP] = slip
        rows[o + _COL_W2] = w2
    cursor = stop

    # Reports, mode changes and the energy account, period by period.
    (iy_on, iy2_on, ds_on, pk_on, lo_on, _, _), (iy_off, iy2_off, ds_off, pk_off, lo_off, _, _) = parts
    w_in = plant.input_torque * (z[1:n + 1, TH1] - z[:n, TH1])
    w_load = plant.load_torque * (z[1:n + 1, TH3] - z[:n, TH3])
    int_y = (iy_on + iy_off).tolist()
    int_y2 = (iy2_on + iy2_off).tolist()
    diss = (ds_on + ds_off).tolist()
    peak = np.maximum(pk_on, pk_off).tolist()
    low = np.minimum(lo_on, lo_off).tolist()
    e_fly = (0.5 * p.flywheel_inertia * z[1:n + 1, W1] ** 2).tolist()
    e_out = (0.5 * p.output_inertia * z[1:n + 1, W3] ** 2).tolist()
    e_spr = (0.5 * p.spring_rate * (z[1:n + 1, TH2] - z[1:n + 1, TH3]) ** 2).tolist()
    starts_l = starts.tolist()
    t_sw_l = t_sw[:n].tolist()
    w_in_l = w_in.tolist()
    w_load_l = w_load.tolist()
    led = plant.ledger
    led.dissipated += float(np.sum(ds_on + ds_off))
    led.input_work += float(np.sum(w_in))
    led.load_work += float(np.sum(w_load))
    acc = plant._acc
    changes = plant._changes
    reports = plant._periods
    index = plant.period_index
    # The first period carries what the sequential path had accumulated at its start.
    a_y, a_y2, a_d, a_pk, a_lo = acc.int_y, acc.int_y2, acc.dissipated, acc.peak, acc.low
    a_in, a_load, a_changes, a_start = acc.input_work, acc.load_work, acc.mode_changes, acc.stored_start
    # Thousands of small records: tuple.__new__ skips the NamedTuple constructors'
    # Python-level __new__ (same objects, a third of the cost).
    new = tuple.__new__
    engaged, held = Mode.ENGAGED, Mode.HELD
    for i in range(n):
        cmd = commands[i]
        changes.append(new(ModeChange, (t_sw_l[i], engaged, held, "switch_off")))
        iy, iy2 = a_y + int_y[i], a_y2 + int_y2[i]
        ref = cmd.torque_reference
        err_sq = iy2 - 2.0 * ref * iy + ref * ref * period
        end = new(StoredEnergy, (e_fly[i], e_out[i], e_spr[i]))
        reports.append(new(PeriodReport, (
            index + i, starts_l[i], period, cmd, iy, iy2, max(a_pk, peak[i]), min(a_lo, low[i]),
            math.sqrt(err_sq) if err_sq > 0.0 else 0.0, a_in + w_in_l[i], a_load + w_load_l[i],
            a_d + diss[i], a_start, end, a_changes + 1,
        )))
        # The next period opens with the clutch on again, as _close_period resolves it.
        changes.append(new(ModeChange, (starts_l[i + 1], held, engaged, "period")))
        a_y = a_y2 = a_d = a_in = a_load = 0.0
        a_pk, a_lo, a_changes, a_start = -math.inf, math.inf, 1, end
    plant.period_index = index + n
    plant.period_start_ns = int(starts_ns[n])
    acc = _PeriodAccumulator(starts_l[n], a_start)
    acc.mode_changes = 1
    plant._acc = acc
    plant.state = z[n, :N_STATE].copy()
    plant.offset = 0.0
    plant.mode = Mode.ENGAGED
    plant._events_at_instant = 0
    return n, cursor

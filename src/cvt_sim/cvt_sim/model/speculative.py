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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .commands import PwmCommand
from .energy import StoredEnergy
from .events import bracketed_root, output_at
from .modes import N_AUG, N_STATE, TH1, TH2, TH3, W1, W3, Actuator, FloatArray, Mode
from .params import Parameters
from .propagator import GL_UNIT_W, GL_UNIT_X, ModePropagator
from .report import ModeChange, PeriodAccumulator, PeriodReport, make_report
from .samples import SampleSink
from .tables import ROW_SLIP, ROW_W2, ROW_Y, ROW_YD, ModeTables

IndexArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

BLOCK_MIN, BLOCK_MAX = 4, 256
_SCAN = 0.5  # the sequential path's two-point scan bound on rate * tau


def eligible(commands: Sequence[PwmCommand], start: int, limit: int) -> int:
    """How many commands from ``start`` (at most ``limit``) fit the pattern."""
    first = commands[start]
    pns = first.period_ns
    n = 0
    for cmd in commands[start:start + limit]:
        if cmd.actuator is not Actuator.CLUTCH or cmd.period_ns != pns or not 0.0 < cmd.on_time < cmd.period:
            break
        n += 1
    return n


def _uniform_samples(prop: ModePropagator, hz: FloatArray, z0: FloatArray, rel0: FloatArray,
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


def _power_increments(prop: ModePropagator, step: float, count: int) -> FloatArray:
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


@dataclass(frozen=True)
class BlockStart:
    """Where a block starts: the plant at the start of its first period, that command applied."""

    state: FloatArray
    input_torque: float
    load_torque: float
    period_start_ns: int
    period_index: int
    acc: PeriodAccumulator  # what the sequential path had accumulated of the first period


@dataclass
class BlockRun:
    """The accepted prefix of a block, for the plant to continue from."""

    accepted: int
    cursor: int                      # the next sample's index
    reports: list[PeriodReport]
    mode_changes: list[ModeChange]
    state: FloatArray                # at the end of the last accepted period
    end_ns: int                      # its end [ns]
    acc: PeriodAccumulator           # of the period opening there (clutch on again)
    input_work: float
    load_work: float
    dissipated: float


def run_block(tables: Mapping[Mode, ModeTables], params: Parameters, start: BlockStart,
              commands: Sequence[PwmCommand], ts: FloatArray, cursor: int, sink: SampleSink,
              grid_step: float | None = None) -> BlockRun | None:
    """Run as many of ``commands`` as pass the checks; None when not one does.

    ``start``: the plant at the start of the first command's period, that
    command already applied (mode ENGAGED). ``grid_step`` [s]: the sample
    times are a uniform grid of that spacing (enables the one-step recursion).
    """
    k = len(commands)
    if k == 0:
        return None
    on_t, off_t = tables[Mode.ENGAGED], tables[Mode.HELD]
    period_ns = commands[0].period_ns
    period = period_ns / 1e9
    t_on = np.array([c.on_time for c in commands])
    t_off = period - t_on
    starts_ns = start.period_start_ns + period_ns * np.arange(k + 1, dtype=np.int64)
    starts = starts_ns / 1e9
    t_sw = starts[:-1] + t_on
    # Transition matrices of every piece: Phi(tau) = sum_m f_m(tau) G_m.
    # Increments Phi(tau) - I = sum_m d_m(tau) G_m keep short pulses accurate.
    inc_on = np.einsum("mk,mij->kij", on_t.prop.basis_rows(t_on), on_t.prop.basis_matrices)
    inc_off = np.einsum("mk,mij->kij", off_t.prop.basis_rows(t_off), off_t.prop.basis_matrices)
    z, z_sw = _states(start, inc_on, inc_off)
    n = _accepted(on_t, off_t, z, z_sw, t_on, t_off)
    if n == 0:
        return None
    # Batch evaluation of samples, integrals and extrema of the accepted pieces.
    stop = int(ts.searchsorted(starts[n]))
    t_samp = ts[cursor:stop]
    seg_of = np.searchsorted(starts[:n + 1], t_samp, side="right") - 1  # period of each sample
    in_on = t_samp < t_sw[seg_of]
    on = _pieces(on_t, params, z[:n], z_sw[:n], t_on[:n], starts[:n], t_samp, seg_of, in_on, grid_step)
    off = _pieces(off_t, params, z_sw[:n], z[1:n + 1], t_off[:n], t_sw[:n], t_samp, seg_of, ~in_on, grid_step)
    if t_samp.size:
        _scatter(sink, params, start, t_samp, in_on, (on, off))
    return _close(params, start, commands, n, stop, z, starts_ns, t_sw, on, off)


def _states(start: BlockStart, inc_on: FloatArray, inc_off: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The states at every period start (k + 1) and at every switch-off (k), by a 7x7 recursion."""
    k = inc_on.shape[0]
    z = np.empty((k + 1, N_AUG))
    z[0, :N_STATE] = start.state
    z[0, N_STATE] = start.input_torque
    z[0, N_STATE + 1] = start.load_torque
    # I + increment holds a short pulse's small entries to full relative precision.
    eye = np.eye(N_AUG)
    step = (eye + inc_off) @ (eye + inc_on)
    z_rows = list(z)  # row views: ndarray.dot(out=) on views is the cheapest call per step
    for s_i, z_i, z_next in zip(list(step), z_rows[:-1], z_rows[1:], strict=True):
        s_i.dot(z_i, out=z_next)
    z_sw = z[:-1] + np.einsum("kij,kj->ki", inc_on, z[:-1])
    return z, z_sw


def _accepted(on_t: ModeTables, off_t: ModeTables, z: FloatArray, z_sw: FloatArray, t_on: FloatArray,
              t_off: FloatArray) -> int:
    """How many periods from the first meet what the speculation assumed."""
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
    return int(bad[0]) if bad.size else int(z_sw.shape[0])


@dataclass
class _PieceFigures:
    """The n pieces of one mode: integrals, extrema and the state at their samples."""

    int_y: FloatArray
    int_y2: FloatArray
    dissipated: FloatArray
    peak: FloatArray
    low: FloatArray
    sample_slots: IndexArray  # indices into the block's samples
    states: FloatArray        # (N_STATE, m)


def _pieces(tables: ModeTables, params: Parameters, z0: FloatArray, z1: FloatArray, tau: FloatArray,
            t0: FloatArray, t_samp: FloatArray, seg_of: IndexArray, mask: BoolArray,
            grid_step: float | None) -> _PieceFigures:
    prop = tables.prop
    nb = prop.n_basis
    n = z0.shape[0]
    nx = GL_UNIT_X.size
    hz = (tables.op @ z0.T).reshape(-1, nb, n).transpose(2, 0, 1)  # (n, cols, nb)
    # Gauss nodes: only y and the damper slip are integrated.
    fn = prop.basis_rows((tau[:, None] * GL_UNIT_X[None, :]).ravel()).reshape(nb, n, nx)
    cols = [ROW_Y, ROW_SLIP]
    vn = hz[:, cols, :] @ fn.transpose(1, 0, 2)  # (n, 2, nx)
    vn += (z0 @ tables.full[:, cols])[:, :, None]
    gy, gs = vn[:, 0], vn[:, 1]
    int_y = tau * (gy @ GL_UNIT_W)
    int_y2 = tau * ((gy * gy) @ GL_UNIT_W)
    diss = params.damping_rate * tau * ((gs * gs) @ GL_UNIT_W)
    # Extrema: both ends exactly (from the recursion's states), and any stationary point.
    ends0 = z0 @ tables.full[:, [ROW_Y, ROW_YD]]
    ends1 = z1 @ tables.full[:, [ROW_Y, ROW_YD]]
    peak = np.maximum(ends0[:, 0], ends1[:, 0])
    low = np.minimum(ends0[:, 0], ends1[:, 0])
    for i in np.flatnonzero(ends0[:, 1] * ends1[:, 1] < 0.0).tolist():
        tm = bracketed_root(output_at(prop, float(ends0[i, 1]), hz[i, ROW_YD]), 0.0, float(tau[i]))
        if tm is not None:
            val = output_at(prop, float(ends0[i, 0]), hz[i, ROW_Y])(tm)
            peak[i], low[i] = max(peak[i], val), min(low[i], val)
    sidx = np.flatnonzero(mask)
    xs = _piece_samples(prop, hz, z0, t_samp, seg_of, sidx, t0, n, grid_step) if sidx.size \
        else np.zeros((N_STATE, 0))
    return _PieceFigures(int_y, int_y2, diss, peak, low, sidx, xs)


def _piece_samples(prop: ModePropagator, hz: FloatArray, z0: FloatArray, t_samp: FloatArray,
                   seg_of: IndexArray, sidx: IndexArray, t0: FloatArray, n: int,
                   grid_step: float | None) -> FloatArray:
    """The states (N_STATE, m) at the samples ``sidx`` of the pieces: padded per piece, then compressed."""
    nb = prop.n_basis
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
        xs: FloatArray = _uniform_samples(prop, hz, z0, rel[:, 0], lmax, grid_step)[valid].T
        return xs
    fs = prop.basis_rows(rel.ravel()).reshape(nb, n, lmax).transpose(1, 0, 2)
    xs = hz[:, :N_STATE, :] @ fs
    xs += z0[:, :N_STATE, None]
    out: FloatArray = xs.transpose(1, 0, 2).reshape(N_STATE, -1)[:, valid.ravel()]
    return out


def _scatter(sink: SampleSink, params: Parameters, start: BlockStart, t_samp: FloatArray, in_on: BoolArray,
             parts: tuple[_PieceFigures, _PieceFigures]) -> None:
    """Samples in time order, both modes' scattered back, written in place into the run's buffer."""
    rows = sink.reserve(t_samp, np.where(in_on, int(Mode.ENGAGED), int(Mode.HELD)))
    for part in parts:
        rows[:N_STATE, part.sample_slots] = part.states
    rows[N_STATE] = start.input_torque
    rows[N_STATE + 1] = start.load_torque
    # Outputs from the state and the mode: omega2 = omega1 (ENGAGED) or 0 (HELD).
    w2 = np.where(in_on, rows[W1], 0.0)
    slip = w2 - rows[W3]
    rows[ROW_Y] = params.spring_rate * (rows[TH2] - rows[TH3])
    rows[ROW_YD] = params.spring_rate * slip
    rows[ROW_SLIP] = slip
    rows[ROW_W2] = w2


def _close(params: Parameters, start: BlockStart, commands: Sequence[PwmCommand], n: int, cursor: int,
           z: FloatArray, starts_ns: NDArray[np.int64], t_sw: FloatArray, on: _PieceFigures,
           off: _PieceFigures) -> BlockRun:
    """Reports, mode changes and the energy account, period by period."""
    period = commands[0].period_ns / 1e9
    w_in = start.input_torque * (z[1:n + 1, TH1] - z[:n, TH1])
    w_load = start.load_torque * (z[1:n + 1, TH3] - z[:n, TH3])
    int_y = (on.int_y + off.int_y).tolist()
    int_y2 = (on.int_y2 + off.int_y2).tolist()
    diss = (on.dissipated + off.dissipated).tolist()
    peak = np.maximum(on.peak, off.peak).tolist()
    low = np.minimum(on.low, off.low).tolist()
    e_fly = (0.5 * params.flywheel_inertia * z[1:n + 1, W1] ** 2).tolist()
    e_out = (0.5 * params.output_inertia * z[1:n + 1, W3] ** 2).tolist()
    e_spr = (0.5 * params.spring_rate * (z[1:n + 1, TH2] - z[1:n + 1, TH3]) ** 2).tolist()
    starts_l = (starts_ns / 1e9).tolist()
    t_sw_l = t_sw[:n].tolist()
    w_in_l = w_in.tolist()
    w_load_l = w_load.tolist()
    acc = start.acc
    changes: list[ModeChange] = []
    reports: list[PeriodReport] = []
    # The first period carries what the sequential path had accumulated at its start.
    a_y, a_y2, a_d, a_pk, a_lo = acc.int_y, acc.int_y2, acc.dissipated, acc.peak, acc.low
    a_in, a_load, a_changes, a_start = acc.input_work, acc.load_work, acc.mode_changes, acc.stored_start
    new = tuple.__new__  # skips NamedTuple's Python-level constructor (thousands of records)
    engaged, held = Mode.ENGAGED, Mode.HELD
    for i in range(n):
        changes.append(new(ModeChange, (t_sw_l[i], engaged, held, "switch_off")))
        end = new(StoredEnergy, (e_fly[i], e_out[i], e_spr[i]))
        reports.append(make_report(start.period_index + i, starts_l[i], period, commands[i], a_y + int_y[i],
                                   a_y2 + int_y2[i], max(a_pk, peak[i]), min(a_lo, low[i]), a_in + w_in_l[i],
                                   a_load + w_load_l[i], a_d + diss[i], a_start, end, a_changes + 1))
        # The next period opens with the clutch on again, as a period's close resolves it.
        changes.append(new(ModeChange, (starts_l[i + 1], held, engaged, "period")))
        a_y = a_y2 = a_d = a_in = a_load = 0.0
        a_pk, a_lo, a_changes, a_start = -np.inf, np.inf, 1, end
    nxt = PeriodAccumulator(starts_l[n], a_start)
    nxt.mode_changes = 1
    return BlockRun(n, cursor, reports, changes, z[n, :N_STATE].copy(), int(starts_ns[n]), nxt,
                    float(np.sum(w_in)), float(np.sum(w_load)), float(np.sum(on.dissipated + off.dissipated)))

"""The switch-mode CVT plant: exact hybrid simulation of the five modes.

:class:`Plant` advances simulated time exactly. Between breakpoints the
mode is linear time invariant and its exact solution is known in closed
form (:mod:`.propagator`); breakpoints are

- PWM period boundaries, where a pending command takes effect;
- commanded switch instants (period start + on-time), placed exactly;
- state events, located by root finding on the exact solution: ratchet
  release (HELD -> FREE, delta reaches 0), ratchet lock (FREE -> HELD, the
  output would turn backwards), over-running clutch release (RELEASED ->
  FREE) and engagement (FREE -> RELEASED, the output would overtake the
  flywheel).

Samples are exact states at any requested times. Each period closes with a
:class:`PeriodReport` of exact integrals (spring torque, its square,
tracking error, damper loss, work) and the :class:`EnergyLedger` keeps the
running balance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from .commands import PwmCommand
from .energy import EnergyLedger, StoredEnergy, stored_energy
from .modes import (
    MODE_DYNAMICS, N_AUG, N_STATE, TH1, TH2, TH3, TIN, TOUT, W1, W3,
    Actuator, Dynamics, FloatArray, Mode, omega2_row, system_matrix,
)
from .params import FIELD_BY_NAME, Parameters
from .propagator import ModePropagator

# Root-finding tolerance on segment-local time [s] (the requirement is 1e-9 s).
EVENT_XTOL = 1e-13
# Longest exactly propagated piece; longer spans are chained (keeps t^j terms small).
MAX_SEGMENT = 1.0
# Mode changes allowed within one advance before the plant declares chattering.
MAX_EVENTS_PER_PERIOD = 1000


@dataclass(frozen=True)
class ModeChange:
    """A change of mode at an exact simulated time [s]."""

    time: float
    previous: Mode
    mode: Mode
    cause: str  # "command", "switch_off", "ratchet_release", "ratchet_lock", ...


@dataclass(frozen=True)
class Samples:
    """Exact plant states at requested times; arrays share the first axis."""

    time: FloatArray     # [s]
    state: FloatArray    # (n, 5): theta1, theta3, omega1, omega3, theta2 [rad, rad/s]
    omega2: FloatArray   # spring input (intermediate shaft) speed [rad/s]
    mode: np.ndarray     # Mode values (int)
    spring_torque: FloatArray  # k delta [N*m]
    damper_torque: FloatArray  # b (omega2 - omega3) [N*m]

    @staticmethod
    def empty() -> "Samples":
        z = np.zeros(0)
        return Samples(z, np.zeros((0, N_STATE)), z, np.zeros(0, dtype=int), z, z)

    @staticmethod
    def concat(parts: list["Samples"]) -> "Samples":
        if not parts:
            return Samples.empty()
        if len(parts) == 1:
            return parts[0]
        return Samples(
            np.concatenate([p.time for p in parts]),
            np.concatenate([p.state for p in parts]),
            np.concatenate([p.omega2 for p in parts]),
            np.concatenate([p.mode for p in parts]),
            np.concatenate([p.spring_torque for p in parts]),
            np.concatenate([p.damper_torque for p in parts]),
        )

    def __len__(self) -> int:
        return int(self.time.size)


@dataclass(frozen=True)
class PeriodReport:
    """Exact figures of one closed PWM period."""

    index: int
    start: float            # [s]
    duration: float         # [s]
    command: PwmCommand     # what was applied
    integral_torque: float  # integral of y dt [N*m*s]
    integral_torque_sq: float  # integral of y^2 dt [N^2*m^2*s]
    peak_torque: float      # max y [N*m]
    min_torque: float       # min y [N*m]
    tracking_error: float   # sqrt(integral of (y - reference)^2 dt) [N*m*s^0.5]
    input_work: float       # [J]
    load_work: float        # [J]
    dissipated: float       # damper [J]
    stored_start: StoredEnergy
    stored_end: StoredEnergy
    mode_changes: int

    @property
    def mean_torque(self) -> float:
        return self.integral_torque / self.duration

    @property
    def rms_error(self) -> float:
        """RMS of y - reference over the period [N*m]."""
        return self.tracking_error / math.sqrt(self.duration)


@dataclass
class AdvanceResult:
    samples: Samples
    mode_changes: list[ModeChange]
    periods: list[PeriodReport]


@dataclass
class _PeriodAccumulator:
    start: float
    stored_start: StoredEnergy
    int_y: float = 0.0
    int_y2: float = 0.0
    peak: float = -math.inf
    low: float = math.inf
    input_work: float = 0.0
    load_work: float = 0.0
    dissipated: float = 0.0
    mode_changes: int = 0


@dataclass
class _EventFn:
    cause: str
    target: Mode
    col: int  # column of g in the per-mode output matrix; col + 1 holds dg/dt


@dataclass
class _ModeTables:
    prop: ModePropagator
    outputs: FloatArray  # (7, n_cols): y, dy/dt, omega2 - omega3, omega2, then event g, dg/dt
    events: list[_EventFn] = field(default_factory=list)


_COL_Y, _COL_YD, _COL_SLIP, _COL_W2 = 0, 1, 2, 3


def sample_grid(t_start: float, t_end: float, interval: float) -> FloatArray:
    """Times k * interval in [t_start, t_end), computed on the nanosecond grid."""
    step = round(interval * 1e9)
    if step <= 0:
        raise ValueError(f"sample interval = {interval!r} is out of range: allowed >= 1e-9 [s]")
    k0 = math.ceil(round(t_start * 1e9) / step)
    k1 = math.ceil(round(t_end * 1e9) / step)
    return np.arange(k0, k1, dtype=np.int64) * step / 1e9


class Plant:
    """Exact simulator of the switch-mode CVT (no ROS; SI units throughout).

    Parameters come from :class:`Parameters` (the paper's by default). The
    plant starts at the parameters' initial state, at time 0, at the start
    of PWM period 0 with ``command`` (default: both switches released).
    """

    def __init__(self, params: Parameters | None = None, command: PwmCommand | None = None) -> None:
        self.params = params if params is not None else Parameters()
        self._tables = self._build_tables(self.params)
        self.reset(command)

    # -- set-up ------------------------------------------------------------------
    @staticmethod
    def _build_tables(p: Parameters) -> dict[Mode, _ModeTables]:
        props = {dyn: ModePropagator(system_matrix(dyn, p)) for dyn in Dynamics}
        k = p.spring_rate
        e = np.eye(N_AUG)
        c_delta = e[TH2] - e[TH3]
        event_defs: dict[Mode, list[tuple[str, FloatArray, Mode]]] = {
            Mode.HELD: [("ratchet_release", c_delta, Mode.FREE)],
            Mode.RELEASED: [("overrun_release", -c_delta, Mode.FREE)],
            Mode.FREE: [("ratchet_lock", e[W3], Mode.HELD),
                        ("overrun_engage", e[W1] - e[W3], Mode.RELEASED)],
        }
        tables: dict[Mode, _ModeTables] = {}
        for mode in Mode:
            prop = props[MODE_DYNAMICS[mode]]
            mt = prop.matrix.T
            w2 = omega2_row(mode)
            cols = [k * c_delta, mt @ (k * c_delta), w2 - e[W3], w2]
            events = []
            for cause, c, target in event_defs.get(mode, []):
                events.append(_EventFn(cause, target, len(cols)))
                cols += [c, mt @ c]
            tables[mode] = _ModeTables(prop, np.array(cols).T, events)
        return tables

    def reset(self, command: PwmCommand | None = None) -> None:
        """Back to the parameters' initial state at t = 0, period 0."""
        p = self.params
        self.time = 0.0
        self.state = np.array([
            p.initial_flywheel_angle, p.initial_output_angle, p.initial_flywheel_speed,
            p.initial_output_speed, p.initial_spring_input_angle,
        ], dtype=float)
        self.input_torque = p.input_torque
        self.load_torque = p.load_torque
        self.command = command if command is not None else PwmCommand(period=p.pwm_period)
        self.pending: PwmCommand | None = None
        self.period_index = 0
        self.period_start_ns = 0
        self.ledger = EnergyLedger(initial=stored_energy(p, self.state))
        self._acc = _PeriodAccumulator(0.0, self.ledger.initial)
        self._changes: list[ModeChange] = []
        self._periods: list[PeriodReport] = []
        self.mode = self._resolve_mode(self._actuator_on())
        self._events_this_period = 0

    def set_parameters(self, params: Parameters) -> None:
        """Change physical parameters from now on; the state carries over."""
        before = self.stored().total
        self._tables = self._build_tables(params)
        self.params = params
        # A new spring rate or inertia changes the stored energy at one instant.
        self.ledger.parameter_steps += self.stored().total - before
        self.mode = self._resolve_mode(self._actuator_on())

    def set_command(self, command: PwmCommand) -> None:
        """Queue a command; it takes effect at the next period boundary."""
        self.pending = command

    def set_torques(self, *, load_torque: float | None = None, input_torque: float | None = None) -> None:
        """Change Tout / Tin [N*m] from the current instant on."""
        if load_torque is not None:
            self.load_torque = FIELD_BY_NAME["load_torque"].check(load_torque)
        if input_torque is not None:
            self.input_torque = FIELD_BY_NAME["input_torque"].check(input_torque)
        if load_torque is not None or input_torque is not None:
            self.mode = self._resolve_mode(self._actuator_on())

    # -- queries -------------------------------------------------------------------
    # Period boundaries sit on the integer-nanosecond grid of ROS time, so
    # they coincide exactly with sample grids built the same way (ns / 1e9).
    @property
    def period_start(self) -> float:
        return self.period_start_ns / 1e9

    @property
    def period_end(self) -> float:
        return (self.period_start_ns + self.command.period_ns) / 1e9

    @property
    def switch_time(self) -> float:
        """When the actuator switches off in the current period [s]."""
        return self.period_start + self.command.on_time

    def stored(self) -> StoredEnergy:
        return stored_energy(self.params, self.state)

    def spring_torque(self) -> float:
        return self.params.spring_rate * float(self.state[TH2] - self.state[TH3])

    def omega2(self) -> float:
        return float(omega2_row(self.mode)[:N_STATE] @ self.state)

    def sample(self) -> Samples:
        """The current state as a one-row :class:`Samples`."""
        return self._sample_block(np.array([self.time]), self._tables[self.mode],
                                  self._coefficients(self._tables[self.mode].prop), self.time)

    # -- advancing -------------------------------------------------------------------
    def advance_to(self, t_end: float, sample_times: FloatArray | None = None) -> AdvanceResult:
        """Advance exactly to ``t_end`` [s].

        ``sample_times`` (sorted, within [now, t_end)) are returned as exact
        samples; a sample at a switching instant shows the state (which is
        continuous) and the mode after the switch.
        """
        if not math.isfinite(t_end) or t_end < self.time:
            raise ValueError(f"t_end = {t_end!r} must be finite and >= the current time {self.time!r}")
        ts = np.asarray(sample_times, dtype=float) if sample_times is not None else np.zeros(0)
        if ts.size and (ts[0] < self.time or ts[-1] > t_end or np.any(np.diff(ts) < 0)):
            raise ValueError(f"sample_times must be sorted and lie within [{self.time!r}, {t_end!r}] [s]")
        self._changes = []
        self._periods = []
        parts: list[Samples] = []
        cursor = 0
        while True:
            bp = min(t_end, self.period_end)
            if self._actuator_on() and self.time < self.switch_time:
                bp = min(bp, self.switch_time)
            while self.time < bp:
                cursor = self._propagate(bp, ts, cursor, parts)
            if self.time >= self.period_end:
                self._close_period()
                continue
            if self.command.actuator is not Actuator.NONE and self.time == self.switch_time \
                    and self.command.on_time < self.command.period and self._mode_is_actuated():
                self._set_mode(self._resolve_mode(False), "switch_off")
            if self.time >= t_end:
                break
        # Samples exactly at t_end belong to the state now reached.
        if cursor < ts.size:
            tail = ts[cursor:]
            tables = self._tables[self.mode]
            parts.append(self._sample_block(tail, tables, self._coefficients(tables.prop), self.time))
        return AdvanceResult(Samples.concat(parts), self._changes, self._periods)

    def run_periods(self, commands: list[PwmCommand], sample_interval: float | None = None) -> AdvanceResult:
        """Run one period per command (each queued at its period's start)."""
        samples: list[Samples] = []
        changes: list[ModeChange] = []
        periods: list[PeriodReport] = []
        for cmd in commands:
            self._apply_now(cmd)
            t_end = self.period_end
            ts = None
            if sample_interval:
                ts = sample_grid(self.time, t_end, sample_interval)
            res = self.advance_to(t_end, ts)
            samples.append(res.samples)
            changes += res.mode_changes
            periods += res.periods
        return AdvanceResult(Samples.concat(samples), changes, periods)

    def _apply_now(self, cmd: PwmCommand) -> None:
        """Start the current period over with ``cmd`` (only at a period start)."""
        if self.time != self.period_start:
            self.set_command(cmd)
            return
        self.command = cmd
        self.pending = None
        self._set_mode(self._resolve_mode(self._actuator_on()), "command")

    # -- internals -------------------------------------------------------------------
    def _actuator_on(self) -> bool:
        c = self.command
        return c.actuator is not Actuator.NONE and self.time < self.period_start + c.on_time

    def _mode_is_actuated(self) -> bool:
        return self.mode in (Mode.ENGAGED, Mode.BRAKED)

    def _delta(self) -> float:
        return float(self.state[TH2] - self.state[TH3])

    def _resolve_mode(self, actuator_on: bool) -> Mode:
        if actuator_on:
            return Mode.ENGAGED if self.command.actuator is Actuator.CLUTCH else Mode.BRAKED
        d = self._delta()
        tol = 1e-12 + 8 * np.finfo(float).eps * abs(float(self.state[TH3]))
        if d > tol:
            return Mode.HELD
        if d < -tol:
            return Mode.RELEASED
        self.state[TH2] = self.state[TH3]  # delta is exactly 0 in FREE
        return Mode.FREE

    def _set_mode(self, mode: Mode, cause: str) -> None:
        if mode is not self.mode:
            self._changes.append(ModeChange(self.time, self.mode, mode, cause))
            self._acc.mode_changes += 1
            self.mode = mode

    def _z(self) -> FloatArray:
        z = np.empty(N_AUG)
        z[:N_STATE] = self.state
        z[TIN] = self.input_torque
        z[TOUT] = self.load_torque
        return z

    def _coefficients(self, prop: ModePropagator) -> FloatArray:
        return prop.coefficients(self._z())

    def _close_period(self) -> None:
        acc = self._acc
        cmd = self.command
        dur = self.time - acc.start
        ref = cmd.torque_reference
        err_sq = acc.int_y2 - 2.0 * ref * acc.int_y + ref * ref * dur
        now = self.stored()
        self._periods.append(PeriodReport(
            index=self.period_index, start=acc.start, duration=dur, command=cmd,
            integral_torque=acc.int_y, integral_torque_sq=acc.int_y2,
            peak_torque=acc.peak, min_torque=acc.low, tracking_error=math.sqrt(max(err_sq, 0.0)),
            input_work=acc.input_work, load_work=acc.load_work, dissipated=acc.dissipated,
            stored_start=acc.stored_start, stored_end=now, mode_changes=acc.mode_changes,
        ))
        self.period_index += 1
        self.period_start_ns += self.command.period_ns
        self._events_this_period = 0
        if self.pending is not None:
            self.command = self.pending
            self.pending = None
        self._acc = _PeriodAccumulator(self.time, now)
        self._set_mode(self._resolve_mode(self._actuator_on()), "period")

    def _sample_block(self, times: FloatArray, tables: _ModeTables, h: FloatArray, t0: float) -> Samples:
        f = tables.prop.basis_array(times - t0)
        z = f @ h
        y = z @ tables.outputs[:, _COL_Y]
        slip = z @ tables.outputs[:, _COL_SLIP]
        return Samples(
            time=np.array(times, dtype=float), state=z[:, :N_STATE].copy(),
            omega2=z @ tables.outputs[:, _COL_W2], mode=np.full(times.size, int(self.mode)),
            spring_torque=y, damper_torque=self.params.damping_rate * slip,
        )

    def _propagate(self, t_target: float, ts: FloatArray, cursor: int, parts: list[Samples]) -> int:
        """One exact piece in the current mode, stopping at the first state event."""
        tables = self._tables[self.mode]
        prop = tables.prop
        t0 = self.time
        tau = min(t_target - t0, MAX_SEGMENT)
        h = self._coefficients(prop)
        hc = h @ tables.outputs  # (n_basis, n_cols): outputs as basis coefficients
        grid = self._scan_grid(prop, tau)
        fg = prop.basis_array(grid)
        vals = fg @ hc  # (n_grid, n_cols)

        tau_end, event = tau, None
        for ev in tables.events:
            t_hit = self._first_crossing(prop, hc[:, ev.col], hc[:, ev.col + 1], grid, vals[:, ev.col],
                                         vals[:, ev.col + 1])
            if t_hit is not None and t_hit < tau_end:
                tau_end, event = t_hit, ev
        if event is not None:
            keep = grid < tau_end
            grid = np.append(grid[keep], tau_end)
            vals = np.vstack([vals[keep], np.array(prop.basis(tau_end)) @ hc])
        seg_end = t0 + tau_end if event is not None or tau < t_target - t0 else t_target

        # Samples inside [t0, seg_end).
        stop = int(np.searchsorted(ts, seg_end, side="left"))
        if stop > cursor:
            parts.append(self._sample_block(ts[cursor:stop], tables, h, t0))
            cursor = stop

        # Exact integrals over the piece.
        p = self.params
        fint, gram = prop.gram(tau_end)
        hy = hc[:, _COL_Y]
        hs = hc[:, _COL_SLIP]
        acc = self._acc
        acc.int_y += float(fint @ hy)
        acc.int_y2 += float(hy @ gram @ hy)
        diss = p.damping_rate * float(hs @ gram @ hs)
        z_end = np.array(prop.basis(tau_end)) @ h
        w_in = self.input_torque * float(z_end[TH1] - self.state[TH1])
        w_load = self.load_torque * float(z_end[TH3] - self.state[TH3])
        acc.dissipated += diss
        acc.input_work += w_in
        acc.load_work += w_load
        self.ledger.dissipated += diss
        self.ledger.input_work += w_in
        self.ledger.load_work += w_load
        peak, low = self._extrema(prop, hc[:, _COL_Y], hc[:, _COL_YD], grid, vals[:, _COL_Y],
                                  vals[:, _COL_YD])
        acc.peak = max(acc.peak, peak)
        acc.low = min(acc.low, low)

        self.state = z_end[:N_STATE].copy()
        self.time = seg_end
        if event is not None:
            self._events_this_period += 1
            if self._events_this_period > MAX_EVENTS_PER_PERIOD:
                raise RuntimeError(f"mode chattering: more than {MAX_EVENTS_PER_PERIOD} events "
                                   f"in period {self.period_index} at t = {self.time!r}")
            if event.target is Mode.FREE or self.mode is Mode.FREE:
                self.state[TH2] = self.state[TH3]  # FREE holds delta = 0 exactly
            self._set_mode(event.target, event.cause)
        return cursor

    @staticmethod
    def _scan_grid(prop: ModePropagator, tau: float) -> FloatArray:
        # Event functions are sums of a low-degree polynomial and exponentials of
        # rate <= prop.rate; on panels of 0.5 / rate neither g nor dg/dt can
        # cross zero twice unseen, which the extremum check below relies on.
        n = 1 + max(1, math.ceil(tau * prop.rate / 0.5))
        return np.linspace(0.0, tau, n)

    @staticmethod
    def _first_crossing(prop: ModePropagator, hg: FloatArray, hd: FloatArray, grid: FloatArray,
                        g: FloatArray, gd: FloatArray) -> float | None:
        """First time in [0, tau] where g goes from >= 0 to < 0."""
        def gf(t: float) -> float:
            return float(np.dot(prop.basis(t), hg))

        def gdf(t: float) -> float:
            return float(np.dot(prop.basis(t), hd))

        if g[0] < 0.0 or (g[0] == 0.0 and gd[0] < 0.0):
            return 0.0  # inconsistent on entry: the one-way device acts at once
        for i in range(grid.size - 1):
            a, b = float(grid[i]), float(grid[i + 1])
            if g[i + 1] < 0.0:
                return float(brentq(gf, a, b, xtol=EVENT_XTOL)) if g[i] > 0.0 else a
            if gd[i] < 0.0 < gd[i + 1]:
                # A dip between scan points: does its minimum go below zero?
                tm = float(brentq(gdf, a, b, xtol=EVENT_XTOL))
                if gf(tm) < 0.0:
                    return float(brentq(gf, a, tm, xtol=EVENT_XTOL))
        return None

    @staticmethod
    def _extrema(prop: ModePropagator, hy: FloatArray, hd: FloatArray, grid: FloatArray,
                 y: FloatArray, yd: FloatArray) -> tuple[float, float]:
        """Exact max and min of y over the piece (endpoints and stationary points)."""
        hi, lo = float(np.max(y)), float(np.min(y))
        flips = np.nonzero(np.sign(yd[:-1]) * np.sign(yd[1:]) < 0)[0]
        for i in flips:
            tm = float(brentq(lambda t: float(np.dot(prop.basis(t), hd)), grid[i], grid[i + 1],
                              xtol=EVENT_XTOL))
            v = float(np.dot(prop.basis(tm), hy))
            hi, lo = max(hi, v), min(lo, v)
        return hi, lo

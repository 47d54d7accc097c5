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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

from . import roadload, speculative
from .commands import PwmCommand
from .energy import EnergyLedger, StoredEnergy, stored_energy
from .modes import (
    MODE_DYNAMICS,
    N_AUG,
    N_STATE,
    TH1,
    TH2,
    TH3,
    TIN,
    TOUT,
    W1,
    W3,
    Actuator,
    Dynamics,
    FloatArray,
    Mode,
    omega2_row,
    system_matrix,
)
from .params import FIELD_BY_NAME, Parameters
from .propagator import ModePropagator

# Root-finding tolerance on segment-local time [s] (the requirement is 1e-9 s).
EVENT_XTOL = 1e-13
# Relative rounding of an output evaluated as a sum of terms (x its sum of |terms|).
ROUNDING = 1e-12
# Longest exactly propagated piece; longer spans are chained (keeps t^j terms small).
MAX_SEGMENT = 1.0
# State events in a row at one instant (within 1e-12 s) before the plant
# declares Zeno chattering; a ratchet rattling at a high but finite rate
# (an undamped stiff spring) is physics and runs on.
MAX_EVENTS_AT_ONE_INSTANT = 64
# When one-way devices flip back and forth at one instant (an excursion shorter
# than double precision resolves), the mode is held this long [s] before the
# next test: the switching resolution of the model.
MIN_DWELL = 1e-9
# A one-way device that keeps flip-flopping (flywheel and output turning
# together through the over-running clutch at ~1e-9 rad/s, a sliding mode)
# would take 1 ns per step forever: each further flip-flop in a row doubles
# the hold, up to this [s]. Both modes then move the machine alike to within
# the hold times its (tiny) relative acceleration.
MAX_CHATTER_DWELL = 1e-3


class ModeChange(NamedTuple):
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


class PeriodReport(NamedTuple):
    """Exact figures of one closed PWM period."""

    period_index: int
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
    full: FloatArray  # (7, 7 + n_cols): identity (the state), then y, dy/dt, w2 - w3, w2, event g, dg/dt
    events: list[_EventFn] = field(default_factory=list)
    op: FloatArray = field(default_factory=lambda: np.zeros(0))  # z0 -> basis coefficients of `full`
    abs_full_t: FloatArray = field(default_factory=lambda: np.zeros(0))  # |full|^T, for rounding scales


_COL_Y, _COL_YD, _COL_SLIP, _COL_W2 = 0, 1, 2, 3  # output columns (after the 7 state columns)
_N_COMMON = N_AUG + 4  # state and the outputs every mode has


class _SampleSink:
    """Collects the sample rows of one advance into one preallocated buffer.

    Samples arrive in time order; writing each piece straight into its place
    saves a concatenation of the whole run (the largest single cost of a
    long batch run). ``capacity`` is the number of requested times.
    """

    def __init__(self, capacity: int) -> None:
        self.times = np.empty(capacity)
        self.rows = np.empty((_N_COMMON, capacity))
        self.modes = np.empty(capacity, dtype=int)
        self.n = 0

    def reserve(self, times: FloatArray, mode: "int | np.ndarray") -> FloatArray:
        """Claim the next ``len(times)`` slots; returns their (_N_COMMON, m) rows to fill."""
        a, b = self.n, self.n + times.size
        if b > self.times.size:
            raise AssertionError("more samples than requested times")  # a bug, not bad input
        self.times[a:b] = times
        self.modes[a:b] = mode
        self.n = b
        return self.rows[:, a:b]

    def add(self, times: FloatArray, rows: FloatArray, mode: "int | np.ndarray") -> None:
        """``rows``: (>= _N_COMMON, len(times)), one column per time; one mode or one per time."""
        self.reserve(times, mode)[:] = rows[:_N_COMMON]




def _root_past(g: Callable[[float], float], a: float, b: float) -> float:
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


def _bracketed_root(g: Callable[[float], float], a: float, b: float) -> float | None:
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
        self._zbuf = np.empty(N_AUG)
        self._tables = self._build_tables(self.params)
        self.reset(command)

    # -- set-up ------------------------------------------------------------------
    @staticmethod
    def _build_tables(p: Parameters) -> dict[Mode, _ModeTables]:
        props = {dyn: ModePropagator(system_matrix(dyn, p)) for dyn in Dynamics}
        k = p.spring_rate
        e = np.eye(N_AUG)
        c_delta = e[TH2] - e[TH3]
        # Torque the ratchet must push on the locked flywheel and shaft: k delta - b w3 - Tin.
        c_lock = k * c_delta - p.damping_rate * e[W3] - e[TIN]
        event_defs: dict[Mode, list[tuple[str, FloatArray, Mode]]] = {
            Mode.ENGAGED: [("flywheel_stall", e[W1], Mode.STALLED)],
            Mode.STALLED: [("flywheel_unstall", c_lock, Mode.ENGAGED)],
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
            full = np.hstack([np.eye(N_AUG), np.array(cols).T])
            tables[mode] = _ModeTables(prop, full, events, prop.output_operator(full), np.abs(full.T))
        return tables

    def reset(self, command: PwmCommand | None = None) -> None:
        """Back to the parameters' initial state at t = 0, period 0."""
        p = self.params
        self.offset = 0.0  # time since the period start [s]: the exact coordinate of switching
        self.state = np.array([
            p.initial_flywheel_angle, p.initial_output_angle, p.initial_flywheel_speed,
            p.initial_output_speed, p.initial_spring_input_angle,
        ], dtype=float)
        self.input_torque = p.input_torque
        self.load_torque = roadload.load_torque(p, float(self.state[W3]))
        self.command = command if command is not None else PwmCommand(period=p.pwm_period)
        self.pending: PwmCommand | None = None
        self.period_index = 0
        self.period_start_ns = 0
        self.ledger = EnergyLedger(initial=stored_energy(p, self.state))
        self._acc = _PeriodAccumulator(0.0, self.ledger.initial)
        self._changes: list[ModeChange] = []
        self._periods: list[PeriodReport] = []
        self.mode = self._resolve_mode(self._actuator_on())
        self._events_at_instant = 0
        self._chatter = 0  # flip-flops in a row (see MAX_CHATTER_DWELL)

    def clone(self) -> "Plant":
        """An independent copy sharing the (immutable) mode tables: a predictor."""
        other = Plant.__new__(Plant)
        other.__dict__.update(self.__dict__)
        other.state = self.state.copy()
        other._zbuf = np.empty(N_AUG)
        other.ledger = EnergyLedger(self.ledger.initial, self.ledger.input_work, self.ledger.load_work,
                                    self.ledger.dissipated, self.ledger.parameter_steps)
        other._acc = _PeriodAccumulator(**self._acc.__dict__)
        other._changes = []
        other._periods = []
        return other

    def predict_period(self, command: PwmCommand) -> PeriodReport:
        """Exact report of one period run with ``command`` from the current state.

        The plant is left untouched; the prediction's period starts now (on
        the nanosecond grid).
        """
        trial = self.clone()
        trial.period_start_ns = round(trial.time * 1e9)
        trial.offset = 0.0
        trial._acc = _PeriodAccumulator(trial.time, trial.stored())
        trial._events_at_instant = 0
        return trial.run_periods([command]).periods[0]

    def actuated_torque(self, actuator: Actuator) -> "Callable[[float], float]":
        """y(t) [N*m], t [s] from now, if ``actuator`` were switched on now and held.

        Exact (the actuated modes have no state events): for predicting when
        a pulse reaches a torque, which a sampled signal cannot show.
        """
        if actuator is Actuator.NONE:
            raise ValueError("actuator must be clutch or brake")
        tables = self._tables[Mode.ENGAGED if actuator is Actuator.CLUTCH else Mode.BRAKED]
        z = self._z()
        hy = (tables.op @ z).reshape(-1, tables.prop.n_basis)[N_AUG + _COL_Y].tolist()
        y0 = float(tables.full[:, N_AUG + _COL_Y] @ z)
        basis = tables.prop.basis
        return lambda t: y0 + math.fsum(a * b for a, b in zip(hy, basis(t), strict=True))

    def set_state(self, state: FloatArray, *, time: float | None = None) -> None:
        """Overwrite the state x = [theta1, theta3, omega1, omega3, theta2] (e.g. from a measurement)."""
        x = np.asarray(state, dtype=float)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise ValueError(f"state must be 5 finite numbers [rad, rad, rad/s, rad/s, rad], got {state!r}")
        self.state = x.copy()
        if time is not None:
            self.time = float(time)
        self.mode = self._resolve_mode(self._actuator_on())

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
    def time(self) -> float:
        """Simulated time [s]: the period start (integer ns) plus the offset within it."""
        return self.period_start_ns / 1e9 + self.offset

    @time.setter
    def time(self, value: float) -> None:
        self.offset = float(value) - self.period_start_ns / 1e9

    @property
    def period_end(self) -> float:
        return (self.period_start_ns + self.command.period_ns) / 1e9

    def stored(self) -> StoredEnergy:
        return stored_energy(self.params, self.state)

    def spring_torque(self) -> float:
        return self.params.spring_rate * float(self.state[TH2] - self.state[TH3])

    def sample(self) -> Samples:
        """The current state as a one-row :class:`Samples`."""
        sink = _SampleSink(1)
        self._sample_now(np.array([self.time]), sink)
        return self._rows_to_samples(sink)

    # -- advancing -------------------------------------------------------------------
    def advance_to(self, t_end: float, sample_times: FloatArray | None = None) -> AdvanceResult:
        """Advance exactly to ``t_end`` [s].

        ``sample_times`` (sorted, within [now, t_end]) are returned as exact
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
        sink = _SampleSink(ts.size)
        cursor = self._advance(t_end, ts, 0, sink)
        if cursor < ts.size:  # samples exactly at t_end: the state now reached
            self._sample_now(ts[cursor:], sink)
        return AdvanceResult(self._rows_to_samples(sink), self._changes, self._periods)

    def run_periods(self, commands: list[PwmCommand], sample_interval: float | None = None) -> AdvanceResult:
        """Run one period per command, each applied at its period's start.

        With ``sample_interval`` [s], samples on that grid (nanosecond-exact)
        over the whole run, end excluded.
        """
        self._changes = []
        self._periods = []
        t_final = (self.period_start_ns + sum(c.period_ns for c in commands)) / 1e9
        ts = sample_grid(self.time, t_final, sample_interval) if sample_interval else np.zeros(0)
        grid_step = round(sample_interval * 1e9) / 1e9 if sample_interval else None
        sink = _SampleSink(ts.size)
        cursor = 0
        i = 0
        block = speculative.BLOCK_MIN  # grows while speculation holds, shrinks when it fails
        skip = 0
        while i < len(commands):
            self._apply_now(commands[i])
            # Speculation assumes one load for the whole block: not with a road load.
            fast = self.pending is None and skip == 0 and not self.params.road_load_active
            n = speculative.eligible(commands, i, block) if fast else 0
            if n > 1:
                done, cursor = speculative.run_block(self, commands[i:i + n], ts, cursor, sink,
                                                     grid_step=grid_step)
                block = min(2 * block, speculative.BLOCK_MAX) if done == n else speculative.BLOCK_MIN
                if done:
                    i += done
                    continue
                skip = 8  # this stretch has events: go exact for a while
            skip = max(skip - 1, 0)
            cursor = self._advance(self.period_end, ts, cursor, sink)
            i += 1
        return AdvanceResult(self._rows_to_samples(sink), self._changes, self._periods)

    def _advance(self, t_end: float, ts: FloatArray, cursor: int, sink: "_SampleSink") -> int:
        # Breakpoints are offsets within the period, so an on-time is applied
        # exactly however large the absolute time has grown.
        while True:
            cmd = self.command
            length = cmd.period_ns / 1e9
            end_ns = round(t_end * 1e9)
            end_off = (end_ns - self.period_start_ns) / 1e9 if end_ns / 1e9 == t_end else t_end - self.period_start
            bp = min(end_off, length)
            if self._actuator_on() and self.offset < cmd.on_time:
                bp = min(bp, cmd.on_time)
            while self.offset < bp:
                cursor = self._propagate(bp, ts, cursor, sink)
            if self.offset >= length:
                self._close_period()
                continue
            if cmd.actuator is not Actuator.NONE and self.offset == cmd.on_time \
                    and cmd.on_time < cmd.period and self._mode_is_actuated():
                self._set_mode(self._resolve_mode(False), "switch_off")
            if self.offset >= end_off:
                return cursor

    def _sample_now(self, times: FloatArray, sink: "_SampleSink") -> None:
        tables = self._tables[self.mode]
        z = self._z()
        hz = (tables.op @ z).reshape(-1, tables.prop.n_basis)
        rows = hz @ tables.prop.basis_rows(times - self.time)
        rows += (tables.full.T @ z)[:, None]
        sink.add(times, rows, int(self.mode))

    def apply_at_boundary(self, cmd: PwmCommand) -> None:
        """At a period start: run this period with ``cmd``; elsewhere: queue it."""
        self._apply_now(cmd)

    def _apply_now(self, cmd: PwmCommand) -> None:
        """Start the current period over with ``cmd`` (only at a period start)."""
        if self.offset != 0.0:
            self.set_command(cmd)
            return
        self.command = cmd
        self.pending = None
        self._set_mode(self._resolve_mode(self._actuator_on()), "command")

    # -- internals -------------------------------------------------------------------
    def _actuator_on(self) -> bool:
        c = self.command
        return c.actuator is not Actuator.NONE and self.offset < c.on_time

    def _mode_is_actuated(self) -> bool:
        return self.mode in (Mode.ENGAGED, Mode.BRAKED, Mode.STALLED)

    def _lock_torque(self) -> float:
        p = self.params
        return p.spring_rate * self._delta() - p.damping_rate * float(self.state[W3]) - self.input_torque

    def _delta(self) -> float:
        return float(self.state[TH2] - self.state[TH3])

    def _resolve_mode(self, actuator_on: bool) -> Mode:
        if actuator_on:
            if self.command.actuator is Actuator.BRAKE:
                return Mode.BRAKED
            if self.state[W1] <= 0.0 and self._lock_torque() >= 0.0:
                self.state[W1] = 0.0
                return Mode.STALLED  # clutching a flywheel at rest against the ratchet
            return Mode.ENGAGED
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

    def _close_period(self) -> None:
        acc = self._acc
        cmd = self.command
        dur = self.offset
        ref = cmd.torque_reference
        err_sq = acc.int_y2 - 2.0 * ref * acc.int_y + ref * ref * dur
        now = self.stored()
        self._periods.append(PeriodReport(
            period_index=self.period_index, start=acc.start, duration=dur, command=cmd,
            integral_torque=acc.int_y, integral_torque_sq=acc.int_y2,
            peak_torque=acc.peak, min_torque=acc.low, tracking_error=math.sqrt(max(err_sq, 0.0)),
            input_work=acc.input_work, load_work=acc.load_work, dissipated=acc.dissipated,
            stored_start=acc.stored_start, stored_end=now, mode_changes=acc.mode_changes,
        ))
        self.period_index += 1
        self.period_start_ns += self.command.period_ns
        self.offset = 0.0
        self._events_at_instant = 0
        if self.pending is not None:
            self.command = self.pending
            self.pending = None
        if self.params.road_load_active:
            # The road load is held over each period, updated at its boundary (roadload).
            self.load_torque = roadload.load_torque(self.params, float(self.state[W3]))
        self._acc = _PeriodAccumulator(self.time, now)
        self._set_mode(self._resolve_mode(self._actuator_on()), "period")

    def _rows_to_samples(self, sink: "_SampleSink") -> Samples:
        n = sink.n
        if n == 0:
            return Samples.empty()
        v = sink.rows[:, :n]
        o = N_AUG
        # Views of the one buffer; state is its transposed (column-major) view.
        return Samples(time=sink.times[:n], state=v[:N_STATE].T, omega2=v[o + _COL_W2], mode=sink.modes[:n],
                       spring_torque=v[o + _COL_Y],
                       damper_torque=self.params.damping_rate * v[o + _COL_SLIP])

    def _propagate(self, off_target: float, ts: FloatArray, cursor: int, out: "_SampleSink",
                   no_events: bool = False) -> int:
        """One exact piece in the current mode, stopping at the first state event.

        A single basis evaluation serves the event scan, the quadrature of the
        period integrals and the requested samples; only a piece cut short by
        an event needs a second one for its quadrature.
        """
        tables = self._tables[self.mode]
        prop = tables.prop
        t0 = self.time
        off0 = self.offset
        tau = min(off_target - off0, MAX_SEGMENT, prop.max_span)
        z = self._zbuf
        z[:N_STATE] = self.state
        z[TIN] = self.input_torque
        z[TOUT] = self.load_torque
        hz = (tables.op @ z).reshape(-1, prop.n_basis)  # outputs x increment coefficients
        base = tables.full.T @ z  # every output at the piece start, exactly
        grid = self._scan_grid(prop, tau)
        nodes, weights = prop.gauss_nodes(tau)
        stop = int(ts.searchsorted(t0 + tau))
        ng, nn = grid.shape[0], nodes.shape[0]
        v = hz @ prop.basis_rows(np.concatenate((grid, nodes, ts[cursor:stop] - t0)))
        v += base[:, None]
        o = N_AUG

        tau_end, event = tau, None
        dwell = self._events_at_instant >= 2  # a flip-flop at this instant: hold for MIN_DWELL
        if dwell and not no_events and tau > MIN_DWELL:
            hold = min(MIN_DWELL * 2.0 ** min(self._chatter, 40), MAX_CHATTER_DWELL, tau)
            self._chatter += 1
            return self._propagate(off0 + hold, ts, cursor, out, no_events=True)
        if tables.events and not no_events:
            # Rounding scale of each output at the start: sum of |terms| of c . z.
            scale = tables.abs_full_t @ np.abs(z)
        for ev in tables.events if not no_events else ():
            c = o + ev.col
            t_hit = self._first_crossing(prop, float(base[c]), hz[c], float(base[c + 1]), hz[c + 1],
                                         v[c, :ng], v[c + 1, :ng], grid,
                                         ROUNDING * float(scale[c]), ROUNDING * float(scale[c + 1]))
            if t_hit is not None and t_hit < tau_end:
                tau_end, event = t_hit, ev
        if event is None:
            y_n = v[o + _COL_Y, ng:ng + nn]
            s_n = v[o + _COL_SLIP, ng:ng + nn]
            z_end = v[:N_STATE, ng - 1]
            off_end = off0 + tau if tau < off_target - off0 else off_target
            ys, yds = v[o + _COL_Y, :ng], v[o + _COL_YD, :ng]
        else:
            nodes, weights = prop.gauss_nodes(tau_end)
            vn = hz @ prop.basis_rows(np.append(nodes, tau_end))
            vn += base[:, None]
            y_n, s_n = vn[o + _COL_Y, :-1], vn[o + _COL_SLIP, :-1]
            z_end = vn[:N_STATE, -1]
            off_end = off0 + tau_end
            keep = grid < tau_end
            ys = np.append(v[o + _COL_Y, :ng][keep], vn[o + _COL_Y, -1])
            yds = np.append(v[o + _COL_YD, :ng][keep], vn[o + _COL_YD, -1])
            grid = np.append(grid[keep], tau_end)
            stop = int(ts.searchsorted(self.period_start + off_end))

        if stop > cursor:  # samples inside [t0, seg_end)
            out.add(ts[cursor:stop], v[:_N_COMMON, ng + nn:ng + nn + stop - cursor], int(self.mode))
            cursor = stop

        # Exact integrals over the piece (the Gauss rule is exact for these integrands).
        int_y = float(weights @ y_n)
        int_y2 = float(weights @ (y_n * y_n))
        diss = self.params.damping_rate * float(weights @ (s_n * s_n))
        w_in = self.input_torque * float(z_end[TH1] - self.state[TH1])
        w_load = self.load_torque * float(z_end[TH3] - self.state[TH3])
        acc = self._acc
        acc.int_y += int_y
        acc.int_y2 += int_y2
        acc.dissipated += diss
        acc.input_work += w_in
        acc.load_work += w_load
        led = self.ledger
        led.dissipated += diss
        led.input_work += w_in
        led.load_work += w_load
        self._extrema(prop, float(base[o + _COL_Y]), hz[o + _COL_Y], float(base[o + _COL_YD]), hz[o + _COL_YD],
                      grid, ys, yds, acc)

        self.state = z_end.copy()
        self.offset = off_end
        if self.mode is Mode.STALLED:
            self.state[W1] = 0.0  # held at rest exactly (the basis sum rounds)
        if event is None:
            self._events_at_instant = 0
            if not no_events:
                self._chatter = 0  # a piece with room for an event and none: not sliding
        else:
            self._events_at_instant = self._events_at_instant + 1 if tau_end < 1e-12 else 0
            if self._events_at_instant > MAX_EVENTS_AT_ONE_INSTANT:
                raise RuntimeError(f"Zeno chattering: {MAX_EVENTS_AT_ONE_INSTANT} state events at "
                                   f"t = {self.time!r} s in mode {self.mode.name}")
            if event.target is Mode.FREE or self.mode is Mode.FREE:
                self.state[TH2] = self.state[TH3]  # FREE holds delta = 0 exactly
            if event.target is Mode.STALLED:
                self.state[W1] = 0.0  # at rest against the ratchet
            self._set_mode(event.target, event.cause)
        return cursor

    @staticmethod
    def _scan_grid(prop: ModePropagator, tau: float) -> FloatArray:
        # Event functions are sums of a low-degree polynomial and exponentials of
        # rate <= prop.rate; on panels of 0.5 / rate neither g nor dg/dt can
        # cross zero twice unseen, which the extremum check below relies on.
        n = max(1, math.ceil(tau * prop.rate / 0.5))
        if n == 1:
            return np.array((0.0, tau))
        g: FloatArray = np.arange(n + 1, dtype=float) * (tau / n)
        g[-1] = tau
        return g

    @staticmethod
    def _first_crossing(prop: ModePropagator, g0: float, hg: FloatArray, gd0: float, hd: FloatArray,
                        g_arr: FloatArray, gd_arr: FloatArray, grid: FloatArray, g_tol: float,
                        gd_tol: float) -> float | None:
        """First time in [0, tau] where g goes from >= 0 to < 0.

        At the start, values within rounding (``g_tol``, ``gd_tol``) of zero
        do not count: a mode entered at its own boundary (a ratchet that just
        locked, a flywheel just released) must not read rounding as a reason
        to leave at once.
        """
        def gf(t: float) -> float:
            return g0 + float(np.dot(prop.basis(t), hg))

        def gdf(t: float) -> float:
            return gd0 + float(np.dot(prop.basis(t), hd))

        g = g_arr.tolist()
        gd = gd_arr.tolist()
        if g[0] < -g_tol or (abs(g[0]) <= g_tol and gd[0] < -gd_tol):
            return 0.0  # inconsistent on entry: the one-way device acts at once
        at_boundary = g[0] <= g_tol  # entered at its own boundary, moving inwards (or still)
        for i in range(len(g) - 1):
            a, b = float(grid[i]), float(grid[i + 1])
            if g[i + 1] < 0.0:
                if i == 0 and at_boundary and gd0 > gd_tol:
                    # Heading inwards, yet out again by the next scan point: the
                    # excursion is short; halve towards the start until inside.
                    t_in = b
                    for _ in range(80):
                        t_in = a + 0.5 * (t_in - a)
                        if gf(t_in) > 0.0:
                            return _root_past(gf, t_in, b)
                    return a
                if i == 0 and at_boundary:
                    # Off the boundary and back within one scan step? With dg/dt ~ 0
                    # at the start its sign is rounding, so look inside the step.
                    sub = [a + (b - a) * j / 16 for j in range(1, 17)]
                    vals = [gf(t) for t in sub]
                    top = max(range(16), key=vals.__getitem__)
                    if vals[top] <= 0.0:
                        return a
                    for j in range(top + 1, 16):
                        if vals[j] < 0.0:
                            return _root_past(gf, sub[j - 1] if vals[j - 1] > 0.0 else sub[top], sub[j])
                    return a
                return _root_past(gf, a, b) if g[i] > 0.0 else a
            if gd[i] < 0.0 < gd[i + 1]:
                # A dip between scan points: does its minimum go below zero?
                tm = _bracketed_root(gdf, a, b)
                if tm is not None and gf(tm) < 0.0 and gf(a) > 0.0:
                    return _root_past(gf, a, tm)
        return None

    @staticmethod
    def _extrema(prop: ModePropagator, y0: float, hy: FloatArray, yd0: float, hd: FloatArray,
                 grid: FloatArray, y: FloatArray, yd: FloatArray, acc: _PeriodAccumulator) -> None:
        """Fold the exact max and min of y over the piece into ``acc``.

        Candidates are the scan points and the stationary points of y between
        them (sign changes of dy/dt on the scan grid).
        """
        yl = y.tolist()
        hi, lo = max(yl), min(yl)
        ydl = yd.tolist()
        for i in range(len(ydl) - 1):
            if ydl[i] * ydl[i + 1] < 0.0:
                tm = _bracketed_root(lambda t: yd0 + float(np.dot(prop.basis(t), hd)), float(grid[i]),
                                     float(grid[i + 1]))
                if tm is None:
                    continue
                val = y0 + float(np.dot(prop.basis(tm), hy))
                hi, lo = max(hi, val), min(lo, val)
        if hi > acc.peak:
            acc.peak = hi
        if lo < acc.low:
            acc.low = lo

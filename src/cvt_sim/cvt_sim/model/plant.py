"""The switch-mode CVT plant: exact hybrid simulation of its modes (:class:`.modes.Mode`).

:class:`Plant` advances simulated time exactly. Between breakpoints the
mode is linear time invariant and its exact solution is known in closed
form (:mod:`.propagator`); breakpoints are

- PWM period boundaries, where a pending command takes effect;
- commanded switch instants (period start + on-time), placed exactly;
- state events, located by root finding on the exact solution
  (:mod:`.events`): ratchet release (HELD -> FREE, delta reaches 0),
  ratchet lock (FREE -> HELD, the output would turn backwards),
  over-running clutch release (RELEASED -> FREE) and engagement
  (FREE -> RELEASED, the output would overtake the flywheel), and the
  flywheel run down to rest where it would turn backwards, held there by the
  ratchet with the shaft (ENGAGED -> STALLED, RELEASED -> RELEASED_AT_REST,
  and under a drag Tin < 0, HELD -> HELD_AT_REST, BRAKED -> BRAKED_AT_REST),
  and let go where the coupled mode's dynamics would turn it forwards again.

Samples are exact states at any requested times. Each period closes with a
:class:`PeriodReport` of exact integrals (spring torque, its square,
tracking error, damper loss, work) and the :class:`EnergyLedger` keeps the
running balance. Whole periods with their samples are what
:mod:`.engine` computes, for every caller that steps a plant in time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import roadload, speculative
from .commands import PwmCommand
from .energy import EnergyLedger, StoredEnergy, stored_energy
from .events import AT_ONE_INSTANT, ROUNDING, extrema, first_crossing, scan_grid
from .modes import AT_REST, N_AUG, N_STATE, TH1, TH2, TH3, TIN, TOUT, W1, W3, Actuator, FloatArray, Mode
from .params import FIELD_BY_NAME, Parameters
from .propagator import ModePropagator
from .report import ModeChange, PeriodAccumulator, PeriodReport
from .samples import Samples, SampleSink, sample_grid
from .tables import N_COMMON, ROW_SLIP, ROW_Y, ROW_YD, EventFn, ModeTables, build_tables

__all__ = ["AdvanceResult", "ModeChange", "PeriodReport", "Plant", "Samples", "sample_grid"]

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


@dataclass
class AdvanceResult:
    samples: Samples
    mode_changes: list[ModeChange]
    periods: list[PeriodReport]


@dataclass
class _Piece:
    """One exactly propagated piece: where it ends and what it integrated."""

    tau: float          # its length [s]
    event: EventFn | None
    z_end: FloatArray   # the state at its end
    int_y: float
    int_y2: float
    dissipated: float
    peak: float
    low: float


@dataclass(frozen=True)
class PulseTorque:
    """The spring torque y(t) [N*m] of a pulse held from now (:meth:`Plant.actuated_torque`), t [s] from now."""

    y0: float             # y now [N*m]
    rows: FloatArray      # its increment's coefficients on the propagator's basis
    coefficients: list[float]  # the same, as floats (the scalar path)
    prop: ModePropagator

    def __call__(self, t: float) -> float:
        """y at one time, summed exactly (math.fsum): what a root finder iterates on."""
        return self.y0 + math.fsum(a * b for a, b in zip(self.coefficients, self.prop.basis(t), strict=True))

    def at(self, t: FloatArray) -> FloatArray:
        """y at many times at once (one product; rounding may differ from the scalar's in the last bits)."""
        return self.y0 + self.rows @ self.prop.basis_rows(t)


class Plant:
    """Exact simulator of the switch-mode CVT (no ROS; SI units throughout).

    Parameters come from :class:`Parameters` (the paper's by default). The
    plant starts at the parameters' initial state, at time 0, at the start
    of PWM period 0 with ``command`` (default: both switches released).
    """

    def __init__(self, params: Parameters | None = None, command: PwmCommand | None = None) -> None:
        self.params = params if params is not None else Parameters()
        self._zbuf = np.empty(N_AUG)
        self._table_sets = {False: build_tables(self.params)}
        self.tables = self._table_sets[False]
        self.reset(command)

    def reset(self, command: PwmCommand | None = None) -> None:
        """Back to the parameters' initial state at t = 0, period 0."""
        p = self.params
        self.offset = 0.0  # time since the period start [s]: the exact coordinate of switching
        self.state = np.array([
            p.initial_flywheel_angle, p.initial_output_angle, p.initial_flywheel_speed,
            p.initial_output_speed, p.initial_spring_input_angle,
        ], dtype=float)
        self.input_torque = p.input_torque
        self._pick_tables()
        self.load_torque = roadload.load_torque(p, float(self.state[W3]))
        self.command = command if command is not None else PwmCommand(period=p.pwm_period)
        self.pending: PwmCommand | None = None
        self.period_index = 0
        self.period_start_ns = 0
        self.ledger = EnergyLedger(initial=stored_energy(p, self.state))
        self._acc = PeriodAccumulator(0.0, self.ledger.initial)
        self._changes: list[ModeChange] = []
        self._periods: list[PeriodReport] = []
        self.mode = self._settle(self._actuator_on())
        self._events_at_instant = 0
        self._left_at_instant = 0  # the modes left at this instant, as bits: a flip-flop returns to one
        self._chatter = 0  # flip-flops in a row (see MAX_CHATTER_DWELL)

    def clone(self) -> Plant:
        """An independent copy sharing the (immutable) mode tables: a predictor."""
        other = Plant.__new__(Plant)
        other.__dict__.update(self.__dict__)
        other.state = self.state.copy()
        other._zbuf = np.empty(N_AUG)
        other.ledger = EnergyLedger(self.ledger.initial, self.ledger.input_work, self.ledger.load_work,
                                    self.ledger.dissipated, self.ledger.parameter_steps)
        other._acc = self._acc.copy()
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
        trial._acc = PeriodAccumulator(trial.time, trial.stored())
        trial._events_at_instant = trial._left_at_instant = 0
        return trial.run_periods([command]).periods[0]

    def augmented_state(self) -> FloatArray:
        """z = [x, Tin, Tout] now: what the mode tables propagate (a copy)."""
        return self._z()

    def actuated_torque(self, actuator: Actuator) -> PulseTorque:
        """y(t) [N*m], t [s] from now, if ``actuator`` were switched on now and held.

        Exact (the actuated modes have no state events): for predicting when
        a pulse reaches a torque, which a sampled signal cannot show.
        """
        if actuator is Actuator.NONE:
            raise ValueError("actuator must be clutch or brake")
        tables = self.tables[Mode.ENGAGED if actuator is Actuator.CLUTCH else Mode.BRAKED]
        z = self._z()
        hy = (tables.op @ z).reshape(-1, tables.prop.n_basis)[ROW_Y]
        return PulseTorque(float(tables.full[:, ROW_Y] @ z), hy, hy.tolist(), tables.prop)

    def set_state(self, state: FloatArray, *, time: float | None = None) -> None:
        """Overwrite the state x = [theta1, theta3, omega1, omega3, theta2] (e.g. from a measurement)."""
        x = np.asarray(state, dtype=float)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise ValueError(f"state must be 5 finite numbers [rad, rad, rad/s, rad/s, rad], got {state!r}")
        self.state = x.copy()
        if time is not None:
            self.time = float(time)
        self.mode = self._settle(self._actuator_on())

    def set_parameters(self, params: Parameters) -> None:
        """Change physical parameters from now on; the state carries over."""
        before = self.stored().total
        self._table_sets = {False: build_tables(params)}
        self.params = params
        self._pick_tables()
        # A new spring rate or inertia changes the stored energy at one instant.
        self.ledger.parameter_steps += self.stored().total - before
        self.mode = self._settle(self._actuator_on())

    def set_command(self, command: PwmCommand) -> None:
        """Queue a command; it takes effect at the next period boundary."""
        self.pending = command

    def apply_at_boundary(self, command: PwmCommand) -> ModeChange | None:
        """At a period start: run this period with ``command``; elsewhere: queue it for the next.

        Returns the mode change the command makes at once, if any.
        """
        if self.offset != 0.0:
            self.set_command(command)
            return None
        self.command = command
        self.pending = None
        before = len(self._changes)
        self._set_mode(self._settle(self._actuator_on()), "command")
        return self._changes[-1] if len(self._changes) > before else None

    def set_torques(self, *, load_torque: float | None = None, input_torque: float | None = None) -> None:
        """Change Tout / Tin [N*m] from the current instant on."""
        if load_torque is not None:
            self.load_torque = FIELD_BY_NAME["load_torque"].check(load_torque)
        if input_torque is not None:
            self.input_torque = FIELD_BY_NAME["input_torque"].check(input_torque)
            self._pick_tables()
        if load_torque is not None or input_torque is not None:
            self.mode = self._settle(self._actuator_on())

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
        sink = SampleSink(1)
        self._sample_now(np.array([self.time]), sink)
        return sink.samples(self.params.damping_rate)

    # -- advancing -------------------------------------------------------------------
    def advance_to(self, t_end: float, sample_times: FloatArray | None = None, *, work: bool = False) -> AdvanceResult:
        """Advance exactly to ``t_end`` [s].

        ``sample_times`` (sorted, within [now, t_end]) are returned as exact
        samples; a sample at a switching instant shows the state (which is
        continuous) and the mode after the switch. With ``work`` the samples
        carry the energy account at their instants (:attr:`Samples.work`).
        """
        if not math.isfinite(t_end) or t_end < self.time:
            raise ValueError(f"t_end = {t_end!r} must be finite and >= the current time {self.time!r}")
        ts = np.asarray(sample_times, dtype=float) if sample_times is not None else np.zeros(0)
        if ts.size and (ts[0] < self.time or ts[-1] > t_end or np.any(np.diff(ts) < 0)):
            raise ValueError(f"sample_times must be sorted and lie within [{self.time!r}, {t_end!r}] [s]")
        self._changes = []
        self._periods = []
        sink = SampleSink(ts.size, work=work)
        cursor = self._advance(t_end, ts, 0, sink)
        if cursor < ts.size:  # samples exactly at t_end: the state now reached
            self._sample_now(ts[cursor:], sink)
        return AdvanceResult(sink.samples(self.params.damping_rate), self._changes, self._periods)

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
        sink = SampleSink(ts.size)
        cursor = 0
        i = 0
        block = speculative.BLOCK_MIN  # grows while speculation holds, shrinks when it fails
        skip = 0
        while i < len(commands):
            self.apply_at_boundary(commands[i])
            # Speculation assumes one load for the whole block: not with a road load.
            # Nor a flywheel under a drag: its stop in HELD is not among the block's checks.
            fast = self.pending is None and skip == 0 and not self.params.road_load_active \
                and self.input_torque >= 0.0
            n = speculative.eligible(commands, i, block) if fast else 0
            if n > 1:
                run = speculative.run_block(self.tables, self.params, self._block_start(), commands[i:i + n],
                                            ts, cursor, sink, grid_step=grid_step) \
                    if self.mode is Mode.ENGAGED else None
                done = 0 if run is None else run.accepted
                block = min(2 * block, speculative.BLOCK_MAX) if done == n else speculative.BLOCK_MIN
                if run is not None:
                    cursor = self._take_block(run)
                    i += done
                    continue
                skip = 8  # this stretch has events: go exact for a while
            skip = max(skip - 1, 0)
            cursor = self._advance(self.period_end, ts, cursor, sink)
            i += 1
        return AdvanceResult(sink.samples(self.params.damping_rate), self._changes, self._periods)

    def _block_start(self) -> speculative.BlockStart:
        return speculative.BlockStart(self.state, self.input_torque, self.load_torque, self.period_start_ns,
                                      self.period_index, self._acc)

    def _take_block(self, run: speculative.BlockRun) -> int:
        """Continue from the end of an accepted batch of periods; returns the sample cursor."""
        led = self.ledger
        led.dissipated += run.dissipated
        led.input_work += run.input_work
        led.load_work += run.load_work
        self._changes.extend(run.mode_changes)
        self._periods.extend(run.reports)
        self.period_index += run.accepted
        self.period_start_ns = run.end_ns
        self._acc = run.acc
        self.state = run.state
        self.offset = 0.0
        self.mode = Mode.ENGAGED
        self._events_at_instant = self._left_at_instant = 0
        return run.cursor

    def _advance(self, t_end: float, ts: FloatArray, cursor: int, sink: SampleSink) -> int:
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
                self._set_mode(self._settle(False), "switch_off")
            if self.offset >= end_off:
                return cursor

    def _sample_now(self, times: FloatArray, sink: SampleSink) -> None:
        tables = self.tables[self.mode]
        z = self._z()
        hz = (tables.op @ z).reshape(-1, tables.prop.n_basis)
        rows = hz @ tables.prop.basis_rows(times - self.time)
        rows += (tables.full.T @ z)[:, None]
        start = sink.n
        sink.add(times, rows, int(self.mode))
        if sink.work is not None:
            led = self.ledger
            w = np.empty((3, times.size))
            w[0] = led.input_work + self.input_torque * (rows[TH1] - self.state[TH1])
            w[1] = led.load_work + self.load_torque * (rows[TH3] - self.state[TH3])
            w[2] = led.dissipated + self._dissipation_to(tables, hz, float((tables.full.T @ z)[ROW_SLIP]),
                                                         times - self.time)
            sink.add_work(start, w)

    # -- internals -------------------------------------------------------------------
    def _actuator_on(self) -> bool:
        c = self.command
        return c.actuator is not Actuator.NONE and self.offset < c.on_time

    def _mode_is_actuated(self) -> bool:
        return self.mode in (Mode.ENGAGED, Mode.BRAKED, Mode.STALLED, Mode.BRAKED_AT_REST)

    def _pick_tables(self) -> None:
        """The mode tables for Tin's sign: under a drag (Tin < 0) a flywheel left to itself runs
        down, and its stop is watched (:func:`.tables.build_tables`)."""
        drag = self.input_torque < 0.0
        if drag not in self._table_sets:
            self._table_sets[drag] = build_tables(self.params, flywheel_drag=drag, like=self._table_sets[False])
        self.tables = self._table_sets[drag]

    def _held_at_rest(self, *, coupled: bool) -> bool:
        """Whether a flywheel at rest is held there, snapped to exactly 0 rad/s if so: ``coupled``
        to the shaft (clutch or over-running clutch), where the ratchet's lock torque is >= 0;
        left to itself, under a drag (Tin < 0)."""
        if not (self.state[W1] <= 0.0 and (self._lock_torque() >= 0.0 if coupled else self.input_torque < 0.0)):
            return False
        self.state[W1] = 0.0
        return True

    def _lock_torque(self) -> float:
        p = self.params
        return p.spring_rate * self._delta() - p.damping_rate * float(self.state[W3]) - self.input_torque

    def _delta(self) -> float:
        return float(self.state[TH2] - self.state[TH3])

    def _settle(self, actuator_on: bool) -> Mode:
        """The mode the state is in, with the state snapped to what that mode holds exactly.

        A flywheel held at rest is at exactly 0 rad/s (modes.AT_REST); delta is
        exactly 0 in FREE.
        """
        if actuator_on:
            if self.command.actuator is Actuator.BRAKE:
                return Mode.BRAKED_AT_REST if self._held_at_rest(coupled=False) else Mode.BRAKED
            return Mode.STALLED if self._held_at_rest(coupled=True) else Mode.ENGAGED
        d = self._delta()
        tol = 1e-12 + 8 * np.finfo(float).eps * abs(float(self.state[TH3]))
        if d > tol:
            return Mode.HELD_AT_REST if self._held_at_rest(coupled=False) else Mode.HELD
        if d < -tol:  # the over-running clutch couples the flywheel to the shaft
            return Mode.RELEASED_AT_REST if self._held_at_rest(coupled=True) else Mode.RELEASED
        self.state[TH2] = self.state[TH3]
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
        now = self.stored()
        self._periods.append(self._acc.close(self.period_index, self.offset, self.command, now))
        self.period_index += 1
        self.period_start_ns += self.command.period_ns
        self.offset = 0.0
        self._events_at_instant = self._left_at_instant = 0
        if self.pending is not None:
            self.command = self.pending
            self.pending = None
        if self.params.road_load_active:
            # The road load is held over each period, updated at its boundary (roadload).
            self.load_torque = roadload.load_torque(self.params, float(self.state[W3]))
        self._acc = PeriodAccumulator(self.time, now)
        self._set_mode(self._settle(self._actuator_on()), "period")

    def _propagate(self, off_target: float, ts: FloatArray, cursor: int, sink: SampleSink) -> int:
        """One exact piece in the current mode, stopping at the first state event.

        A single basis evaluation serves the event scan, the quadrature of the
        period integrals and the requested samples; only a piece cut short by
        an event needs a second one for its quadrature.
        """
        tables = self.tables[self.mode]
        prop = tables.prop
        tau = min(off_target - self.offset, MAX_SEGMENT, prop.max_span)
        no_events = False
        if self._events_at_instant >= 2 and self._left_at_instant >> int(self.mode) & 1 and tau > MIN_DWELL:
            # A flip-flop at this instant (back in a mode it left): hold the mode, events
            # unseen, for the dwell. A chain of events through new modes is not one: it goes
            # on event by event (a mode held there, such as HELD under a drag before the
            # flywheel's stop, would turn the flywheel backwards).
            hold = min(MIN_DWELL * 2.0 ** min(self._chatter, 40), MAX_CHATTER_DWELL, tau)
            self._chatter += 1
            tau = min((self.offset + hold) - self.offset, MAX_SEGMENT, prop.max_span)
            off_target = self.offset + hold
            no_events = True
        t0 = self.time
        z = self._zbuf
        z[:N_STATE] = self.state
        z[TIN] = self.input_torque
        z[TOUT] = self.load_torque
        hz = (tables.op @ z).reshape(-1, prop.n_basis)  # outputs x increment coefficients
        base = tables.full.T @ z  # every output at the piece start, exactly
        grid = scan_grid(prop, tau)
        nodes, weights = prop.gauss_nodes(tau)
        stop = int(ts.searchsorted(t0 + tau))
        ng, nn = grid.shape[0], nodes.shape[0]
        v = hz @ prop.basis_rows(np.concatenate((grid, nodes, ts[cursor:stop] - t0)))
        v += base[:, None]
        piece = self._integrate(tables, z, hz, base, v, grid, weights, tau, no_events)
        off_end = (self.offset + tau if tau < off_target - self.offset else off_target) if piece.event is None \
            else self.offset + piece.tau
        if piece.event is not None:
            stop = int(ts.searchsorted(self.period_start + off_end))
        if stop > cursor:  # samples inside [t0, piece end)
            start = sink.n
            sink.add(ts[cursor:stop], v[:N_COMMON, ng + nn:ng + nn + stop - cursor], int(self.mode))
            if sink.work is not None:
                sink.add_work(start, self._sample_work(tables, hz, base, v[:, ng + nn:ng + nn + stop - cursor],
                                                       ts[cursor:stop] - t0))
            cursor = stop
        self._account(piece)
        self._end_piece(piece, off_end, no_events)
        return cursor

    def _integrate(self, tables: ModeTables, z: FloatArray, hz: FloatArray, base: FloatArray, v: FloatArray,
                   grid: FloatArray, weights: FloatArray, tau: float, no_events: bool) -> _Piece:
        """Where the piece ends (its first state event, if any) and its exact integrals.

        ``v`` holds the outputs at the scan grid, then the Gauss nodes of [0, tau], then the samples.
        """
        prop = tables.prop
        ng = grid.shape[0]
        nn = weights.shape[0]
        tau_end, event = tau, None
        if tables.events and not no_events:
            # Rounding scale of each output at the start: sum of |terms| of c . z.
            scale = tables.abs_full_t @ np.abs(z)
            for ev in tables.events:
                c = ev.row
                t_hit = first_crossing(prop, float(base[c]), hz[c], float(base[c + 1]), hz[c + 1],
                                       v[c, :ng], v[c + 1, :ng], grid,
                                       ROUNDING * float(scale[c]), ROUNDING * float(scale[c + 1]))
                if t_hit is not None and t_hit < tau_end:
                    tau_end, event = t_hit, ev
        if event is None:
            y_n = v[ROW_Y, ng:ng + nn]
            s_n = v[ROW_SLIP, ng:ng + nn]
            z_end = v[:N_STATE, ng - 1]
            ys, yds = v[ROW_Y, :ng], v[ROW_YD, :ng]
        else:
            nodes, weights = prop.gauss_nodes(tau_end)
            vn = hz @ prop.basis_rows(np.append(nodes, tau_end))
            vn += base[:, None]
            y_n, s_n = vn[ROW_Y, :-1], vn[ROW_SLIP, :-1]
            z_end = vn[:N_STATE, -1]
            keep = grid < tau_end
            ys = np.append(v[ROW_Y, :ng][keep], vn[ROW_Y, -1])
            yds = np.append(v[ROW_YD, :ng][keep], vn[ROW_YD, -1])
            grid = np.append(grid[keep], tau_end)
        # Exact integrals over the piece (the Gauss rule is exact for these integrands).
        hi, lo = extrema(prop, float(base[ROW_Y]), hz[ROW_Y], float(base[ROW_YD]), hz[ROW_YD], grid, ys, yds)
        return _Piece(tau_end, event, z_end, float(weights @ y_n), float(weights @ (y_n * y_n)),
                      self.params.damping_rate * float(weights @ (s_n * s_n)), hi, lo)

    def _sample_work(self, tables: ModeTables, hz: FloatArray, base: FloatArray, rows: FloatArray,
                     rel: FloatArray) -> FloatArray:
        """The energy account (3, m) at samples ``rows`` taken ``rel`` [s] into the piece."""
        led = self.ledger
        w = np.empty((3, rel.size))
        w[0] = led.input_work + self.input_torque * (rows[TH1] - self.state[TH1])
        w[1] = led.load_work + self.load_torque * (rows[TH3] - self.state[TH3])
        w[2] = led.dissipated + self._dissipation_to(tables, hz, float(base[ROW_SLIP]), rel)
        return w

    def _dissipation_to(self, tables: ModeTables, hz: FloatArray, slip0: float, rel: FloatArray) -> FloatArray:
        """Damper loss [J] from the piece start to each of the sorted times ``rel`` [s] into it.

        Gauss quadrature between consecutive times, summed: exact, as for the
        period integrals.
        """
        starts = np.concatenate(([0.0], rel[:-1]))
        nodes, weights = tables.prop.interval_nodes(starts, rel - starts)
        slip = hz[ROW_SLIP] @ tables.prop.basis_rows(nodes.ravel()) + slip0
        per = (weights * (slip * slip).reshape(nodes.shape)).sum(axis=1)
        return self.params.damping_rate * np.cumsum(per)

    def _account(self, piece: _Piece) -> None:
        """Fold a piece's integrals into the period and the energy ledger."""
        w_in = self.input_torque * float(piece.z_end[TH1] - self.state[TH1])
        w_load = self.load_torque * float(piece.z_end[TH3] - self.state[TH3])
        acc = self._acc
        acc.int_y += piece.int_y
        acc.int_y2 += piece.int_y2
        acc.dissipated += piece.dissipated
        acc.input_work += w_in
        acc.load_work += w_load
        led = self.ledger
        led.dissipated += piece.dissipated
        led.input_work += w_in
        led.load_work += w_load
        if piece.peak > acc.peak:
            acc.peak = piece.peak
        if piece.low < acc.low:
            acc.low = piece.low

    def _end_piece(self, piece: _Piece, off_end: float, no_events: bool) -> None:
        """Move to the piece's end; at a state event, into the event's mode."""
        self.state = piece.z_end.copy()
        self.offset = off_end
        if self.mode in AT_REST:
            self.state[W1] = 0.0  # held at rest exactly (the basis sum rounds)
        event = piece.event
        if event is None:
            self._events_at_instant = self._left_at_instant = 0
            if not no_events:
                self._chatter = 0  # a piece with room for an event and none: not sliding
            return
        if piece.tau < AT_ONE_INSTANT:
            self._events_at_instant += 1
            self._left_at_instant |= 1 << int(self.mode)
        else:
            self._events_at_instant = 0
            self._left_at_instant = 1 << int(self.mode)
            self._chatter = 0  # an event after a piece of its own: the flip-flops were not in a row
        if self._events_at_instant > MAX_EVENTS_AT_ONE_INSTANT:
            raise RuntimeError(f"Zeno chattering: {MAX_EVENTS_AT_ONE_INSTANT} state events at "
                               f"t = {self.time!r} s in mode {self.mode.name}")
        if event.target is Mode.FREE or self.mode is Mode.FREE:
            self.state[TH2] = self.state[TH3]  # FREE holds delta = 0 exactly
        if event.target in AT_REST:
            self.state[W1] = 0.0  # at rest against the ratchet
        self._set_mode(event.target, event.cause)

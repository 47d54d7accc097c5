"""One PWM period computed whole: the one stepping path of every caller.

Once a period's command is latched at its boundary the whole period is
determined: its samples on the sample grid, its report and its mode
changes. :func:`run_period` computes it in one call (each exactly
propagated piece evaluates all of its samples at once). The real-time and
lockstep plant nodes, ``replay --resimulate`` and the core's closed loop
all step with it, so a recording resimulates bit for bit by construction.

Sample k of a run lies at exactly k * sample_ns nanoseconds of simulated
time; the period owns the samples in [its start, its end). A sample on the
boundary belongs to the next period: it shows the mode after the switch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .commands import PwmCommand
from .modes import TH2, TH3, W1, W3, FloatArray
from .plant import Plant
from .report import ModeChange, PeriodReport
from .samples import WORK_DISSIPATED, WORK_INPUT, WORK_LOAD, Samples


@dataclass(frozen=True)
class PeriodRun:
    """What one period (or the rest of it, from where the plant stood) did."""

    period_index: int
    period_start_ns: int        # simulated time of the period's start [ns]
    command: PwmCommand         # what ran
    input_torque: float         # Tin over the period [N*m]
    load_torque: float          # Tout over the period (held, with a road load) [N*m]
    times_ns: NDArray[np.int64]  # each sample's simulated time [ns], on the grid
    samples: Samples            # exact, with the energy account (Samples.work)
    stored: FloatArray          # (n, 3): flywheel, output and spring energy at each sample [J]
    residual: FloatArray        # the energy balance's residual at each sample (rounding only) [J]
    report: PeriodReport
    mode_changes: list[ModeChange]

    @property
    def offsets(self) -> FloatArray:
        """Each sample's time since the period start [s], exact on the nanosecond grid."""
        out: FloatArray = (self.times_ns - self.period_start_ns) / 1e9
        return out

    def __len__(self) -> int:
        return int(self.times_ns.size)


def grid_times_ns(start_ns: int, end_ns: int, sample_ns: int) -> NDArray[np.int64]:
    """The grid's instants k * sample_ns in [start_ns, end_ns) [ns]."""
    if sample_ns <= 0:
        raise ValueError(f"sample_ns = {sample_ns!r} is out of range: allowed integers >= 1 [ns]")
    k0 = -(-start_ns // sample_ns)
    k1 = -(-end_ns // sample_ns)
    out: NDArray[np.int64] = np.arange(k0, k1, dtype=np.int64) * sample_ns
    return out


def run_period(plant: Plant, sample_ns: int, command: PwmCommand | None = None) -> PeriodRun:
    """Advance ``plant`` from where it stands to the end of its current period.

    ``command`` (at a period start only) is latched first; without one the
    plant runs the command it has. Returns the period's samples on the grid
    of ``sample_ns`` [ns] (from the period start, or after the plant's instant
    in mid-period) and its report; the plant is left at the next period's
    start, its (pending or repeated) command applied.
    """
    if command is not None and plant.offset != 0.0:
        raise ValueError(f"a command is latched at a period boundary; the plant is {plant.offset!r} s into "
                         f"period {plant.period_index}")
    first = plant.apply_at_boundary(command) if command is not None else None
    index, start_ns, cmd = plant.period_index, plant.period_start_ns, plant.command
    t_in, t_out = plant.input_torque, plant.load_torque
    end_ns = start_ns + cmd.period_ns
    # In mid-period (the rest of it after a change) the sample at the plant's own
    # instant is the one already taken; the float time there may round past it.
    now_ns = start_ns if plant.offset == 0.0 else round(plant.time * 1e9) + 1
    times_ns = grid_times_ns(now_ns, end_ns, sample_ns)
    res = plant.advance_to(end_ns / 1e9, times_ns / 1e9, work=True)
    s = res.samples
    p = plant.params
    x = s.state
    stored = np.empty((len(s), 3))
    stored[:, 0] = 0.5 * p.flywheel_inertia * x[:, W1] ** 2
    stored[:, 1] = 0.5 * p.output_inertia * x[:, W3] ** 2
    delta = x[:, TH2] - x[:, TH3]
    stored[:, 2] = 0.5 * p.spring_rate * delta * delta
    assert s.work is not None
    led = plant.ledger
    residual = (stored.sum(axis=1) - led.initial.total) - (
        s.work[:, WORK_INPUT] - s.work[:, WORK_LOAD] - s.work[:, WORK_DISSIPATED] + led.parameter_steps)
    changes = ([first] if first is not None else []) + res.mode_changes
    return PeriodRun(index, start_ns, cmd, t_in, t_out, times_ns, s, stored, residual, res.periods[0], changes)

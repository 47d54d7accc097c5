"""The paper's numerical results, recomputed with the exact model.

Van de Ven & Demetriou (2011): Table 2 (error norm of the first period for
on-times of 0.2-0.7 % of the period), Table 3 (Optimization II: the best
on-time on a 0.0125 % grid per damping ratio) and the runs behind Figs. 5-7.
The paper's values are kept here only to print beside ours and to test
against; every number reported as ours is computed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .commands import PwmCommand
from .control import minimize_on_grid, threshold_on_time
from .modes import Actuator, FloatArray
from .params import Parameters
from .plant import Plant, Samples

# Paper, Table 2 (b = 55.0): on-time as % of the period -> ||y - Tout||.
PAPER_TABLE2: tuple[tuple[float, float], ...] = (
    (0.2, 88.0127), (0.3, 65.4133), (0.4, 43.0896), (0.5, 21.2616), (0.6, 6.1507), (0.7, 24.2381),
)
# Paper, Table 3: damping ratio -> (optimal on-time % on its grid, error norm).
PAPER_TABLE3: tuple[tuple[float, float, float], ...] = (
    (0.02, 0.5750, 5.8850), (0.04, 0.5875, 5.9614), (0.06, 0.5875, 5.9536),
    (0.08, 0.6000, 5.9609), (0.10, 0.6000, 6.0990), (0.12, 0.6125, 6.2420),
)
GRID_STEP_PERCENT = 0.0125
GRID_RANGE_PERCENT = (0.5, 0.7)


def first_period_error(plant: Plant, on_percent: float) -> float:
    """||y - Tout||_L2(0, dt) of the first period for an on-time in % of the period.

    ``plant`` is reset to its initial state first (the paper's start).
    """
    p = plant.params
    plant.reset()
    cmd = PwmCommand(Actuator.CLUTCH, on_percent / 100.0 * p.pwm_period, p.pwm_period, p.load_torque)
    return plant.run_periods([cmd]).periods[0].tracking_error


@dataclass(frozen=True)
class Table2Row:
    on_percent: float
    error_norm: float
    paper: float

    @property
    def rel_diff(self) -> float:
        return (self.error_norm - self.paper) / self.paper


def table2(params: Parameters | None = None) -> list[Table2Row]:
    plant = Plant(params or Parameters())
    return [Table2Row(pct, first_period_error(plant, pct), ref) for pct, ref in PAPER_TABLE2]


@dataclass(frozen=True)
class Table3Row:
    zeta: float
    ts_percent: float           # best on-time on the paper's grid [% of period]
    error_norm: float           # our norm at that on-time
    continuous_ts_percent: float
    continuous_error_norm: float
    paper_ts_percent: float
    paper_error_norm: float
    grid: FloatArray            # the on-times tried [% of period]
    grid_errors: FloatArray     # our norm at each

    @property
    def rel_diff(self) -> float:
        return (self.error_norm - self.paper_error_norm) / self.paper_error_norm


def percent_grid(step: float = GRID_STEP_PERCENT,
                 lo_hi: tuple[float, float] = GRID_RANGE_PERCENT) -> FloatArray:
    n = round((lo_hi[1] - lo_hi[0]) / step)
    grid: FloatArray = lo_hi[0] + step * np.arange(n + 1, dtype=float)
    return grid


def table3(params: Parameters | None = None, *, zetas: tuple[float, ...] | None = None) -> list[Table3Row]:
    """Optimization II: for each damping ratio, the best first-period on-time."""
    base = params or Parameters()
    rows = []
    grid = percent_grid()
    refs = {z: (ts, e) for z, ts, e in PAPER_TABLE3}
    for zeta in zetas or tuple(refs):
        plant = Plant(base.with_damping_ratio(zeta))
        errs = np.array([first_period_error(plant, g) for g in grid])
        i = int(np.argmin(errs))
        ct, ce = minimize_on_grid(lambda pct: first_period_error(plant, pct),
                                  float(grid[max(i - 1, 0)]), float(grid[min(i + 1, grid.size - 1)]), 8,
                                  xatol=1e-9)
        ref_ts, ref_err = refs.get(zeta, (float("nan"), float("nan")))
        rows.append(Table3Row(zeta, float(grid[i]), float(errs[i]), ct, ce, ref_ts, ref_err, grid, errs))
    return rows


def hysteresis_run(params: Parameters | None = None, *, periods: int = 10, margin: float = 0.01,
                   sample_interval: float = 1e-4) -> tuple[Samples, list[float]]:
    """Fig. 5: each period starts on and switches off once y - Tout > margin * Tout.

    The switch instant is predicted exactly from the state at each period
    start (a 0.3 ms pulse falls between samples). Returns the samples and
    the on-times [s] used.
    """
    p = params or Parameters()
    plant = Plant(p)
    on_times: list[float] = []
    parts: list[Samples] = []
    for _ in range(periods):
        ts = threshold_on_time(plant, p.load_torque, margin=margin, period=p.pwm_period)
        on_times.append(ts)
        parts.append(plant.run_periods([PwmCommand(Actuator.CLUTCH, ts, p.pwm_period, p.load_torque)],
                                       sample_interval).samples)
    return Samples.concat(parts), on_times


def switch_time_runs(params: Parameters | None = None, *, sample_interval: float = 1e-5,
                     ) -> list[tuple[float, Samples]]:
    """Fig. 6: the first period for each of Table 2's on-times."""
    p = params or Parameters()
    plant = Plant(p)
    out = []
    for pct, _ in PAPER_TABLE2:
        plant.reset()
        cmd = PwmCommand(Actuator.CLUTCH, pct / 100.0 * p.pwm_period, p.pwm_period, p.load_torque)
        out.append((pct, plant.run_periods([cmd], sample_interval).samples))
    return out

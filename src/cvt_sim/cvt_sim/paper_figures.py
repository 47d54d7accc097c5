"""PNG figures of the paper's runs (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .figures import save_figure
from .model.paper import Table3Row
from .model.samples import Samples


def figure5(samples: Samples, load_torque: float, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(samples.time, samples.spring_torque, lw=1.0, label="spring torque y(t)")
    ax.axhline(load_torque, color="k", ls="--", lw=0.8, label="Tout")
    ax.set(xlabel="time [s]", ylabel="torque [N·m]",
           title="Fig. 5: output over 10 periods, switch off at y - Tout > 1 % Tout")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def figure6(runs: list[tuple[float, Samples]], load_torque: float, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for pct, s in runs:
        ax.plot(s.time * 1e3, s.spring_torque, lw=1.0, label=f"{pct:.1f} % on")
    ax.axhline(load_torque, color="k", ls="--", lw=0.8, label="Tout")
    ax.set(xlabel="time [ms]", ylabel="spring torque [N·m]",
           title="Fig. 6: first period for on-times of 0.2-0.7 % of the period")
    ax.legend(ncol=2, fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def figure7(rows: list[Table3Row], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for r in rows:
        line, = ax.plot(r.grid, r.grid_errors, marker=".", lw=1.0, label=f"ζ = {r.zeta:.2f}")
        ax.plot([r.continuous_ts_percent], [r.continuous_error_norm], marker="*", ms=10,
                color=line.get_color())
    ax.set(xlabel="on-time [% of period]", ylabel="‖y − Tout‖ [N·m·s^0.5]",
           title="Fig. 7: error norm against on-time per damping ratio (★ continuous optimum)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)

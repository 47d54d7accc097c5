"""PNG plots of a recorded run (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..figures import save_figure
from .run import Run


def plot_run(run: Run, out: Path) -> list[Path]:
    """Spring torque against setpoint, shaft speeds, energies, per-period error."""
    t, s = run.state_t, run.state
    paths = []
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(t, s["spring_torque"], lw=0.8, label="spring torque y")
    if run.setpoint.size:
        ax.step(run.setpoint_t, run.setpoint, where="post", color="k", lw=1.0, ls="--", label="setpoint")
    ax.set(xlabel="simulated time [s]", ylabel="torque [N·m]", title="Spring torque against the setpoint")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    paths.append(save_figure(fig, out / "torque.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    a1.plot(t, s["flywheel_speed"], lw=0.8, label="flywheel ω1")
    a1.set(ylabel="[rad/s]")
    a1.legend(loc="best")
    a2.plot(t, s["spring_input_speed"], lw=0.6, alpha=0.6, label="spring input ω2")
    a2.plot(t, s["output_speed"], lw=1.0, label="output ω3")
    a2.set(xlabel="simulated time [s]", ylabel="[rad/s]")
    a2.legend(loc="best")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.set_title("Shaft speeds")
    paths.append(save_figure(fig, out / "speeds.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for key, label in (("flywheel_energy", "flywheel"), ("output_energy", "output (vehicle)"),
                       ("spring_energy", "spring"), ("dissipated", "damper loss (cumulative)"),
                       ("load_work", "load work (cumulative)"), ("input_work", "input work (cumulative)")):
        ax.plot(t, s[key] / 1e3, lw=1.0, label=label)
    ax.set(xlabel="simulated time [s]", ylabel="energy [kJ]", title="Energies")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(save_figure(fig, out / "energies.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    if run.cycles:
        ax.semilogy([c.period_start for c in run.cycles],
                    np.maximum([c.tracking_error for c in run.cycles], 1e-12), ".", ms=3)
    ax.set(xlabel="period start [s]", ylabel="‖y − T‖ over the period [N·m·s^0.5]",
           title="Per-period tracking error (exact, from the period reports)")
    ax.grid(alpha=0.3, which="both")
    paths.append(save_figure(fig, out / "period_error.png"))
    return paths

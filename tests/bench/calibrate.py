"""The machine calibration figure every benchmark prints: how fast this machine is right now.

These machines differ up to 7x in speed between sessions, so a figure means
little without one: a pure Python loop of three million additions (the
figure the project's notes quote: 0.09-0.2 s on a fast session, 0.63-1.45 s
on a slow one) and a numpy-heavy model run (60 s simulated of clutch pulses
against 600 N*m, the flywheel running empty: the sequential path). Best of
three each, in the same run as the figures they calibrate. Beside them, the
share of CPU time the hypervisor stole (/proc/stat) during the calibration,
and (:func:`run_steal`, at a benchmark's end) over its whole run.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any


def python_loop_s(n: int = 3_000_000, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        x = 0
        for i in range(n):
            x += i
        best = min(best, time.perf_counter() - t)
    return best


def model_60s_s(repeat: int = 3) -> float:
    """The exact model: 60 s simulated, 1200 clutch periods, 1 kHz samples, events all the way."""
    from cvt_sim.model import Actuator, Plant, PwmCommand

    cmds = [PwmCommand(Actuator.CLUTCH, 4e-4, 0.05, 600.0)] * 1200
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        Plant().run_periods(cmds, 1e-3)
        best = min(best, time.perf_counter() - t)
    return best


def cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, all) clock ticks of every CPU since boot, from /proc/stat; None where there is none.

    Steal is time the hypervisor gave this VM's CPUs to someone else: on a shared
    VM it can take 40 % of the CPU for minutes, and every timing figure with it.
    """
    try:
        with open("/proc/stat", encoding="utf-8") as f:
            ticks = [int(x) for x in f.readline().split()[1:9]]  # user .. steal (guest time is in user)
    except (OSError, ValueError):
        return None
    return (ticks[7] if len(ticks) == 8 else 0), sum(ticks)


def steal_share(since: tuple[int, int] | None) -> float | None:
    """The share of all CPU time stolen by the hypervisor from ``since`` (cpu_ticks()) to now."""
    now = cpu_ticks()
    if since is None or now is None or now[1] <= since[1]:
        return None
    return (now[0] - since[0]) / (now[1] - since[1])


_started: tuple[int, int] | None = None  # cpu_ticks() when calibration() began: the run's start


def calibration() -> dict[str, Any]:
    """The figures, and one line saying what machine this is."""
    global _started
    _started = cpu_ticks()
    cal = {"python_loop_3m_s": python_loop_s(), "model_60s_s": model_60s_s(), "cpus": os.cpu_count(),
           "cpu": cpu_model()}
    cal["steal_share"] = steal_share(_started)
    return cal


def describe(cal: dict[str, Any]) -> str:
    steal = cal.get("steal_share")
    return (f"machine: {cal['cpus']} x {cal['cpu']}; calibration: 3M-iteration Python loop "
            f"{cal['python_loop_3m_s']:.3f} s, a 60 s model run with events {cal['model_60s_s'] * 1e3:.1f} ms"
            + (f"; hypervisor steal {steal:.0%} of the CPU time meanwhile" if steal is not None else ""))


def run_steal(cal: dict[str, Any]) -> str:
    """Add the steal over the whole run so far to ``cal`` (``steal_share_run``); the line that says it."""
    steal = steal_share(_started)
    cal["steal_share_run"] = steal
    if steal is None:
        return "hypervisor steal over the run: not known here (no /proc/stat)"
    return (f"hypervisor steal over the run: {steal:.0%} of the CPU time"
            + (" (timing figures are then the host's, not this code's)" if steal > 0.05 else ""))

"""The machine calibration figure every benchmark prints: how fast this machine is right now.

These machines differ up to 7x in speed between sessions, so a figure means
little without one: a pure Python loop of three million additions (the
figure the project's notes quote: 0.09-0.2 s on a fast session, 0.63-1.45 s
on a slow one) and a numpy-heavy model run (60 s simulated of clutch pulses
against 600 N*m, the flywheel running empty: the sequential path). Best of
three each, in the same run as the figures they calibrate.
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


def calibration() -> dict[str, Any]:
    """The figures, and one line saying what machine this is."""
    cal = {"python_loop_3m_s": python_loop_s(), "model_60s_s": model_60s_s(), "cpus": os.cpu_count(),
           "cpu": cpu_model()}
    return cal


def describe(cal: dict[str, Any]) -> str:
    return (f"machine: {cal['cpus']} x {cal['cpu']}; calibration: 3M-iteration Python loop "
            f"{cal['python_loop_3m_s']:.3f} s, a 60 s model run with events {cal['model_60s_s'] * 1e3:.1f} ms")

"""Drive cycles: a speed trace turned into the torque the output shaft must deliver.

A trace is a CSV of ``t`` [s] and ``speed`` [m/s] (lines starting with
``#`` are comments), linear between points. The demand on the spring is
what the car needs to follow it: the inertial torque of the output
(I3 * dv/dt / r, I3 holding the car's mass) plus the road load at that
speed. A driver does not jerk: the acceleration is averaged over
``smoothing`` seconds, so the demand ramps instead of stepping at each
corner of the trace. Negative demand is braking, which the controller
does regeneratively through the brake.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .modes import FloatArray
from .params import Parameters
from .roadload import RoadLoad


@dataclass(frozen=True)
class SpeedTrace:
    time: FloatArray   # [s], strictly increasing from 0
    speed: FloatArray  # [m/s]

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    def at(self, t: float) -> float:
        return float(np.interp(t, self.time, self.speed))


def load_speed_trace(path: str | Path) -> SpeedTrace:
    """Read a ``t,speed`` CSV; errors name the row and field."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    except OSError as exc:
        raise ValueError(f"{p}: cannot read speed trace: {exc.strerror}") from None
    rows = list(csv.DictReader(io.StringIO("\n".join(lines))))
    if not rows or "t" not in rows[0] or "speed" not in rows[0]:
        raise ValueError(f"{p}: expected CSV columns t [s], speed [m/s]")
    ts: list[float] = []
    vs: list[float] = []
    for i, r in enumerate(rows):
        try:
            t, v = float(r["t"]), float(r["speed"])
        except (TypeError, ValueError):
            raise ValueError(f"{p}: row {i + 1}: t and speed must be numbers, got {r!r}") from None
        if not (math.isfinite(t) and math.isfinite(v)) or abs(v) > 100.0:
            raise ValueError(f"{p}: row {i + 1}: speed = {v!r} is out of range: allowed finite [-100, 100] [m/s]")
        if ts and t <= ts[-1]:
            raise ValueError(f"{p}: row {i + 1}: t = {t!r} must be greater than the row before ({ts[-1]!r})")
        ts.append(t)
        vs.append(v)
    if len(ts) < 2 or ts[0] != 0.0:
        raise ValueError(f"{p}: a trace needs at least two rows, the first at t = 0")
    return SpeedTrace(np.array(ts), np.array(vs))


@dataclass(frozen=True)
class TorqueDemand:
    time: FloatArray    # [s], uniform
    torque: FloatArray  # spring torque demand [N*m]
    speed: FloatArray   # the trace's speed there [m/s]

    def at(self, t: float) -> float:
        return float(np.interp(t, self.time, self.torque))


def torque_demand(trace: SpeedTrace, params: Parameters, *, step: float = 0.01,
                  smoothing: float = 1.0) -> TorqueDemand:
    """The output torque [N*m] that follows ``trace`` with the car of ``params``.

    The road load is the car's (rolling resistance, drag, grade) whether or not
    the plant applies it: the demand is what the road asks for.
    """
    if not (0.0 < step <= 1.0):
        raise ValueError(f"step = {step!r} is out of range: allowed (0, 1] [s]")
    t = np.arange(0.0, trace.duration + 0.5 * step, step)
    v = np.interp(t, trace.time, trace.speed)
    a = np.gradient(v, t)
    n = max(1, round(smoothing / step))
    if n > 1:
        kernel = np.ones(n) / n
        a = np.convolve(np.pad(a, (n // 2, n - 1 - n // 2), mode="edge"), kernel, mode="valid")
    road = RoadLoad.from_params(params)
    r = params.wheel_radius
    # The demand on the spring beyond any constant load the plant adds itself.
    demand = params.output_inertia * a / r + road.torques(v / r) + params.load_torque
    return TorqueDemand(t, demand, v)

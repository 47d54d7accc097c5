"""``setpoint``: torque profiles on ``/cvt/torque_setpoint`` (std_msgs/Float64, N*m).

``profile``: ``constant`` (``value``), ``steps`` (``times`` [s] and ``values``:
each value holds from its time on), ``ramp`` (from ``value`` at ``rate`` N*m/s,
clamped to ``limit``), ``sine`` (``offset`` + ``amplitude`` sin(2 pi
``frequency`` t)), ``table`` (``file``: YAML {t: [...], torque: [...]} or a
CSV with columns t,torque; linear between points, held after the last), or
``drive_cycle`` (``file``: a speed trace, CSV t [s], speed [m/s]; the torque
the car of the model parameters needs to follow it, road load included:
cvt_sim.model.drivecycle). Time is the node's clock from its start
(simulated time with use_sim_time).

With ``preview_horizon`` > 0 it also publishes ``/cvt/torque_preview``
(TorquePreview): the profile at ``preview_interval`` from 0.1 s ago to
``preview_horizon`` ahead, which the ``predictive`` controller aims at.
"""

from __future__ import annotations

import bisect
import csv
import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from std_msgs.msg import Float64, String

from cvt_sim_interfaces.msg import TorquePreview

from ..model import yaml_numbers
from .base import CvtNode, ros_time, run_node
from .qos import COMMAND_QOS, LATCHED_QOS

if TYPE_CHECKING:
    from ..model import Parameters

PREVIEW_HISTORY = 0.1  # [s] of the past each preview repeats
PROFILES = ("constant", "steps", "ramp", "sine", "table", "drive_cycle")
Profile = Callable[[float], float]


def load_table(path: str) -> tuple[list[float], list[float]]:
    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        doc = yaml_numbers.load(p.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or "t" not in doc or "torque" not in doc:
            raise ValueError(f"{p}: expected a mapping with lists 't' [s] and 'torque' [N*m]")
        ts, vs = [float(v) for v in doc["t"]], [float(v) for v in doc["torque"]]
    else:
        with p.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        if not rows or "t" not in rows[0] or "torque" not in rows[0]:
            raise ValueError(f"{p}: expected CSV columns t [s], torque [N*m]")
        ts, vs = [float(r["t"]) for r in rows], [float(r["torque"]) for r in rows]
    if len(ts) != len(vs) or not ts or any(b <= a for a, b in itertools.pairwise(ts)):
        raise ValueError(f"{p}: 't' must be strictly increasing and as long as 'torque'")
    if not all(math.isfinite(v) for v in ts + vs):
        raise ValueError(f"{p}: every t and torque must be finite")
    return ts, vs


def make_profile(kind: str, *, value: float = 0.0, times: list[float] | None = None,
                 values: list[float] | None = None, rate: float = 0.0, limit: float = math.inf,
                 offset: float = 0.0, amplitude: float = 0.0, frequency: float = 0.0,
                 file: str = "", params: "Parameters | None" = None) -> Profile:
    """The setpoint [N*m] as a function of time [s] since start."""
    if kind == "constant":
        return lambda t: value
    if kind == "steps":
        ts, vs = list(times or []), list(values or [])
        if not ts or len(ts) != len(vs) or any(b <= a for a, b in itertools.pairwise(ts)):
            raise ValueError("steps: 'times' must be increasing and as long as 'values'")
        return lambda t: vs[max(bisect.bisect_right(ts, t) - 1, 0)] if t >= ts[0] else value
    if kind == "ramp":
        lim = abs(limit)
        return lambda t: max(-lim, min(lim, value + rate * t))
    if kind == "sine":
        return lambda t: offset + amplitude * math.sin(2.0 * math.pi * frequency * t)
    if kind == "table":
        ts, vs = load_table(file)

        def table(t: float) -> float:
            if t <= ts[0]:
                return vs[0]
            if t >= ts[-1]:
                return vs[-1]
            i = bisect.bisect_right(ts, t) - 1
            w = (t - ts[i]) / (ts[i + 1] - ts[i])
            return vs[i] + w * (vs[i + 1] - vs[i])
        return table
    if kind == "drive_cycle":
        from ..model import Parameters
        from ..model.drivecycle import load_speed_trace, torque_demand

        return torque_demand(load_speed_trace(file), params or Parameters()).at
    raise ValueError(f"profile = {kind!r} is not allowed: one of {', '.join(PROFILES)}")


class SetpointNode(CvtNode):
    def __init__(self) -> None:
        super().__init__("setpoint")
        params = self.declare_model()  # the car, for drive_cycle
        d = self.declare_parameter
        d("profile", "constant", ParameterDescriptor(description=f"one of {', '.join(PROFILES)}"))
        d("value", 600.0, ParameterDescriptor(description="constant value / ramp start / before the first step [N*m]"))
        d("times", [0.0], ParameterDescriptor(description="steps: switch times [s]"))
        d("values", [600.0], ParameterDescriptor(description="steps: values [N*m]"))
        d("rate", 0.0, ParameterDescriptor(description="ramp rate [N*m/s]"))
        d("limit", 12500.0, ParameterDescriptor(description="ramp clamp |T| [N*m]"))
        d("offset", 0.0, ParameterDescriptor(description="sine offset [N*m]"))
        d("amplitude", 0.0, ParameterDescriptor(description="sine amplitude [N*m]"))
        d("frequency", 0.0, ParameterDescriptor(description="sine frequency [Hz]"))
        d("file", "", ParameterDescriptor(description="table: YAML or CSV file of t [s], torque [N*m]; "
                                                    "drive_cycle: CSV of t [s], speed [m/s]"))
        d("preview_horizon", 1.0, ParameterDescriptor(
            description="torque_preview: how far ahead [s], [0, 10]; 0 = off"))
        d("preview_interval", 0.005, ParameterDescriptor(description="torque_preview: point spacing [s], (0, 1]"))
        d("publish_rate_hz", 20.0, ParameterDescriptor(description="publication rate [Hz], (0, 1000]"))
        d("start_with_plant", True, ParameterDescriptor(
            description="start the profile at the plant's time 0 (its epoch, from /cvt/parameters; until then "
                        "the profile's first value is published), else at this node's start"))
        g = lambda name: self.get_parameter(name).value
        self.profile = make_profile(
            str(g("profile")), value=float(g("value")), times=[float(v) for v in g("times")],
            values=[float(v) for v in g("values")], rate=float(g("rate")), limit=float(g("limit")),
            offset=float(g("offset")), amplitude=float(g("amplitude")), frequency=float(g("frequency")),
            file=str(g("file")), params=params)
        self.preview_horizon = float(g("preview_horizon"))
        self.preview_interval = float(g("preview_interval"))
        if not 0.0 <= self.preview_horizon <= 10.0:
            raise ValueError(f"preview_horizon = {self.preview_horizon!r} is out of range: allowed [0, 10] [s]")
        if not 0.0 < self.preview_interval <= 1.0:
            raise ValueError(f"preview_interval = {self.preview_interval!r} is out of range: allowed (0, 1] [s]")
        self.grid: dict[int, float] = {}  # preview grid index -> profile value [N*m]
        # As deep as the setpoints: a reader decides how many it keeps (the controller the
        # newest), and a recorder gets every one.
        self.pub_preview = self.create_publisher(TorquePreview, "/cvt/torque_preview", COMMAND_QOS) \
            if self.preview_horizon > 0 else None
        rate = float(g("publish_rate_hz"))
        if not 0.0 < rate <= 1000.0:
            raise ValueError(f"publish_rate_hz = {rate!r} is out of range: allowed (0, 1000] [Hz]")
        self.pub = self.create_publisher(Float64, "/cvt/torque_setpoint", COMMAND_QOS)
        self.t0: float | None = None
        self.last_tick_ns: int | None = None  # the clock at the last publish [ns]
        self.last_seen_ns = -1  # the clock at the last look of tick_if_still [ns]
        if bool(g("start_with_plant")):
            # Profile time 0 is the plant's time 0, from its latched parameters (its epoch):
            # a late joiner gets them, where the first samples may have passed it by. A
            # reset moves the epoch, and the profile starts again with the plant.
            self.create_subscription(String, "/cvt/parameters", self.on_plant_parameters, LATCHED_QOS)
        else:
            self.t0 = self.get_clock().now().nanoseconds / 1e9
            self.tick()
        if bool(g("use_sim_time")):
            # Simulated time stands still before /clock starts, and while a lockstep
            # plant waits for the controller, which may itself wait for a preview
            # published before its reader had matched this writer (and so lost): the
            # timer below does not fire then. Repeat the last values on the steady
            # clock meanwhile; they are the same values, so the run does not change.
            self.create_timer(0.1, self.tick_if_still, clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0 / rate, self.tick)

    def on_plant_parameters(self, msg: String) -> None:
        doc = yaml_numbers.load(msg.data)
        epoch = doc.get("epoch_ns") if isinstance(doc, dict) else None
        if not isinstance(epoch, int):
            return
        if self.t0 != epoch / 1e9:
            self.t0 = epoch / 1e9
            self.tick()  # at once: the controller has the profile before the plant's first sample

    def tick_if_still(self) -> None:
        """Publish again when the clock has not moved since the last look (0.1 s of steady time ago).

        Wherever it stands: a lockstep plant that published period 0 and waits
        for the controller leaves it short of this node's next tick, and the
        controller may have missed the first values (its readers not matched yet).
        """
        now = self.get_clock().now().nanoseconds
        if self.last_tick_ns is not None and now == self.last_seen_ns:
            self.tick()
        self.last_seen_ns = now

    def tick(self) -> None:
        if self.t0 is None:
            # Before the plant's time 0: the profile's first value, so that a controller that
            # waits for a setpoint (wait_for_setpoint) has it when the plant starts.
            self.pub.publish(Float64(data=float(self.profile(0.0))))
            return
        now_ns = self.get_clock().now().nanoseconds
        self.last_tick_ns = now_ns
        t = max(now_ns / 1e9 - self.t0, 0.0)
        self.pub.publish(Float64(data=float(self.profile(t))))
        if self.pub_preview is not None:
            # Points on a fixed grid of profile time (every message agrees where they
            # overlap), from PREVIEW_HISTORY back: a reader a little behind this node's
            # clock (lockstep) still finds its present in it.
            dt = self.preview_interval
            first = max(math.floor((t - PREVIEW_HISTORY) / dt), 0)
            n = round((self.preview_horizon + PREVIEW_HISTORY) / dt) + 1
            msg = TorquePreview()
            msg.header.stamp = ros_time(now_ns - round((t - first * dt) * 1e9))
            msg.interval = dt
            # Consecutive previews share all but their newest points: each grid point
            # is evaluated once (a drive cycle's profile is not free at 100 Hz).
            for i in [i for i in self.grid if i < first]:
                del self.grid[i]
            for i in range(first, first + n):
                if i not in self.grid:
                    self.grid[i] = float(self.profile(i * dt))
            msg.torque = [self.grid[i] for i in range(first, first + n)]
            self.pub_preview.publish(msg)


def main(args: list[str] | None = None) -> None:
    run_node(SetpointNode, "setpoint", args)


if __name__ == "__main__":
    main()

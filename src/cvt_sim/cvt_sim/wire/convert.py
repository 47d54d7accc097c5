"""Messages and the core, both ways, without ROS: stamps, commands, reports, sample streams.

Messages are read duck-typed (any object with the message's attributes:
rclpy's classes, rosbags' decoded ones), and written as CDR bytes through
the fixed layouts of :mod:`.cdr`, which is what the plant publishes.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..model.commands import PwmCommand
from ..model.engine import PeriodRun
from ..model.faults import Faults
from ..model.modes import TH1, TH2, TH3, W1, W3, FloatArray
from ..model.report import PeriodReport
from ..model.roadload import state_of_charge
from ..model.samples import WORK_DISSIPATED, WORK_INPUT, WORK_LOAD
from .cdr import Layout

NS = 1_000_000_000
JOINTS = ("flywheel", "spring_input", "output")
# PlantState's fields from here to the end are known only when a sample goes out.
LIVE_FIELDS_FROM = "watchdog_active"


def stamp_ns(msg: Any) -> int:
    """A message's header stamp [ns]."""
    return int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)


def stamp_parts(ns: Any) -> tuple[Any, Any]:
    """(sec, nanosec) of a time [ns], for an int or an integer array."""
    return ns // NS, ns % NS


class StateSample(NamedTuple):
    """What a controller reads of a PlantState sample."""

    stamp_ns: int
    period_index: int
    period_start: float     # [s]
    time_in_period: float   # [s]
    state: FloatArray       # x = [theta1, theta3, omega1, omega3, theta2]
    load_torque: float      # [N*m]
    input_torque: float     # [N*m]
    received_ns: int = 0    # when the reader's middleware received it, on the reader's clock (0: not known)

    @property
    def time(self) -> float:
        """The sample's simulated time [s]."""
        return self.period_start + self.time_in_period


def state_sample(m: Any) -> StateSample:
    """From a PlantState message, or a record of its fixed layout (:meth:`Wire.state_record`)."""
    if isinstance(m, np.void):
        x = np.array([m["flywheel_angle"], m["output_angle"], m["flywheel_speed"], m["output_speed"],
                      m["spring_input_angle"]], dtype=float)
        return StateSample(int(m["header.stamp.sec"]) * NS + int(m["header.stamp.nanosec"]), int(m["period_index"]),
                           float(m["period_start"]), float(m["time_in_period"]), x, float(m["load_torque"]),
                           float(m["input_torque"]))
    x = np.array([m.flywheel_angle, m.output_angle, m.flywheel_speed, m.output_speed, m.spring_input_angle],
                 dtype=float)
    return StateSample(stamp_ns(m), int(m.period_index), float(m.period_start), float(m.time_in_period), x,
                       float(m.load_torque), float(m.input_torque))


def command_from_msg(msg: Any) -> PwmCommand:
    """The core's command from a PwmCommand message; a bad field raises the command's Refusal."""
    return PwmCommand(msg.actuator, float(msg.on_time), float(msg.period), float(msg.torque_reference))


def report_fields(r: PeriodReport, epoch_ns: int) -> dict[str, Any]:
    """The CycleReport fields of a period report; stamped at the period's end."""
    sec, nsec = stamp_parts(epoch_ns + round((r.start + r.duration) * 1e9))
    return {
        "header.stamp.sec": sec, "header.stamp.nanosec": nsec, "period_index": r.period_index,
        "period_start": r.start, "period": r.duration, "actuator": int(r.command.actuator),
        "on_time": r.command.on_time, "torque_reference": r.command.torque_reference,
        "integral_torque": r.integral_torque, "integral_torque_sq": r.integral_torque_sq,
        "mean_torque": r.mean_torque, "peak_torque": r.peak_torque, "min_torque": r.min_torque,
        "tracking_error": r.tracking_error, "rms_error": r.rms_error, "input_work": r.input_work,
        "load_work": r.load_work, "dissipated": r.dissipated,
        "spring_energy_change": r.stored_end.spring - r.stored_start.spring,
        "flywheel_energy_change": r.stored_end.flywheel - r.stored_start.flywheel,
        "mode_changes": r.mode_changes,
    }


@dataclass
class EncodedPeriod:
    """A period's messages, serialized: one entry per sample, and the report."""

    times_ns: NDArray[np.int64]  # simulated time of each sample [ns]
    joint_states: list[bytes]
    spring_torque: list[bytes]
    state: list[bytes]           # PlantState up to its live fields (Wire.finish_state completes it)
    clock: list[bytes]
    cycle: bytes
    period_index: int
    end_ns: int                  # the period's end, simulated [ns]


class Wire:
    """The plant's streams as fixed CDR layouts (built once; they read the ``.msg`` files)."""

    @cached_property
    def joint_state(self) -> Layout:
        n = len(JOINTS)
        return Layout("sensor_msgs/msg/JointState", constants={"name": list(JOINTS)},
                      lengths={"position": n, "velocity": n, "effort": n})

    @cached_property
    def float64(self) -> Layout:
        return Layout("std_msgs/msg/Float64")

    @cached_property
    def plant_state(self) -> Layout:
        return Layout("cvt_sim_interfaces/msg/PlantState")

    @cached_property
    def clock(self) -> Layout:
        return Layout("rosgraph_msgs/msg/Clock")

    @cached_property
    def cycle_report(self) -> Layout:
        return Layout("cvt_sim_interfaces/msg/CycleReport")

    @cached_property
    def live_fields(self) -> tuple[str, ...]:
        """PlantState's fields from LIVE_FIELDS_FROM to the end, in wire order."""
        names = self.plant_state.fields
        return names[names.index(LIVE_FIELDS_FROM):]

    @cached_property
    def _state_tail(self) -> tuple[int, struct.Struct]:
        return self.plant_state.tail(LIVE_FIELDS_FROM)

    def state_record(self, data: bytes) -> np.void | None:
        """The fields of a serialized PlantState of this layout, or None (another version of the message)."""
        try:
            return self.plant_state.decode(data)
        except ValueError:
            return None

    @cached_property
    def _state_head(self) -> Callable[[bytes], tuple[Any, ...] | None]:
        return self.plant_state.picker("header.stamp.sec", "header.stamp.nanosec", "period_index",
                                       "period_start", "time_in_period")

    def state_head(self, data: bytes) -> tuple[int, int, float, float] | None:
        """(stamp [ns], period_index, period_start [s], time_in_period [s]) of a serialized
        PlantState of this layout, or None (another version of the message)."""
        got = self._state_head(data)
        if got is None:
            return None
        sec, nsec, k, start, t = got
        return sec * NS + nsec, k, start, t

    def finish_state(self, head: bytes, *live: Any) -> bytes:
        """A PlantState's bytes with its live fields (watchdog_active on) filled in."""
        off, packer = self._state_tail
        return head[:off] + packer.pack(*live)

    def encode_period(self, run: PeriodRun, epoch_ns: int, faults: Faults, params: Any, *,
                      with_clock: bool = False) -> EncodedPeriod:
        """Every message of one period: three per sample (and /clock), and the report."""
        n = len(run)
        s = run.samples
        x = s.state
        exact_angles = np.column_stack([x[:, TH1], x[:, TH2], x[:, TH3]])
        exact_speeds = np.column_stack([x[:, W1], s.omega2, x[:, W3]])
        key = (run.period_index, int(run.times_ns[0]) if n else 0)
        angles, speeds = faults.measure(exact_angles, exact_speeds, key)
        stamps = epoch_ns + run.times_ns
        sec, nsec = stamp_parts(stamps)
        y = s.spring_torque
        damper = s.damper_torque
        joint = self.joint_state.encode({
            "header.stamp.sec": sec, "header.stamp.nanosec": nsec, "position": angles, "velocity": speeds,
            "effort": np.column_stack([np.full(n, run.input_torque), y, y + damper])}, n)
        torque = self.float64.encode({"data": y}, n)
        assert s.work is not None
        state = self.plant_state.encode({
            "header.stamp.sec": sec, "header.stamp.nanosec": nsec, "mode": s.mode,
            "period_index": run.period_index, "period_start": run.period_start_ns / 1e9,
            "time_in_period": run.offsets,
            "flywheel_angle": angles[:, 0], "spring_input_angle": angles[:, 1], "output_angle": angles[:, 2],
            "flywheel_speed": speeds[:, 0], "spring_input_speed": speeds[:, 1], "output_speed": speeds[:, 2],
            "deflection": angles[:, 1] - angles[:, 2], "spring_torque": y, "damper_torque": damper,
            "load_torque": run.load_torque, "input_torque": run.input_torque,
            "vehicle_speed": params.wheel_radius * x[:, W3],
            "flywheel_state_of_charge": state_of_charge(params, x[:, W1]),
            "flywheel_energy": run.stored[:, 0], "output_energy": run.stored[:, 1],
            "spring_energy": run.stored[:, 2], "input_work": s.work[:, WORK_INPUT],
            "load_work": s.work[:, WORK_LOAD], "dissipated": s.work[:, WORK_DISSIPATED],
            "energy_residual": run.residual}, n)
        clock = self.clock.encode({"clock.sec": sec, "clock.nanosec": nsec}, n) if with_clock else []
        cycle = self.cycle_report.encode(report_fields(run.report, epoch_ns), 1)[0]
        end_ns = run.period_start_ns + run.command.period_ns
        return EncodedPeriod(run.times_ns, joint, torque, state, clock, cycle, run.period_index, end_ns)

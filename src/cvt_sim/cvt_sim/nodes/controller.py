"""``controller``: torque setpoint in, one PWM command per period out.

Subscribes ``/cvt/torque_setpoint`` (std_msgs/Float64, N*m: positive drives
through the clutch, negative brakes regeneratively through the brake, zero
releases both) and ``/cvt/state``. On the first sample of each period it
predicts, with the exact model and the measured state, the state at the
next period boundary and sends the command for that period:

- ``threshold``: the paper's rule, on until the spring torque exceeds the
  reference by ``threshold_margin`` (1 %), the switch instant predicted
  (a 0.3 ms pulse falls between samples);
- ``optimal``: the paper's Optimization I, the on-time minimising the
  predicted integral of (y - T)^2 over the period.

A setpoint that is not finite or beyond the spring's capacity
(``max_spring_torque``) is refused with a logged reason; the last valid one
is kept.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from cvt_sim_interfaces.msg import PlantState
from cvt_sim_interfaces.msg import PwmCommand as PwmCommandMsg

from ..model import Actuator, Plant, PwmCommand, optimal_on_time, threshold_on_time
from .common import (
    COMMAND_QOS,
    LATEST_QOS,
    STREAM_QOS,
    RateLimitedLog,
    accepted,
    check_unknown_overrides,
    declare_model_parameters,
    refused,
    run_node,
    validate_changes,
)

STRATEGIES = ("threshold", "optimal")


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        self.params = declare_model_parameters(self)
        self.declare_parameter("strategy", "threshold", ParameterDescriptor(
            description=f"on-time rule: one of {', '.join(STRATEGIES)}"))
        self.declare_parameter("threshold_margin", 0.01, ParameterDescriptor(
            description="threshold rule: switch off at (1 + margin) * |T| [-], in [0, 1]"))
        self.strategy = self._check_strategy(str(self.get_parameter("strategy").value))
        self.margin = float(self.get_parameter("threshold_margin").value)
        self.model = Plant(self.params)
        self.setpoint = 0.0
        self.sent_for: int = -1  # period index the last command was computed for
        self.epoch: int | None = None  # the plant's stamp at simulated time 0 [ns]
        self.current = PwmCommand(period=self.params.pwm_period)
        self.log = RateLimitedLog(self)
        self.pub = self.create_publisher(PwmCommandMsg, "/cvt/pwm_cmd", COMMAND_QOS)
        # The state first (the executor serves subscriptions in creation order), and
        # only the latest setpoint kept: a flood of setpoints never delays a command.
        self.create_subscription(PlantState, "/cvt/state", self.on_state, STREAM_QOS)
        self.create_subscription(Float64, "/cvt/torque_setpoint", self.on_setpoint, LATEST_QOS)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        check_unknown_overrides(self)
        self.get_logger().info(f"controller: {self.strategy} strategy, period {self.params.pwm_period:g} s")

    @staticmethod
    def _check_strategy(name: str) -> str:
        if name not in STRATEGIES:
            raise ValueError(f"strategy = {name!r} is not allowed: one of {', '.join(STRATEGIES)}")
        return name

    def on_set_parameters(self, params: list[Parameter]) -> Any:
        for p in params:
            if p.name == "strategy" and p.value not in STRATEGIES:
                return refused(f"strategy = {p.value!r} is not allowed: one of {', '.join(STRATEGIES)}")
            if p.name == "threshold_margin" and not (isinstance(p.value, float) and 0.0 <= p.value <= 1.0):
                return refused(f"threshold_margin = {p.value!r} is out of range: allowed [0, 1]")
        new, reason = validate_changes(self.params, params)
        if new is None:
            return refused(reason)
        for p in params:
            if p.name == "strategy":
                self.strategy = str(p.value)
            elif p.name == "threshold_margin":
                self.margin = float(p.value)
        if new != self.params:
            self.params = new
            self.model = Plant(new)
        return accepted()

    def on_setpoint(self, msg: Float64) -> None:
        value = msg.data
        cap = self.params.max_spring_torque
        if not math.isfinite(value) or abs(value) > cap:
            self.log.warn("setpoint", f"torque setpoint {value!r} refused: allowed finite values in "
                          f"[-{cap:g}, {cap:g}] N*m (max_spring_torque); keeping {self.setpoint:g} N*m")
            return
        self.setpoint = float(value)

    def on_state(self, msg: PlantState) -> None:
        k = int(msg.period_index)
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        # The plant's time origin: stamp less its simulated time. A reset or a
        # restarted plant moves it (or sends the period index back): it runs no
        # command of ours now.
        epoch = stamp - round((k * self.params.pwm_period + float(msg.time_in_period)) * 1e9)
        moved = self.epoch is not None and abs(epoch - self.epoch) > 0.5e9 * self.params.pwm_period
        if k < self.sent_for or moved:
            self.get_logger().info(f"plant restarted or reset (period {self.sent_for} -> {k}, time origin moved "
                                   f"{0 if self.epoch is None else (epoch - self.epoch) / 1e9:+.3f} s): "
                                   "resynchronising")
            self.sent_for = -1
            self.current = PwmCommand(period=self.params.pwm_period)
        self.epoch = epoch
        if k <= self.sent_for or msg.time_in_period > 0.5 * self.current.period:
            return  # answer each period once, early in it
        period = self.params.pwm_period
        x = np.array([msg.flywheel_angle, msg.output_angle, msg.flywheel_speed, msg.output_speed,
                      msg.spring_input_angle])
        model = self.model
        model.reset(self.current)  # the command the plant is running now (sent a period ago)
        model.set_torques(load_torque=msg.load_torque, input_torque=msg.input_torque)
        model.offset = min(float(msg.time_in_period), self.current.period)
        model.set_state(x)
        # Where will the machine be when the next period starts? (advance_to closes
        # the period there, so the model then stands at that period's start.)
        model.advance_to(model.period_end)
        self.sent_for = k
        cmd = self.decide(model, period)
        self.current = cmd
        out = PwmCommandMsg()
        out.header.stamp = self.get_clock().now().to_msg()
        out.actuator = int(cmd.actuator)
        out.period = cmd.period
        out.on_time = cmd.on_time
        out.torque_reference = cmd.torque_reference
        self.pub.publish(out)

    def decide(self, model: Plant, period: float) -> PwmCommand:
        ref = self.setpoint
        if ref == 0.0:
            return PwmCommand(Actuator.NONE, 0.0, period, 0.0)
        actuator = Actuator.CLUTCH if ref > 0 else Actuator.BRAKE
        if self.strategy == "optimal":
            on, _ = optimal_on_time(model, ref, period=period, actuator=actuator, grid=24)
        else:
            on = threshold_on_time(model, ref, margin=self.margin, period=period, actuator=actuator)
        return PwmCommand(actuator, min(max(on, 0.0), period), period, ref)


def main(args: list[str] | None = None) -> None:
    run_node(ControllerNode, "controller", args)


if __name__ == "__main__":
    main()

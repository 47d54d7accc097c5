"""``/diagnostics`` (diagnostic_msgs/DiagnosticArray) once a second of wall time, from a node's health status."""

from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ..health import Status
from .qos import QUIET_PUB

PERIOD = 1.0  # [s] of wall time between reports (steady: a lockstep plant's /clock may stand still)
HARDWARE_ID = "cvt_sim"


class DiagnosticsPublisher:
    """Publishes ``report()`` on /diagnostics every PERIOD, as rqt_robot_monitor and Foxglove read it."""

    def __init__(self, node: Node, report: Callable[[], Status]) -> None:
        self.node = node
        self.report = report
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10, event_callbacks=QUIET_PUB)
        self.timer = node.create_timer(PERIOD, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self) -> None:
        st = self.report()
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(level=bytes([int(st.level)]), name=st.name, message=st.message,
                                       hardware_id=HARDWARE_ID,
                                       values=[KeyValue(key=k, value=v) for k, v in st.values.items()])]
        self.pub.publish(msg)
